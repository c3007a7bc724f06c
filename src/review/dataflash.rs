//! A reader of ArduPilot's DataFlash logs (`.bin`, what the firmware writes to its SD card),
//! for `review::autopilot`. The format is self-describing: each message is
//! `0xA3 0x95 <type>` and a packed little-endian payload, and the `FMT` messages (type 128,
//! whose own layout is fixed) give each type its name, length, field types and field names.
//! Fields are looked up by name, values scaled as pymavlink's DFReader scales them
//! (`c`/`C`/`e`/`E` hundredths, `L` 1e-7 degrees).
//!
//! Why not a crate: the one that fits (`ardupilot-binlog` 0.2) sizes a payload as the
//! declared length − 3 without checking it, so a corrupt `FMT` declaring a length under 3
//! overflows (a panic in a debug build, an allocation of 2⁶⁴ bytes in a release one), and it
//! skips unreadable bytes without counting them. This reader is short; `tests/it/review.rs`
//! checks it against pymavlink, the reference parser, message by message.
//!
//! Bad input never panics: a byte that does not start a known, complete message is skipped
//! and counted ([`Stats::skipped_bytes`]), as a reader of a log cut short by a crash must.

use std::collections::HashMap;

/// Why a file is not a readable DataFlash log.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DataFlashError {
    #[error("not a DataFlash log (it does not start with a 0xA3 0x95 message header)")]
    NotDataFlash,
    #[error("no FMT message in it: its messages cannot be read")]
    NoFormats,
}

/// One message type, from its `FMT`.
#[derive(Debug, Clone, PartialEq)]
struct Format {
    name: String,
    /// Payload bytes (the declared length less the 3-byte header).
    size: usize,
    /// (label, type, offset in the payload).
    fields: Vec<(String, u8, usize)>,
}

/// What a read went through.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    pub messages: u64,
    pub formats: u64,
    /// Bytes that started no readable message (corruption, a cut-off tail, a type without
    /// an `FMT`), skipped one at a time until a message header.
    pub skipped_bytes: u64,
    /// `FMT` messages refused: a length that disagrees with the field types, or an unknown
    /// type letter.
    pub bad_formats: u64,
}

/// One message of a wanted type.
pub struct Msg<'a> {
    pub name: &'a str,
    fields: &'a [(String, u8, usize)],
    payload: &'a [u8],
}

fn type_size(c: u8) -> Option<usize> {
    Some(match c {
        b'b' | b'B' | b'M' => 1,
        b'h' | b'H' | b'c' | b'C' => 2,
        b'i' | b'I' | b'e' | b'E' | b'f' | b'L' | b'n' => 4,
        b'q' | b'Q' | b'd' => 8,
        b'N' => 16,
        b'Z' | b'a' => 64,
        _ => return None,
    })
}

