//! The companion's control tick: `tick(now, inputs) -> outputs`, pure (DESIGN.md principles
//! 1–3). `osprey fly`, the wire-mode SITL and the fast SITL all call [`Companion::tick`], so
//! the code that flies in simulation is the code that flies the vehicle.
//!
//! One tick, normally on each new vehicle mocap frame:
//!
//! 1. **estimate** — push the frame (time of validity = camera mid-exposure) into the
//!    [`MocapEstimator`] and predict the state to `now` (latency compensation);
//! 2. **position law** — the registry's controller (paper eqs. 20, 23, 27, 30 for the
//!    adaptive law) turns the estimate and the mission's reference into an attitude + thrust
//!    candidate; a controller error becomes a non-finite candidate, so one guard owns it;
//! 3. **guards** ([`super::guards`]) — stale/lost mocap, heartbeat lost, geofence, tilt,
//!    setpoint-tilt and thrust limits, non-finite output, servo faults, policy failures, m̂
//!    pinned at a projection bound; plus the operator's own rule, enforced here: once Osprey
//!    has the vehicle, a mode change by the pilot (RC or GCS) makes it stop commanding;
//! 4. **outputs** — what the shell should send ([`FlightCommand`]), the arm goal, the log
//!    record ([`Tick`]) and the events of this tick.
//!
//! The shell measures the tick's compute time and the mocap→setpoint latency (it owns the
//! clock) and fills [`Tick::timing`] before logging.

use nalgebra::{UnitQuaternion, Vector3};

use super::guards::policy::PolicyOutcome;
use super::guards::servo::ServoSample;
use super::guards::{
    ArmAction, Decision, EventKind, FlightAction, GuardEvent, GuardId, GuardInputs, Guards,
    PolicyAction, SetpointCandidate,
};
use crate::arm::observation::Observation;
use crate::config::Config;
use crate::control::controller::PositionController;
use crate::control::position::{PositionOutput, PositionSetpoint, attitude_from_thrust_dir};
use crate::control::thrust_model::ThrustModel;
use crate::control::{GRAVITY_M_S2, MAX_DT_S};
use crate::estimate::{Estimate, EstimatorConfig, MocapEstimator, MocapSample};
use crate::frames::EulerZxy;
use crate::log::record::{
    AdaptiveEstimates, ArmJoints, AutopilotState, BodyPose, PolicyStep, Reference, SetpointSent,
    StateEstimate, TickTiming, TrackingErrors,
};
use crate::log::{Event, Level, Tick};
use crate::time::Stamp;

/// The stow pose: the arm hanging straight down (η1 = 3π/2, η2 = 0), clamped to the joints'
/// configured limits.
pub const STOW_RAD: [f64; 2] = [3.0 * std::f64::consts::FRAC_PI_2, 0.0];

/// While flying blind on stale mocap, the thrust is held this fraction below hover until the
/// open-loop descent reaches the configured rate (a = f g), then at hover: the vehicle then
/// sinks at about `stale_descent_m_s` without any position measurement.
const BLIND_THRUST_CUT: f64 = 0.05;

/// What the autopilot last told us.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AutopilotInput {
    /// Receipt time of the newest HEARTBEAT.
    pub heartbeat_last: Option<Stamp>,
    /// A hole in the autopilot's attitude stream heard of this tick, s of its clock.
    pub stream_hole_s: Option<f64>,
    /// Attitude, mode and arming state, once heard.
    pub state: Option<AutopilotState>,
    /// The autopilot is in the mode Osprey flies it in (OFFBOARD / GUIDED_NOGPS) or in the
    /// LAND that Osprey asked for.
    pub in_companion_mode: bool,
}

/// The arm's state this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmInput {
    pub present_rad: [f64; 2],
    pub present_vel_rad_s: [f64; 2],
    /// The bus cycle's health (fed to the servo guard).
    pub servo: ServoSample,
}

