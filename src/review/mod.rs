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

pub mod autopilot;
pub mod browser;
pub mod compare;
pub mod dataflash;
mod figures;
pub mod svg;
pub mod ulog;

use figures::figures;

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::Value;

use crate::log::channels::Quat;
use crate::log::reader::{Completeness, FlightLogData};
use crate::log::sitl::{self, SitlMetaError};
use crate::scorecard::{
    FlightCounts, FlightSetup, Mode, ScoreTick, Scorecard, TruthSample, score_flight,
};
use svg::{BLACK, BLUE, Chart, GREEN, GREY, HLine, ORANGE, PURPLE, RED, Series, Series3, esc};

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
/// Events of one kind listed at each end of the table.
const EVENTS_SHOWN: usize = 3;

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

/// An autopilot event as words. Logs written before the flight log said them in words hold
/// the link event's debug form (`ModeChanged { from: Some(Mode { profile: Px4, custom_mode:
/// 196608 }), to: … }`); those are read back into the same words the runtime now writes
/// ("mode POSCTL → OFFBOARD", "WARNING: text"). Anything else is returned as it is.
pub fn readable(message: &str) -> std::borrow::Cow<'_, str> {
    use crate::config::AutopilotProfile;
    use crate::io::mavlink::modes::Mode;
    use crate::io::mavlink::status::LinkEvent;
    use std::borrow::Cow;
    let modes = |text: &str| -> Vec<Mode> {
        let mut out = Vec::new();
        let mut rest = text;
        while let Some(i) = rest.find("profile: ") {
            rest = &rest[i + 9..];
            let profile = if rest.starts_with("Px4") {
                AutopilotProfile::Px4
            } else if rest.starts_with("Ardupilot") {
                AutopilotProfile::Ardupilot
            } else {
                return Vec::new();
            };
            let Some(j) = rest.find("custom_mode: ") else {
                return Vec::new();
            };
            rest = &rest[j + 13..];
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            let Ok(custom_mode) = digits.parse() else {
                return Vec::new();
            };
            out.push(Mode {
                profile,
                custom_mode,
            });
        }
        out
    };
    let event = if let Some(rest) = message.strip_prefix("ModeChanged {") {
        let m = modes(rest);
        match (rest.trim_start().starts_with("from: None"), m.as_slice()) {
            (true, [to]) => Some(LinkEvent::ModeChanged {
                from: None,
                to: *to,
            }),
            (false, [from, to]) => Some(LinkEvent::ModeChanged {
                from: Some(*from),
                to: *to,
            }),
            _ => None,
        }
    } else if let Some(rest) = message.strip_prefix("StatusText { severity: ") {
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        let text = rest
            .split_once("text: \"")
            .and_then(|(_, t)| t.strip_suffix("\" }"));
        match (digits.parse::<u8>(), text) {
            (Ok(severity), Some(t)) => Some(LinkEvent::StatusText {
                severity,
                text: t.replace("\\\"", "\"").replace("\\\\", "\\"),
            }),
            _ => None,
        }
    } else {
        match message {
            "ArmedChanged { armed: true }" => Some(LinkEvent::ArmedChanged { armed: true }),
            "ArmedChanged { armed: false }" => Some(LinkEvent::ArmedChanged { armed: false }),
            "HeartbeatRegained" => Some(LinkEvent::HeartbeatRegained),
            _ => None,
        }
    };
    match event {
        Some(e) => Cow::Owned(e.to_string()),
        None => Cow::Borrowed(message),
    }
}

/// Every event with its index among events of its kind (1-based), that kind's count and
/// the kind's text: events of one kind (same level, source and text but for its numbers),
/// e.g. the 20 Hz arm tasks of a SITL mission, are shown by their first and last few.
fn event_kinds(d: &FlightLogData) -> Vec<(usize, &crate::log::channels::LogMsg, usize, String)> {
    let kind = |e: &crate::log::channels::LogMsg| {
        // Each number (digits and their point) becomes one `#`.
        let mut text = String::new();
        let mut in_num = false;
        for c in readable(&e.message).chars() {
            let digit = c.is_ascii_digit() || (in_num && c == '.');
            if digit && !in_num {
                text.push('#');
            } else if !digit {
                text.push(c);
            }
            in_num = digit;
        }
        format!("{} [{}] {text}", e.level, e.name)
    };
    let mut per_kind: HashMap<String, usize> = HashMap::new();
    for e in &d.events {
        *per_kind.entry(kind(&e.msg)).or_default() += 1;
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    d.events
        .iter()
        .map(|e| {
            let k = kind(&e.msg);
            let total = per_kind.get(&k).copied().unwrap_or(0);
            let n = seen.entry(k.clone()).or_default();
            *n += 1;
            (*n, &e.msg, total, k)
        })
        .collect()
}

/// A run of consecutive events of one kind (see [`event_kinds`]).
pub struct EventPhase<'a> {
    pub first: &'a crate::log::channels::LogMsg,
    /// The run's last event, when it has more than one.
    pub last: Option<&'a crate::log::channels::LogMsg>,
    pub count: usize,
}

