//! The mocap state estimator: [`super::kalman`] for position, [`super::attitude`] for
//! orientation, prediction to the caller's time, gating of glitches.

use nalgebra::{UnitQuaternion, Vector3};

use super::EstimateError;
use super::attitude::AlphaBetaSo3;
use super::kalman::ConstAccelKf;
use crate::control::VehicleState;
use crate::time::Stamp;

/// One rigid-body pose from Motive, already in the world frame (see `frames`), stamped with
/// its time of validity (camera mid-exposure), not its arrival time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapSample {
    pub stamp: Stamp,
    pub pos_w_m: Vector3<f64>,
    pub att_w_flu: UnitQuaternion<f64>,
}

/// Samples closer together than this are not distinct camera frames (Motive's fastest
/// cameras run at 1 kHz or less), s. Such a sample is refused like an out-of-order one: the
/// attitude filter's rate is a difference quotient, and a few milliradians of noise over a
/// nanosecond is a rate of millions of rad/s that the prediction then carries for
/// `max_predict_s`. (Found by the wire soak: a frame delayed by a latency fault arrived with
/// a capture stamp 1 ns after the previous one, from float rounding of the latency, and the
/// predicted attitude jumped to 1.2 rad on a level vehicle.)
pub const MIN_SAMPLE_DT_S: f64 = 5e-4;

/// Filter parameters; the defaults suit OptiTrack at 120 Hz on a ~1.7 kg quadrotor.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// σ of mocap position, m (OptiTrack: well under 1 mm for a good calibration).
    pub pos_sigma_m: f64,
    /// Spectral density of white jerk, m²/s⁵: larger follows manoeuvres faster, noisier.
    pub jerk_psd_m2_s5: f64,
    /// α-β gains of the attitude filter.
    pub att_alpha: f64,
    pub att_beta: f64,
    /// Longest prediction (latency compensation) applied, s.
    pub max_predict_s: f64,
    /// A gap longer than this resets the attitude filter's rate, s.
    pub max_gap_s: f64,
    /// Position innovation gate, m.
    pub gate_pos_m: f64,
    /// Attitude innovation gate, rad.
    pub gate_att_rad: f64,
    /// Consecutive rejections after which the filter re-initialises on the measurement.
    pub reacquire_after: u32,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            pos_sigma_m: 1e-3,
            // From a scan on the tests' figure-eight (σ = 1 mm / 0.1°, 10 ms latency): velocity
            // RMS 0.021 / 0.028 / 0.034 / 0.041 / 0.062 m/s at q = 0.5 / 2 / 5 / 10 / 50. q = 5
            // (bandwidth ≈ (q/σ²)^(1/6) ≈ 13 rad/s, 4× the position loop's 3 rad/s) keeps
            // margin for manoeuvres sharper than the test's.
            jerk_psd_m2_s5: 5.0,
            // α = 0.2 / 0.3 / 0.4 / 0.5 gave attitude RMS 0.20 / 0.126 / 0.128 / 0.146° and rate
            // RMS 0.081 / 0.059 / 0.060 / 0.077 rad/s; β = α²/(2 − α) (Benedict–Bordner).
            att_alpha: 0.3,
            att_beta: 0.3 * 0.3 / 1.7,
            max_predict_s: 0.05,
            max_gap_s: 0.1,
            gate_pos_m: 0.3,
            gate_att_rad: 0.6,
            reacquire_after: 12,
        }
    }
}

impl EstimatorConfig {
    fn check(&self) -> Result<(), EstimateError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let checks = [
            (pos(self.pos_sigma_m), "pos_sigma_m > 0"),
            (pos(self.jerk_psd_m2_s5), "jerk_psd_m2_s5 > 0"),
            (
                self.att_alpha > 0.0 && self.att_alpha <= 1.0,
                "0 < att_alpha ≤ 1",
            ),
            (
                self.att_beta > 0.0 && self.att_beta < 4.0 - 2.0 * self.att_alpha,
                "0 < att_beta < 4 − 2 att_alpha (α-β stability)",
            ),
            (
                self.max_predict_s.is_finite() && self.max_predict_s >= 0.0,
                "max_predict_s ≥ 0",
            ),
            (pos(self.max_gap_s), "max_gap_s > 0"),
            (pos(self.gate_pos_m), "gate_pos_m > 0"),
            (pos(self.gate_att_rad), "gate_att_rad > 0"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, what)) => Err(EstimateError::InvalidConfig(what)),
            None => Ok(()),
        }
    }
}

/// The state at the time asked for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub state: VehicleState,
    pub acc_w_m_s2: Vector3<f64>,
    /// The time the estimate is for.
    pub stamp: Stamp,
    /// `stamp` − time of validity of the newest sample used, s (what the guard checks).
    pub age_s: f64,
}

#[derive(Debug, Clone)]
struct Filters {
    pos: ConstAccelKf,
    att: AlphaBetaSo3,
    stamp: Stamp,
}

/// See the module docs of [`super`].
#[derive(Debug, Clone)]
pub struct MocapEstimator {
    cfg: EstimatorConfig,
    f: Option<Filters>,
    rejected_in_row: u32,
    errors: u64,
    samples: u64,
}

/// Guesses at initialisation: the vehicle may already be moving a little.
const INIT_SIGMA_V: f64 = 1.0;
const INIT_SIGMA_A: f64 = 5.0;

impl MocapEstimator {
    pub fn new(cfg: EstimatorConfig) -> Result<Self, EstimateError> {
        cfg.check()?;
        Ok(Self {
            cfg,
            f: None,
            rejected_in_row: 0,
            errors: 0,
            samples: 0,
        })
    }

