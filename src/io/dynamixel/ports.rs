//! What is plugged in: serial ports (to name them when the configured one is missing) and the
//! FTDI latency timer of the U2D2, whose 16 ms default caps the bus at ~60 exchanges per
//! second unless a udev rule sets it to 1 ms.

use std::path::{Path, PathBuf};

/// USB vendor/product of the U2D2 (an FTDI FT232H).
pub const U2D2_VID_PID: (u16, u16) = (0x0403, 0x6014);

/// One serial port the system knows about.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PortInfo {
    pub name: String,
    /// USB vendor:product, if it is a USB device.
    pub usb: Option<(u16, u16)>,
    pub product: Option<String>,
}

impl PortInfo {
    pub fn looks_like_u2d2(&self) -> bool {
        self.usb == Some(U2D2_VID_PID)
    }
}

/// Serial ports found by scanning sysfs (no libudev needed).
pub fn available() -> Vec<PortInfo> {
    serialport::available_ports()
        .unwrap_or_default()
        .into_iter()
        .map(|p| match p.port_type {
            serialport::SerialPortType::UsbPort(u) => PortInfo {
                name: p.port_name,
                usb: Some((u.vid, u.pid)),
                product: u.product,
            },
            _ => PortInfo {
                name: p.port_name,
                usb: None,
                product: None,
            },
        })
        .collect()
}

/// The FTDI latency timer of `port` in ms (following symlinks such as `/dev/dynamixel`), if the
/// port is a USB-serial device that has one.
pub fn latency_timer_ms(port: &Path) -> Option<u32> {
    let real: PathBuf = std::fs::canonicalize(port).ok()?;
    let name = real.file_name()?.to_str()?;
    let p = Path::new("/sys/bus/usb-serial/devices")
        .join(name)
        .join("latency_timer");
    std::fs::read_to_string(p).ok()?.trim().parse().ok()
}