/// The events with each run of one kind folded into one phase: the SITL mission's 20 Hz
/// arm goals become "arm Joints at 5.00 s … (901 like it; the last: … at 50.00 s)", and a
/// mode change between two runs splits them.
pub fn event_phases(d: &FlightLogData) -> Vec<EventPhase<'_>> {
    let mut out: Vec<(String, EventPhase)> = Vec::new();
    for (_, e, _, kind) in event_kinds(d) {
        match out.last_mut() {
            Some((k, p)) if *k == kind => {
                p.last = Some(e);
                p.count += 1;
            }
            _ => out.push((
                kind,
                EventPhase {
                    first: e,
                    last: None,
                    count: 1,
                },
            )),
        }
    }
    out.into_iter().map(|(_, p)| p).collect()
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

const STYLE: &str = "body{font-family:sans-serif;margin:24px auto;max-width:820px;color:#222}\
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd}\
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}\
td.num{text-align:right;font-family:monospace}figure{margin:14px 0}figcaption{font-size:12px;color:#555}\
.missing{border:1px dashed #bbb;padding:8px;margin:14px 0;font-size:13px;color:#555}\
.warn{background:#fff3cd;border:1px solid #e0c060;padding:8px}.ok{color:#2a7a2a}\
pre{background:#f6f6f6;padding:8px;font-size:12px;overflow:auto;max-height:480px}";

/// The check the browser test reads: every `figure.plot` must hold an SVG with data marks
/// and a non-empty box; it writes the count into `#plot-check` and logs a console error for
/// each failure (a script error leaves the marker unwritten).
const SCRIPT: &str = r#"(function(){
var figs=document.querySelectorAll('figure.plot');var drawn=0;
figs.forEach(function(f){var s=f.querySelector('svg');
var n=s?s.querySelectorAll('polyline,circle,rect').length:0;var b=s?s.getBBox():null;
if(s&&n>2&&b.width>0&&b.height>0){drawn++;f.setAttribute('data-drawn','yes');}
else{console.error('plot not drawn: '+f.id);}});
var p=document.getElementById('plot-check');
p.textContent='plots drawn: '+drawn+' of '+figs.length;
p.setAttribute('data-ok',(drawn===figs.length&&figs.length>0)?'yes':'no');
})();"#;

/// Each figure as a `figure.plot` (the browser check's target), or a box saying why not.
fn push_figures(h: &mut String, figs: Vec<Fig>) {
    for f in figs {
        match f.svg {
            Ok(s) => {
                let _ = write!(
                    h,
                    "<figure class=\"plot\" id=\"fig-{}\">{s}<figcaption>{}</figcaption></figure>",
                    f.id,
                    esc(&f.caption)
                );
            }
            Err(why) => {
                let _ = write!(
                    h,
                    "<div class=\"missing\" id=\"fig-{}\"><b>{}</b>: {}</div>",
                    f.id,
                    esc(&f.caption),
                    esc(&why)
                );
            }
        }
    }
}

/// The whole report as one HTML document (no external references of any kind).
pub fn report_html(
    d: &FlightLogData,
    card: &Result<ReviewCard, ReviewError>,
    log_name: &str,
) -> String {
    report_html_with(d, card, log_name, None)
}

