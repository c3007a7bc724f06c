//! The autopilot's own log of the flight beside the companion's
//! (`osprey review FLIGHT.mcap --autopilot-log FLIGHT.ulg|FLIGHT.bin`): what the autopilot received
//! against what Osprey sent, what it tracked, what it drove the motors with, and what its
//! estimator made of the mocap.
//!
//! **Reading.** PX4's ULog (`.ulg`) is read by [`super::ulog`], field by name, so a real
//! PX4 log and the emulated PX4's (`osprey_sitl::fc::ulog`) read the same way: `vehicle_attitude_setpoint` (q_d, thrust_body), `vehicle_attitude` (q),
//! `actuator_outputs` (output[], instance 0), `vehicle_visual_odometry` (position, the
//! mocap as the autopilot received it) and `vehicle_local_position` (x, y, z: the EKF's
//! estimate). ArduPilot's DataFlash (`.bin`) is read by [`super::dataflash`], message by
//! name, so a real ArduCopter log and the emulated one (`osprey_sitl::fc::dataflash`) read
//! the same way: `GUIA` (the guided attitude target as ModeGuided took it: Roll, Pitch, Yaw
//! in degrees, Thrust), `ATT` (Roll, Pitch, Yaw), `RCOU` (C1…C14, PWM µs), `VISP` (PX, PY,
//! PZ: the vision as received) and `XKF1` of core 0 (PN, PE, PD: EKF3's estimate). Euler
//! angles are ArduPilot's z-y-x of body FRD → NED.
//!
//! **Aligning.** The two logs have different clocks (the autopilot's boot time, Osprey's
//! flight clock) and nothing in either ties them together, so they are aligned by their
//! data: the collective thrust Osprey sent (`/setpoint`, normalised) and the thrust the
//! autopilot took (−`thrust_body[2]`) are resampled on a 10 ms grid and the offset with the
//! smallest mean squared difference over the whole companion flight is taken (searched at
//! 100 ms over every offset that keeps 90 % of the flight inside the autopilot's log, then at 10 ms
//! and 1 ms around the best). The offset includes the link's delay: it says when the
//! autopilot acted on a setpoint. The residual (RMS thrust difference at the offset) is
//! reported beside it: near zero when the autopilot took what was sent.

use std::fmt::Write;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};

use super::svg::{self, BLUE, GREEN, GREY, ORANGE, PURPLE, RED, Series, esc};
use super::{Fig, chart, fig};
use crate::frames::{EulerZxy, world_flu_quat_from_ned_frd, world_from_ned};
use crate::log::reader::FlightLogData;

/// What the review uses of an autopilot log, on the autopilot's clock (s since boot).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AutopilotLog {
    /// "PX4 ULog", …
    pub format: String,
    /// Where each series came from in the file (the figures' legends).
    pub sources: Sources,
    /// The attitude setpoint the controller took: time, body FRD → NED, thrust 0..1.
    pub setpoints: Vec<(f64, UnitQuaternion<f64>, f64)>,
    /// The attitude estimate: time, body FRD → NED.
    pub attitude: Vec<(f64, UnitQuaternion<f64>)>,
    /// Motor outputs (instance 0).
    pub outputs: Vec<(f64, Vec<f64>)>,
    /// External vision as received (NED, m).
    pub vision: Vec<(f64, Vector3<f64>)>,
    /// The EKF's local position (NED, m).
    pub local_position: Vec<(f64, Vector3<f64>)>,
}

/// The names, in the autopilot's log, of what the review plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Sources {
    pub setpoint: &'static str,
    pub attitude: &'static str,
    pub outputs: &'static str,
    pub outputs_unit: &'static str,
}

impl Sources {
    pub const PX4: Self = Self {
        setpoint: "vehicle_attitude_setpoint",
        attitude: "vehicle_attitude",
        outputs: "actuator_outputs",
        outputs_unit: "output",
    };
    pub const ARDUPILOT: Self = Self {
        setpoint: "GUIA",
        attitude: "ATT",
        outputs: "RCOU",
        outputs_unit: "PWM µs",
    };
}

impl Default for Sources {
    fn default() -> Self {
        Self::PX4
    }
}

