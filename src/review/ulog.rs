//! A reader of PX4's ULog files (the format's public specification, "ULog File Format" in
//! the PX4 user guide), for `review::autopilot`: the definitions (`F`), subscriptions (`A`)
//! and data (`D`) messages, with fields looked up by name at their offsets in the message's
//! format (nested formats and padding fields sized recursively). Everything else is skipped.
//!
//! Why not a crate: the one that fits (`yule_log` 0.4) pulls `env_logger` and `regex` into
//! the library's build — with it CI's library test build went from 413 to 454 s, in a run
//! with a 15-minute budget — for a reader this short. `tests/it/review.rs` checks this one
//! against pyulog, the reference parser, topic by topic.
//!
//! Bad input is a typed error naming the offset, never a panic: every read is bounds-checked.

use std::collections::HashMap;

/// Why a file is not a readable ULog.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UlogError {
    #[error("not a ULog file (no ULog magic in its first bytes)")]
    NotUlog,
    #[error("message at byte {offset} runs past the end of the file ({size} bytes announced)")]
    Truncated { offset: usize, size: usize },
    #[error("format {name}: {why}")]
    BadFormat { name: String, why: String },
}

/// One field of a format: name, type, array length (1 for a scalar).
#[derive(Debug, Clone, PartialEq)]
struct Field {
    name: String,
    ty: String,
    count: usize,
}

/// One data message of a subscribed topic.
pub struct Sample<'a> {
    pub topic: &'a str,
    pub multi_id: u8,
    fields: &'a [(String, String, usize, usize)],
    data: &'a [u8],
}

impl Sample<'_> {
    fn field(&self, name: &str) -> Option<(&str, usize, usize)> {
        self.fields
            .iter()
            .find(|(n, ..)| n == name)
            .map(|(_, ty, off, count)| (ty.as_str(), *off, *count))
    }

    /// A numeric field (the first element of an array) as f64.
    pub fn num(&self, name: &str) -> Option<f64> {
        let (ty, off, _) = self.field(name)?;
        scalar(ty, self.data.get(off..)?)
    }

    /// A numeric array field as f64s (a scalar as one element).
    pub fn nums(&self, name: &str) -> Option<Vec<f64>> {
        let (ty, off, count) = self.field(name)?;
        let size = prim_size(ty)?;
        (0..count)
            .map(|i| scalar(ty, self.data.get(off + i * size..)?))
            .collect()
    }
}

fn prim_size(ty: &str) -> Option<usize> {
    Some(match ty {
        "int8_t" | "uint8_t" | "bool" | "char" => 1,
        "int16_t" | "uint16_t" => 2,
        "int32_t" | "uint32_t" | "float" => 4,
        "int64_t" | "uint64_t" | "double" => 8,
        _ => return None,
    })
}

fn scalar(ty: &str, b: &[u8]) -> Option<f64> {
    let arr = |n: usize| b.get(..n);
    Some(match ty {
        "int8_t" => f64::from(i8::from_le_bytes(arr(1)?.try_into().ok()?)),
        "uint8_t" | "bool" => f64::from(*b.first()?),
        "int16_t" => f64::from(i16::from_le_bytes(arr(2)?.try_into().ok()?)),
        "uint16_t" => f64::from(u16::from_le_bytes(arr(2)?.try_into().ok()?)),
        "int32_t" => f64::from(i32::from_le_bytes(arr(4)?.try_into().ok()?)),
        "uint32_t" => f64::from(u32::from_le_bytes(arr(4)?.try_into().ok()?)),
        "float" => f64::from(f32::from_le_bytes(arr(4)?.try_into().ok()?)),
        "int64_t" => i64::from_le_bytes(arr(8)?.try_into().ok()?) as f64,
        "uint64_t" => u64::from_le_bytes(arr(8)?.try_into().ok()?) as f64,
        "double" => f64::from_le_bytes(arr(8)?.try_into().ok()?),
        _ => return None,
    })
}

fn parse_format(body: &[u8]) -> Result<(String, Vec<Field>), UlogError> {
    let text = String::from_utf8_lossy(body);
    let (name, rest) = text.split_once(':').ok_or_else(|| UlogError::BadFormat {
        name: text.to_string(),
        why: "no ':' after the name".into(),
    })?;
    let mut fields = Vec::new();
    for f in rest.split(';').filter(|f| !f.trim().is_empty()) {
        let (ty, fname) = f
            .trim()
            .split_once(' ')
            .ok_or_else(|| UlogError::BadFormat {
                name: name.to_string(),
                why: format!("field {f:?} has no name"),
            })?;
        let (ty, count) = match ty.split_once('[') {
            Some((t, n)) => (
                t,
                n.trim_end_matches(']')
                    .parse::<usize>()
                    .map_err(|_| UlogError::BadFormat {
                        name: name.to_string(),
                        why: format!("array size in {ty:?}"),
                    })?,
            ),
            None => (ty, 1),
        };
        fields.push(Field {
            name: fname.to_string(),
            ty: ty.to_string(),
            count,
        });
    }
    Ok((name.to_string(), fields))
}

/// Size of format `name` (nested formats included), bounded in depth against cycles.
fn format_size(formats: &HashMap<String, Vec<Field>>, name: &str, depth: usize) -> Option<usize> {
    if depth > 16 {
        return None;
    }
    formats.get(name)?.iter().try_fold(0usize, |acc, f| {
        let one = match prim_size(&f.ty) {
            Some(s) => s,
            None => format_size(formats, &f.ty, depth + 1)?,
        };
        acc.checked_add(one.checked_mul(f.count)?)
    })
}

