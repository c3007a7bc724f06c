//! Read a flight log back (for `osprey review`, `tune --from-log`, replays and tests).
//!
//! The reader walks the file record by record (chunks decompressed, CRCs checked) rather
//! than trusting the summary at the end, so a log whose writer was killed reads back up to
//! its last complete chunk. What it finds is reported, never guessed:
//!
//! * not MCAP (wrong magic, empty) → [`ReadError::NotMcap`];
//! * MCAP but not written by Osprey (no `osprey` metadata record) → [`ReadError::Foreign`],
//!   naming the library that wrote it and its topics;
//! * an Osprey log cut short → `Ok` with [`Completeness::Truncated`]: how many bytes of the
//!   file were readable, why reading stopped, and the last message time — everything up to
//!   there is in the returned [`FlightLogData`];
//! * a complete log (footer read) that was not closed by Osprey (no `osprey.end`) is
//!   reported as [`Completeness::NotClosed`].
//!
//! The whole file is read into memory: a 10-minute flight at 120 Hz is a few tens of MB.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::de::DeserializeOwned;

use super::channels::{
    self, AdaptiveMsg, ArmJointsMsg, AutopilotMsg, CHANNELS, LogMsg, PolicyMsg, PoseInFrame,
    ReferenceMsg, SetpointMsg, StateEstimateMsg, TimingMsg, TrackingErrorsMsg,
};
use super::sitl::{self, SitlTickMsg, SitlTruthMsg};
use super::writer::{META_END, META_OPEN};

/// Why a file could not be read as a flight log at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not an MCAP file ({reason})", path.display())]
    NotMcap { path: PathBuf, reason: String },
    #[error(
        "{} is an MCAP file but not an Osprey flight log (written by {library:?}; topics: {})",
        path.display(),
        if topics.is_empty() { "none read".to_string() } else { topics.join(", ") }
    )]
    Foreign {
        path: PathBuf,
        library: String,
        topics: Vec<String>,
    },
    #[error(
        "{}: the log is cut short before its metadata ({reason}); {valid_bytes} of {file_bytes} bytes readable, nothing to recover",
        path.display()
    )]
    TruncatedBeforeMetadata {
        path: PathBuf,
        reason: String,
        valid_bytes: u64,
        file_bytes: u64,
    },
}

/// How much of the log there is.
#[derive(Debug, Clone, PartialEq)]
pub enum Completeness {
    /// Footer read and the writer's `osprey.end` record present.
    Complete,
    /// The MCAP file is whole, but Osprey did not write its closing record.
    NotClosed,
    /// The file stops early (killed writer, full disk, copied while open).
    Truncated {
        /// Bytes up to the end of the last record that could be read.
        valid_bytes: u64,
        file_bytes: u64,
        /// The reader's own words for where it stopped.
        reason: String,
    },
}

/// One message with its MCAP log time (UTC ns).
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<T> {
    pub log_time_ns: u64,
    pub msg: T,
}

/// Everything read from one log, by channel, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlightLogData {
    /// The `osprey` metadata record: git_rev, scenario, mode, model_sha256, config_toml,
    /// clock_offset_ns, created_utc, format_version, …
    pub meta: BTreeMap<String, String>,
    /// The `osprey.end` record, if the writer closed the log.
    pub end: Option<BTreeMap<String, String>>,
    pub mocap_vehicle: Vec<Stamped<PoseInFrame>>,
    pub mocap_target: Vec<Stamped<PoseInFrame>>,
    pub estimate: Vec<Stamped<StateEstimateMsg>>,
    pub reference: Vec<Stamped<ReferenceMsg>>,
    pub errors: Vec<Stamped<TrackingErrorsMsg>>,
    pub adaptive: Vec<Stamped<AdaptiveMsg>>,
    pub setpoint: Vec<Stamped<SetpointMsg>>,
    pub autopilot: Vec<Stamped<AutopilotMsg>>,
    pub arm: Vec<Stamped<ArmJointsMsg>>,
    pub policy: Vec<Stamped<PolicyMsg>>,
    pub timing: Vec<Stamped<TimingMsg>>,
    pub events: Vec<Stamped<LogMsg>>,
    /// The simulator's side of a SITL log (`log::sitl`): empty / `None` otherwise.
    pub sitl_ticks: Vec<Stamped<SitlTickMsg>>,
    pub sitl_truth: Vec<Stamped<SitlTruthMsg>>,
    pub sitl: Option<BTreeMap<String, String>>,
    /// Messages per topic, Osprey's and any other.
    pub counts: BTreeMap<String, u64>,
    /// Messages on known topics whose JSON did not decode (per topic).
    pub undecodable: BTreeMap<String, u64>,
    /// Largest log time of any message read.
    pub last_log_time_ns: Option<u64>,
    pub completeness: Option<Completeness>,
}