/// What the mission wants this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionInput {
    /// ζd, ζ̇d, ζ̈d, ψd.
    pub reference: PositionSetpoint,
    /// Joint goals (η1, η2), if the arm is in use.
    pub arm_goal_rad: Option<[f64; 2]>,
    /// Osprey has switched the autopilot into its mode and armed: from now on, leaving that
    /// mode is the pilot taking over.
    pub engaged: bool,
    /// The mission holds a payload (between `pick` and `drop`; for the log's scene).
    pub payload_held: bool,
}

/// Everything one tick reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInputs {
    /// The new vehicle frame (its time of validity), if one arrived since the last tick.
    pub mocap: Option<MocapSample>,
    /// The target rigid body, if configured and seen.
    pub target: Option<BodyPose>,
    pub autopilot: AutopilotInput,
    pub arm: Option<ArmInput>,
    pub mission: MissionInput,
    /// This tick's policy outcome, if the policy ran.
    pub policy: Option<PolicyOutcome>,
    /// The observation the policy was given this tick (logged on `/policy`).
    pub policy_obs: Option<Observation>,
}

/// An attitude + thrust setpoint to send (SET_ATTITUDE_TARGET).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeCommand {
    /// Body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    pub thrust_n: f64,
    /// 0..1 through the thrust model, within the guards' limits.
    pub thrust_norm: f64,
}

/// What the shell does with the autopilot this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FlightCommand {
    /// Send this setpoint.
    Attitude(AttitudeCommand),
    /// Command LAND through MAVLink (until the autopilot reports it) and send no setpoint.
    Land,
    /// Send nothing: not flying yet, or the pilot has taken over.
    Idle,
}

/// Everything one tick produces.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutputs {
    pub command: FlightCommand,
    /// New joint goals to write, or `None` to write none (the servos hold their last goal).
    pub arm_goal_rad: Option<[f64; 2]>,
    pub decision: Decision,
    /// The log record (timing left for the shell to fill).
    pub record: Tick,
    /// Transitions this tick (guards, pilot override), already as log events.
    pub events: Vec<Event>,
    /// The guard transitions themselves (for scorecards and tests).
    pub guard_events: Vec<GuardEvent>,
}

#[derive(Debug, thiserror::Error)]
pub enum TickError {
    #[error("estimator config: {0}")]
    Estimator(#[from] crate::estimate::EstimateError),
    #[error("position.thrust_full_scale_n / thrust_curve do not make a thrust model")]
    ThrustModel,
}

/// Counters a scorecard or `osprey review` wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickCounters {
    pub ticks: u64,
    pub frames_in: u64,
    /// Frames the estimator refused (non-finite, out of order, gated).
    pub frames_rejected: u64,
    pub controller_errors: u64,
    pub setpoints: u64,
}

/// The companion's state between ticks: estimator, controller, guards.
#[derive(Clone)]
pub struct Companion {
    est: MocapEstimator,
    controller: Box<dyn PositionController>,
    guards: Guards,
    thrust: ThrustModel,
    c1_per_s: Vector3<f64>,
    stow_rad: [f64; 2],
    mocap_last: Option<Stamp>,
    last_ctrl: Option<Stamp>,
    last_out: Option<PositionOutput>,
    blind_since: Option<Stamp>,
    pilot_override: bool,
    land: bool,
    /// The autopilot refused LAND: the companion flies the descent (see `land_refused`).
    land_refused: bool,
    /// `guards.stale_descent_m_s` and `guards.mocap_stale_ms` (in s).
    descent_m_s: f64,
    stale_s: f64,
    seq: u64,
    counters: TickCounters,
    nominal_period_s: f64,
    /// `position.mass_min_kg`, `mass_max_kg` (logged beside m̂).
    mass_bounds_kg: [f64; 2],
}

impl std::fmt::Debug for Companion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Companion")
            .field("controller", &self.controller.name())
            .field("counters", &self.counters)
            .field("land", &self.land)
            .field("pilot_override", &self.pilot_override)
            .finish_non_exhaustive()
    }
}

