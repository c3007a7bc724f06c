//! `osprey review`: a flight log in, its scorecard and a self-contained HTML report out.
//! Pure: [`scorecard`] and [`report_html`] take what `log::reader` read and return values;
//! files, the browser and the command line are `cli/review.rs`'s.
//!
//! **The scorecard.** A wire-SITL log carries the simulator's side (`log::sitl`): the
//! plant's truth per frame, the scorecard's view of every tick and the run's counters. The
//! scorecard is recomputed from those with `scorecard::score_flight` — the function
//! `osprey sitl` itself called — using the latency samples from the companion's own
//! `/timing` channel, then checked key by key against the scorecard `osprey sitl` stored
//! (any disagreement is reported, never hidden). A log without that side (`osprey fly`, or
//! a SITL log truncated before it) gets the keys that the companion's channels and its
//! closing record (`run.*` counters in `osprey.end`) determine, with the mocap pose as the
//! truth (the scorecard's definition for a real flight); the rest are `null` and listed
//! under `not_recorded`.
//!
//! **The report** draws the paper's figures for the flight: the 3-D track against the
//! reference (Figs. 5, 13), positions and errors e1 (6, 14; eq. 20), z-x-y Euler angles
//! against the attitude setpoint and their errors e3, e5, e7 (7, 16; eqs. 21–22), arm joints
//! and end-effector error (8, 15), the mass estimate m̂ of eq. (27) with its projection
//! bounds and the robust term ω̂ / δω of eq. (30) (9, 16, 20), loop-timing and latency
//! histograms and an event timeline; then the scorecard, the effective config, the model
//! hash and the git revision. What the log does not hold is said so, by name.
//!
//! **Two flights** ([`compare`]): one report with both overlaid and a scorecard diff table.
//!
//! This file computes the scorecard and holds the figures' common parts; `figures.rs` draws
//! the figures, `events.rs` turns the events into words and phases, `html.rs` assembles the
//! report.

pub mod autopilot;
pub mod browser;
pub mod compare;
pub mod dataflash;
mod events;
mod figures;
mod html;
pub mod svg;
pub mod ulog;

use events::{EVENTS_SHOWN, event_kinds};
pub use events::{EventPhase, event_phases, readable};
use figures::figures;
use html::{SCRIPT, STYLE, push_figures};
pub use html::{report_html, report_html_with};

use std::collections::HashMap;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::Value;

use crate::log::channels::Quat;
use crate::log::reader::FlightLogData;
use crate::log::sitl::{self, SitlMetaError};
use crate::scorecard::{
    FlightCounts, FlightSetup, Mode, ScoreTick, Scorecard, TruthSample, score_flight,
};
use svg::{BLACK, BLUE, Chart, GREEN, GREY, HLine, ORANGE, PURPLE, RED, Series, Series3};

