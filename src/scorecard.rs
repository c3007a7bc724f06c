//! The scorecard: one summary per flight (SITL or real), printed by `osprey sitl` and
//! `osprey review`, and as one JSON object with `--json`. SI units; every key carries its
//! unit as a suffix (DESIGN.md, "The scorecard").
//!
//! # Definitions
//!
//! Let the **score window** be `[score_from_s, end]`, `score_from_s` the end of the take-off
//! (the scenario says when), and e(t) = ‖ζ(t) − ζd(t)‖ the true position error (the plant's
//! truth in SITL, the mocap pose in a real flight). All RMS values are over the controller's
//! samples (120 Hz, one per mocap frame) in their window.
//!
//! * `pos_rms_m`, `pos_max_m` — RMS and maximum of e over the score window.
//! * `pos_rms_pickdrop_m` — RMS of e over the union of `[t_k, t_k + W)` for every payload
//!   event k (pick or drop) at t_k, W = `pickdrop_window_s` (5 s unless the scenario says
//!   otherwise): how well a controller rides out a mass step. `null` without payload events.
//! * `att_rms_rad` — RMS of the angle of `q_sp⁻¹ q` (attitude setpoint sent to the autopilot
//!   vs true attitude) over the score window: the inner loop's tracking.
//! * `pitch_arm_rms_rad` — RMS of the paper's z-x-y pitch error θ − θd over the score window:
//!   the arm moves in the body x–z plane, so its reaction shows in pitch (the quantity the
//!   paper's DDPG arm policy minimises).
//! * `ee_rms_m` — RMS of ‖p_e − p_e,d‖ over the score window, p_e the true end-effector
//!   position and p_e,d = ζd + Rz(ψd) X_e(ηd) the one the mission wants (vehicle on its
//!   reference, level, arm at its reference).
//! * `mass_final_rel_err` — |m̂ − m| / m at the end, m the true total mass then; `null` for
//!   a controller without a mass estimate.
//! * `mass_settle_s` — the issue's definition: after each payload event, the time until the
//!   estimate is within 5 % of the true total mass, |m̂ − m| ≤ 0.05 m, *and stays there* until
//!   the next event (or the end); the worst over the events. `null` if the controller has no
//!   estimate, there are no events, or it never settles. Weak for small payloads: a 0.1 kg
//!   pick on a 1.34 kg vehicle is a 7 % step, so an estimate that moves by only a third of the
//!   step already counts as settled — hence the next key.
//! * `mass_step_settle_s` — stricter: after each event, the time until m̂ has taken up the
//!   payload step, |m̂(t) − (m̂₀ + Δm)| ≤ 0.1 |Δm| (m̂₀ the mean estimate over the second before
//!   the event, Δm the true change), and stays within that band until the next event; the
//!   worst over the events. It measures adaptation speed independently of any steady bias in
//!   m̂ (which absorbs unmodelled forces along thrust). `null` as above.
//! * `latency_p50_us`, `latency_p99_us` — the companion's own delay: NatNet datagram
//!   *read* → SET_ATTITUDE_TARGET *written* to the link, per setpoint sent on a tick with a
//!   frame (`wire` and `real` modes); `null` in `fast` mode, which has no wire. It does not
//!   include how old the data was when it was read — that is the next two keys.
//! * `mocap_age_p50_ms`, `mocap_age_p99_ms` — the age of the data each command came from:
//!   camera mid-exposure of the newest vehicle frame (Motive's latency ticks, counted back
//!   from the kernel's arrival stamp) → SET_ATTITUDE_TARGET written, per setpoint sent.
//!   Motive's own latency, the network, the time the datagram queued on the socket and the
//!   companion's processing are all in it; `null` in `fast` mode.
//! * `queue_delay_p99_us` — per tick, the longest any NatNet datagram had waited in the
//!   socket queue (kernel arrival → read) since the tick before: how far behind its stream
//!   the reader was (the frame acted on is the newest and may be fresh even then); `null` in
//!   `fast` mode.
//! * `touchdown_m_s` — how fast the vehicle came down at the end: the highest descent speed
//!   −ż (backward differences of the truth, or the mocap pose in a real flight) over the
//!   0.3 s before its last sample more than 3 cm above where it started, and the step onto
//!   the ground. `null` unless the flight flew (≥ 0.2 m up) and ends within 3 cm of its
//!   starting height (landed where it took off from level ground).
//! * `frames_rx`, `frames_dropped` — mocap frames given to the estimator; frames lost or
//!   refused by it (non-finite, out of order, gated).
//! * `setpoints_tx` — attitude + thrust setpoints sent to the autopilot.
//! * `failsafes` — what the guard saw, in order of first occurrence, each once (e.g.
//!   `mocap_stale`, `controller_error`, `tilt_limit`).
//! * `crashed` — the plant failed (non-finite state), touched the ground after take-off, or
//!   tilted past 90°.