impl Companion {
    /// A companion flying `controller` with the thresholds of `cfg`, started at `start` (a
    /// source that never reports is timed from there).
    pub fn new(
        cfg: &Config,
        controller: Box<dyn PositionController>,
        start: Stamp,
    ) -> Result<Self, TickError> {
        let p = &cfg.position;
        let thrust = ThrustModel::new(p.thrust_full_scale_n, p.thrust_curve)
            .ok_or(TickError::ThrustModel)?;
        let clamp = |v: f64, j: &crate::config::JointConfig| {
            v.clamp(j.min_rad.min(j.max_rad), j.max_rad.max(j.min_rad))
        };
        let mut controller = controller;
        controller.reset();
        Ok(Self {
            est: MocapEstimator::new(EstimatorConfig::default())?,
            controller,
            guards: Guards::new(cfg, start),
            thrust,
            c1_per_s: Vector3::from(p.c1_per_s),
            stow_rad: [
                clamp(STOW_RAD[0], &cfg.arm.joint1),
                clamp(STOW_RAD[1], &cfg.arm.joint2),
            ],
            mocap_last: None,
            last_ctrl: None,
            last_out: None,
            blind_since: None,
            pilot_override: false,
            land: false,
            land_refused: false,
            descent_m_s: cfg.guards.stale_descent_m_s,
            stale_s: cfg.guards.mocap_stale_ms * 1e-3,
            seq: 0,
            counters: TickCounters::default(),
            nominal_period_s: 1.0 / cfg.runtime.control_rate_hz.max(1.0),
            mass_bounds_kg: [p.mass_min_kg, p.mass_max_kg],
        })
    }

    pub fn controller(&self) -> &dyn PositionController {
        self.controller.as_ref()
    }

    pub fn counters(&self) -> TickCounters {
        self.counters
    }

    /// LAND has been decided (latched).
    pub fn landing(&self) -> bool {
        self.land
    }

    /// The policy guard has benched the arm policy for the rest of the flight.
    pub fn policy_latched(&self) -> bool {
        self.guards.policy.latched()
    }

    /// The pilot took the vehicle; Osprey no longer commands it.
    pub fn pilot_override(&self) -> bool {
        self.pilot_override
    }

    /// Time of validity of the newest accepted vehicle frame.
    pub fn mocap_last(&self) -> Option<Stamp> {
        self.mocap_last
    }

    /// A vehicle frame the loop does not tick on (the stream is faster than the control
    /// rate, `runtime::pacer`): it still feeds the estimator, so the tick that follows
    /// predicts from every sample.
    pub fn observe(&mut self, m: &MocapSample) {
        self.counters.frames_in += 1;
        match self.est.push(m) {
            Ok(()) => self.mocap_last = Some(m.stamp),
            Err(_) => self.counters.frames_rejected += 1,
        }
    }

    /// Control-loop stalls so far (`guards::stall`).
    pub fn loop_stalls(&self) -> u64 {
        self.guards.stall.stalls()
    }

    /// The mocap guard has fired (stale or lost) and not recovered.
    pub fn mocap_guard_fired(&self) -> bool {
        self.guards.mocap.state() != super::guards::mocap::MocapState::Fresh
    }

    /// The newest estimate predicted to `now`, if the estimator has started.
    pub fn estimate_at(&self, now: Stamp) -> Option<Estimate> {
        self.est.estimate_at(now).ok()
    }

    /// Normalised thrust that holds m̂ in hover.
    pub fn hover_thrust_norm(&self) -> f64 {
        let m = self.controller.mass_estimate_kg().unwrap_or(0.0);
        self.thrust.normalised(m * GRAVITY_M_S2)
    }

    /// The autopilot's own offboard-loss timeout (PX4 `COM_OF_LOSS_T`, once read): the
    /// link-quiet guard's window is never longer.
    pub fn limit_link_quiet_s(&mut self, timeout_s: f64) {
        self.guards.link_quiet.limit_to_s(timeout_s);
    }

    /// Ask for LAND from outside the guards (operator Ctrl-C / SIGTERM, mission end).
    pub fn request_land(&mut self) {
        self.land = true;
    }