#[derive(Debug, thiserror::Error)]
pub enum AutopilotLogError {
    #[error("cannot read autopilot log {path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("autopilot log {path}: not a readable ULog: {why}")]
    Ulog { path: String, why: String },
    #[error("autopilot log {path}: not a readable DataFlash log: {why}")]
    DataFlash { path: String, why: String },
    #[error(
        "autopilot log {path}: {what} is not read (PX4 ULog .ulg and ArduPilot DataFlash .bin are); review the companion's log alone"
    )]
    Unsupported { path: String, what: &'static str },
    #[error(
        "autopilot log {path}: no attitude setpoint in it ({source_name}): nothing to align with"
    )]
    NoSetpoints {
        path: String,
        source_name: &'static str,
    },
}

/// Read an autopilot log, by its extension.
pub fn read(path: &Path) -> Result<AutopilotLog, AutopilotLogError> {
    let p = path.display().to_string();
    match path.extension().and_then(|e| e.to_str()) {
        Some("ulg") => read_ulog(path),
        Some("bin") | Some("BIN") => read_dataflash(path),
        _ => Err(AutopilotLogError::Unsupported {
            path: p,
            what: "a file without the .ulg or .bin extension",
        }),
    }
}

fn read_ulog(path: &Path) -> Result<AutopilotLog, AutopilotLogError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| AutopilotLogError::Io {
        path: p.clone(),
        source,
    })?;
    let quat = |a: &[f64]| -> Option<UnitQuaternion<f64>> {
        let q = nalgebra::Quaternion::new(*a.first()?, *a.get(1)?, *a.get(2)?, *a.get(3)?);
        (q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-3)
            .then(|| UnitQuaternion::from_quaternion(q))
    };
    let mut log = AutopilotLog {
        format: "PX4 ULog".into(),
        ..AutopilotLog::default()
    };
    let topics = [
        "vehicle_attitude_setpoint",
        "vehicle_attitude",
        "actuator_outputs",
        "vehicle_visual_odometry",
        "vehicle_local_position",
    ];
    super::ulog::read(&bytes, &topics, |s| {
        let Some(t) = s.num("timestamp").map(|us| us * 1e-6) else {
            return;
        };
        match s.topic {
            "vehicle_attitude_setpoint" => {
                let q = s.nums("q_d").and_then(|a| quat(&a));
                let thrust = s.nums("thrust_body").and_then(|a| a.get(2).map(|z| -z));
                if let (Some(q), Some(th)) = (q, thrust) {
                    log.setpoints.push((t, q, th));
                }
            }
            "vehicle_attitude" => {
                if let Some(q) = s.nums("q").and_then(|a| quat(&a)) {
                    log.attitude.push((t, q));
                }
            }
            "actuator_outputs" if s.multi_id == 0 => {
                let n = s.num("noutputs").unwrap_or(16.0).clamp(0.0, 16.0) as usize;
                if let Some(mut o) = s.nums("output") {
                    o.truncate(n);
                    log.outputs.push((t, o));
                }
            }
            "vehicle_visual_odometry" => {
                if let Some(a) = s.nums("position").filter(|a| a.len() >= 3) {
                    log.vision.push((t, Vector3::new(a[0], a[1], a[2])));
                }
            }
            "vehicle_local_position" => {
                if let (Some(x), Some(y), Some(z)) = (s.num("x"), s.num("y"), s.num("z")) {
                    log.local_position.push((t, Vector3::new(x, y, z)));
                }
            }
            _ => {}
        }
    })
    .map_err(|e| AutopilotLogError::Ulog {
        path: p.clone(),
        why: e.to_string(),
    })?;
    if log.setpoints.is_empty() {
        return Err(AutopilotLogError::NoSetpoints {
            path: p,
            source_name: log.sources.setpoint,
        });
    }
    Ok(log)
}

