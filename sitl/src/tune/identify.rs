//! What a real flight log says about the vehicle, for `osprey tune --from-log`: its total mass
//! as the adaptive law identified it (m̂ of eq. 27, `/control/adaptive`) and the level of the
//! disturbance along thrust the robust term estimated (ω̂_ζ of eq. 30).
//!
//! * **Airborne samples only.** m̂ means nothing on the ground, so a sample counts once the
//!   estimated height (`/estimate`, same `seq`) is [`AIRBORNE_M`] above the lowest height of
//!   the flight, and [`SETTLE_S`] after the first such sample (the take-off transient).
//! * **Mass** = the median of m̂ over those samples (robust to the transients after a pick or
//!   drop; a flight that carries a payload most of the time identifies the loaded mass).
//! * **Disturbance** = the 95th percentile of |ω̂_ζ − ω_ζ0|. ω̂ is bounded by d (eq. 30), so
//!   a level at 90 % of the logged d or more says the robust term was saturated: the real
//!   disturbance is at least d, and the level is reported as 2 d (noted in the result).
//! * If the median m̂ sits on one of the logged projection bounds, the mass is where the
//!   projection stopped it, not where the vehicle is: that is noted too.

use std::collections::HashMap;

use osprey::config::Config;
use osprey::log::reader::FlightLogData;

/// Height above the flight's lowest estimate that counts as airborne, m.
pub const AIRBORNE_M: f64 = 0.2;
/// Time after leaving the ground before samples count, s.
pub const SETTLE_S: f64 = 5.0;
/// Fewest airborne samples to identify from (1 s at 120 Hz).
pub const MIN_SAMPLES: usize = 120;

#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    #[error("the log has no /control/adaptive messages (was the adaptive controller flying?)")]
    NoAdaptive,
    #[error(
        "only {found} airborne samples with a finite mass estimate (need {MIN_SAMPLES}: {AIRBORNE_M} m above the lowest height, {SETTLE_S} s after take-off)"
    )]
    TooFew { found: usize },
}

/// The identification.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    pub mass_kg: f64,
    pub disturbance_m_s2: f64,
    pub samples: usize,
    /// The config the flight logged (its gains are the sweep's default centre), if readable.
    pub logged_config: Option<Config>,
    /// What the reader of the result should know.
    pub notes: Vec<String>,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Identify mass and disturbance level from a read log.
pub fn identify(log: &FlightLogData) -> Result<Identified, IdentifyError> {
    if log.adaptive.is_empty() {
        return Err(IdentifyError::NoAdaptive);
    }
    let logged_config = log
        .meta
        .get("config_toml")
        .and_then(|t| Config::from_toml_str(t, std::path::Path::new("log:config_toml")).ok());
    let mut notes = Vec::new();
    if logged_config.is_none() {
        notes.push("the log's config could not be read: defaults assumed for ω0 and d".into());
    }
    let position = logged_config
        .as_ref()
        .map(|c| c.position.clone())
        .unwrap_or_default();

    let height: HashMap<u64, f64> = log
        .estimate
        .iter()
        .filter(|e| e.msg.pos_w_m.z.is_finite())
        .map(|e| (e.msg.seq, e.msg.pos_w_m.z))
        .collect();
    let ground = height.values().copied().fold(f64::INFINITY, f64::min);
    let mut first_airborne: Option<f64> = None;
    let mut masses = Vec::new();
    let mut dist = Vec::new();
    for a in &log.adaptive {
        let m = &a.msg;
        let Some(&z) = height.get(&m.seq) else {
            continue;
        };
        if z - ground < AIRBORNE_M {
            continue;
        }
        let t0 = *first_airborne.get_or_insert(m.t_s);
        if m.t_s - t0 < SETTLE_S || !m.mass_kg.is_finite() {
            continue;
        }
        masses.push(m.mass_kg);
        let w = m.omega_hat.zeta - position.robust_w0_m_s2;
        if w.is_finite() {
            dist.push(w.abs());
        }
    }
    if masses.len() < MIN_SAMPLES {
        return Err(IdentifyError::TooFew {
            found: masses.len(),
        });
    }
    masses.sort_by(f64::total_cmp);
    dist.sort_by(f64::total_cmp);
    let mass_kg = percentile(&masses, 0.5);
    let mut disturbance = if dist.is_empty() {
        0.0
    } else {
        percentile(&dist, 0.95)
    };
    let d = position.robust_d_m_s2;
    if d > 0.0 && disturbance >= 0.9 * d {
        notes.push(format!(
            "ω̂_ζ was saturated at the logged d = {d} m/s²: the disturbance is at least that; centred on 2 d"
        ));
        disturbance = 2.0 * d;
    }
    let tol = 0.01;
    if (mass_kg - position.mass_min_kg).abs() <= tol
        || (position.mass_max_kg - mass_kg).abs() <= tol
    {
        notes.push(format!(
            "m̂ sat on a logged projection bound ([{}, {}] kg): the vehicle's mass may lie beyond it",
            position.mass_min_kg, position.mass_max_kg
        ));
    }
    Ok(Identified {
        mass_kg,
        disturbance_m_s2: disturbance,
        samples: masses.len(),
        logged_config,
        notes,
    })
}