impl FlightLogData {
    pub fn completeness(&self) -> &Completeness {
        self.completeness
            .as_ref()
            .unwrap_or(&Completeness::NotClosed)
    }

    pub fn is_complete(&self) -> bool {
        matches!(self.completeness(), Completeness::Complete)
    }

    /// Messages on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.counts.get(topic).copied().unwrap_or(0)
    }

    /// One line on what was read, e.g. for `osprey review`.
    pub fn describe(&self) -> String {
        let ticks = self.count(CHANNELS[channels::TIMING].topic);
        let head = format!(
            "scenario {:?}, git {}, {} ticks, {} events",
            self.meta.get("scenario").map(String::as_str).unwrap_or("?"),
            self.meta.get("git_rev").map(String::as_str).unwrap_or("?"),
            ticks,
            self.events.len()
        );
        match self.completeness() {
            Completeness::Complete => format!("{head}; complete"),
            Completeness::NotClosed => format!("{head}; the writer did not close the log"),
            Completeness::Truncated {
                valid_bytes,
                file_bytes,
                reason,
            } => format!(
                "{head}; TRUNCATED: read {valid_bytes} of {file_bytes} bytes, stopped at: {reason}"
            ),
        }
    }
}

/// Read the log at `path`.
pub fn read_file(path: &Path) -> Result<FlightLogData, ReadError> {
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_bytes(&bytes, path)
}

fn push<T: DeserializeOwned>(
    v: &mut Vec<Stamped<T>>,
    bad: &mut u64,
    log_time_ns: u64,
    data: &[u8],
) {
    match serde_json::from_slice(data) {
        Ok(msg) => v.push(Stamped { log_time_ns, msg }),
        Err(_) => *bad += 1,
    }
}

/// Read a log held in memory; `path` names it in errors.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<FlightLogData, ReadError> {
    let file_bytes = bytes.len() as u64;
    if !bytes.starts_with(mcap::MAGIC) {
        let reason = if bytes.is_empty() {
            "the file is empty".to_string()
        } else {
            let n = bytes.len().min(8);
            format!(
                "starts with {:02x?} instead of the MCAP magic",
                bytes.get(..n).unwrap_or(&[])
            )
        };
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
            reason,
        });
    }
    // A chunk whose header claims an absurd uncompressed size would make the mcap crate
    // reserve that much memory (and abort the process): read only the records before it.
    let (bytes, oversized) = match oversized_chunk(bytes) {
        Some((at, declared)) => (
            bytes.get(..at).unwrap_or(bytes),
            Some(format!(
                "the chunk at byte {at} is corrupt (it declares {declared} uncompressed bytes, the limit is {MAX_CHUNK_UNCOMPRESSED}, or its records overrun it)"
            )),
        ),
        None => (bytes, None),
    };
    let reader = StreamRecords::new(bytes, bytes.len() as u64);

    let mut d = FlightLogData::default();
    let mut library = String::new();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut footer = false;
    let mut stop: Option<String> = None;
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                stop = Some(e.to_string());
                break;
            }
        };
        match rec {
            Record::Header(h) => library = h.library,
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let Some(topic) = topics.get(&header.channel_id) else {
                    continue;
                };
                *d.counts.entry(topic.clone()).or_default() += 1;
                d.last_log_time_ns = Some(d.last_log_time_ns.unwrap_or(0).max(header.log_time));
                let mut bad = 0;
                let t = header.log_time;
                if topic == sitl::TOPIC_TICK || topic == sitl::TOPIC_TRUTH {
                    if topic == sitl::TOPIC_TICK {
                        push(&mut d.sitl_ticks, &mut bad, t, &data);
                    } else {
                        push(&mut d.sitl_truth, &mut bad, t, &data);
                    }
                    if bad > 0 {
                        *d.undecodable.entry(topic.clone()).or_default() += bad;
                    }
                    continue;
                }
                let Some(idx) = CHANNELS.iter().position(|c| c.topic == topic) else {
                    continue;
                };
                match idx {
                    channels::MOCAP_VEHICLE => push(&mut d.mocap_vehicle, &mut bad, t, &data),
                    channels::MOCAP_TARGET => push(&mut d.mocap_target, &mut bad, t, &data),
                    channels::ESTIMATE => push(&mut d.estimate, &mut bad, t, &data),
                    channels::REFERENCE => push(&mut d.reference, &mut bad, t, &data),
                    channels::ERRORS => push(&mut d.errors, &mut bad, t, &data),
                    channels::ADAPTIVE => push(&mut d.adaptive, &mut bad, t, &data),
                    channels::SETPOINT => push(&mut d.setpoint, &mut bad, t, &data),
                    channels::AUTOPILOT => push(&mut d.autopilot, &mut bad, t, &data),
                    channels::ARM => push(&mut d.arm, &mut bad, t, &data),
                    channels::POLICY => push(&mut d.policy, &mut bad, t, &data),
                    channels::TIMING => push(&mut d.timing, &mut bad, t, &data),
                    channels::EVENTS => push(&mut d.events, &mut bad, t, &data),
                    _ => {}
                }
                if bad > 0 {
                    *d.undecodable.entry(topic.clone()).or_default() += bad;
                }
            }
            Record::Metadata(m) if m.name == META_OPEN => d.meta = m.metadata,
            Record::Metadata(m) if m.name == META_END => d.end = Some(m.metadata),
            Record::Metadata(m) if m.name == sitl::META_SITL => d.sitl = Some(m.metadata),
            Record::Footer(_) => footer = true,
            _ => {}
        }
    }
    if oversized.is_some() {
        stop = oversized;
    }
    let valid_bytes = readable_prefix(bytes);

    if d.meta.is_empty() {
        if let Some(reason) = stop.filter(|_| topics.is_empty()) {
            return Err(ReadError::TruncatedBeforeMetadata {
                path: path.to_path_buf(),
                reason,
                valid_bytes,
                file_bytes,
            });
        }
        return Err(ReadError::Foreign {
            path: path.to_path_buf(),
            library,
            topics: topics.into_values().collect(),
        });
    }
    d.completeness = Some(match stop {
        Some(reason) => Completeness::Truncated {
            valid_bytes,
            file_bytes,
            reason,
        },
        None if !footer => Completeness::Truncated {
            valid_bytes,
            file_bytes,
            reason: "the file ends without a footer".into(),
        },
        None if d.end.is_none() => Completeness::NotClosed,
        None => Completeness::Complete,
    });
    Ok(d)
}