fn read_dataflash(path: &Path) -> Result<AutopilotLog, AutopilotLogError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| AutopilotLogError::Io {
        path: p.clone(),
        source,
    })?;
    let mut log = AutopilotLog {
        format: "ArduPilot DataFlash".into(),
        sources: Sources::ARDUPILOT,
        ..AutopilotLog::default()
    };
    // ArduPilot's Euler angles: z-y-x, degrees, body FRD → NED.
    let q = |r: f64, p: f64, y: f64| {
        [r, p, y].iter().all(|a| a.is_finite()).then(|| {
            UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians())
        })
    };
    let wanted = ["GUIA", "ATT", "RCOU", "VISP", "XKF1"];
    let stats = super::dataflash::read(&bytes, &wanted, |m| {
        let Some(t) = m.num("TimeUS").map(|us| us * 1e-6) else {
            return;
        };
        let rpy = |r: &str, p: &str, y: &str| q(m.num(r)?, m.num(p)?, m.num(y)?);
        let ned = |x: &str, y: &str, z: &str| Some(Vector3::new(m.num(x)?, m.num(y)?, m.num(z)?));
        match m.name {
            "GUIA" => {
                if let (Some(q), Some(th)) = (rpy("Roll", "Pitch", "Yaw"), m.num("Thrust")) {
                    log.setpoints.push((t, q, th));
                }
            }
            "ATT" => {
                if let Some(q) = rpy("Roll", "Pitch", "Yaw") {
                    log.attitude.push((t, q));
                }
            }
            "RCOU" => {
                let c: Vec<f64> = (1..=14).map_while(|i| m.num(&format!("C{i}"))).collect();
                // Unused channels log 0: the outputs end at the last driven one.
                let n = c.iter().rposition(|v| *v > 0.0).map_or(0, |k| k + 1);
                log.outputs.push((t, c[..n].to_vec()));
            }
            "VISP" => {
                if let Some(v) = ned("PX", "PY", "PZ") {
                    log.vision.push((t, v));
                }
            }
            "XKF1" if m.num("C").unwrap_or(0.0) == 0.0 => {
                if let Some(v) = ned("PN", "PE", "PD") {
                    log.local_position.push((t, v));
                }
            }
            _ => {}
        }
    })
    .map_err(|e| AutopilotLogError::DataFlash {
        path: p.clone(),
        why: e.to_string(),
    })?;
    if stats.skipped_bytes > 0 || stats.bad_formats > 0 {
        log.format = format!(
            "ArduPilot DataFlash, {} unreadable bytes skipped, {} bad FMT",
            stats.skipped_bytes, stats.bad_formats
        );
    }
    if log.setpoints.is_empty() {
        return Err(AutopilotLogError::NoSetpoints {
            path: p,
            source_name: log.sources.setpoint,
        });
    }
    Ok(log)
}

/// How the autopilot's clock maps onto the companion's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// Companion flight clock = autopilot time + `offset_s`.
    pub offset_s: f64,
    /// RMS of (thrust taken − thrust sent) at that offset, over the companion's flight.
    pub thrust_rms: f64,
    /// Grid samples compared.
    pub samples: usize,
}

const GRID_S: f64 = 0.01;

/// `pts` (sorted by time) sampled at t0 + k·dt by linear interpolation, k < n.
fn resample(pts: &[(f64, f64)], t0: f64, dt: f64, n: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for k in 0..n {
        let t = t0 + k as f64 * dt;
        while j + 1 < pts.len() && pts[j + 1].0 <= t {
            j += 1;
        }
        let v = match (pts.get(j), pts.get(j + 1)) {
            (Some(a), Some(b)) if b.0 > a.0 && t >= a.0 => {
                a.1 + (b.1 - a.1) * ((t - a.0) / (b.0 - a.0)).clamp(0.0, 1.0)
            }
            (Some(a), _) => a.1,
            _ => f64::NAN,
        };
        out.push(v);
    }
    out
}

/// The share of the companion's flight that must lie inside the autopilot's log at an
/// offset tried: the two logs of one flight may start and end within a few milliseconds of
/// each other (as the emulator's do), a real autopilot's log normally spans more.
const MIN_OVERLAP: f64 = 0.9;

/// Mean squared difference of the sent thrust `a` (already on the 10 ms grid from `t0`)
/// against `taken` shifted by `offset` (companion = ap + offset), every `stride` samples,
/// over the samples inside the autopilot's log; infinite when under [`MIN_OVERLAP`] of them
/// are.
fn cost(a: &[f64], t0: f64, taken: &[(f64, f64)], offset: f64, stride: usize) -> f64 {
    let n = a.len();
    let (Some(first), Some(last)) = (taken.first(), taken.last()) else {
        return f64::INFINITY;
    };
    let b = resample(taken, t0 - offset, GRID_S, n);
    let (mut s, mut m, mut all) = (0.0, 0usize, 0usize);
    for k in (0..n).step_by(stride.max(1)) {
        all += 1;
        let t_ap = t0 + k as f64 * GRID_S - offset;
        if t_ap < first.0 || t_ap > last.0 {
            continue;
        }
        let d = a[k] - b[k];
        if d.is_finite() {
            s += d * d;
            m += 1;
        }
    }
    if m == 0 || (m as f64) < MIN_OVERLAP * all as f64 {
        f64::INFINITY
    } else {
        s / m as f64
    }
}

