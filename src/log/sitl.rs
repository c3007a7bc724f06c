//! The simulator's side of a SITL flight log: what only the simulator knows (the plant's
//! truth, the scenario's score window, the run's counters and the scorecard it printed),
//! added to the companion's log by `osprey sitl` once the companion has closed it.
//!
//! The scorecard of a SITL flight (`crate::scorecard::score_flight`) compares the
//! companion's ticks with the plant's truth, which the companion never sees. So that
//! `osprey review` can recompute that scorecard from the file alone, the wire SITL rewrites
//! the closed log with three more things (every original record is copied unchanged):
//!
//! | what | content |
//! |---|---|
//! | `/sitl/tick` (`osprey.SitlTick`) | per companion tick: t_s, flying, ζd, attitude setpoint, m̂, desired end effector (body) |
//! | `/sitl/truth` (`osprey.SitlTruth`) | per mocap frame: the plant's position, attitude, end effector, total mass, crashed |
//! | metadata `osprey.sitl` | setup (controller, gains, attitude, seed, score window), counters (frames, setpoints, failsafes, wall_s, take-off time) and `scorecard_json` as printed |
//!
//! Why a rewrite and not a second writer on the open log: the truth rows are produced by the
//! simulator's thread while the companion's writer may already be closing, so writing them
//! live would race the close; the scorecard exists only after both are done. MCAP has no
//! append, so the file is copied record by record into a temporary file that replaces it.
//! Numbers are JSON (shortest round-trip form) and metadata numbers Rust's `f64` text, both
//! read back bit for bit (serde_json's `float_roundtrip`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata, Record};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::json;

use super::channels::{Quat, Xyz};
use crate::scorecard::{FlightCounts, FlightSetup, Mode, ScoreTick, Scorecard, TruthSample};

/// Metadata record name of the simulator's side.
pub const META_SITL: &str = "osprey.sitl";
pub const TOPIC_TICK: &str = "/sitl/tick";
pub const TOPIC_TRUTH: &str = "/sitl/truth";

fn num<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// `/sitl/tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SitlTickMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub flying: bool,
    pub ref_pos_w_m: Xyz,
    pub att_sp_w_flu: Option<Quat>,
    pub mass_est_kg: Option<f64>,
    pub ee_ref_b_m: Option<Xyz>,
}

/// `/sitl/truth`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SitlTruthMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub pos_w_m: Xyz,
    pub att_w_flu: Quat,
    pub end_effector_w_m: Xyz,
    #[serde(deserialize_with = "num")]
    pub total_mass_kg: f64,
    pub crashed: bool,
}

fn v3(x: &Xyz) -> Vector3<f64> {
    Vector3::new(x.x, x.y, x.z)
}

/// The stored quaternion exactly (no renormalisation: it was unit when written).
fn uq(q: &Quat) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(q.w, q.x, q.y, q.z))
}

impl SitlTickMsg {
    pub fn to_score(&self) -> ScoreTick {
        ScoreTick {
            t_s: self.t_s,
            flying: self.flying,
            ref_pos_w_m: v3(&self.ref_pos_w_m),
            att_sp_w_flu: self.att_sp_w_flu.as_ref().map(uq),
            mass_est_kg: self.mass_est_kg,
            ee_ref_b_m: self.ee_ref_b_m.as_ref().map(v3),
        }
    }
}

impl SitlTruthMsg {
    pub fn to_score(&self) -> TruthSample {
        TruthSample {
            t_s: self.t_s,
            pos_w_m: v3(&self.pos_w_m),
            att_w_flu: uq(&self.att_w_flu),
            end_effector_w_m: v3(&self.end_effector_w_m),
            total_mass_kg: self.total_mass_kg,
            crashed: self.crashed,
        }
    }
}

/// What `osprey sitl` adds to its log.
pub struct SitlRecord<'a> {
    pub setup: &'a FlightSetup,
    pub counts: &'a FlightCounts,
    pub ticks: &'a [ScoreTick],
    pub truth: &'a [TruthSample],
    pub card: &'a Scorecard,
}