    /// The autopilot refused LAND (denied or unanswered, after the shell's retry): from now
    /// on the companion lands the vehicle itself instead of going quiet. With a fresh
    /// estimate the position law tracks the mission's descent reference (level, bounded
    /// rate: `guards.stale_descent_m_s`); without one it flies the blind level descent of the
    /// stale-mocap guard. The mission disarms on the ground.
    pub fn land_refused(&mut self) {
        self.land = true;
        self.land_refused = true;
    }

    /// The companion is flying the descent itself (LAND was refused).
    pub fn companion_descent(&self) -> bool {
        self.land_refused
    }

    /// One control tick at `now` (see the module docs). Never panics; bad inputs are counted
    /// and handled by the guards.
    pub fn tick(&mut self, now: Stamp, inp: &TickInputs) -> TickOutputs {
        self.counters.ticks += 1;
        let mut guard_events = Vec::new();
        let mut events = Vec::new();

        // 1. Estimate.
        if let Some(m) = &inp.mocap {
            self.counters.frames_in += 1;
            match self.est.push(m) {
                Ok(()) => self.mocap_last = Some(m.stamp),
                Err(_) => self.counters.frames_rejected += 1,
            }
        }
        let est = self.est.estimate_at(now).ok();

        // 2. Position law (only on a fresh frame and a started estimator: between frames the
        // last setpoint stands, as the autopilot holds it).
        let reference = inp.mission.reference;
        let mut out = None;
        if let (Some(e), true) = (&est, inp.mocap.is_some()) {
            let dt = self
                .last_ctrl
                .map_or(self.nominal_period_s, |l| now.secs_since(l).max(1e-4));
            self.last_ctrl = Some(now);
            match self
                .controller
                .update(&e.state, &reference, dt.min(MAX_DT_S))
            {
                Ok(o) => out = Some(o),
                Err(_) => self.counters.controller_errors += 1,
            }
        }
        let nan = f64::NAN;
        let mut sp = match (&out, inp.mocap.is_some()) {
            (Some(o), _) => SetpointCandidate {
                att_w_flu: o.att_w_flu,
                thrust_norm: o.thrust_norm,
            },
            // A frame came and the law failed (or the estimator refused to start): a
            // non-finite candidate, which the non-finite guard replaces and answers for.
            (None, true) => SetpointCandidate {
                att_w_flu: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                    nan, nan, nan, nan,
                )),
                thrust_norm: nan,
            },
            // No frame this tick (a watchdog tick): repeat the last setpoint.
            (None, false) => match &self.last_out {
                Some(o) => SetpointCandidate {
                    att_w_flu: o.att_w_flu,
                    thrust_norm: o.thrust_norm,
                },
                None => SetpointCandidate {
                    att_w_flu: level_at_yaw(est.as_ref().map(|e| &e.state.att_w_flu)),
                    thrust_norm: self.hover_thrust_norm(),
                },
            },
        };
        if let Some(o) = out {
            self.last_out = Some(o);
        }

        // 3. Guards.
        let att_meas = est
            .as_ref()
            .map(|e| e.state.att_w_flu)
            .or(inp.autopilot.state.map(|a| a.att_w_flu))
            .unwrap_or_else(UnitQuaternion::identity);
        let pos = est.as_ref().map_or(reference.pos_w_m, |e| e.state.pos_w_m);
        let mass = self.controller.mass_estimate_kg().unwrap_or(f64::NAN);
        let ginp = GuardInputs {
            mocap_last: self.mocap_last,
            heartbeat_last: inp.autopilot.heartbeat_last,
            stream_hole_s: inp.autopilot.stream_hole_s,
            in_companion_mode: inp.autopilot.in_companion_mode,
            pos_w_m: pos,
            att_w_flu: att_meas,
            mass_est_kg: mass,
            hover_thrust_norm: self.hover_thrust_norm(),
            servo: inp.arm.map(|a| a.servo),
            policy: inp.policy,
        };
        let mut decision = self.guards.step(now, &ginp, &mut sp, &mut guard_events);
        let guard_flight = decision.flight;
        if decision.flight == FlightAction::Land {
            self.land = true;
        }
        if self.land {
            decision.flight = FlightAction::Land;
        }

        // The pilot's rule: once engaged, a mode Osprey did not choose means hands off.
        if inp.mission.engaged
            && !self.pilot_override
            && inp.autopilot.state.is_some()
            && !inp.autopilot.in_companion_mode
        {
            self.pilot_override = true;
            let mode = inp.autopilot.state.map_or("?", |a| a.mode);
            events.push(Event {
                stamp: now,
                level: Level::Warning,
                source: "pilot",
                message: format!("autopilot left Osprey's mode (now {mode}): stopped commanding")
                    .into(),
            });
        }

        // 4. Outputs.
        let command = if self.pilot_override {
            FlightCommand::Idle
        } else if est.is_none() && !self.land {
            // Never saw the vehicle: nothing sensible to send.
            FlightCommand::Idle
        } else {
            // LAND refused: the guards' own answer this tick decides how the companion
            // descends (a guard that wants LAND gets the closed-loop descent while the
            // estimate is fresh, the blind one otherwise).
            let flight = match (decision.flight, self.land_refused) {
                (FlightAction::Land, true) => match guard_flight {
                    FlightAction::Land if est.as_ref().is_none_or(|e| e.age_s > self.stale_s) => {
                        FlightAction::LevelDescend {
                            descent_m_s: self.descent_m_s,
                        }
                    }
                    FlightAction::Land => FlightAction::Continue,
                    other => other,
                },
                (f, _) => f,
            };
            match flight {
                FlightAction::Land => FlightCommand::Land,
                FlightAction::Continue => {
                    self.blind_since = None;
                    FlightCommand::Attitude(self.command_from(&sp))
                }
                FlightAction::LevelDescend { descent_m_s } => {
                    let since = *self.blind_since.get_or_insert(now);
                    let hover = self.hover_thrust_norm();
                    let t_cut = descent_m_s.max(0.0) / (BLIND_THRUST_CUT * GRAVITY_M_S2);
                    let u = if now.secs_since(since) < t_cut {
                        hover * (1.0 - BLIND_THRUST_CUT)
                    } else {
                        hover
                    };
                    let level = SetpointCandidate {
                        att_w_flu: level_at_yaw(Some(&att_meas)),
                        thrust_norm: u,
                    };
                    FlightCommand::Attitude(self.command_from(&level))
                }
            }
        };
        if matches!(command, FlightCommand::Attitude(_)) {
            self.counters.setpoints += 1;
        }
        let arm_goal_rad = match decision.arm {
            _ if inp.arm.is_none() => inp.mission.arm_goal_rad,
            ArmAction::Continue => inp.mission.arm_goal_rad,
            ArmAction::Hold => None,
            ArmAction::Stow => Some(self.stow_rad),
        };
        // A benched (latched) policy's proposal is not followed even when it is finite: the
        // servos keep their last goal. (On a failing tick the mission's goal is already the
        // shield's hold pose.)
        let arm_goal_rad = match (decision.policy, inp.policy) {
            (PolicyAction::Shield, Some(PolicyOutcome::Action(_))) if inp.arm.is_some() => None,
            _ => arm_goal_rad,
        };
        events.extend(guard_events.iter().map(GuardEvent::to_log_event));

        let record = self.record(now, inp, est.as_ref(), out.as_ref(), &command, arm_goal_rad);
        TickOutputs {
            command,
            arm_goal_rad,
            decision,
            record,
            events,
            guard_events,
        }
    }

    fn command_from(&self, sp: &SetpointCandidate) -> AttitudeCommand {
        AttitudeCommand {
            att_w_flu: sp.att_w_flu,
            thrust_n: self.thrust.thrust_n(sp.thrust_norm),
            thrust_norm: sp.thrust_norm,
        }
    }

    fn record(
        &mut self,
        now: Stamp,
        inp: &TickInputs,
        est: Option<&Estimate>,
        out: Option<&PositionOutput>,
        command: &FlightCommand,
        arm_goal_rad: Option<[f64; 2]>,
    ) -> Tick {
        let seq = self.seq;
        self.seq += 1;
        let r = &inp.mission.reference;
        let state = est.map(|e| e.state);
        let mocap_vehicle = match &inp.mocap {
            Some(m) => BodyPose {
                stamp: m.stamp,
                pos_w_m: m.pos_w_m,
                att_w_b: m.att_w_flu,
                tracked: true,
            },
            None => BodyPose {
                stamp: self.mocap_last.unwrap_or(now),
                pos_w_m: state.map_or(Vector3::zeros(), |s| s.pos_w_m),
                att_w_b: state.map_or(UnitQuaternion::identity(), |s| s.att_w_flu),
                tracked: false,
            },
        };
        let estimate = StateEstimate {
            pos_w_m: state.map_or(Vector3::zeros(), |s| s.pos_w_m),
            vel_w_m_s: state.map_or(Vector3::zeros(), |s| s.vel_w_m_s),
            att_w_flu: state.map_or(UnitQuaternion::identity(), |s| s.att_w_flu),
            rate_b_rad_s: state.map_or(Vector3::zeros(), |s| s.rate_b_rad_s),
            age_s: est.map_or(0.0, |e| e.age_s.max(0.0)),
        };
        // e1, e2 from the law (eq. 20); attitude errors against the sent setpoint (the
        // attitude loop itself is the autopilot's, so e4, e6, e8 use zero desired rates).
        let e1 = out.map_or(estimate.pos_w_m - r.pos_w_m, |o| o.e1_w_m);
        let e2 = out.map_or(
            estimate.vel_w_m_s - r.vel_w_m_s + self.c1_per_s.component_mul(&e1),
            |o| o.e2_w_m_s,
        );
        let setpoint = match command {
            FlightCommand::Attitude(c) => Some(SetpointSent {
                att_w_flu: c.att_w_flu,
                thrust_n: c.thrust_n,
                thrust_norm: c.thrust_norm,
                sent: now,
            }),
            _ => None,
        };
        let ang = |a: f64| crate::control::attitude::wrap_pi(a);
        let (e3, e5, e7) = match &setpoint {
            Some(s) => {
                let m = EulerZxy::from_quaternion(&estimate.att_w_flu);
                let d = EulerZxy::from_quaternion(&s.att_w_flu);
                (
                    ang(m.roll_rad - d.roll_rad),
                    ang(m.pitch_rad - d.pitch_rad),
                    ang(m.yaw_rad - d.yaw_rad),
                )
            }
            None => (0.0, 0.0, 0.0),
        };
        let w = estimate.rate_b_rad_s;
        let fin = |x: f64| if x.is_finite() { x } else { 0.0 };
        let mass = self.controller.mass_estimate_kg().unwrap_or(0.0);
        let w_hat = out.map_or(0.0, |o| o.w_hat_m_s2);
        let arm = inp.arm.map(|a| ArmJoints {
            goal_rad: nalgebra::Vector2::from(arm_goal_rad.unwrap_or(a.present_rad)),
            present_rad: nalgebra::Vector2::from(a.present_rad),
            present_vel_rad_s: nalgebra::Vector2::from(a.present_vel_rad_s),
            payload_held: inp.mission.payload_held,
        });
        let obs = inp.policy_obs.as_ref().map_or(&[][..], |o| o.as_slice());
        let policy = inp.policy.and_then(|p| match p {
            PolicyOutcome::Action(a) => PolicyStep::new(obs, a, false),
            PolicyOutcome::Failed => PolicyStep::new(obs, [0.0, 0.0], true),
        });
        Tick {
            seq,
            stamp: now,
            mocap_vehicle,
            mocap_target: inp.target,
            estimate,
            reference: Reference {
                pos_w_m: r.pos_w_m,
                vel_w_m_s: r.vel_w_m_s,
                acc_w_m_s2: r.acc_w_m_s2,
                yaw_rad: r.yaw_rad,
            },
            errors: TrackingErrors {
                e1_m: e1,
                e2_m_s: e2,
                e3_rad: fin(e3),
                e4_rad_s: fin(w.x),
                e5_rad: fin(e5),
                e6_rad_s: fin(w.y),
                e7_rad: fin(e7),
                e8_rad_s: fin(w.z),
            },
            adaptive: AdaptiveEstimates {
                mass_kg: fin(mass),
                inertia_kg_m2: Vector3::zeros(),
                omega_hat: [fin(w_hat), 0.0, 0.0, 0.0],
                delta_omega: [fin(w_hat), 0.0, 0.0, 0.0],
                mass_bounds_kg: self.mass_bounds_kg,
            },
            setpoint,
            autopilot: inp.autopilot.state,
            arm,
            policy,
            timing: TickTiming::default(),
        }
    }
}