/// Align the autopilot's log with the companion's by the thrust (see the module docs);
/// `None` when either has no setpoints or no offset puts [`MIN_OVERLAP`] of the companion's
/// flight inside the autopilot's log.
pub fn align(d: &FlightLogData, ap: &AutopilotLog) -> Option<Alignment> {
    let sent: Vec<(f64, f64)> = d
        .setpoint
        .iter()
        .map(|s| (s.msg.sent_t_s, s.msg.thrust_norm))
        .filter(|(t, v)| t.is_finite() && v.is_finite())
        .collect();
    let taken: Vec<(f64, f64)> = ap.setpoints.iter().map(|(t, _, th)| (*t, *th)).collect();
    let (sf, sl) = (sent.first()?.0, sent.last()?.0);
    let (tf, tl) = (taken.first()?.0, taken.last()?.0);
    // Offsets that keep the flight [sf, sl] inside the autopilot's [tf, tl], widened by the
    // share of the flight allowed outside it.
    let slack = (1.0 - MIN_OVERLAP) * (sl - sf);
    let (lo, hi) = (sl - tl - slack, sf - tf + slack);
    if lo > hi + 1e-9 {
        return None;
    }
    // The sent side is the same at every offset: on the grid once.
    let a = resample(&sent, sf, GRID_S, ((sl - sf) / GRID_S) as usize);
    let search = |from: f64, to: f64, step: f64, stride: usize| -> f64 {
        let n = (((to - from) / step).ceil() as usize).max(1);
        (0..=n)
            .map(|k| (from + k as f64 * step).min(to))
            .map(|o| (o, cost(&a, sf, &taken, o, stride)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(from, |(o, _)| o)
    };
    let coarse = search(lo, hi, 0.1, 10);
    let mid = search((coarse - 0.1).max(lo), (coarse + 0.1).min(hi), GRID_S, 2);
    let fine = search((mid - GRID_S).max(lo), (mid + GRID_S).min(hi), 0.001, 1);
    let mse = cost(&a, sf, &taken, fine, 1);
    Some(Alignment {
        offset_s: fine,
        thrust_rms: mse.sqrt(),
        samples: ((sl - sf) / GRID_S) as usize,
    })
}

fn pitch(q_ned_frd: &UnitQuaternion<f64>) -> f64 {
    EulerZxy::from_quaternion(&world_flu_quat_from_ned_frd(q_ned_frd)).pitch_rad
}

/// The figures of the autopilot's side, on the companion's flight clock, clipped to the
/// companion's flight.
pub(super) fn figures(d: &FlightLogData, ap: &AutopilotLog, al: &Alignment) -> Vec<Fig> {
    let o = al.offset_s;
    let (t0, t1) = match (d.timing.first(), d.timing.last()) {
        (Some(a), Some(b)) => (a.msg.t_s, b.msg.t_s),
        _ => (f64::NEG_INFINITY, f64::INFINITY),
    };
    let inside = |t: f64| t >= t0 && t <= t1;
    let mut figs = Vec::new();
    let sent: Vec<(f64, f64)> = d
        .setpoint
        .iter()
        .map(|s| (s.msg.sent_t_s, s.msg.thrust_norm))
        .collect();
    let taken: Vec<(f64, f64)> = ap
        .setpoints
        .iter()
        .map(|(t, _, th)| (t + o, *th))
        .filter(|(t, _)| inside(*t))
        .collect();
    figs.push(fig(
        "ap-thrust",
        &format!(
            "thrust: sent by Osprey vs taken by the autopilot ({}, aligned by {:+.3} s, RMS difference {:.4})",
            ap.format, o, al.thrust_rms
        ),
        svg::line_chart(&chart(
            "thrust, normalised",
            "0..1",
            vec![
                Series::new("sent (/setpoint)", BLUE, sent),
                Series::new(&format!("taken ({})", ap.sources.setpoint), ORANGE, taken).dashed(),
            ],
            &[],
        )),
        "no setpoint in one of the logs",
    ));
    let sp_sent: Vec<(f64, f64)> = d
        .setpoint
        .iter()
        .map(|s| (s.msg.sent_t_s, s.msg.euler_zxy_rad.pitch))
        .collect();
    let sp_taken: Vec<(f64, f64)> = ap
        .setpoints
        .iter()
        .map(|(t, q, _)| (t + o, pitch(q)))
        .filter(|(t, _)| inside(*t))
        .collect();
    let tracked: Vec<(f64, f64)> = ap
        .attitude
        .iter()
        .map(|(t, q)| (t + o, pitch(q)))
        .filter(|(t, _)| inside(*t))
        .collect();
    figs.push(fig(
        "ap-pitch",
        "pitch θ (z-x-y Euler): setpoint sent, setpoint the autopilot took, attitude it tracked",
        svg::line_chart(&chart(
            "pitch: setpoint and tracking",
            "rad",
            vec![
                Series::new("sent", BLUE, sp_sent),
                Series::new("taken", ORANGE, sp_taken).dashed(),
                Series::new(
                    &format!("tracked ({})", ap.sources.attitude),
                    GREEN,
                    tracked,
                ),
            ],
            &[],
        )),
        "no attitude in the autopilot's log",
    ));
    let colors = [BLUE, ORANGE, GREEN, PURPLE, RED, GREY];
    let n_out = ap.outputs.first().map_or(0, |(_, v)| v.len()).min(8);
    let outs: Vec<Series> = (0..n_out)
        .map(|i| {
            Series::new(
                &format!("output[{i}]"),
                colors[i % colors.len()],
                ap.outputs
                    .iter()
                    .map(|(t, v)| (t + o, v.get(i).copied().unwrap_or(f64::NAN)))
                    .filter(|(t, _)| inside(*t))
                    .collect(),
            )
        })
        .collect();
    figs.push(fig(
        "ap-outputs",
        &format!("motor outputs ({})", ap.sources.outputs),
        (!outs.is_empty())
            .then(|| svg::line_chart(&chart("motor outputs", ap.sources.outputs_unit, outs, &[])))
            .flatten(),
        "no motor outputs in the autopilot's log",
    ));
    // The autopilot's view of the position against the mocap (world z up).
    let mocap: Vec<(f64, f64)> = d
        .mocap_vehicle
        .iter()
        .map(|m| (m.msg.t_s, m.msg.pose.position.z))
        .collect();
    let mut est = vec![Series::new("mocap (companion)", BLUE, mocap)];
    for (name, pts, color) in [
        ("vision as received", &ap.vision, ORANGE),
        ("EKF local position", &ap.local_position, GREEN),
    ] {
        let s: Vec<(f64, f64)> = pts
            .iter()
            .map(|(t, p)| (t + o, world_from_ned(*p).z))
            .filter(|(t, _)| inside(*t))
            .collect();
        if !s.is_empty() {
            est.push(Series::new(name, color, s).dashed());
        }
    }
    figs.push(fig(
        "ap-height",
        "height: the mocap against the autopilot's vision input and estimate",
        (est.len() >= 2)
            .then(|| svg::line_chart(&chart("height z (world, up)", "m", est, &[])))
            .flatten(),
        "no vision or local position in the autopilot's log",
    ));
    figs
}

/// The autopilot's log as the review takes it: its path, and what was read and aligned (or
/// why not).
pub struct AutopilotSection {
    pub path: String,
    pub result: Result<(AutopilotLog, Option<Alignment>), String>,
}

impl AutopilotSection {
    /// Read `path` and align it with `d`.
    pub fn load(path: &Path, d: &FlightLogData) -> Self {
        Self {
            path: path.display().to_string(),
            result: read(path)
                .map(|ap| {
                    let al = align(d, &ap);
                    (ap, al)
                })
                .map_err(|e| e.to_string()),
        }
    }

    /// The section's figures (none when it was not read or not aligned).
    pub(super) fn figures(&self, d: &FlightLogData) -> Vec<Fig> {
        match &self.result {
            Ok((ap, Some(al))) => figures(d, ap, al),
            _ => Vec::new(),
        }
    }

    /// The SVGs of its figures, by id (for `--png`).
    pub fn figure_svgs(&self, d: &FlightLogData) -> Vec<(&'static str, String)> {
        self.figures(d)
            .into_iter()
            .filter_map(|f| f.svg.ok().map(|s| (f.id, s)))
            .collect()
    }
}

/// The report's section about the autopilot's log.
pub(super) fn section_html(
    h: &mut String,
    path: &str,
    r: &Result<(AutopilotLog, Option<Alignment>), String>,
) {
    h.push_str("<h2>The autopilot's log</h2>");
    match r {
        Err(e) => {
            let _ = write!(h, "<p class=\"warn\">{}</p>", esc(e));
        }
        Ok((ap, None)) => {
            let _ = write!(
                h,
                "<p class=\"warn\"><code>{}</code> ({}, {} setpoints) does not overlap this flight at any offset: not aligned.</p>",
                esc(path),
                esc(&ap.format),
                ap.setpoints.len()
            );
        }
        Ok((ap, Some(al))) => {
            let _ = write!(
                h,
                "<p><code>{}</code> ({}): {} setpoints, {} attitude samples, {} output samples, {} vision samples, {} EKF positions. Aligned by the thrust: companion t = autopilot t {:+.3} s (RMS thrust difference {:.4} over {} samples of 10 ms).</p>",
                esc(path),
                esc(&ap.format),
                ap.setpoints.len(),
                ap.attitude.len(),
                ap.outputs.len(),
                ap.vision.len(),
                ap.local_position.len(),
                al.offset_s,
                al.thrust_rms,
                al.samples
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_interpolates_and_holds_the_ends() {
        let pts = [(0.0, 0.0), (1.0, 1.0), (2.0, 0.0)];
        let r = resample(&pts, -0.5, 0.5, 7);
        assert_eq!(r, vec![0.0, 0.0, 0.5, 1.0, 0.5, 0.0, 0.0]);
    }

    #[test]
    fn a_shifted_copy_of_the_thrust_aligns_to_its_shift() {
        // A thrust history with structure (steps and a ramp), seen by the autopilot 123.456 s
        // into its boot: the search finds the shift to the millisecond.
        let sent: Vec<(f64, f64)> = (0..3000)
            .map(|k| {
                let t = k as f64 / 120.0;
                (
                    t,
                    0.5 + 0.1 * (t * 0.7).sin() + if (8.0..9.0).contains(&t) { 0.2 } else { 0.0 },
                )
            })
            .collect();
        let shift = 123.456;
        let taken: Vec<(f64, f64)> = (0..40_000)
            .map(|k| {
                let t = k as f64 / 250.0;
                let tc = t - shift;
                let v = resample(&sent, tc, 1.0, 1)[0];
                (t, if (0.0..25.0).contains(&tc) { v } else { 0.3 })
            })
            .collect();
        let (lo, hi) = (
            sent[sent.len() - 1].0 - taken[taken.len() - 1].0,
            sent[0].0 - taken[0].0,
        );
        assert!(lo <= -shift && -shift <= hi);
        let mut d = FlightLogData::default();
        for (t, v) in &sent {
            d.setpoint.push(crate::log::reader::Stamped {
                log_time_ns: 0,
                msg: crate::log::channels::SetpointMsg {
                    t_s: *t,
                    seq: 0,
                    att_w_flu: crate::log::channels::Quat {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        w: 1.0,
                    },
                    euler_zxy_rad: crate::log::channels::Rpy {
                        roll: 0.0,
                        pitch: 0.0,
                        yaw: 0.0,
                    },
                    thrust_n: 0.0,
                    thrust_norm: *v,
                    sent_t_s: *t,
                },
            });
        }
        let ap = AutopilotLog {
            setpoints: taken
                .iter()
                .map(|(t, v)| (*t, UnitQuaternion::identity(), *v))
                .collect(),
            ..AutopilotLog::default()
        };
        let al = align(&d, &ap).unwrap();
        assert!((al.offset_s + shift).abs() < 0.002, "{al:?}");
        assert!(al.thrust_rms < 0.01, "{al:?}");
    }

    #[test]
    fn unknown_files_are_refused_by_name() {
        let e = read(Path::new("flight.csv")).unwrap_err().to_string();
        assert!(e.contains(".ulg") && e.contains(".bin"), "{e}");
        let e = read(Path::new("/nonexistent/flight.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read"), "{e}");
    }

    #[test]
    fn a_dataflash_log_without_a_guided_target_says_what_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.bin");
        // One FMT (its own) and nothing else.
        let mut v = vec![0xA3, 0x95, 128, 128, 89];
        for (s, n) in [
            ("FMT", 4),
            ("BBnNZ", 16),
            ("Type,Length,Name,Format,Columns", 64),
        ] {
            let mut b = s.as_bytes().to_vec();
            b.resize(n, 0);
            v.extend(b);
        }
        std::fs::write(&p, &v).unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("GUIA"), "{e}");
        std::fs::write(&p, b"not a log").unwrap();
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("not a readable DataFlash"), "{e}");
    }
}
