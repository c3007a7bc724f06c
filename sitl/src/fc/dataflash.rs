//! The emulated ArduPilot's own flight log, in ArduPilot's DataFlash format (`.bin`): what a
//! real ArduCopter writes to its SD card, so that
//! `osprey review FLIGHT.mcap --autopilot-log FLIGHT.bin` has the same kind of file from SITL
//! as from the vehicle.
//!
//! The format is self-describing: every message is `0xA3 0x95 <type>` and a packed payload,
//! and the file first carries one `FMT` message (type 128) per message type, naming its
//! fields and their types (`Q` u64, `B` u8, `b` i8, `H` u16, `I` u32, `f` f32, `M` flight
//! mode u8, `Z` char[64]). Readers (pymavlink's DFReader, the `ardupilot-binlog` crate that
//! `osprey review` uses) look messages and fields up by name. The names, field lists and
//! types are the firmware's (ArduCopter 4.6's `LogStructure.h` and `Log.cpp`):
//!
//! | message | fields used | when |
//! |---|---|---|
//! | `GUIA` | TimeUS, Type (6: angle), Roll, Pitch, Yaw (deg), Thrust (0..1) | each SET_ATTITUDE_TARGET the controller takes |
//! | `ATT` | TimeUS, DesRoll, Roll, DesPitch, Pitch, DesYaw, Yaw (deg, z-y-x Euler of body FRD → NED) | 100 Hz |
//! | `RCOU` | TimeUS, C1..C14 (PWM µs) | 100 Hz, when the vehicle has rotors |
//! | `VISP` | TimeUS, RTimeUS, PX, PY, PZ (NED, m) | each vision message fused |
//! | `MODE` | TimeUS, Mode, ModeNum (ArduCopter's mode number), Rsn | on change |
//! | `EV` | TimeUS, Id (10 armed, 11 disarmed) | on change |
//! | `MSG` | TimeUS, Message | the firmware's banner |
//!
//! One liberty: the emulated vehicle's rotors are speeds, not PWM, so `RCOU` holds
//! 1000 + 1000 · (ω/ω_max)² µs (thrust ∝ ω², and ArduPilot's PWM is linear in thrust with
//! `MOT_THST_EXPO` 0). Times are microseconds of the autopilot's boot clock (the emulator's
//! clock), as in a real log.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// The messages the emulator logs: (type, name, field types, field names), as the firmware
/// defines them.
pub const FORMATS: &[(u8, &str, &str, &str)] = &[
    (128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
    (91, "MSG", "QZ", "TimeUS,Message"),
    (92, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn"),
    (93, "EV", "QB", "TimeUS,Id"),
    (
        94,
        "ATT",
        "QffffffB",
        "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF",
    ),
    (
        95,
        "GUIA",
        "QBffffffff",
        "TimeUS,Type,Roll,Pitch,Yaw,RollRt,PitchRt,YawRt,Thrust,ClimbRt",
    ),
    (
        96,
        "RCOU",
        "QHHHHHHHHHHHHHH",
        "TimeUS,C1,C2,C3,C4,C5,C6,C7,C8,C9,C10,C11,C12,C13,C14",
    ),
    (
        97,
        "VISP",
        "QQIffffffffBBb",
        "TimeUS,RTimeUS,CTimeMS,PX,PY,PZ,R,P,Y,PErr,AErr,Rst,Ign,Q",
    ),
];

/// Bytes of one field of DataFlash type `c` (the types [`FORMATS`] uses).
fn field_size(c: char) -> Option<usize> {
    Some(match c {
        'b' | 'B' | 'M' => 1,
        'h' | 'H' => 2,
        'i' | 'I' | 'f' | 'n' => 4,
        'q' | 'Q' => 8,
        'N' => 16,
        'Z' => 64,
        _ => return None,
    })
}

/// The packed payload of one message, fields in format order.
#[derive(Default)]
pub struct Fields(Vec<u8>);

impl Fields {
    pub fn q(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u32(mut self, v: u32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u16(mut self, v: u16) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    pub fn u8(mut self, v: u8) -> Self {
        self.0.push(v);
        self
    }
    pub fn f(mut self, v: f32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A fixed-size text field (`n` 4, `N` 16, `Z` 64 bytes), zero-padded, cut to fit.
    pub fn text(mut self, s: &str, size: usize) -> Self {
        let b = s.as_bytes();
        let n = b.len().min(size);
        self.0.extend_from_slice(&b[..n]);
        self.0.resize(self.0.len() + size - n, 0);
        self
    }
}

/// A DataFlash file being written.
pub struct DataFlashWriter {
    w: BufWriter<File>,
}

impl DataFlashWriter {
    /// Create `path` with the `FMT` of every message of [`FORMATS`] (FMT's own first, as the
    /// firmware writes it) and the banner `MSG`.
    pub fn create(path: &Path, banner: &str) -> io::Result<Self> {
        let mut me = Self {
            w: BufWriter::new(File::create(path)?),
        };
        for (ty, name, fmt, labels) in FORMATS {
            let size: usize = fmt.chars().map(|c| field_size(c).unwrap_or(0)).sum();
            let len = u8::try_from(3 + size)
                .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "message too long"))?;
            let body = Fields::default()
                .u8(*ty)
                .u8(len)
                .text(name, 4)
                .text(fmt, 16)
                .text(labels, 64);
            me.raw(128, &body.0)?;
        }
        me.write("MSG", Fields::default().q(0).text(banner, 64))?;
        Ok(me)
    }

    fn raw(&mut self, ty: u8, payload: &[u8]) -> io::Result<()> {
        self.w.write_all(&[0xA3, 0x95, ty])?;
        self.w.write_all(payload)
    }

    /// One message `name` (one of [`FORMATS`]); its payload must be the format's size.
    pub fn write(&mut self, name: &str, f: Fields) -> io::Result<()> {
        let Some((ty, _, fmt, _)) = FORMATS.iter().find(|(_, n, _, _)| *n == name) else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("DataFlash message {name} has no format"),
            ));
        };
        let size: usize = fmt.chars().map(|c| field_size(c).unwrap_or(0)).sum();
        if f.0.len() != size {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "DataFlash {name}: {} payload bytes, its format {fmt} takes {size}",
                    f.0.len()
                ),
            ));
        }
        self.raw(*ty, &f.0)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.w.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_format_uses_known_types_and_names_each_field() {
        for (_, name, fmt, labels) in FORMATS {
            assert!(name.len() <= 4, "{name}");
            assert!(fmt.chars().all(|c| field_size(c).is_some()), "{name} {fmt}");
            assert_eq!(fmt.len(), labels.split(',').count(), "{name}");
        }
    }

    #[test]
    fn a_payload_of_the_wrong_size_is_refused_by_name() {
        let path = std::env::temp_dir().join(format!("osprey-df-{}.bin", std::process::id()));
        let mut w = DataFlashWriter::create(&path, "test").unwrap();
        let e = w.write("EV", Fields::default().q(1)).unwrap_err();
        assert!(e.to_string().contains("EV"), "{e}");
        let e = w.write("NOPE", Fields::default()).unwrap_err();
        assert!(e.to_string().contains("NOPE"), "{e}");
        w.write("EV", Fields::default().q(1).u8(10)).unwrap();
        drop(w);
        let _ = std::fs::remove_file(path);
    }
}