/// Where the scorecard came from.
#[derive(Debug, Clone, PartialEq)]
pub enum CardOrigin {
    /// Recomputed from the simulator's records; `stored` is what `osprey sitl` printed (if
    /// the log has it) and `disagreements` the keys where the two differ.
    Sitl {
        stored: Option<Box<Scorecard>>,
        disagreements: Vec<String>,
    },
    /// From the companion's channels alone; these keys are not recorded in the log.
    FromLog { not_recorded: Vec<&'static str> },
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReviewCard {
    pub card: Scorecard,
    pub origin: CardOrigin,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReviewError {
    #[error("{0}")]
    SitlMeta(#[from] SitlMetaError),
    #[error("the log holds no control tick: no scorecard")]
    NoTicks,
}

/// Keys a log without the simulator's side cannot determine.
const NOT_IN_COMPANION_LOG: &[&str] = &[
    "controller",
    "gains",
    "attitude",
    "autopilot",
    "seed",
    "wall_s",
    "pos_rms_pickdrop_m",
    "ee_rms_m",
    "mass_final_rel_err",
    "mass_settle_s",
    "mass_step_settle_s",
    "frames_rx",
    "frames_dropped",
    "failsafes",
    "crashed",
];

impl ReviewCard {
    /// The scorecard as JSON: for a SITL log exactly the object `osprey sitl --json`
    /// printed; otherwise unknown keys are `null` and named under `not_recorded`.
    pub fn to_json(&self) -> Value {
        let mut v = serde_json::to_value(&self.card).unwrap_or(Value::Null);
        if let (CardOrigin::FromLog { not_recorded }, Value::Object(m)) = (&self.origin, &mut v) {
            for k in not_recorded {
                m.insert((*k).to_string(), Value::Null);
            }
            m.insert(
                "not_recorded".into(),
                Value::from(
                    not_recorded
                        .iter()
                        .map(|k| Value::from(*k))
                        .collect::<Vec<_>>(),
                ),
            );
        }
        v
    }

    /// Rows for the report's table (`not recorded in this log` where the log lacks a key).
    pub fn rows(&self) -> Vec<(&'static str, String)> {
        let missing: &[&str] = match &self.origin {
            CardOrigin::FromLog { not_recorded } => not_recorded,
            CardOrigin::Sitl { .. } => &[],
        };
        self.card
            .rows()
            .into_iter()
            .map(|(k, v)| {
                if missing.contains(&k) {
                    (k, "not recorded in this log".to_string())
                } else {
                    (k, v)
                }
            })
            .collect()
    }
}

fn quat(q: &Quat) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(q.w, q.x, q.y, q.z))
}

fn v3(x: &crate::log::channels::Xyz) -> Vector3<f64> {
    Vector3::new(x.x, x.y, x.z)
}

/// Latency samples as the companion logged them, in tick order.
fn latency_us(d: &FlightLogData) -> Vec<f64> {
    d.timing
        .iter()
        .filter_map(|t| t.msg.mocap_to_setpoint_us)
        .collect()
}

/// Every timing sample of `/timing`, in tick order.
fn timing_samples(d: &FlightLogData) -> sitl::TimingSamples {
    sitl::TimingSamples {
        latency_us: latency_us(d),
        mocap_age_ms: d.timing.iter().filter_map(|t| t.msg.mocap_age_ms).collect(),
        queue_delay_us: d
            .timing
            .iter()
            .filter_map(|t| t.msg.queue_delay_us)
            .collect(),
    }
}

/// The flight's scorecard (module docs).
pub fn scorecard(d: &FlightLogData) -> Result<ReviewCard, ReviewError> {
    if let Some(meta) = &d.sitl {
        let (setup, counts) = sitl::parse_metadata(meta, timing_samples(d))?;
        let ticks: Vec<ScoreTick> = d.sitl_ticks.iter().map(|t| t.msg.to_score()).collect();
        let truth: Vec<TruthSample> = d.sitl_truth.iter().map(|t| t.msg.to_score()).collect();
        let card = score_flight(&setup, &counts, &ticks, &truth);
        let stored: Option<Box<Scorecard>> = meta
            .get("scorecard_json")
            .and_then(|s| serde_json::from_str(s).ok());
        let disagreements = match &stored {
            Some(s) => differences(&card, s),
            None => vec!["scorecard_json: missing or unreadable".into()],
        };
        return Ok(ReviewCard {
            card,
            origin: CardOrigin::Sitl {
                stored,
                disagreements,
            },
        });
    }
    companion_card(d)
}

/// Keys whose values differ (exactly: both went through the same code on the same bits).
pub fn differences(a: &Scorecard, b: &Scorecard) -> Vec<String> {
    let (va, vb) = (
        serde_json::to_value(a).unwrap_or(Value::Null),
        serde_json::to_value(b).unwrap_or(Value::Null),
    );
    let (Value::Object(ma), Value::Object(mb)) = (&va, &vb) else {
        return vec!["not objects".into()];
    };
    let mut keys: Vec<&String> = ma.keys().chain(mb.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| ma.get(*k) != mb.get(*k))
        .map(|k| {
            format!(
                "{k}: recomputed {}, stored {}",
                ma.get(k).unwrap_or(&Value::Null),
                mb.get(k).unwrap_or(&Value::Null)
            )
        })
        .collect()
}

/// A scorecard from the companion's channels, the mocap pose standing in for the truth.
fn companion_card(d: &FlightLogData) -> Result<ReviewCard, ReviewError> {
    // Every per-tick channel but the optional ones is written on every tick, in order: the
    // i-th message of each belongs to the same tick.
    let n = d
        .timing
        .len()
        .min(d.reference.len())
        .min(d.mocap_vehicle.len());
    if n == 0 {
        return Err(ReviewError::NoTicks);
    }
    let sp: HashMap<u64, UnitQuaternion<f64>> = d
        .setpoint
        .iter()
        .map(|s| (s.msg.seq, quat(&s.msg.att_w_flu)))
        .collect();
    let mut ticks = Vec::with_capacity(n);
    let mut truth = Vec::with_capacity(n);
    for i in 0..n {
        let t = &d.timing[i].msg;
        let r = &d.reference[i].msg;
        let m = &d.mocap_vehicle[i].msg;
        let att_sp = sp.get(&t.seq).copied();
        ticks.push(ScoreTick {
            t_s: t.t_s,
            flying: att_sp.is_some(),
            ref_pos_w_m: v3(&r.pos_w_m),
            att_sp_w_flu: att_sp,
            mass_est_kg: None,
            ee_ref_b_m: None,
        });
        truth.push(TruthSample {
            t_s: t.t_s,
            pos_w_m: v3(&m.pose.position),
            att_w_flu: quat(&m.pose.orientation),
            end_effector_w_m: Vector3::zeros(),
            total_mass_kg: f64::NAN,
            crashed: false,
        });
    }
    let mode = match d.meta.get("mode").map(String::as_str) {
        Some("wire") => Mode::Wire,
        Some("fast") => Mode::Fast,
        _ => Mode::Real,
    };
    let setup = FlightSetup {
        scenario: d.meta.get("scenario").cloned().unwrap_or_default(),
        controller: String::new(),
        gains: String::new(),
        attitude: String::new(),
        autopilot: String::new(),
        mode,
        seed: 0,
        score_from_s: 0.0,
        duration_s: f64::INFINITY,
        pickdrop_window_s: 5.0,
    };
    let mut counts = FlightCounts {
        flying_from_s: ticks.iter().find(|t| t.flying).map(|t| t.t_s),
        latency_us: latency_us(d),
        mocap_age_ms: timing_samples(d).mocap_age_ms,
        queue_delay_us: timing_samples(d).queue_delay_us,
        frames_rx: 0,
        frames_dropped: 0,
        setpoints_tx: d.setpoint.len() as u64,
        failsafes: vec![],
        wall_s: 0.0,
    };
    let mut setup = setup;
    let mut not_recorded = NOT_IN_COMPANION_LOG.to_vec();
    // The run's own counters, when the companion closed the log (`osprey fly`, `sitl`).
    let run = |k: &str| {
        d.end
            .as_ref()
            .and_then(|e| e.get(&format!("run.{k}")))
            .filter(|v| !v.is_empty())
    };
    let mut known = |k: &'static str| not_recorded.retain(|n| *n != k);
    if let Some(v) = run("controller") {
        setup.controller = v.clone();
        known("controller");
    }
    if let Some(v) = run("frames_rx").and_then(|v| v.parse().ok()) {
        counts.frames_rx = v;
        known("frames_rx");
    }
    if let Some(v) = run("frames_dropped").and_then(|v| v.parse().ok()) {
        counts.frames_dropped = v;
        known("frames_dropped");
    }
    if let Some(v) = run("setpoints_tx").and_then(|v| v.parse().ok()) {
        counts.setpoints_tx = v;
    }
    if let Some(v) = run("failsafes").and_then(|v| serde_json::from_str(v).ok()) {
        counts.failsafes = v;
        known("failsafes");
    }
    if let Some(v) = run("wall_s").and_then(|v| v.parse().ok()) {
        counts.wall_s = v;
        known("wall_s");
    }
    Ok(ReviewCard {
        card: score_flight(&setup, &counts, &ticks, &truth),
        origin: CardOrigin::FromLog { not_recorded },
    })
}

// ---------------------------------------------------------------------------------------
// The report.

/// One figure: an SVG, or why it is missing.
struct Fig {
    id: &'static str,
    caption: String,
    svg: Result<String, String>,
}

fn fig(id: &'static str, caption: &str, svg: Option<String>, missing: &str) -> Fig {
    Fig {
        id,
        caption: caption.to_string(),
        svg: svg.ok_or_else(|| missing.to_string()),
    }
}

const NOT_RECORDED: &str = "not recorded in this log";

fn chart(title: &str, y_label: &str, series: Vec<Series>, vmarks: &[f64]) -> Chart {
    Chart {
        title: title.into(),
        x_label: "t (s, flight clock)".into(),
        y_label: y_label.into(),
        series,
        hlines: vec![],
        vmarks: vmarks.to_vec(),
    }
}

/// The mass projection bounds of the effective config (`position.mass_min_kg`, `…max…`).
fn mass_bounds(config_toml: &str) -> Option<(f64, f64)> {
    let v: toml::Table = config_toml.parse().ok()?;
    let p = v.get("position")?;
    Some((
        p.get("mass_min_kg")?.as_float()?,
        p.get("mass_max_kg")?.as_float()?,
    ))
}

/// ‖p_e − (ζd + X_e(ηd))‖ at every tick the simulator joined to a truth frame.
fn ee_error(d: &FlightLogData) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let truth = &d.sitl_truth;
    let mut j = 0;
    for t in &d.sitl_ticks {
        let t = &t.msg;
        while j + 1 < truth.len() && truth[j].msg.t_s < t.t_s - 1e-9 {
            j += 1;
        }
        let (Some(tr), Some(b)) = (truth.get(j), &t.ee_ref_b_m) else {
            continue;
        };
        if (tr.msg.t_s - t.t_s).abs() > 1e-6 || !t.flying {
            continue;
        }
        let want = v3(&t.ref_pos_w_m) + v3(b);
        out.push((t.t_s, (v3(&tr.msg.end_effector_w_m) - want).norm()));
    }
    out
}

/// The SVG figures by id (for `--png`); missing figures are left out.
pub fn figure_svgs(d: &FlightLogData) -> Vec<(&'static str, String)> {
    figures(d)
        .into_iter()
        .filter_map(|f| f.svg.ok().map(|s| (f.id, s)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::readable;

    #[test]
    fn runs_of_one_kind_fold_into_phases_and_another_kind_splits_them() {
        use crate::log::channels::{LogMsg, Time};
        use crate::log::reader::{FlightLogData, Stamped};
        let ev = |t: f64, msg: &str| Stamped {
            log_time_ns: (t * 1e9) as u64,
            msg: LogMsg {
                timestamp: Time::from_unix_ns((t * 1e9) as u64),
                level: 2,
                message: msg.into(),
                name: "mission".into(),
                file: String::new(),
                line: 0,
                t_s: t,
            },
        };
        let d = FlightLogData {
            events: vec![
                ev(1.0, "arm Joints at 1.00 s: goal (4.710, 0.000) rad"),
                ev(1.05, "arm Joints at 1.05 s: goal (4.712, 0.001) rad"),
                ev(1.1, "arm Joints at 1.10 s: goal (4.714, 0.002) rad"),
                ev(1.2, "arm Pick at 1.20 s: goal (4.714, 0.002) rad"),
                ev(1.25, "arm Joints at 1.25 s: goal (4.716, 0.003) rad"),
            ],
            ..FlightLogData::default()
        };
        let p = super::event_phases(&d);
        let shape: Vec<(f64, Option<f64>, usize)> = p
            .iter()
            .map(|p| (p.first.t_s, p.last.map(|l| l.t_s), p.count))
            .collect();
        assert_eq!(
            shape,
            vec![(1.0, Some(1.1), 3), (1.2, None, 1), (1.25, None, 1)]
        );
    }

    #[test]
    fn events_of_older_logs_read_back_into_the_words_the_runtime_now_writes() {
        for (logged, words) in [
            (
                "ModeChanged { from: Some(Mode { profile: Px4, custom_mode: 196608 }), to: Mode { profile: Px4, custom_mode: 393216 } }",
                "mode POSCTL → OFFBOARD",
            ),
            (
                "ModeChanged { from: Some(Mode { profile: Ardupilot, custom_mode: 20 }), to: Mode { profile: Ardupilot, custom_mode: 9 } }",
                "mode GUIDED_NOGPS → LAND",
            ),
            (
                "ModeChanged { from: None, to: Mode { profile: Px4, custom_mode: 50593792 } }",
                "mode AUTO.LOITER",
            ),
            (
                "StatusText { severity: 4, text: \"Failsafe enabled: \\\"no offboard\\\"\" }",
                "WARNING: Failsafe enabled: \"no offboard\"",
            ),
            ("ArmedChanged { armed: false }", "disarmed"),
        ] {
            assert_eq!(readable(logged), words);
        }
        // Anything else, and anything malformed, is left as it is.
        for other in [
            "guard latched LAND",
            "ModeChanged { from: Some(Mode { profile: Px5, custom_mode: 1 }) }",
            "StatusText { severity: x, text: \"a\" }",
        ] {
            assert_eq!(readable(other), other);
        }
    }
}
