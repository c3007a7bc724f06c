//! The emulated PX4's own flight log, in PX4's ULog format (the format's public
//! specification, "ULog File Format" in the PX4 user guide): what a real PX4 writes to its
//! SD card, so that `osprey review FLIGHT.mcap --autopilot-log FLIGHT.ulg` has the same
//! kind of file from SITL as from the vehicle.
//!
//! Topics and fields are the firmware's names and types (a subset of each message's fields:
//! ULog readers look fields up by name, as `osprey review` and pyulog do):
//!
//! | topic | fields | when |
//! |---|---|---|
//! | `vehicle_attitude_setpoint` | timestamp, q_d[4], thrust_body[3] | each SET_ATTITUDE_TARGET the controller takes |
//! | `vehicle_attitude` | timestamp, q[4] (body FRD → NED) | 100 Hz |
//! | `actuator_outputs` | timestamp, noutputs, output[16] (rotor speeds, rad/s) | 100 Hz, when the vehicle has rotors |
//! | `vehicle_visual_odometry` | timestamp, timestamp_sample, position[3] (NED) | each vision message fused |
//! | `vehicle_status` | timestamp, nav_state, arming_state | on change |
//!
//! Timestamps are microseconds of the autopilot's boot clock (the emulator's clock), as in
//! a real log; nothing in the file ties them to the companion's clock, which is why the
//! review aligns the two logs by their data.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// The topics the emulator logs, with their ULog format strings.
pub const FORMATS: &[(&str, &str)] = &[
    (
        "vehicle_attitude_setpoint",
        "uint64_t timestamp;float[4] q_d;float[3] thrust_body;",
    ),
    ("vehicle_attitude", "uint64_t timestamp;float[4] q;"),
    (
        "actuator_outputs",
        "uint64_t timestamp;uint32_t noutputs;float[16] output;",
    ),
    (
        "vehicle_visual_odometry",
        "uint64_t timestamp;uint64_t timestamp_sample;float[3] position;",
    ),
    (
        "vehicle_status",
        "uint64_t timestamp;uint8_t nav_state;uint8_t arming_state;",
    ),
];

/// A ULog file being written.
pub struct UlogWriter {
    w: BufWriter<File>,
    ids: HashMap<&'static str, u16>,
}

/// The packed bytes of one data message, fields in format order.
#[derive(Default)]
pub struct Payload(Vec<u8>);

impl Payload {
    pub fn u64(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u32(mut self, v: u32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u8(mut self, v: u8) -> Self {
        self.0.push(v);
        self
    }
    pub fn f32s(mut self, v: &[f32]) -> Self {
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
}

impl UlogWriter {
    /// Create `path`: header, flag bits, `info` key/values (`sys_name` and the like), the
    /// formats of [`FORMATS`] and one subscription each.
    pub fn create(path: &Path, start_us: u64, info: &[(&str, &str)]) -> io::Result<Self> {
        let mut w = BufWriter::new(File::create(path)?);
        // Magic "ULog" 0x01 0x12 0x35, version 1, start timestamp.
        w.write_all(&[0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35, 0x01])?;
        w.write_all(&start_us.to_le_bytes())?;
        let mut me = Self {
            w,
            ids: HashMap::new(),
        };
        // Flag bits: no compatible or incompatible flags, no appended data.
        me.msg(b'B', &[0u8; 40])?;
        for (k, v) in info {
            let key = format!("char[{}] {k}", v.len());
            let mut body = vec![u8::try_from(key.len()).unwrap_or(u8::MAX)];
            body.extend_from_slice(key.as_bytes());
            body.extend_from_slice(v.as_bytes());
            me.msg(b'I', &body)?;
        }
        for (name, fields) in FORMATS {
            me.msg(b'F', format!("{name}:{fields}").as_bytes())?;
        }
        for (id, (name, _)) in FORMATS.iter().enumerate() {
            let id = u16::try_from(id).unwrap_or(u16::MAX);
            let mut body = vec![0u8];
            body.extend_from_slice(&id.to_le_bytes());
            body.extend_from_slice(name.as_bytes());
            me.msg(b'A', &body)?;
            me.ids.insert(name, id);
        }
        Ok(me)
    }

    fn msg(&mut self, ty: u8, body: &[u8]) -> io::Result<()> {
        let len = u16::try_from(body.len())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "ULog message too long"))?;
        self.w.write_all(&len.to_le_bytes())?;
        self.w.write_all(&[ty])?;
        self.w.write_all(body)
    }

    /// One data message of `topic` (one of [`FORMATS`]).
    pub fn data(&mut self, topic: &str, p: Payload) -> io::Result<()> {
        let Some(id) = self.ids.get(topic).copied() else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("ULog topic {topic} has no format"),
            ));
        };
        let mut body = id.to_le_bytes().to_vec();
        body.extend_from_slice(&p.0);
        self.msg(b'D', &body)
    }

    /// A logged string (the firmware's console line), level '0'..'7' as syslog.
    pub fn text(&mut self, level: u8, t_us: u64, text: &str) -> io::Result<()> {
        let mut body = vec![level];
        body.extend_from_slice(&t_us.to_le_bytes());
        body.extend_from_slice(text.as_bytes());
        self.msg(b'L', &body)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.w.flush()
    }
}