use std::collections::BTreeMap;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::frames::EulerZxy;

/// Which world the flight happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Fast,
    Wire,
    Real,
}

/// One flight's summary; see the module docs for every key's definition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scorecard {
    pub scenario: String,
    pub controller: String,
    /// `default` or `paper` (the position law's gain set) for the adaptive controller; the
    /// baselines' own name otherwise.
    pub gains: String,
    /// Inner attitude path of the (emulated) autopilot: `px4` or `adaptive`.
    pub attitude: String,
    /// The autopilot that flew: `fast` (the in-process inner loop), `emulated-px4`,
    /// `emulated-ardupilot` (the wire SITL's emulator), `px4-sitl`, `ardupilot-sitl` (real
    /// firmware), or empty where the log does not say.
    #[serde(default)]
    pub autopilot: String,
    pub mode: Mode,
    pub seed: u64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub pos_rms_m: f64,
    pub pos_max_m: f64,
    pub pos_rms_pickdrop_m: Option<f64>,
    pub att_rms_rad: f64,
    pub pitch_arm_rms_rad: f64,
    pub ee_rms_m: f64,
    pub mass_final_rel_err: Option<f64>,
    pub mass_settle_s: Option<f64>,
    pub mass_step_settle_s: Option<f64>,
    #[serde(default)]
    pub touchdown_m_s: Option<f64>,
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
    #[serde(default)]
    pub mocap_age_p50_ms: Option<f64>,
    #[serde(default)]
    pub mocap_age_p99_ms: Option<f64>,
    #[serde(default)]
    pub queue_delay_p99_us: Option<f64>,
    pub frames_rx: u64,
    pub frames_dropped: u64,
    pub setpoints_tx: u64,
    pub failsafes: Vec<String>,
    pub crashed: bool,
    /// With `--compare`: the same keys for every baseline flown on the same scenario and seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baselines: Option<BTreeMap<String, Scorecard>>,
}

/// The keys of [`Scorecard::rows`], in its order (what `osprey::expect` can check).
const KEYS: [&str; 29] = [
    "scenario",
    "controller",
    "gains",
    "attitude",
    "autopilot",
    "mode",
    "seed",
    "sim_s",
    "wall_s",
    "pos_rms_m",
    "pos_max_m",
    "pos_rms_pickdrop_m",
    "att_rms_rad",
    "pitch_arm_rms_rad",
    "ee_rms_m",
    "mass_final_rel_err",
    "mass_settle_s",
    "mass_step_settle_s",
    "touchdown_m_s",
    "latency_p50_us",
    "latency_p99_us",
    "mocap_age_p50_ms",
    "mocap_age_p99_ms",
    "queue_delay_p99_us",
    "frames_rx",
    "frames_dropped",
    "setpoints_tx",
    "failsafes",
    "crashed",
];