/// Level attitude at the measured heading (yaw 0 if unknown or not finite).
fn level_at_yaw(att: Option<&UnitQuaternion<f64>>) -> UnitQuaternion<f64> {
    let yaw = att.map_or(0.0, |q| EulerZxy::from_quaternion(q).yaw_rad);
    let yaw = if yaw.is_finite() { yaw } else { 0.0 };
    attitude_from_thrust_dir(&Vector3::z(), yaw)
}

/// The name a scorecard's `failsafes` lists for a guard transition (`None` for recoveries).
pub fn failsafe_name(e: &GuardEvent) -> Option<&'static str> {
    if e.kind == EventKind::Recovered {
        return None;
    }
    Some(match (e.guard, e.kind) {
        (GuardId::Mocap, EventKind::Triggered) => "mocap_stale",
        (GuardId::Mocap, _) => "mocap_lost",
        (GuardId::Heartbeat, _) => "heartbeat_lost",
        (GuardId::Geofence, _) => "geofence",
        (GuardId::Tilt, _) => "tilt_limit",
        (GuardId::SetpointTilt, _) => "setpoint_tilt_limit",
        (GuardId::Thrust, _) => "thrust_saturated",
        (GuardId::NonFinite, _) => "controller_error",
        (GuardId::Servo, _) => "servo_fault",
        (GuardId::Policy, _) => "policy_failure",
        (GuardId::MassPinned, _) => "mass_pinned",
        // A single stall is a warning (a host pause), not a failsafe; the LAND is.
        (GuardId::LoopStall, EventKind::Warning) => return None,
        (GuardId::LoopStall, _) => "loop_stall",
        (GuardId::LinkQuiet, _) => "link_quiet",
    })
}