/// Every record of an MCAP file read from `src` as it goes (one chunk in memory at a time;
/// `&[u8]` for a file already in memory), chunks unpacked and their CRCs checked: the mcap
/// crate's `ChunkFlattener` loop, plus the record length limit it does not expose — without
/// one, a corrupt length inside a compressed chunk makes the crate reserve that many bytes
/// (8·10¹⁸ in a property test) and the allocation failure aborts the process. Streaming lets
/// `log::sitl::append` copy a 30-minute log without holding its ~250 MB.
pub(crate) struct StreamRecords<R> {
    src: R,
    reader: LinearReader,
}

impl<R: std::io::Read> StreamRecords<R> {
    /// Records of `src`, a file of `file_bytes` bytes. No record is longer than
    /// [`MAX_CHUNK_UNCOMPRESSED`], nor than the file itself with [`MIN_RECORD_LIMIT`] of room
    /// for a compressed chunk's inner records: the mcap crate allocates (and zero-fills) a
    /// record's declared length before it reads it, so a 17 KB file whose first record
    /// claimed 200 MB took 76 ms in a release build and over 10 s in the fuzz build (the
    /// `mcap_reader` fuzz target's timeout).
    pub(crate) fn new(src: R, file_bytes: u64) -> Self {
        let limit = MAX_CHUNK_UNCOMPRESSED.min(file_bytes.max(MIN_RECORD_LIMIT));
        let limit = usize::try_from(limit).unwrap_or(usize::MAX);
        Self {
            src,
            reader: LinearReader::new_with_options(
                LinearReaderOptions::default()
                    .with_skip_end_magic(true)
                    .with_validate_chunk_crcs(true)
                    .with_record_length_limit(limit),
            ),
        }
    }
}

impl<R: std::io::Read> Iterator for StreamRecords<R> {
    type Item = mcap::McapResult<Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let buf = self.reader.insert(need);
                    match self.src.read(buf) {
                        // 0 tells the reader the file ended.
                        Ok(n) => self.reader.notify_read(n),
                        Err(e) => {
                            self.reader.notify_read(0);
                            return Some(Err(mcap::McapError::Io(e)));
                        }
                    }
                }
                // Attachments are skipped unparsed: Osprey writes none, and mcap 0.26's
                // parser slices `body[header_len..len - 4]` without a check, which panics on
                // a short one (the `mcap_reader` fuzz target's first crash).
                Ok(LinearReadEvent::Record { opcode, .. })
                    if opcode == mcap::records::op::ATTACHMENT => {}
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(Record::into_owned));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