impl Scorecard {
    /// The keys every scorecard's [`Scorecard::rows`] has, in order.
    pub fn key_names() -> &'static [&'static str] {
        &KEYS
    }

    /// The value of a numeric key, unrounded (`None` for a text key, an unknown one, a key
    /// with no value in this flight, or a non-finite value).
    pub fn number(&self, key: &str) -> Option<f64> {
        let c = self;
        let v = match key {
            "seed" => Some(c.seed as f64),
            "sim_s" => Some(c.sim_s),
            "wall_s" => Some(c.wall_s),
            "pos_rms_m" => Some(c.pos_rms_m),
            "pos_max_m" => Some(c.pos_max_m),
            "pos_rms_pickdrop_m" => c.pos_rms_pickdrop_m,
            "att_rms_rad" => Some(c.att_rms_rad),
            "pitch_arm_rms_rad" => Some(c.pitch_arm_rms_rad),
            "ee_rms_m" => Some(c.ee_rms_m),
            "mass_final_rel_err" => c.mass_final_rel_err,
            "mass_settle_s" => c.mass_settle_s,
            "mass_step_settle_s" => c.mass_step_settle_s,
            "touchdown_m_s" => c.touchdown_m_s,
            "latency_p50_us" => c.latency_p50_us,
            "latency_p99_us" => c.latency_p99_us,
            "mocap_age_p50_ms" => c.mocap_age_p50_ms,
            "mocap_age_p99_ms" => c.mocap_age_p99_ms,
            "queue_delay_p99_us" => c.queue_delay_p99_us,
            "frames_rx" => Some(c.frames_rx as f64),
            "frames_dropped" => Some(c.frames_dropped as f64),
            "setpoints_tx" => Some(c.setpoints_tx as f64),
            _ => None,
        };
        v.filter(|x| x.is_finite())
    }

    /// Every key with its value as text, in the order of the struct (`-` for null), for a
    /// human-readable table; `baselines` is left out.
    pub fn rows(&self) -> Vec<(&'static str, String)> {
        let f = |x: f64| format!("{x:.4}");
        let o = |x: Option<f64>| x.map_or_else(|| "-".to_string(), f);
        let mode = match self.mode {
            Mode::Fast => "fast",
            Mode::Wire => "wire",
            Mode::Real => "real",
        };
        vec![
            ("scenario", self.scenario.clone()),
            ("controller", self.controller.clone()),
            ("gains", self.gains.clone()),
            ("attitude", self.attitude.clone()),
            ("autopilot", self.autopilot.clone()),
            ("mode", mode.to_string()),
            ("seed", self.seed.to_string()),
            ("sim_s", format!("{:.3}", self.sim_s)),
            ("wall_s", format!("{:.3}", self.wall_s)),
            ("pos_rms_m", f(self.pos_rms_m)),
            ("pos_max_m", f(self.pos_max_m)),
            ("pos_rms_pickdrop_m", o(self.pos_rms_pickdrop_m)),
            ("att_rms_rad", f(self.att_rms_rad)),
            ("pitch_arm_rms_rad", f(self.pitch_arm_rms_rad)),
            ("ee_rms_m", f(self.ee_rms_m)),
            ("mass_final_rel_err", o(self.mass_final_rel_err)),
            ("mass_settle_s", o(self.mass_settle_s)),
            ("mass_step_settle_s", o(self.mass_step_settle_s)),
            ("touchdown_m_s", o(self.touchdown_m_s)),
            ("latency_p50_us", o(self.latency_p50_us)),
            ("latency_p99_us", o(self.latency_p99_us)),
            ("mocap_age_p50_ms", o(self.mocap_age_p50_ms)),
            ("mocap_age_p99_ms", o(self.mocap_age_p99_ms)),
            ("queue_delay_p99_us", o(self.queue_delay_p99_us)),
            ("frames_rx", self.frames_rx.to_string()),
            ("frames_dropped", self.frames_dropped.to_string()),
            ("setpoints_tx", self.setpoints_tx.to_string()),
            (
                "failsafes",
                if self.failsafes.is_empty() {
                    "none".to_string()
                } else {
                    self.failsafes.join(",")
                },
            ),
            ("crashed", self.crashed.to_string()),
        ]
    }
}