/// [`report_html`] with the autopilot's own log of the flight beside it.
pub fn report_html_with(
    d: &FlightLogData,
    card: &Result<ReviewCard, ReviewError>,
    log_name: &str,
    autopilot: Option<&autopilot::AutopilotSection>,
) -> String {
    let mut h = String::with_capacity(512 * 1024);
    let scen = d.meta.get("scenario").map(String::as_str).unwrap_or("?");
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Flight review: {}</title><style>{STYLE}</style></head><body>",
        esc(scen)
    );
    let _ = write!(
        h,
        "<h1>Flight review: {}</h1><p>Log <code>{}</code>, {}.</p>",
        esc(scen),
        esc(log_name),
        esc(&d.describe())
    );
    match d.completeness() {
        Completeness::Complete => {}
        Completeness::NotClosed => h.push_str(
            "<p class=\"warn\">The writer did not close this log: it may end early. Everything below is what could be read.</p>",
        ),
        Completeness::Truncated {
            valid_bytes,
            file_bytes,
            reason,
        } => {
            let _ = write!(
                h,
                "<p class=\"warn\">TRUNCATED log: {valid_bytes} of {file_bytes} bytes readable (stopped at: {}). Everything below is what could be read.</p>",
                esc(reason)
            );
        }
    }
    if !d.undecodable.is_empty() {
        let list: Vec<String> = d
            .undecodable
            .iter()
            .map(|(k, v)| format!("{k}: {v}"))
            .collect();
        let _ = write!(
            h,
            "<p class=\"warn\">Messages that did not decode (left out): {}</p>",
            esc(&list.join(", "))
        );
    }

    h.push_str("<h2>Scorecard</h2>");
    match card {
        Ok(c) => {
            match &c.origin {
                CardOrigin::Sitl {
                    disagreements,
                    stored,
                } => {
                    if disagreements.is_empty() {
                        h.push_str("<p class=\"ok\">Recomputed from the simulator's records in this log; equal, key by key, to the scorecard <code>osprey sitl</code> printed for this flight.</p>");
                    } else {
                        let _ = write!(
                            h,
                            "<p class=\"warn\">Recomputed from the simulator's records; it differs from the scorecard stored by <code>osprey sitl</code>{}: {}</p>",
                            if stored.is_some() { "" } else { " (none stored)" },
                            esc(&disagreements.join("; "))
                        );
                    }
                }
                CardOrigin::FromLog { .. } => h.push_str(
                    "<p>From the companion's channels, with the mocap pose as the truth (no simulator records in this log); keys the log cannot determine say so.</p>",
                ),
            }
            h.push_str("<table><tr><th>key</th><th>value</th></tr>");
            for (k, v) in c.rows() {
                let _ = write!(h, "<tr><td>{k}</td><td class=\"num\">{}</td></tr>", esc(&v));
            }
            h.push_str("</table>");
        }
        Err(e) => {
            let _ = write!(
                h,
                "<p class=\"warn\">No scorecard: {}</p>",
                esc(&e.to_string())
            );
        }
    }

    h.push_str("<h2>Figures</h2><p id=\"plot-check\" data-ok=\"pending\">plots: checking…</p>");
    push_figures(&mut h, figures(d));
    if let Some(a) = autopilot {
        autopilot::section_html(&mut h, &a.path, &a.result);
        push_figures(&mut h, a.figures(d));
    }

    h.push_str("<h2>Events</h2>");
    if d.events.is_empty() {
        h.push_str("<p>No events in this log.</p>");
    } else {
        let phases = event_phases(d);
        let _ = write!(
            h,
            "<p>{} events in {} rows: a run of events of one kind (the same words but for \
             their numbers, e.g. the arm's goals of a mission's tasks) is one phase, shown by \
             its first and last.</p>",
            d.events.len(),
            phases.len()
        );
        h.push_str("<table id=\"events\"><tr><th>t (s)</th><th>level</th><th>source</th><th>message</th></tr>");
        for p in &phases {
            let lvl = ["?", "debug", "info", "warning", "error", "fatal"]
                .get(usize::from(p.first.level))
                .copied()
                .unwrap_or("?");
            let (t, msg) = match p.last {
                Some(last) => (
                    format!("{:.3}–{:.3}", p.first.t_s, last.t_s),
                    format!(
                        "{} … ({} like it; the last: {})",
                        readable(&p.first.message),
                        p.count,
                        readable(&last.message)
                    ),
                ),
                None => (
                    format!("{:.3}", p.first.t_s),
                    readable(&p.first.message).into_owned(),
                ),
            };
            let _ = write!(
                h,
                "<tr><td class=\"num\">{t}</td><td>{lvl}</td><td>{}</td><td>{}</td></tr>",
                esc(&p.first.name),
                esc(&msg)
            );
        }
        h.push_str("</table>");
    }

    h.push_str("<h2>Flight</h2><table>");
    let get = |k: &str| {
        d.meta
            .get(k)
            .filter(|v| !v.is_empty())
            .cloned()
            .unwrap_or_else(|| NOT_RECORDED.to_string())
    };
    for k in [
        "git_rev",
        "osprey_version",
        "model_sha256",
        "scenario",
        "mode",
        "created_utc",
        "format_version",
    ] {
        let _ = write!(h, "<tr><td>{k}</td><td>{}</td></tr>", esc(&get(k)));
    }
    if let Some(s) = &d.sitl {
        for k in ["controller", "gains", "attitude", "autopilot", "seed"] {
            if let Some(v) = s.get(k) {
                let _ = write!(h, "<tr><td>sitl {k}</td><td>{}</td></tr>", esc(v));
            }
        }
    }
    h.push_str(
        "</table><h2>Messages per topic</h2><table><tr><th>topic</th><th>messages</th></tr>",
    );
    let counts: BTreeMap<&String, &u64> = d.counts.iter().collect();
    for (k, v) in counts {
        let _ = write!(h, "<tr><td>{}</td><td class=\"num\">{v}</td></tr>", esc(k));
    }
    h.push_str("</table>");
    if let Some(end) = &d.end {
        h.push_str("<h2>Writer's closing record</h2><table>");
        for (k, v) in end {
            let _ = write!(
                h,
                "<tr><td>{}</td><td class=\"num\">{}</td></tr>",
                esc(k),
                esc(v)
            );
        }
        h.push_str("</table>");
    }
    let _ = write!(
        h,
        "<h2>Effective config</h2><pre>{}</pre>",
        esc(&get("config_toml"))
    );
    let _ = write!(h, "<script>{SCRIPT}</script></body></html>");
    h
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