impl Msg<'_> {
    /// A numeric field as f64, scaled as pymavlink scales it; `None` for a missing or a text
    /// field.
    pub fn num(&self, label: &str) -> Option<f64> {
        let (_, ty, off) = self.fields.iter().find(|(l, ..)| l == label)?;
        let b = self.payload.get(*off..*off + type_size(*ty)?)?;
        let a2 = || -> Option<[u8; 2]> { b.get(..2)?.try_into().ok() };
        let a4 = || -> Option<[u8; 4]> { b.get(..4)?.try_into().ok() };
        let a8 = || -> Option<[u8; 8]> { b.get(..8)?.try_into().ok() };
        Some(match ty {
            b'b' => f64::from(i8::from_le_bytes([*b.first()?])),
            b'B' | b'M' => f64::from(*b.first()?),
            b'h' => f64::from(i16::from_le_bytes(a2()?)),
            b'H' => f64::from(u16::from_le_bytes(a2()?)),
            b'c' => f64::from(i16::from_le_bytes(a2()?)) / 100.0,
            b'C' => f64::from(u16::from_le_bytes(a2()?)) / 100.0,
            b'i' => f64::from(i32::from_le_bytes(a4()?)),
            b'I' => f64::from(u32::from_le_bytes(a4()?)),
            b'e' => f64::from(i32::from_le_bytes(a4()?)) / 100.0,
            b'E' => f64::from(u32::from_le_bytes(a4()?)) / 100.0,
            b'L' => f64::from(i32::from_le_bytes(a4()?)) * 1e-7,
            b'f' => f64::from(f32::from_le_bytes(a4()?)),
            b'd' => f64::from_le_bytes(a8()?),
            b'q' => i64::from_le_bytes(a8()?) as f64,
            b'Q' => u64::from_le_bytes(a8()?) as f64,
            _ => return None,
        })
    }

    /// A text field (`n`, `N`, `Z`), up to its first NUL.
    pub fn text(&self, label: &str) -> Option<String> {
        let (_, ty, off) = self.fields.iter().find(|(l, ..)| l == label)?;
        if !matches!(ty, b'n' | b'N' | b'Z') {
            return None;
        }
        let b = self.payload.get(*off..*off + type_size(*ty)?)?;
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        Some(String::from_utf8_lossy(&b[..end]).into_owned())
    }
}