/// RMS of a series (0 for an empty one).
pub fn rms(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        0.0
    } else {
        (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
    }
}

/// The `p`-th percentile (nearest rank on `(n − 1) p / 100`) of `v`; `None` if empty. The
/// one definition behind every latency figure (`RunReport`, the wire scorecard, `review`).
pub fn percentile(v: &[f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let i = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
    s.get(i.min(s.len() - 1)).copied()
}

/// What a flight was (names and the score window), for [`score_flight`].
#[derive(Debug, Clone, PartialEq)]
pub struct FlightSetup {
    pub scenario: String,
    pub controller: String,
    pub gains: String,
    pub attitude: String,
    pub autopilot: String,
    pub mode: Mode,
    pub seed: u64,
    /// Start of the score window, s after the take-off began.
    pub score_from_s: f64,
    /// End of the score window, s after the take-off began.
    pub duration_s: f64,
    pub pickdrop_window_s: f64,
}

/// The run's counters, for [`score_flight`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FlightCounts {
    /// When the take-off began, flight clock, s.
    pub flying_from_s: Option<f64>,
    /// NatNet datagram read → setpoint written, µs, one per setpoint.
    pub latency_us: Vec<f64>,
    /// Camera mid-exposure → setpoint written, ms, one per setpoint.
    pub mocap_age_ms: Vec<f64>,
    /// Per tick, the longest wait of a datagram in the socket queue since the last, µs.
    pub queue_delay_us: Vec<f64>,
    pub frames_rx: u64,
    pub frames_dropped: u64,
    pub setpoints_tx: u64,
    pub failsafes: Vec<String>,
    pub wall_s: f64,
}

/// One companion tick as the scorecard sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreTick {
    /// Flight clock, s.
    pub t_s: f64,
    /// The mission was in its flying phase (take-off and legs).
    pub flying: bool,
    pub ref_pos_w_m: Vector3<f64>,
    /// The attitude setpoint sent this tick, body FLU → world.
    pub att_sp_w_flu: Option<UnitQuaternion<f64>>,
    pub mass_est_kg: Option<f64>,
    /// Where the arm reference puts the end effector, body frame (from the vehicle's
    /// reference position), m.
    pub ee_ref_b_m: Option<Vector3<f64>>,
}

/// The truth at one mocap frame (the plant in SITL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    pub t_s: f64,
    pub pos_w_m: Vector3<f64>,
    pub att_w_flu: UnitQuaternion<f64>,
    pub end_effector_w_m: Vector3<f64>,
    pub total_mass_kg: f64,
    pub crashed: bool,
}