/// The record length a file shorter than this may still hold (inside a compressed chunk).
pub const MIN_RECORD_LIMIT: u64 = 1 << 20;

/// The largest uncompressed chunk the reader accepts. Osprey's writer closes a chunk at
/// about 4 MiB (`LogOptions::chunk_size_bytes`); a header claiming more than this is corrupt.
pub const MAX_CHUNK_UNCOMPRESSED: u64 = 256 << 20;

/// The first top-level chunk record whose header declares more than
/// [`MAX_CHUNK_UNCOMPRESSED`] bytes: (its offset, the declared size). Found by the property
/// test `given_a_corrupted_log_then_reading_is_total` (a flipped byte in a chunk header
/// asked for 8·10¹⁸ bytes, and the allocation failure aborted the process).
fn oversized_chunk(bytes: &[u8]) -> Option<(usize, u64)> {
    let u64_at = |i: usize| -> Option<u64> {
        let b: [u8; 8] = bytes.get(i..i.checked_add(8)?)?.try_into().ok()?;
        Some(u64::from_le_bytes(b))
    };
    let mut at = mcap::MAGIC.len();
    loop {
        let op = *bytes.get(at)?;
        let len = usize::try_from(u64_at(at + 1)?).ok()?;
        let body = at + 9;
        if op == mcap::records::op::CHUNK {
            // Chunk body: message start time, message end time, uncompressed size, …
            let declared = u64_at(body.checked_add(16)?)?;
            if declared > MAX_CHUNK_UNCOMPRESSED || !uncompressed_chunk_ok(bytes, body) {
                return Some((at, declared));
            }
        }
        if op == mcap::records::op::FOOTER {
            return None;
        }
        at = body.checked_add(len)?;
    }
}

/// An uncompressed chunk's records must end exactly where its data does: mcap 0.26 subtracts
/// each record's length from what is left of the chunk without a check (an overflow panic,
/// found by the `mcap_reader` fuzz target). Compressed chunks, and bodies too short to tell,
/// pass (the reader reports those itself).
fn uncompressed_chunk_ok(bytes: &[u8], body: usize) -> bool {
    let u64_at = |i: usize| -> Option<u64> {
        let b: [u8; 8] = bytes.get(i..i.checked_add(8)?)?.try_into().ok()?;
        Some(u64::from_le_bytes(b))
    };
    let check = || -> Option<bool> {
        let name_len_at = body.checked_add(28)?;
        let b: [u8; 4] = bytes.get(name_len_at..name_len_at + 4)?.try_into().ok()?;
        let name_len = usize::try_from(u32::from_le_bytes(b)).ok()?;
        if name_len != 0 {
            return Some(true);
        }
        let size_at = name_len_at + 4;
        let size = usize::try_from(u64_at(size_at)?).ok()?;
        let start = size_at + 8;
        let end = start.checked_add(size)?;
        let mut i = start;
        while i < end {
            let len = usize::try_from(u64_at(i + 1)?).ok()?;
            i = i.checked_add(9)?.checked_add(len)?;
        }
        Some(i == end)
    };
    check().unwrap_or(true)
}

/// Length of the longest prefix made of whole top-level records (magic included): where a
/// truncated file stops making sense. Walks the `opcode u8, length u64` record framing only.
fn readable_prefix(bytes: &[u8]) -> u64 {
    let mut at = mcap::MAGIC.len();
    while let Some(head) = bytes.get(at..at + 9) {
        let mut len = [0u8; 8];
        len.copy_from_slice(head.get(1..9).unwrap_or(&[0; 8]));
        let Ok(len) = usize::try_from(u64::from_le_bytes(len)) else {
            break;
        };
        let Some(end) = (at + 9).checked_add(len) else {
            break;
        };
        if end > bytes.len() {
            break;
        }
        at = end;
        if head.first() == Some(&mcap::records::op::FOOTER) {
            break;
        }
    }
    at as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_longer_than_the_file_is_refused_before_it_is_read() {
        // The fuzz target's timeout: the first record of a 17 KB file claims 80 MB. The
        // reader must refuse the length, not allocate it and wait for bytes that never come.
        let mut b = mcap::MAGIC.to_vec();
        b.push(mcap::records::op::HEADER);
        b.extend(83_886_129u64.to_le_bytes());
        b.resize(17_591, 0);
        let e = read_bytes(&b, Path::new("f.mcap")).unwrap_err().to_string();
        assert!(e.contains("exceeds limit"), "{e}");
        assert!(e.contains("8 of 17591 bytes readable"), "{e}");
    }
}