/// Text of a fixed-size field: up to its first NUL.
fn fixed_str(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// A format from an `FMT` payload (Type B, Length B, Name n, Format N, Columns Z), or `None`
/// when its length disagrees with its field types.
fn parse_fmt(p: &[u8]) -> Option<(u8, Format)> {
    let (ty, len) = (*p.first()?, usize::from(*p.get(1)?));
    let name = fixed_str(p.get(2..6)?);
    let types = fixed_str(p.get(6..22)?);
    let labels = fixed_str(p.get(22..86)?);
    let size = len.checked_sub(3)?;
    let mut fields = Vec::new();
    let mut off = 0;
    let mut labels = labels.split(',');
    for c in types.bytes() {
        let label = labels.next().unwrap_or_default().to_string();
        fields.push((label, c, off));
        off += type_size(c)?;
    }
    (off == size && !name.is_empty()).then_some((ty, Format { name, size, fields }))
}

const FMT_TYPE: u8 = 128;
/// FMT's own payload: 1 + 1 + 4 + 16 + 64 bytes.
const FMT_SIZE: usize = 86;

/// Read `bytes`, calling `f` for each message whose name is in `wanted`.
pub fn read(
    bytes: &[u8],
    wanted: &[&str],
    mut f: impl FnMut(&Msg),
) -> Result<Stats, DataFlashError> {
    if bytes.get(..2) != Some(&[0xA3, 0x95]) {
        return Err(DataFlashError::NotDataFlash);
    }
    let mut formats: HashMap<u8, Format> = HashMap::new();
    let mut st = Stats::default();
    let mut i = 0;
    while i + 3 <= bytes.len() {
        if bytes[i] != 0xA3 || bytes[i + 1] != 0x95 {
            i += 1;
            st.skipped_bytes += 1;
            continue;
        }
        let ty = bytes[i + 2];
        let size = if ty == FMT_TYPE {
            Some(FMT_SIZE)
        } else {
            formats.get(&ty).map(|f| f.size)
        };
        let Some(payload) = size.and_then(|n| bytes.get(i + 3..i + 3 + n)) else {
            // A type without a format, or a message cut off by the end of the file.
            i += 1;
            st.skipped_bytes += 1;
            continue;
        };
        if ty == FMT_TYPE {
            match parse_fmt(payload) {
                Some((t, fm)) => {
                    formats.insert(t, fm);
                    st.formats += 1;
                }
                None => st.bad_formats += 1,
            }
        } else if let Some(fm) = formats.get(&ty) {
            st.messages += 1;
            if wanted.contains(&fm.name.as_str()) {
                f(&Msg {
                    name: &fm.name,
                    fields: &fm.fields,
                    payload,
                });
            }
        }
        i += 3 + payload.len();
    }
    st.skipped_bytes += (bytes.len() - i) as u64;
    if st.formats == 0 {
        return Err(DataFlashError::NoFormats);
    }
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt_msg(ty: u8, len: u8, name: &str, types: &str, labels: &str) -> Vec<u8> {
        let mut v = vec![0xA3, 0x95, FMT_TYPE, ty, len];
        for (s, n) in [(name, 4), (types, 16), (labels, 64)] {
            let mut b = s.as_bytes().to_vec();
            b.resize(n, 0);
            v.extend(b);
        }
        v
    }

    fn log() -> Vec<u8> {
        // ATT as ArduCopter 4.5 writes it: centidegrees (c) and unsigned centidegrees (C).
        let mut v = fmt_msg(
            129,
            3 + 8 + 2 + 2 + 2 + 4,
            "ATT",
            "QccCf",
            "TimeUS,Roll,Pitch,Yaw,X",
        );
        v.extend([0xA3, 0x95, 129]);
        v.extend(1_500_000u64.to_le_bytes());
        v.extend((-1234i16).to_le_bytes());
        v.extend(250i16.to_le_bytes());
        v.extend(35_999u16.to_le_bytes());
        v.extend(0.5f32.to_le_bytes());
        v
    }

    #[test]
    fn fields_are_found_by_name_and_scaled() {
        let mut got = Vec::new();
        let st = read(&log(), &["ATT"], |m| {
            got.push((
                m.num("TimeUS"),
                m.num("Roll"),
                m.num("Pitch"),
                m.num("Yaw"),
                m.num("X"),
                m.num("Nope"),
            ))
        })
        .unwrap();
        assert_eq!(st.messages, 1);
        assert_eq!(st.skipped_bytes, 0);
        assert_eq!(
            got,
            vec![(
                Some(1.5e6),
                Some(-12.34),
                Some(2.5),
                Some(359.99),
                Some(0.5),
                None
            )]
        );
    }

    #[test]
    fn corrupt_bytes_and_a_cut_tail_are_skipped_and_counted() {
        let mut v = log();
        let one = v[89..].to_vec();
        v.extend([1, 2, 3, 0xA3]);
        v.extend(&one);
        v.extend(&one[..7]);
        let mut n = 0;
        let st = read(&v, &["ATT"], |_| n += 1).unwrap();
        assert_eq!(n, 2);
        assert_eq!(st.skipped_bytes, 4 + 7);
    }

    #[test]
    fn a_format_whose_length_disagrees_with_its_types_is_refused() {
        // Lengths 0, 1, 2 (below the header) and 10 (the types take 8) are all refused.
        let mut v = Vec::new();
        for len in [0u8, 1, 2, 10] {
            v.extend(fmt_msg(130, len, "BAD", "Q", "TimeUS"));
        }
        v.extend(fmt_msg(131, 3 + 8, "OK", "Q", "TimeUS"));
        let st = read(&v, &[], |_| {}).unwrap();
        assert_eq!((st.bad_formats, st.formats), (4, 1));
        assert_eq!(
            read(b"ULog\x01", &[], |_| {}),
            Err(DataFlashError::NotDataFlash)
        );
        assert_eq!(
            read(&[0xA3, 0x95, 7, 0, 0], &[], |_| {}),
            Err(DataFlashError::NoFormats)
        );
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // A cheap sweep: every prefix of a valid log, and the log with each byte flipped.
        let v = log();
        for n in 0..v.len() {
            let _ = read(&v[..n], &["ATT"], |m| {
                let _ = m.num("Yaw");
            });
        }
        for k in 0..v.len() {
            let mut w = v.clone();
            w[k] ^= 0xff;
            let _ = read(&w, &["ATT"], |m| {
                let _ = (m.num("Roll"), m.text("Roll"));
            });
        }
    }
}