/// The scorecard of one flight from its ticks and the truth at each frame (module docs):
/// each tick is joined to the truth sample at the same time (±1 µs). `osprey sitl` (wire)
/// and `osprey review` both call this, so a review of a SITL log reproduces its scorecard.
pub fn score_flight(
    setup: &FlightSetup,
    counts: &FlightCounts,
    ticks: &[ScoreTick],
    truth: &[TruthSample],
) -> Scorecard {
    let t0 = counts.flying_from_s.unwrap_or(0.0);
    let from = t0 + setup.score_from_s;
    let to = t0 + setup.duration_s;
    let mut pos = Vec::new();
    let mut pos_t = Vec::new();
    let (mut att, mut pitch, mut ee) = (Vec::new(), Vec::new(), Vec::new());
    let mut masses = Vec::new();
    let mut j = 0;
    for row in ticks {
        while j + 1 < truth.len() && truth[j].t_s < row.t_s - 1e-9 {
            j += 1;
        }
        let Some(tr) = truth.get(j) else { break };
        if (tr.t_s - row.t_s).abs() > 1e-6 || !row.flying || row.t_s < t0 || row.t_s > to {
            continue;
        }
        let r = row.ref_pos_w_m;
        if row.t_s >= from {
            pos.push((tr.pos_w_m - r).norm());
            pos_t.push(row.t_s - t0);
            if let Some(q) = &row.att_sp_w_flu {
                att.push(q.angle_to(&tr.att_w_flu));
                pitch.push(crate::control::attitude::wrap_pi(
                    EulerZxy::from_quaternion(&tr.att_w_flu).pitch_rad
                        - EulerZxy::from_quaternion(q).pitch_rad,
                ));
            }
            if let Some(b) = row.ee_ref_b_m {
                ee.push((tr.end_effector_w_m - (r + b)).norm());
            }
        }
        if let Some(m) = row.mass_est_kg {
            masses.push((row.t_s - t0, m, tr.total_mass_kg));
        }
    }
    let mut events = Vec::new();
    let mut last_mass = truth.first().map_or(0.0, |t| t.total_mass_kg);
    for w in truth.windows(2) {
        if (w[1].total_mass_kg - w[0].total_mass_kg).abs() > 1e-6 {
            events.push(MassEvent {
                t_s: w[1].t_s - t0,
                mass_before_kg: last_mass,
                mass_after_kg: w[1].total_mass_kg,
            });
        }
        last_mass = w[1].total_mass_kg;
    }
    let (settle, step_settle) = if masses.is_empty() {
        (None, None)
    } else {
        settle_times(&masses, &events)
    };
    let w = setup.pickdrop_window_s;
    let pickdrop: Vec<f64> = pos
        .iter()
        .zip(&pos_t)
        .filter(|(_, t)| events.iter().any(|e| **t >= e.t_s && **t < e.t_s + w))
        .map(|(p, _)| *p)
        .collect();
    Scorecard {
        scenario: setup.scenario.clone(),
        controller: setup.controller.clone(),
        gains: setup.gains.clone(),
        attitude: setup.attitude.clone(),
        autopilot: setup.autopilot.clone(),
        mode: setup.mode,
        seed: setup.seed,
        sim_s: truth.last().map_or(0.0, |t| t.t_s),
        wall_s: counts.wall_s,
        pos_rms_m: rms(&pos),
        pos_max_m: pos.iter().copied().fold(0.0, f64::max),
        pos_rms_pickdrop_m: (!events.is_empty()).then(|| rms(&pickdrop)),
        att_rms_rad: rms(&att),
        pitch_arm_rms_rad: rms(&pitch),
        ee_rms_m: rms(&ee),
        mass_final_rel_err: masses.last().map(|(_, m, mt)| (m - mt).abs() / mt),
        mass_settle_s: settle,
        mass_step_settle_s: step_settle,
        touchdown_m_s: touchdown_speed(
            &truth
                .iter()
                .map(|t| (t.t_s, t.pos_w_m.z))
                .collect::<Vec<_>>(),
        ),
        latency_p50_us: percentile(&counts.latency_us, 50.0),
        latency_p99_us: percentile(&counts.latency_us, 99.0),
        mocap_age_p50_ms: percentile(&counts.mocap_age_ms, 50.0),
        mocap_age_p99_ms: percentile(&counts.mocap_age_ms, 99.0),
        queue_delay_p99_us: percentile(&counts.queue_delay_us, 99.0),
        frames_rx: counts.frames_rx,
        frames_dropped: counts.frames_dropped,
        setpoints_tx: counts.setpoints_tx,
        failsafes: counts.failsafes.clone(),
        crashed: truth.iter().any(|t| t.crashed),
        baselines: None,
    }
}

/// Above the starting height by more than this, the vehicle is off the ground (`touchdown_m_s`).
pub const TOUCHDOWN_CLEARANCE_M: f64 = 0.03;
/// The window before the last airborne sample in which `touchdown_m_s` looks, s.
pub const TOUCHDOWN_WINDOW_S: f64 = 0.3;