/// Who drives the arm, for the shell: the policy, or the shield's fallback.
pub fn policy_in_charge(d: &Decision) -> bool {
    d.policy == PolicyAction::UsePolicy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::registry;

    fn companion() -> Companion {
        let cfg = Config::default();
        let c = registry::build(registry::PRIMARY, &cfg).unwrap();
        Companion::new(&cfg, c, Stamp::ZERO).unwrap()
    }

    fn inputs(t: f64, z: f64) -> TickInputs {
        TickInputs {
            mocap: Some(MocapSample {
                stamp: Stamp::from_secs_f64(t - 0.005),
                pos_w_m: Vector3::new(0.0, 0.0, z),
                att_w_flu: UnitQuaternion::identity(),
            }),
            target: None,
            autopilot: AutopilotInput {
                heartbeat_last: Some(Stamp::from_secs_f64(t)),
                stream_hole_s: None,
                state: None,
                in_companion_mode: true,
            },
            arm: None,
            mission: MissionInput {
                reference: PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0),
                arm_goal_rad: Some([4.71, 0.0]),
                engaged: false,
                payload_held: false,
            },
            policy: None,
            policy_obs: None,
        }
    }

    #[test]
    fn given_no_vehicle_frame_yet_then_nothing_is_commanded() {
        let mut c = companion();
        let mut i = inputs(0.1, 1.0);
        i.mocap = None;
        let out = c.tick(Stamp::from_secs_f64(0.01), &i);
        assert_eq!(out.command, FlightCommand::Idle);
        assert!(out.record.setpoint.is_none());
    }

    #[test]
    fn given_a_hover_at_the_reference_then_a_level_setpoint_near_hover_thrust_is_sent_and_logged() {
        let mut c = companion();
        let mut last = None;
        for k in 1..=240 {
            let t = f64::from(k) / 120.0;
            let out = c.tick(Stamp::from_secs_f64(t), &inputs(t, 1.0));
            assert!(out.events.is_empty(), "{:?}", out.events);
            last = Some(out);
        }
        let out = last.unwrap();
        let FlightCommand::Attitude(a) = out.command else {
            panic!("{:?}", out.command)
        };
        assert!(a.att_w_flu.angle() < 0.05);
        assert!((a.thrust_norm - c.hover_thrust_norm()).abs() < 0.05);
        let sp = out.record.setpoint.unwrap();
        assert_eq!(sp.thrust_norm, a.thrust_norm);
        assert_eq!(out.record.seq, 239);
        assert_eq!(c.counters().setpoints, 240);
    }

    #[test]
    fn given_an_operator_land_request_then_land_is_latched() {
        let mut c = companion();
        c.tick(Stamp::from_secs_f64(0.01), &inputs(0.01, 1.0));
        c.request_land();
        for k in 2..10 {
            let t = f64::from(k) / 120.0;
            let out = c.tick(Stamp::from_secs_f64(t), &inputs(t, 1.0));
            assert_eq!(out.command, FlightCommand::Land);
            assert_eq!(out.decision.flight, FlightAction::Land);
        }
    }

    #[test]
    fn given_land_refused_then_the_companion_commands_the_descent_itself_closed_loop_or_blind() {
        let mut c = companion();
        c.tick(Stamp::from_secs_f64(0.01), &inputs(0.01, 1.0));
        c.request_land();
        let t = 2.0 / 120.0;
        assert_eq!(
            c.tick(Stamp::from_secs_f64(t), &inputs(t, 1.0)).command,
            FlightCommand::Land
        );
        // The autopilot refused: setpoints again, from the position law on the mission's
        // (descent) reference while the estimate is fresh.
        c.land_refused();
        assert!(c.companion_descent() && c.landing());
        for k in 3..60 {
            let t = f64::from(k) / 120.0;
            let mut i = inputs(t, 1.0);
            i.mission.reference = PositionSetpoint {
                vel_w_m_s: Vector3::new(0.0, 0.0, -0.3),
                ..PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0 - 0.3 * t), 0.0)
            };
            let out = c.tick(Stamp::from_secs_f64(t), &i);
            let FlightCommand::Attitude(a) = out.command else {
                panic!("tick {k}: {:?}", out.command)
            };
            assert!(
                a.att_w_flu.angle() < 0.1,
                "not level: {}",
                a.att_w_flu.angle()
            );
            assert_eq!(
                out.decision.flight,
                FlightAction::Land,
                "still a LAND, logged"
            );
        }
        // Mocap gone for 2 s (the mocap guard wants LAND): the blind level descent.
        let t = 3.0;
        let mut i = inputs(t, 1.0);
        i.mocap = None;
        let out = c.tick(Stamp::from_secs_f64(t), &i);
        let FlightCommand::Attitude(a) = out.command else {
            panic!("{:?}", out.command)
        };
        assert!(a.att_w_flu.angle() < 1e-6, "level: {}", a.att_w_flu.angle());
        assert!(a.thrust_norm < c.hover_thrust_norm(), "descending");
    }

    #[test]
    fn given_engaged_when_the_mode_changes_then_commanding_stops_with_one_event() {
        let mut c = companion();
        let mut i = inputs(0.01, 1.0);
        i.mission.engaged = true;
        i.autopilot.state = Some(AutopilotState {
            att_w_flu: UnitQuaternion::identity(),
            custom_mode: 0,
            base_mode: 0x81,
            armed: true,
            mode: "POSCTL",
        });
        i.autopilot.in_companion_mode = false;
        let a = c.tick(Stamp::from_secs_f64(0.01), &i);
        let b = c.tick(Stamp::from_secs_f64(0.02), &i);
        assert_eq!(a.command, FlightCommand::Idle);
        assert_eq!(b.command, FlightCommand::Idle);
        assert_eq!(a.events.len(), 1);
        assert_eq!(a.events[0].source, "pilot");
        assert!(b.events.is_empty());
    }
}