#[derive(Debug, thiserror::Error)]
pub enum AppendError {
    #[error("cannot read {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {what}", path.display())]
    Mcap {
        path: PathBuf,
        what: String,
        #[source]
        source: mcap::McapError,
    },
    #[error("{}: no `osprey` metadata with clock_offset_ns: not a closed Osprey log", path.display())]
    NotOsprey { path: PathBuf },
    #[error("cannot encode the simulator's records")]
    Encode(#[from] serde_json::Error),
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Fast => "fast",
        Mode::Wire => "wire",
        Mode::Real => "real",
    }
}

/// The `osprey.sitl` metadata of a flight.
pub fn metadata(rec: &SitlRecord<'_>) -> Result<BTreeMap<String, String>, serde_json::Error> {
    let s = rec.setup;
    let c = rec.counts;
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("scenario", s.scenario.clone());
    put("controller", s.controller.clone());
    put("gains", s.gains.clone());
    put("attitude", s.attitude.clone());
    put("autopilot", s.autopilot.clone());
    put("mode", mode_name(s.mode).into());
    put("seed", s.seed.to_string());
    put("score_from_s", s.score_from_s.to_string());
    put("duration_s", s.duration_s.to_string());
    put("pickdrop_window_s", s.pickdrop_window_s.to_string());
    put(
        "flying_from_s",
        c.flying_from_s.map(|x| x.to_string()).unwrap_or_default(),
    );
    put("frames_rx", c.frames_rx.to_string());
    put("frames_dropped", c.frames_dropped.to_string());
    put("setpoints_tx", c.setpoints_tx.to_string());
    put("failsafes", serde_json::to_string(&c.failsafes)?);
    put("wall_s", c.wall_s.to_string());
    put("latency_samples", c.latency_us.len().to_string());
    put("scorecard_json", serde_json::to_string(rec.card)?);
    Ok(m)
}

/// Why the simulator's metadata could not be read back.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("osprey.sitl metadata: {key}: {why}")]
pub struct SitlMetaError {
    pub key: String,
    pub why: String,
}

/// Setup and counters from `osprey.sitl`; the latency samples come from the log's
/// The per-tick timing samples of a log's `/timing` channel, in tick order (what the
/// scorecard's latency, mocap-age and queue-delay percentiles are computed from).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TimingSamples {
    pub latency_us: Vec<f64>,
    pub mocap_age_ms: Vec<f64>,
    pub queue_delay_us: Vec<f64>,
}

/// `/timing` channel (`latency_us`), as the companion logged them.
pub fn parse_metadata(
    m: &BTreeMap<String, String>,
    timing: TimingSamples,
) -> Result<(FlightSetup, FlightCounts), SitlMetaError> {
    let get = |k: &str| {
        m.get(k).ok_or_else(|| SitlMetaError {
            key: k.into(),
            why: "missing".into(),
        })
    };
    fn parse<T: std::str::FromStr>(k: &str, v: &str) -> Result<T, SitlMetaError> {
        v.parse().map_err(|_| SitlMetaError {
            key: k.into(),
            why: format!("{v:?} is not a number"),
        })
    }
    let f = |k: &str| get(k).and_then(|v| parse::<f64>(k, v));
    let u = |k: &str| get(k).and_then(|v| parse::<u64>(k, v));
    let mode = match get("mode")?.as_str() {
        "fast" => Mode::Fast,
        "wire" => Mode::Wire,
        "real" => Mode::Real,
        other => {
            return Err(SitlMetaError {
                key: "mode".into(),
                why: format!("unknown mode {other:?}"),
            });
        }
    };
    let setup = FlightSetup {
        scenario: get("scenario")?.clone(),
        controller: get("controller")?.clone(),
        gains: get("gains")?.clone(),
        attitude: get("attitude")?.clone(),
        // Logs written before the key existed flew the emulated PX4.
        autopilot: m
            .get("autopilot")
            .cloned()
            .unwrap_or_else(|| "emulated-px4".into()),
        mode,
        seed: u("seed")?,
        score_from_s: f("score_from_s")?,
        duration_s: f("duration_s")?,
        pickdrop_window_s: f("pickdrop_window_s")?,
    };
    let flying = get("flying_from_s")?;
    let counts = FlightCounts {
        flying_from_s: if flying.is_empty() {
            None
        } else {
            Some(parse("flying_from_s", flying)?)
        },
        latency_us: timing.latency_us,
        mocap_age_ms: timing.mocap_age_ms,
        queue_delay_us: timing.queue_delay_us,
        frames_rx: u("frames_rx")?,
        frames_dropped: u("frames_dropped")?,
        setpoints_tx: u("setpoints_tx")?,
        failsafes: serde_json::from_str(get("failsafes")?).map_err(|e| SitlMetaError {
            key: "failsafes".into(),
            why: e.to_string(),
        })?,
        wall_s: f("wall_s")?,
    };
    Ok((setup, counts))
}