/// `touchdown_m_s` (module docs) from the vehicle's (t, z) track, z up.
pub fn touchdown_speed(track: &[(f64, f64)]) -> Option<f64> {
    let &(_, z0) = track.first()?;
    let &(_, z_end) = track.last()?;
    let airborne = |z: f64| z > z0 + TOUCHDOWN_CLEARANCE_M;
    if !track.iter().any(|&(_, z)| z > z0 + 0.2) || airborne(z_end) {
        return None;
    }
    let k = track.iter().rposition(|&(_, z)| airborne(z))?;
    let t_contact = track[k].0;
    // The pairs ending in the window, up to and including the step onto the ground.
    track[..=(k + 1).min(track.len() - 1)]
        .windows(2)
        .filter(|w| w[1].0 >= t_contact - TOUCHDOWN_WINDOW_S && w[1].0 > w[0].0)
        .map(|w| (w[0].1 - w[1].1) / (w[1].0 - w[0].0))
        .filter(|v| v.is_finite())
        .reduce(f64::max)
}

/// One payload event seen by [`settle_times`]: when, and the true total mass after it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassEvent {
    pub t_s: f64,
    pub mass_before_kg: f64,
    pub mass_after_kg: f64,
}

/// `mass_settle_s` and `mass_step_settle_s` from a time series of (t, m̂, m_true) and the
/// payload events (see the module docs). Samples must be in time order.
pub fn settle_times(
    samples: &[(f64, f64, f64)],
    events: &[MassEvent],
) -> (Option<f64>, Option<f64>) {
    if events.is_empty() || samples.is_empty() {
        return (None, None);
    }
    let mut worst_rel: Option<f64> = Some(0.0);
    let mut worst_step: Option<f64> = Some(0.0);
    for (k, ev) in events.iter().enumerate() {
        let end = events.get(k + 1).map_or(f64::INFINITY, |n| n.t_s);
        let before: Vec<f64> = samples
            .iter()
            .filter(|(t, _, _)| *t >= ev.t_s - 1.0 && *t < ev.t_s)
            .map(|(_, m, _)| *m)
            .collect();
        let m0 = if before.is_empty() {
            None
        } else {
            Some(before.iter().sum::<f64>() / before.len() as f64)
        };
        let dm = ev.mass_after_kg - ev.mass_before_kg;
        let window: Vec<&(f64, f64, f64)> = samples
            .iter()
            .filter(|(t, _, _)| *t >= ev.t_s && *t < end)
            .collect();
        let rel = last_entry(&window, ev.t_s, |m, truth| {
            (m - truth).abs() <= 0.05 * truth
        });
        let step = m0.and_then(|m0| {
            let target = m0 + dm;
            last_entry(&window, ev.t_s, |m, _| (m - target).abs() <= 0.1 * dm.abs())
        });
        worst_rel = max_opt(worst_rel, rel);
        worst_step = max_opt(worst_step, step);
    }
    (worst_rel, worst_step)
}

/// Time from `t0` to the start of the final run of samples that satisfy `ok` (which must
/// reach the window's end); `None` if the last sample does not satisfy it.
fn last_entry(window: &[&(f64, f64, f64)], t0: f64, ok: impl Fn(f64, f64) -> bool) -> Option<f64> {
    let last = window.last()?;
    if !ok(last.1, last.2) {
        return None;
    }
    let mut start = last.0;
    for s in window.iter().rev() {
        if ok(s.1, s.2) {
            start = s.0;
        } else {
            break;
        }
    }
    Some((start - t0).max(0.0))
}