    /// Samples refused (non-finite, out of order, gated) since construction.
    pub fn error_count(&self) -> u64 {
        self.errors
    }

    /// Samples accepted.
    pub fn sample_count(&self) -> u64 {
        self.samples
    }

    /// Fold in one sample. A refused sample leaves the filter as it was.
    pub fn push(&mut self, s: &MocapSample) -> Result<(), EstimateError> {
        let r = self.push_inner(s);
        match r {
            Ok(()) => self.samples += 1,
            Err(_) => self.errors = self.errors.saturating_add(1),
        }
        r
    }

    fn init(&mut self, s: &MocapSample) {
        let c = &self.cfg;
        self.f = Some(Filters {
            pos: ConstAccelKf::new(
                &s.pos_w_m,
                c.pos_sigma_m,
                c.jerk_psd_m2_s5,
                INIT_SIGMA_V,
                INIT_SIGMA_A,
            ),
            att: AlphaBetaSo3::new(s.att_w_flu, c.att_alpha, c.att_beta),
            stamp: s.stamp,
        });
        self.rejected_in_row = 0;
    }

    fn push_inner(&mut self, s: &MocapSample) -> Result<(), EstimateError> {
        if !s.pos_w_m.iter().all(|x| x.is_finite()) {
            return Err(EstimateError::NonFinite("position"));
        }
        if !s.att_w_flu.coords.iter().all(|x| x.is_finite()) {
            return Err(EstimateError::NonFinite("attitude"));
        }
        let Some(f) = &self.f else {
            self.init(s);
            return Ok(());
        };
        if s.stamp.ns < f.stamp.ns.saturating_add((MIN_SAMPLE_DT_S * 1e9) as u64) {
            return Err(EstimateError::OutOfOrder {
                prev_s: f.stamp.as_secs_f64(),
                got_s: s.stamp.as_secs_f64(),
            });
        }
        let dt = s.stamp.secs_since(f.stamp);
        // Gate on the predicted innovations before touching the state.
        let mut pos_pred = f.pos.clone();
        pos_pred.predict(dt);
        let dp = pos_pred.innovation(&s.pos_w_m).norm();
        let mut att = f.att.clone();
        if dt > self.cfg.max_gap_s {
            att.rate = Vector3::zeros();
        }
        let da = att.innovation(&s.att_w_flu, dt).norm();
        let gate = if dp > self.cfg.gate_pos_m {
            Some(("position", dp, self.cfg.gate_pos_m))
        } else if da > self.cfg.gate_att_rad {
            Some(("attitude", da, self.cfg.gate_att_rad))
        } else {
            None
        };
        if let Some((what, value, gate)) = gate {
            self.rejected_in_row += 1;
            if self.rejected_in_row >= self.cfg.reacquire_after {
                self.init(s);
                return Ok(());
            }
            return Err(EstimateError::Outlier { what, value, gate });
        }
        pos_pred.update(&s.pos_w_m);
        att.step(&s.att_w_flu, dt);
        self.f = Some(Filters {
            pos: pos_pred,
            att,
            stamp: s.stamp,
        });
        self.rejected_in_row = 0;
        Ok(())
    }

    /// The state predicted to `now` (latency compensation, capped at `max_predict_s`).
    /// A `now` before the newest sample returns that sample's estimate with a negative age.
    pub fn estimate_at(&self, now: Stamp) -> Result<Estimate, EstimateError> {
        let f = self.f.as_ref().ok_or(EstimateError::NotInitialised)?;
        let age_s = now.secs_since(f.stamp);
        let h = age_s.clamp(0.0, self.cfg.max_predict_s);
        let x = f.pos.peek(h);
        let att = f.att.peek(h);
        Ok(Estimate {
            state: VehicleState {
                pos_w_m: x.row(0).transpose(),
                vel_w_m_s: x.row(1).transpose(),
                att_w_flu: att,
                rate_b_rad_s: f.att.rate,
            },
            acc_w_m_s2: x.row(2).transpose(),
            stamp: now,
            age_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(ns: u64, roll_rad: f64) -> MocapSample {
        MocapSample {
            stamp: Stamp { ns },
            pos_w_m: Vector3::new(0.0, 0.0, 1.0),
            att_w_flu: UnitQuaternion::from_euler_angles(roll_rad, 0.0, 0.0),
        }
    }

    #[test]
    fn given_a_sample_a_nanosecond_after_the_last_then_it_is_refused_and_the_attitude_holds() {
        let mut e = MocapEstimator::new(EstimatorConfig::default()).unwrap();
        let t0 = 286_775_000_000u64;
        e.push(&sample(t0, 0.0)).unwrap();
        e.push(&sample(t0 + 8_333_333, 0.001)).unwrap();
        // Same frame again, 1 ns later, with a different noise draw (3 mrad of roll).
        let dup = e.push(&sample(t0 + 8_333_334, 0.004));
        assert!(
            matches!(dup, Err(EstimateError::OutOfOrder { .. })),
            "{dup:?}"
        );
        // The prediction 50 ms on stays level (it would be ~10⁵ rad off with a 1 ns rate).
        let est = e
            .estimate_at(Stamp {
                ns: t0 + 58_333_333,
            })
            .unwrap();
        let tilt = crate::frames::tilt_rad(&est.state.att_w_flu);
        assert!(tilt < 0.02, "tilt {tilt} rad");
        // The next real frame is taken.
        e.push(&sample(t0 + 16_666_667, 0.0)).unwrap();
        assert_eq!(e.sample_count(), 3);
    }
}