/// Add the simulator's records to the closed log at `path` (see the module docs). The file
/// is replaced only once the new one is complete.
pub fn append(path: &Path, rec: &SitlRecord<'_>) -> Result<(), AppendError> {
    // Streamed, twice: the log of a long flight is hundreds of MB, and holding it here made
    // a 30-minute wire SITL end at 190 MB of RSS (the soak's memory check).
    let head = read_head(path)?;
    let tmp = path.with_extension("mcap.tmp");
    let file = File::create(&tmp).map_err(|source| AppendError::Write {
        path: tmp.clone(),
        source,
    })?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile(head.profile)
        .library(head.library)
        .create(BufWriter::new(file))
        .map_err(mcap_err(path, "cannot start the copy"))?;
    let copied = copy_records(path, &mut w)?;
    write_sitl_records(path, &mut w, rec, &copied, head.offset_ns)?;
    w.finish()
        .map_err(mcap_err(path, "cannot finish the copy"))?;
    let mut out = w.into_inner();
    std::io::Write::flush(&mut out).map_err(|source| AppendError::Write {
        path: tmp.clone(),
        source,
    })?;
    drop(out);
    std::fs::rename(&tmp, path).map_err(|source| AppendError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(())
}

/// The log's records, streamed from the file.
fn open_records(
    path: &Path,
) -> Result<super::reader::StreamRecords<std::io::BufReader<File>>, AppendError> {
    File::open(path)
        .and_then(|f| Ok((f.metadata()?.len(), f)))
        .map(|(len, f)| super::reader::StreamRecords::new(std::io::BufReader::new(f), len))
        .map_err(|source| AppendError::Read {
            path: path.to_path_buf(),
            source,
        })
}

/// The error of an MCAP step (`what`) on the log at `path`; owns its copies of both, so a
/// step's error outlives the borrow.
fn mcap_err(path: &Path, what: &str) -> impl FnOnce(mcap::McapError) -> AppendError + use<> {
    let path = path.to_path_buf();
    let what = what.to_string();
    move |source| AppendError::Mcap { path, what, source }
}

/// What the copy keeps from the companion's log's head.
struct LogHead {
    library: String,
    profile: String,
    /// The clock mapping of the companion's log (flight clock → UTC log time).
    offset_ns: i128,
}

/// The header and the `osprey` metadata: the first records the writer puts down.
fn read_head(path: &Path) -> Result<LogHead, AppendError> {
    let mut offset_ns: Option<i128> = None;
    let mut library = String::new();
    let mut profile = String::new();
    for r in open_records(path)? {
        match r.map_err(mcap_err(path, "unreadable record"))? {
            Record::Header(h) => {
                library = h.library;
                profile = h.profile;
            }
            Record::Metadata(m) if m.name == super::writer::META_OPEN => {
                offset_ns = m
                    .metadata
                    .get("clock_offset_ns")
                    .and_then(|v| v.parse().ok());
                break;
            }
            _ => {}
        }
    }
    let Some(offset_ns) = offset_ns else {
        return Err(AppendError::NotOsprey {
            path: path.to_path_buf(),
        });
    };
    Ok(LogHead {
        library,
        profile,
        offset_ns,
    })
}

/// What the copy of the original records used: the new schemas and channels take the ids
/// after these, and the new messages' sequence numbers follow the last one.
struct Copied {
    max_schema: u16,
    max_channel: u16,
    seq: u32,
}

/// Copy every record of the log at `path` into `w`, unchanged.
fn copy_records(path: &Path, w: &mut mcap::Writer<BufWriter<File>>) -> Result<Copied, AppendError> {
    let merr = |what: &str| mcap_err(path, what);
    let mut c = Copied {
        max_schema: 0,
        max_channel: 0,
        seq: 0,
    };
    for r in open_records(path)? {
        match r.map_err(merr("unreadable record"))? {
            Record::Schema { header, data } => {
                c.max_schema = c.max_schema.max(header.id);
                w.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                    .map_err(merr("schema"))?;
            }
            Record::Channel(ch) => {
                c.max_channel = c.max_channel.max(ch.id);
                w.add_channel_with_id(
                    ch.id,
                    ch.schema_id,
                    &ch.topic,
                    &ch.message_encoding,
                    &ch.metadata,
                )
                .map_err(merr("channel"))?;
            }
            Record::Message { header, data } => {
                c.seq = c.seq.max(header.sequence);
                w.write_to_known_channel(&header, &data)
                    .map_err(merr("message"))?;
            }
            Record::Metadata(m) => w.write_metadata(&m).map_err(merr("metadata"))?,
            _ => {}
        }
    }
    Ok(c)
}

/// The simulator's records after the copy: the two channels with their schemas, every tick
/// and truth row at its flight time on the log's clock (`offset_ns`), and the `osprey.sitl`
/// metadata.
fn write_sitl_records(
    path: &Path,
    w: &mut mcap::Writer<BufWriter<File>>,
    rec: &SitlRecord<'_>,
    copied: &Copied,
    offset_ns: i128,
) -> Result<(), AppendError> {
    let merr = |what: &str| mcap_err(path, what);
    let log_time = |t_s: f64| {
        let ns = (t_s * 1e9).round() as i128 + offset_ns;
        u64::try_from(ns.max(0)).unwrap_or(u64::MAX)
    };
    let mut seq = copied.seq;
    let schema_tick = serde_json::to_vec(&json!({
        "title": "osprey.SitlTick",
        "description": "the simulator's view of one companion tick (for the scorecard)",
        "type": "object",
    }))?;
    let schema_truth = serde_json::to_vec(&json!({
        "title": "osprey.SitlTruth",
        "description": "the plant's truth at one mocap frame",
        "type": "object",
    }))?;
    let st = copied.max_schema + 1;
    let sr = copied.max_schema + 2;
    w.add_schema_with_id(st, "osprey.SitlTick", "jsonschema", &schema_tick)
        .map_err(merr("schema"))?;
    w.add_schema_with_id(sr, "osprey.SitlTruth", "jsonschema", &schema_truth)
        .map_err(merr("schema"))?;
    let ct = copied.max_channel + 1;
    let cr = copied.max_channel + 2;
    let none = BTreeMap::new();
    w.add_channel_with_id(ct, st, TOPIC_TICK, "json", &none)
        .map_err(merr("channel"))?;
    w.add_channel_with_id(cr, sr, TOPIC_TRUTH, "json", &none)
        .map_err(merr("channel"))?;
    for t in rec.ticks {
        let msg = SitlTickMsg {
            t_s: t.t_s,
            flying: t.flying,
            ref_pos_w_m: t.ref_pos_w_m.into(),
            att_sp_w_flu: t.att_sp_w_flu.map(Quat::from),
            mass_est_kg: t.mass_est_kg,
            ee_ref_b_m: t.ee_ref_b_m.map(Xyz::from),
        };
        seq = seq.wrapping_add(1);
        let lt = log_time(t.t_s);
        let header = MessageHeader {
            channel_id: ct,
            sequence: seq,
            log_time: lt,
            publish_time: lt,
        };
        w.write_to_known_channel(&header, &serde_json::to_vec(&msg)?)
            .map_err(merr("message"))?;
    }
    for t in rec.truth {
        let msg = SitlTruthMsg {
            t_s: t.t_s,
            pos_w_m: t.pos_w_m.into(),
            att_w_flu: t.att_w_flu.into(),
            end_effector_w_m: t.end_effector_w_m.into(),
            total_mass_kg: t.total_mass_kg,
            crashed: t.crashed,
        };
        seq = seq.wrapping_add(1);
        let lt = log_time(t.t_s);
        let header = MessageHeader {
            channel_id: cr,
            sequence: seq,
            log_time: lt,
            publish_time: lt,
        };
        w.write_to_known_channel(&header, &serde_json::to_vec(&msg)?)
            .map_err(merr("message"))?;
    }
    w.write_metadata(&Metadata {
        name: META_SITL.into(),
        metadata: metadata(rec)?,
    })
    .map_err(merr("metadata"))?;
    Ok(())
}
