//! What one flight scores: the cost J of the module docs of [`super`] (position-error RMS
//! after take-off and around every pick and drop, the fraction of steps with m̂ of eq. 27
//! held at a projection bound, failsafes and a crash), from the fast or the wire SITL's
//! flight, and [`fly`], which flies one setting on one case on the sweep's backend.

use osprey::config::Config;
use osprey::control::registry;
use serde::Serialize;

use super::{Backend, Case, Setting, SweepSpec};
use crate::fast::{self, Flight, GainSet, RunOptions};

/// Weight of the pinned fraction (1.0 = pinned the whole flight costs as much as 10 cm RMS).
pub const W_PIN: f64 = 10.0;
/// Cost of each failsafe raised.
pub const W_FAILSAFE: f64 = 5.0;
/// Cost of a crash.
pub const W_CRASH: f64 = 50.0;

/// What one flight scored.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunScore {
    pub pos_rms_m: f64,
    pub pos_rms_pickdrop_m: Option<f64>,
    pub pinned_frac: f64,
    pub failsafes: Vec<String>,
    pub crashed: bool,
    pub mass_final_kg: Option<f64>,
    pub cost: f64,
}

/// J of one flight (module docs).
pub fn run_cost(
    pos_rms_m: f64,
    pickdrop_rms_m: Option<f64>,
    pinned_frac: f64,
    failsafes: usize,
    crashed: bool,
) -> f64 {
    let j = 100.0 * pickdrop_rms_m.unwrap_or(0.0)
        + 100.0 * pos_rms_m
        + W_PIN * pinned_frac
        + W_FAILSAFE * failsafes as f64
        + if crashed { W_CRASH } else { 0.0 };
    if j.is_finite() { j } else { f64::INFINITY }
}

/// Fraction of the trace after `from_s` with m̂ within `tol_kg` of a bound.
pub fn pinned_fraction(flight: &Flight, from_s: f64, lo: f64, hi: f64, tol_kg: f64) -> f64 {
    pinned_fraction_of(
        flight.trace.iter().map(|s| (s.t_s, s.mass_est_kg)),
        from_s,
        lo,
        hi,
        tol_kg,
    )
}

/// [`pinned_fraction`] of any (t, m̂) series.
pub fn pinned_fraction_of(
    samples: impl Iterator<Item = (f64, Option<f64>)>,
    from_s: f64,
    lo: f64,
    hi: f64,
    tol_kg: f64,
) -> f64 {
    let (mut n, mut pinned) = (0u64, 0u64);
    for (_, m) in samples.filter(|(t, _)| *t >= from_s) {
        if let Some(m) = m {
            n += 1;
            if m - lo <= tol_kg || hi - m <= tol_kg {
                pinned += 1;
            }
        }
    }
    if n == 0 {
        0.0
    } else {
        pinned as f64 / n as f64
    }
}

/// Score a finished flight of `setting`.
pub fn score_flight(flight: &Flight, case: &Case, setting: &Setting, cfg: &Config) -> RunScore {
    let pinned = pinned_fraction(
        flight,
        case.scenario.score_from_s(),
        setting.mass_min_kg,
        setting.mass_max_kg,
        cfg.guards.mass_pinned_tol_kg,
    );
    score_card(
        &flight.card,
        pinned,
        flight.trace.last().and_then(|s| s.mass_est_kg),
    )
}

/// Score a wire flight of `setting`: the pinned fraction and the final m̂ over the
/// companion's own trace while its mission flew (its scenario time starts at take-off,
/// `flying_from_s`; the landing after the scenario is not scored: on the ground m̂ drifts
/// to a bound, which is no fault of the bounds).
pub fn score_wire_flight(
    flight: &crate::wire::WireFlight,
    case: &Case,
    setting: &Setting,
    cfg: &Config,
) -> RunScore {
    let trace: Vec<_> = flight.report.trace.iter().filter(|r| r.flying).collect();
    let from = flight.report.flying_from_s.unwrap_or(0.0) + case.scenario.score_from_s();
    let pinned = pinned_fraction_of(
        trace.iter().map(|r| (r.t_s, r.mass_est_kg)),
        from,
        setting.mass_min_kg,
        setting.mass_max_kg,
        cfg.guards.mass_pinned_tol_kg,
    );
    score_card(
        &flight.card,
        pinned,
        trace.iter().rev().find_map(|r| r.mass_est_kg),
    )
}

/// A flight's [`RunScore`] from its scorecard and pinned fraction.
fn score_card(
    card: &osprey::scorecard::Scorecard,
    pinned: f64,
    mass_final_kg: Option<f64>,
) -> RunScore {
    let failsafes: Vec<String> = card
        .failsafes
        .iter()
        .filter(|f| f.as_str() != "mass_pinned")
        .cloned()
        .collect();
    RunScore {
        pos_rms_m: card.pos_rms_m,
        pos_rms_pickdrop_m: card.pos_rms_pickdrop_m,
        pinned_frac: pinned,
        cost: run_cost(
            card.pos_rms_m,
            card.pos_rms_pickdrop_m,
            pinned,
            failsafes.len(),
            card.crashed,
        ),
        failsafes,
        crashed: card.crashed,
        mass_final_kg,
    }
}

/// Fly `setting` on `case`.
pub fn fly(
    spec: &SweepSpec,
    base: &Config,
    setting: &Setting,
    case: &Case,
) -> Result<RunScore, String> {
    let mut cfg = base.clone();
    cfg.position = setting.apply(&base.position, spec.centre.mass_kg);
    if let Backend::Wire(w) = &spec.backend {
        let opts = crate::wire::WireOptions {
            personality: w.personality,
            firmware: w.firmware.clone(),
            log_dir: w.log_dir.clone(),
            quad_mass_kg: spec.quad_mass_kg,
            ..crate::wire::WireOptions::default()
        };
        let flight = crate::wire::run(&case.scenario, &cfg, &opts).map_err(|e| e.to_string())?;
        return Ok(score_wire_flight(&flight, case, setting, &cfg));
    }
    let cfg = fast::companion_config(&case.scenario, &cfg, GainSet::Default)
        .map_err(|e| e.to_string())?;
    let opts = RunOptions {
        quad_mass_kg: spec.quad_mass_kg,
        ..RunOptions::default()
    };
    let flight = fast::run_named(&case.scenario, &cfg, registry::PRIMARY, &opts)
        .map_err(|e| e.to_string())?;
    Ok(score_flight(&flight, case, setting, &cfg))
}