fn max_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.max(b)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_list_is_the_rows_keys_in_order() {
        let c: Scorecard = serde_json::from_str(
            r#"{"scenario":"s","controller":"c","gains":"g","attitude":"a","mode":"fast",
            "seed":1,"sim_s":1.0,"wall_s":1.0,"pos_rms_m":0.0,"pos_max_m":0.0,
            "pos_rms_pickdrop_m":null,"att_rms_rad":0.0,"pitch_arm_rms_rad":0.0,"ee_rms_m":0.0,
            "mass_final_rel_err":null,"mass_settle_s":null,"mass_step_settle_s":null,
            "latency_p50_us":null,"latency_p99_us":null,"frames_rx":0,"frames_dropped":0,
            "setpoints_tx":0,"failsafes":[],"crashed":false}"#,
        )
        .unwrap();
        let keys: Vec<&str> = c.rows().iter().map(|(k, _)| *k).collect();
        assert_eq!(keys, Scorecard::key_names());
    }

    fn series(f: impl Fn(f64) -> (f64, f64)) -> Vec<(f64, f64, f64)> {
        (0..2000)
            .map(|i| {
                let t = i as f64 * 0.01;
                let (m, truth) = f(t);
                (t, m, truth)
            })
            .collect()
    }

    #[test]
    fn given_an_estimate_that_converges_exponentially_then_both_settle_times_match_the_analytic_ones()
     {
        // Truth steps 1.0 → 1.2 kg at t = 5 s; m̂ = 1.2 − 0.2 e^{−(t−5)/τ}, τ = 0.5 s.
        let tau = 0.5;
        let s = series(|t| {
            let truth = if t < 5.0 { 1.0 } else { 1.2 };
            let m = if t < 5.0 {
                1.0
            } else {
                1.2 - 0.2 * (-(t - 5.0) / tau).exp()
            };
            (m, truth)
        });
        let ev = [MassEvent {
            t_s: 5.0,
            mass_before_kg: 1.0,
            mass_after_kg: 1.2,
        }];
        let (rel, step) = settle_times(&s, &ev);
        // Within 5 % of 1.2 (0.06 kg): 0.2 e^{−t/τ} ≤ 0.06 → t = τ ln(0.2/0.06).
        let want_rel = tau * (0.2f64 / 0.06).ln();
        // Within 10 % of the step (0.02 kg): t = τ ln 10.
        let want_step = tau * 10f64.ln();
        assert!(
            (rel.unwrap() - want_rel).abs() < 0.011,
            "{rel:?} vs {want_rel}"
        );
        assert!(
            (step.unwrap() - want_step).abs() < 0.011,
            "{step:?} vs {want_step}"
        );
    }

    #[test]
    fn given_an_estimate_that_leaves_its_band_before_the_next_event_then_it_has_not_settled() {
        let s = series(|t| {
            let truth = if t < 5.0 { 1.0 } else { 1.2 };
            // Right at once, then drifts away for good at t = 12 s.
            let m = if t < 5.0 {
                1.0
            } else if t < 12.0 {
                1.2
            } else {
                1.5
            };
            (m, truth)
        });
        let ev = [MassEvent {
            t_s: 5.0,
            mass_before_kg: 1.0,
            mass_after_kg: 1.2,
        }];
        assert_eq!(settle_times(&s, &ev), (None, None));
        // Bounded by the next event: with the truth stepping at 12 s too, the move belongs
        // to that event, and both settle at once.
        let s2 = series(|t| {
            let truth = if t < 5.0 {
                1.0
            } else if t < 12.0 {
                1.2
            } else {
                1.5
            };
            let m = if t < 5.0 {
                1.0
            } else if t < 12.0 {
                1.2
            } else {
                1.5
            };
            (m, truth)
        });
        let ev2 = [
            ev[0],
            MassEvent {
                t_s: 12.0,
                mass_before_kg: 1.2,
                mass_after_kg: 1.5,
            },
        ];
        assert_eq!(settle_times(&s2, &ev2), (Some(0.0), Some(0.0)));
        assert_eq!(settle_times(&s, &[]), (None, None));
    }

    /// A 120 Hz track: on the ground at 0.1 m, up to 1.1 m, down at `v` m/s onto the ground.
    fn landing_track(v: f64, end_z: f64) -> Vec<(f64, f64)> {
        let dt = 1.0 / 120.0;
        let mut out = Vec::new();
        let mut t = 0.0;
        for k in 0..600 {
            let z = 0.1 + (k as f64 / 300.0).min(1.0);
            out.push((t, z));
            t += dt;
        }
        let mut z = 1.1;
        while z > end_z {
            z = (z - v * dt).max(end_z);
            out.push((t, z));
            t += dt;
        }
        for _ in 0..240 {
            out.push((t, end_z));
            t += dt;
        }
        out
    }

    #[test]
    fn given_a_landing_at_a_steady_speed_then_touchdown_is_that_speed() {
        for v in [0.3, 0.7, 1.24] {
            let got = touchdown_speed(&landing_track(v, 0.1)).unwrap();
            assert!((got - v).abs() < 1e-6, "{v}: {got}");
        }
    }

    #[test]
    fn given_a_flight_that_does_not_end_on_its_ground_then_there_is_no_touchdown() {
        // Ends hovering 0.5 m up.
        assert_eq!(touchdown_speed(&landing_track(0.7, 0.6)), None);
        // Never flew: 1 cm of noise on the ground.
        let ground: Vec<(f64, f64)> = (0..100)
            .map(|k| (k as f64 / 120.0, 0.1 + 0.01 * (k % 2) as f64))
            .collect();
        assert_eq!(touchdown_speed(&ground), None);
        assert_eq!(touchdown_speed(&[]), None);
        // A NaN sample in the descent is skipped, not propagated.
        let mut t = landing_track(0.5, 0.1);
        let n = t.len() - 250;
        t[n].1 = f64::NAN;
        let got = touchdown_speed(&t).unwrap();
        assert!((got - 0.5).abs() < 1e-6, "{got}");
    }

    #[test]
    fn the_json_has_every_scorecard_key_of_the_design() {
        let card = Scorecard {
            scenario: "s".into(),
            controller: "adaptive".into(),
            gains: "default".into(),
            attitude: "px4".into(),
            autopilot: "fast".into(),
            mode: Mode::Fast,
            seed: 1,
            sim_s: 1.0,
            wall_s: 0.1,
            pos_rms_m: 0.01,
            pos_max_m: 0.02,
            pos_rms_pickdrop_m: None,
            att_rms_rad: 0.0,
            pitch_arm_rms_rad: 0.0,
            ee_rms_m: 0.0,
            mass_final_rel_err: Some(0.01),
            mass_settle_s: None,
            mass_step_settle_s: None,
            touchdown_m_s: None,
            latency_p50_us: None,
            latency_p99_us: None,
            mocap_age_p50_ms: None,
            mocap_age_p99_ms: None,
            queue_delay_p99_us: None,
            frames_rx: 1,
            frames_dropped: 0,
            setpoints_tx: 1,
            failsafes: vec![],
            crashed: false,
            baselines: None,
        };
        let v = serde_json::to_value(&card).unwrap();
        for key in [
            "scenario",
            "controller",
            "mode",
            "sim_s",
            "wall_s",
            "pos_rms_m",
            "pos_max_m",
            "pos_rms_pickdrop_m",
            "att_rms_rad",
            "pitch_arm_rms_rad",
            "ee_rms_m",
            "mass_final_rel_err",
            "mass_settle_s",
            "latency_p50_us",
            "latency_p99_us",
            "mocap_age_p50_ms",
            "mocap_age_p99_ms",
            "queue_delay_p99_us",
            "frames_rx",
            "frames_dropped",
            "setpoints_tx",
            "failsafes",
            "crashed",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["mode"], "fast");
        assert!(v.get("baselines").is_none());
        // The human table has the same keys as the JSON.
        let obj = v.as_object().unwrap();
        let rows = card.rows();
        assert_eq!(rows.len(), obj.len());
        assert!(rows.iter().all(|(k, _)| obj.contains_key(*k)));
    }
}