/// Read `bytes`, calling `each` for every data message of a topic in `topics`.
pub fn read(bytes: &[u8], topics: &[&str], mut each: impl FnMut(&Sample)) -> Result<(), UlogError> {
    const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
    if bytes.get(..7) != Some(&MAGIC[..]) || bytes.len() < 16 {
        return Err(UlogError::NotUlog);
    }
    let mut formats: HashMap<String, Vec<Field>> = HashMap::new();
    // msg_id → (topic, multi_id, [(field, type, offset, count)]) for the wanted topics.
    type Layout = (String, u8, Vec<(String, String, usize, usize)>);
    let mut subs: HashMap<u16, Layout> = HashMap::new();
    let mut at = 16;
    while let Some(head) = bytes.get(at..at + 3) {
        let size = usize::from(u16::from_le_bytes([head[0], head[1]]));
        let ty = head[2];
        let body = bytes
            .get(at + 3..at + 3 + size)
            .ok_or(UlogError::Truncated { offset: at, size })?;
        match ty {
            b'F' => {
                let (name, fields) = parse_format(body)?;
                formats.insert(name, fields);
            }
            b'A' if body.len() >= 3 => {
                let multi_id = body[0];
                let id = u16::from_le_bytes([body[1], body[2]]);
                let name = String::from_utf8_lossy(&body[3..]).to_string();
                if topics.contains(&name.as_str())
                    && let Some(fields) = formats.get(&name)
                {
                    let mut off = 0usize;
                    let mut layout = Vec::new();
                    for f in fields {
                        let one = prim_size(&f.ty)
                            .or_else(|| format_size(&formats, &f.ty, 1))
                            .ok_or_else(|| UlogError::BadFormat {
                                name: name.clone(),
                                why: format!("type {} of {} is not defined", f.ty, f.name),
                            })?;
                        layout.push((f.name.clone(), f.ty.clone(), off, f.count));
                        off += one * f.count;
                    }
                    subs.insert(id, (name, multi_id, layout));
                }
            }
            b'D' if body.len() >= 2 => {
                let id = u16::from_le_bytes([body[0], body[1]]);
                if let Some((topic, multi_id, fields)) = subs.get(&id) {
                    each(&Sample {
                        topic,
                        multi_id: *multi_id,
                        fields,
                        data: &body[2..],
                    });
                }
            }
            _ => {}
        }
        at += 3 + size;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(ty: u8, body: &[u8]) -> Vec<u8> {
        let mut v = (body.len() as u16).to_le_bytes().to_vec();
        v.push(ty);
        v.extend_from_slice(body);
        v
    }

    fn file() -> Vec<u8> {
        let mut f = vec![0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35, 0x01];
        f.extend_from_slice(&0u64.to_le_bytes());
        f.extend(msg(b'B', &[0; 40]));
        f.extend(msg(b'F', b"inner:float a;uint8_t[3] _padding0;"));
        f.extend(msg(
            b'F',
            b"outer:uint64_t timestamp;inner[2] nest;float[3] v;int16_t k;",
        ));
        let mut a = vec![1u8];
        a.extend_from_slice(&7u16.to_le_bytes());
        a.extend_from_slice(b"outer");
        f.extend(msg(b'A', &a));
        let mut d = 7u16.to_le_bytes().to_vec();
        d.extend_from_slice(&1_500_000u64.to_le_bytes());
        d.extend_from_slice(&[0; 14]); // two nested `inner` of 7 bytes
        for x in [1.0f32, -2.0, 3.5] {
            d.extend_from_slice(&x.to_le_bytes());
        }
        d.extend_from_slice(&(-5i16).to_le_bytes());
        f.extend(msg(b'D', &d));
        f
    }

    #[test]
    fn fields_are_found_past_nested_formats_and_padding() {
        let mut got = Vec::new();
        read(&file(), &["outer"], |s| {
            got.push((
                s.topic.to_string(),
                s.multi_id,
                s.num("timestamp"),
                s.nums("v"),
                s.num("k"),
                s.num("missing"),
            ))
        })
        .unwrap();
        assert_eq!(
            got,
            vec![(
                "outer".to_string(),
                1,
                Some(1_500_000.0),
                Some(vec![1.0, -2.0, 3.5]),
                Some(-5.0),
                None
            )]
        );
    }

    #[test]
    fn cut_and_foreign_files_are_typed_errors() {
        assert_eq!(
            read(b"PK\x03\x04 not a ulog", &[], |_| {}),
            Err(UlogError::NotUlog)
        );
        let f = file();
        for cut in [20, f.len() - 3] {
            let e = read(&f[..cut], &["outer"], |_| {}).unwrap_err();
            assert!(matches!(e, UlogError::Truncated { .. }), "{cut}: {e}");
        }
        // A data message shorter than its format: the fields past its end read as absent.
        let mut g = f.clone();
        let mut d = 7u16.to_le_bytes().to_vec();
        d.extend_from_slice(&9u64.to_le_bytes());
        g.extend(msg(b'D', &d));
        let mut seen = Vec::new();
        read(&g, &["outer"], |s| {
            seen.push((s.num("timestamp"), s.nums("v")))
        })
        .unwrap();
        assert_eq!(seen.last(), Some(&(Some(9.0), None)));
    }
}
