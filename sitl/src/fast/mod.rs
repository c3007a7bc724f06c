//! The fast SITL: the companion's controller flying the coupled plant in-process, no I/O,
//! as fast as the CPU allows (`osprey sitl --fast`).
//!
//! ```text
//!  trajectory ─▶ PositionController (the code the runtime calls, Box<dyn …>) ─▶ attitude + thrust
//!      ▲              ▲ VehicleState                                             │ (setpoint latency)
//!      │        MocapEstimator ◀── 120 Hz mocap of the plant's truth             ▼
//!      │        (latency, noise, drops)                              emulated autopilot inner loop
//!      │                                                             (`inner`: PX4 P→PID or the
//!  arm reference ─▶ servo profiles ─▶ joint torques ──▶ coupled plant ◀── motor speeds  paper's law)
//!                                                       (1 kHz, payload pick/drop, ground)
//! ```
//!
//! The controller runs once per mocap frame, at the frame's arrival time (as the companion
//! does, driven by NatNet), on the estimate predicted to that time. Mocap poses are the
//! plant's truth at the frame's time of validity plus Gaussian noise, delivered `latency_s`
//! later; the autopilot gets its setpoints `setpoint_latency_s` after they are computed and
//! measures its own attitude and gyro rates (truth + gyro noise), like a Pixhawk's AHRS.
//! Payload picks grab an object at rest at the end effector (an inelastic capture: the
//! vehicle feels the impulse); drops let it go.
//!
//! **Thrust calibration.** The companion's `position.thrust_full_scale_n` is set to the
//! emulated autopilot's real full-scale thrust (`4 k_F w_max²`, linear thrust curve): what a
//! user gets by calibrating from a hover (`ThrustModel::from_hover`). A miscalibration would
//! be absorbed by m̂ and show up as a mass error, which is not what these scenarios test.
//!
//! Everything random (mocap noise, drops, gyro noise) comes from the seed: same scenario,
//! seed and controller → the same scorecard, bit for bit, except `wall_s`.

pub mod randomize;
pub mod scenario;
pub mod servo;

use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use osprey::config::{Config, PositionConfig};
use osprey::control::controller::PositionController;
use osprey::control::registry;
use osprey::runtime::tick::{Companion, TickInputs, TickOutputs, failsafe_name};
use osprey::scorecard::{self, MassEvent, Mode, Scorecard};
use osprey::time::Stamp;
use osprey::traj::{Hover, Lemniscate, MinSnap, Reference, Sequence, Takeoff, Trajectory};

use crate::closed_loop::{ClosedLoop, LoopSetup, Mission, World};
use crate::inner::{AttitudePath, AttitudeTarget, InnerConfig, InnerLoop, locked_arm_inertia};
use crate::motive::rng::Rng;
use crate::plant::{EnvironmentParams, PayloadParams, Plant, euler_zxy};
use scenario::{FigureSpec, PayloadAction};
pub use scenario::{Scenario, ScenarioError};
use servo::ArmServos;

/// Which position-law gains the adaptive controller flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GainSet {
    /// The project's defaults (`PositionConfig::default()`, or the config file's).
    #[default]
    Default,
    /// The paper's Sec. IV-A1 set (`PositionConfig::paper()`), limits kept from the config.
    Paper,
}

impl GainSet {
    pub fn name(self) -> &'static str {
        match self {
            GainSet::Default => "default",
            GainSet::Paper => "paper",
        }
    }
}

impl std::str::FromStr for GainSet {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "default" => Ok(GainSet::Default),
            "paper" => Ok(GainSet::Paper),
            _ => Err(format!("unknown gain set `{s}` (default, paper)")),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FastError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("scenario {scenario}: config override: {message}")]
    Config { scenario: String, message: String },
    #[error("controller: {0}")]
    Controller(#[from] registry::RegistryError),
    #[error("scenario {scenario}: {message}")]
    Setup { scenario: String, message: String },
}

/// What a run may change from the scenario file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub seed: Option<u64>,
    pub attitude: Option<AttitudePath>,
    pub gains: GainSet,
    /// Faults injected into the companion's inputs (guard scenario tests).
    pub faults: Faults,
    /// Fly the scenario's vehicle with this frame mass m_q instead of its file's, kg (the
    /// arm is unchanged): `osprey tune --from-log` flies the mass a real flight identified.
    pub quad_mass_kg: Option<f64>,
}

/// Faults the fast world can inject, each a window `[from, to)` of simulated seconds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// No vehicle frames reach the companion.
    pub mocap_blackout_s: Option<(f64, f64)>,
    /// No autopilot heartbeat reaches the companion.
    pub heartbeat_blackout_s: Option<(f64, f64)>,
    /// The servos report this Hardware Error Status bit set (e.g. 0x20 overload) from then on.
    pub servo_error_from_s: Option<(f64, u8)>,
    /// The pilot switches the autopilot out of the companion's mode at this time (the
    /// emulated autopilot then holds a level hover on its own).
    pub pilot_takeover_s: Option<f64>,
}

fn within(w: Option<(f64, f64)>, t: f64) -> bool {
    w.is_some_and(|(a, b)| t >= a && t < b)
}

pub use crate::closed_loop::LAND_SPEED_M_S;

/// One controller step's record (the scorecard is computed from these).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    pub t_s: f64,
    pub pos_w_m: Vector3<f64>,
    pub pos_ref_w_m: Vector3<f64>,
    pub pos_err_m: f64,
    pub att_err_rad: f64,
    pub pitch_err_rad: f64,
    pub ee_err_m: f64,
    pub mass_est_kg: Option<f64>,
    pub mass_true_kg: f64,
    /// Normalised thrust the autopilot is flying.
    pub thrust_norm: f64,
    pub eta_rad: [f64; 2],
    pub eta_ref_rad: [f64; 2],
    /// Joint torques applied in the last plant step, N·m.
    pub joint_torque_nm: [f64; 2],
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Flight {
    /// Every guard transition the companion reported, in order.
    pub guard_events: Vec<osprey::runtime::guards::GuardEvent>,
    /// Events of the pilot rule (mode change → stop commanding).
    pub other_events: Vec<osprey::log::Event>,
    /// The companion asked for LAND (a guard, or the end of the mission).
    pub land_commanded_s: Option<f64>,
    /// The vehicle touched down under the autopilot's LAND (the flight ends there).
    pub landed: bool,
    /// The companion stopped commanding because the pilot took over.
    pub pilot_override: bool,
    pub card: Scorecard,
    pub trace: Vec<TraceSample>,
    pub servo_saturated_steps: u64,
    pub inner_updates: u64,
}

/// The companion's config for a scenario: `base` (file or defaults) → gain set → the
/// scenario's `[config]` overrides → thrust calibrated to the emulated autopilot.
pub fn companion_config(
    scenario: &Scenario,
    base: &Config,
    gains: GainSet,
) -> Result<Config, FastError> {
    let err = |message: String| FastError::Config {
        scenario: scenario.name.clone(),
        message,
    };
    let mut cfg = base.clone();
    if gains == GainSet::Paper {
        let p = PositionConfig::paper();
        let b = &base.position;
        cfg.position = PositionConfig {
            max_tilt_rad: b.max_tilt_rad,
            thrust_min_n: b.thrust_min_n,
            thrust_max_n: b.thrust_max_n,
            thrust_full_scale_n: b.thrust_full_scale_n,
            thrust_curve: b.thrust_curve,
            projection: b.projection,
            projection_band_kg: b.projection_band_kg,
            ..p
        };
    }
    if !scenario.config.is_empty() {
        let mut v = toml::Table::try_from(&cfg).map_err(|e| err(e.to_string()))?;
        merge(&mut v, &scenario.config);
        cfg = toml::Value::Table(v)
            .try_into()
            .map_err(|e: toml::de::Error| err(e.to_string()))?;
    }
    let params = scenario.vehicle_params()?;
    let full_scale = 4.0 * params.rotors.k_f * params.rotors.speed_max_rad_s.powi(2);
    cfg.position.thrust_full_scale_n = full_scale;
    cfg.position.thrust_curve = 0.0;
    cfg.position.thrust_max_n = cfg.position.thrust_max_n.min(full_scale);
    let violations = cfg.validate();
    if let Some(v) = violations.first() {
        return Err(err(v.to_string()));
    }
    Ok(cfg)
}

fn merge(into: &mut toml::Table, from: &toml::Table) {
    for (k, v) in from {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The reference: take-off from `start` to the scenario's height, then its figure.
pub fn trajectory(scenario: &Scenario, start: Vector3<f64>) -> Result<Sequence, FastError> {
    let setup = |e: osprey::traj::TrajError| FastError::Setup {
        scenario: scenario.name.clone(),
        message: e.to_string(),
    };
    let top = Vector3::new(start.x, start.y, scenario.takeoff.height_m);
    let t_up = scenario.takeoff.duration_s;
    let takeoff = Takeoff::between(start, top, t_up, 0.0).map_err(setup)?;
    let figure = match &scenario.figure {
        FigureSpec::Hover => Reference::Hover(Hover::new(top, 0.0).map_err(setup)?),
        FigureSpec::Lemniscate {
            half_x_m,
            half_y_m,
            period_s,
            ramp_s,
        } => Reference::Lemniscate(
            Lemniscate::new(top, *half_x_m, *half_y_m, *period_s, *ramp_s, 0.0)
                .and_then(|l| l.stopping_at(scenario.figure_s()))
                .map_err(setup)?,
        ),
        FigureSpec::Minsnap { segment_s, .. } => {
            let pts: Vec<Vector3<f64>> = scenario.waypoints().iter().map(|w| top + w).collect();
            Reference::MinSnap(MinSnap::new(&pts, segment_s, 0.0).map_err(setup)?)
        }
    };
    // Then hold where the figure came to rest (a minimum-snap figure already holds its last
    // waypoint; a hover holds the take-off point).
    let mut legs = vec![(0.0, Reference::Takeoff(takeoff))];
    let t_hold = t_up + scenario.figure_s();
    let rest = figure.sample(scenario.figure_s()).pos_w_m;
    let lemniscate = matches!(figure, Reference::Lemniscate(_));
    legs.push((t_up, figure));
    if lemniscate && scenario.end_hold_s > 0.0 {
        legs.push((
            t_hold,
            Reference::Hover(Hover::new(rest, 0.0).map_err(setup)?),
        ));
    }
    Sequence::new(legs).map_err(setup)
}

/// Fly one controller (from the registry by name) through a scenario.
pub fn run_named(
    scenario: &Scenario,
    cfg: &Config,
    controller: &str,
    opts: &RunOptions,
) -> Result<Flight, FastError> {
    let c = registry::build(controller, cfg)?;
    run(scenario, cfg, c, opts)
}

/// Fly `controller` (built from `cfg`, the config of [`companion_config`]) through
/// `scenario`: the companion's [`Companion::tick`] with `cfg`'s guards, in the
/// [`ClosedLoop`] the training environment flies too.
pub fn run(
    scenario: &Scenario,
    cfg: &Config,
    controller: Box<dyn PositionController>,
    opts: &RunOptions,
) -> Result<Flight, FastError> {
    let wall = Instant::now();
    let seed = opts.seed.unwrap_or(scenario.seed);
    // The seed's draws of the scenario's [randomize] table (`randomize`): the world flown.
    let (drawn, _) = scenario.for_seed(seed)?;
    let scenario = &drawn;
    let path = opts.attitude.unwrap_or(scenario.autopilot.attitude);
    let (mut lp, traj) = build_loop(scenario, cfg, controller, opts, seed, path)?;
    let mut world = FastWorld {
        scenario,
        faults: &opts.faults,
        trace: Vec::with_capacity((scenario.duration_s * scenario.mocap.rate_hz) as usize + 8),
        traj,
        guard_events: Vec::new(),
        other_events: Vec::new(),
        failsafes: Vec::new(),
    };
    let dt = lp.dt_s();
    let n_steps = (scenario.duration_s / dt).round() as u64;
    let mut next_event = 0usize;
    let mut events: Vec<MassEvent> = Vec::new();
    let (mut crashed, mut landed) = (false, false);
    let mut sim_s = 0.0;
    for _ in 0..n_steps {
        let t = lp.time_s();
        sim_s = t;
        payload_events(scenario, &mut lp, t, &mut next_event, &mut events)?;
        let report = lp.step(&mut world);
        if report.pilot_took_over {
            flag(&mut world.failsafes, "pilot_takeover");
        }
        if report.autopilot_error {
            flag(&mut world.failsafes, "autopilot_error");
        }
        if report.plant_error.is_some() {
            crashed = true;
            break;
        }
        let plant = lp.plant();
        let tilt = osprey::frames::tilt_rad(&plant.state().att_bw);
        if tilt > 1.0 {
            flag(&mut world.failsafes, "tilt_limit");
        }
        let touched_after_takeoff = plant
            .last_touchdown()
            .is_some_and(|td| td.time_s > scenario.takeoff.duration_s);
        if lp.landing() && plant.contact() == crate::plant::Contact::Grounded {
            // The autopilot landed and disarms: the flight ends here, not in a crash.
            landed = true;
            break;
        }
        if tilt > std::f64::consts::FRAC_PI_2 || touched_after_takeoff {
            crashed = true;
            break;
        }
    }
    if lp.inner().error_count() > 0 {
        flag(&mut world.failsafes, "autopilot_error");
    }
    let counts = lp.counts();
    let card = score(
        scenario,
        lp.companion().controller(),
        opts,
        path,
        seed,
        &world.trace,
        &events,
        scenario.score_from_s(),
        sim_s + dt,
        wall.elapsed().as_secs_f64(),
        (counts.frames_rx, counts.frames_dropped, counts.setpoints_tx),
        world.failsafes,
        crashed,
    );
    Ok(Flight {
        guard_events: world.guard_events,
        other_events: world.other_events,
        land_commanded_s: lp.land_commanded_s(),
        landed,
        pilot_override: lp.companion().pilot_override(),
        card,
        trace: world.trace,
        servo_saturated_steps: lp.servos().saturated_steps(),
        inner_updates: lp.inner().update_count(),
    })
}

/// The scenario's world around the companion: plant (with the scenario's [plant] changes),
/// the emulated autopilot (flying `path`, mixing with the vehicle as it knows it), servos.
fn build_loop(
    scenario: &Scenario,
    cfg: &Config,
    controller: Box<dyn PositionController>,
    opts: &RunOptions,
    seed: u64,
    path: AttitudePath,
) -> Result<(ClosedLoop, Sequence), FastError> {
    let setup = |message: String| FastError::Setup {
        scenario: scenario.name.clone(),
        message,
    };
    // `params`: the vehicle as the autopilot's mixer knows it; the plant is built with the
    // scenario's [plant] changes on top.
    let mut params = scenario.vehicle_params()?;
    let mut built = scenario.plant_params()?;
    if let Some(m) = opts.quad_mass_kg {
        params.quad.mass_kg = m;
        built.quad.mass_kg = m;
        params
            .validate()
            .map_err(|e| setup(format!("quad_mass_kg = {m}: {e}")))?;
    }
    let env = EnvironmentParams {
        wind: scenario.wind.clone(),
        ..EnvironmentParams::default()
    };
    let mut plant = Plant::new(built, env).map_err(|e| setup(e.to_string()))?;
    plant.set_rotor_thrust_loss(scenario.plant.thrust_loss);
    let traj = trajectory(scenario, plant.state().pos_w_m)?;
    let eta0 = plant.state().eta_rad;
    let inner_cfg = InnerConfig {
        path,
        ..InnerConfig::for_vehicle(&params.rotors, locked_arm_inertia(plant.model(), &eta0))
    };
    let inner = InnerLoop::new(inner_cfg, &params.rotors).map_err(|e| setup(e.to_string()))?;
    let servos = ArmServos::new(
        [eta0.x, eta0.y],
        scenario.arm.profile_velocity_rad_s,
        scenario.arm.profile_accel_rad_s2,
    );
    let companion =
        Companion::new(cfg, controller, Stamp::ZERO).map_err(|e| setup(e.to_string()))?;
    let lp = ClosedLoop::new(
        LoopSetup {
            plant,
            inner,
            servos,
            rotors: params.rotors.clone(),
            mocap: scenario.mocap.clone(),
            setpoint_latency_s: scenario.autopilot.setpoint_latency_s,
            gyro_sigma_rad_s: scenario.autopilot.gyro_sigma_rad_s,
            plant_rate_hz: scenario.plant_rate_hz,
            rng: Rng::new(seed ^ 0x6f73_7072_6579),
            target: AttitudeTarget {
                att_w_flu: UnitQuaternion::identity(),
                thrust_norm: 0.0,
            },
            arm_goal_rad: scenario.arm.reference(0.0).0,
            pilot_takeover_s: opts.faults.pilot_takeover_s,
        },
        companion,
    );
    Ok((lp, traj))
}

/// The scenario's payload events due at `t`: picks grab an object at rest at the end
/// effector (an inelastic capture), drops let it go.
fn payload_events(
    scenario: &Scenario,
    lp: &mut ClosedLoop,
    t: f64,
    next: &mut usize,
    events: &mut Vec<MassEvent>,
) -> Result<(), FastError> {
    while let Some(ev) = scenario.payload.get(*next) {
        if ev.t_s > t + 1e-9 {
            break;
        }
        *next += 1;
        let plant = lp.plant_mut();
        let before = plant.total_mass_kg();
        match ev.action {
            PayloadAction::Pick => {
                let side = 0.05f64;
                let i = ev
                    .inertia_kg_m2
                    .unwrap_or([ev.mass_kg * side * side / 6.0; 3]);
                let p = PayloadParams {
                    mass_kg: ev.mass_kg,
                    inertia_kg_m2: i,
                };
                plant
                    .attach_payload(&p, &Vector3::zeros(), &Vector3::zeros())
                    .map_err(|e| FastError::Setup {
                        scenario: scenario.name.clone(),
                        message: format!("pick at {} s: {e}", ev.t_s),
                    })?;
            }
            PayloadAction::Drop => {
                plant.release_payload();
            }
        }
        events.push(MassEvent {
            t_s: ev.t_s,
            mass_before_kg: before,
            mass_after_kg: plant.total_mass_kg(),
        });
    }
    Ok(())
}

fn flag(f: &mut Vec<String>, what: &str) {
    if !f.iter().any(|x| x == what) {
        f.push(what.to_string());
    }
}

/// The fast SITL's side of the loop: the scenario's mission, the injected faults, and the
/// trace and guard events of every tick.
struct FastWorld<'a> {
    scenario: &'a Scenario,
    faults: &'a Faults,
    traj: Sequence,
    trace: Vec<TraceSample>,
    guard_events: Vec<osprey::runtime::guards::GuardEvent>,
    other_events: Vec<osprey::log::Event>,
    failsafes: Vec<String>,
}

impl World for FastWorld<'_> {
    fn mission(&mut self, t_s: f64, _plant: &Plant) -> Mission {
        Mission {
            reference: self.traj.sample(t_s).setpoint(),
            arm_goal_rad: Some(self.scenario.arm.reference(t_s).0),
        }
    }

    fn perturb(&mut self, t_s: f64, inputs: &mut TickInputs) {
        let f = self.faults;
        if inputs
            .mocap
            .is_some_and(|m| within(f.mocap_blackout_s, m.stamp.as_secs_f64()))
        {
            inputs.mocap = None;
        }
        if within(f.heartbeat_blackout_s, t_s) {
            inputs.autopilot.heartbeat_last =
                f.heartbeat_blackout_s.map(|(a, _)| Stamp::from_secs_f64(a));
        }
        if let (Some((from, bits)), Some(arm)) = (f.servo_error_from_s, inputs.arm.as_mut()) {
            if t_s >= from {
                arm.servo.hardware_errors[0] = osprey::io::dynamixel::error::HardwareErrors(bits);
            }
        }
    }

    fn ticked(&mut self, t_s: f64, lp: &ClosedLoop, out: &TickOutputs) {
        for e in &out.guard_events {
            if let Some(name) = failsafe_name(e) {
                flag(&mut self.failsafes, name);
            }
        }
        self.guard_events.extend(out.guard_events.iter().cloned());
        self.other_events
            .extend(out.events.iter().filter(|e| e.source == "pilot").cloned());
        self.trace.push(sample_now(
            lp.plant(),
            &self.traj,
            self.scenario,
            lp.target(),
            lp.companion().controller(),
            t_s,
            lp.last_joint_torque_nm(),
        ));
    }
}

fn sample_now(
    plant: &Plant,
    traj: &Sequence,
    scenario: &Scenario,
    target: &AttitudeTarget,
    controller: &dyn PositionController,
    t: f64,
    joint_torque_nm: [f64; 2],
) -> TraceSample {
    let s = plant.state();
    let r = traj.sample(t);
    let pos_err = (s.pos_w_m - r.pos_w_m).norm();
    let att_err = target.att_w_flu.angle_to(&s.att_bw);
    let pitch_err = osprey::control::attitude::wrap_pi(
        euler_zxy(&s.att_bw).pitch_rad - euler_zxy(&target.att_w_flu).pitch_rad,
    );
    let (eta_d, _) = scenario.arm.reference(t);
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), r.yaw_rad);
    let ee_d = r.pos_w_m + yaw * plant.model().end_effector_b(&Vector2::from(eta_d));
    TraceSample {
        t_s: t,
        pos_w_m: s.pos_w_m,
        pos_ref_w_m: r.pos_w_m,
        pos_err_m: pos_err,
        att_err_rad: att_err,
        pitch_err_rad: pitch_err,
        ee_err_m: (plant.end_effector_w() - ee_d).norm(),
        mass_est_kg: controller.mass_estimate_kg(),
        mass_true_kg: plant.total_mass_kg(),
        thrust_norm: target.thrust_norm,
        eta_rad: [s.eta_rad.x, s.eta_rad.y],
        eta_ref_rad: eta_d,
        joint_torque_nm,
    }
}

#[allow(clippy::too_many_arguments)]
fn score(
    scenario: &Scenario,
    controller: &dyn PositionController,
    opts: &RunOptions,
    path: AttitudePath,
    seed: u64,
    trace: &[TraceSample],
    events: &[MassEvent],
    score_from: f64,
    sim_s: f64,
    wall_s: f64,
    (frames_rx, frames_dropped, setpoints_tx): (u64, u64, u64),
    failsafes: Vec<String>,
    crashed: bool,
) -> Scorecard {
    let window: Vec<&TraceSample> = trace.iter().filter(|s| s.t_s >= score_from).collect();
    let col = |f: fn(&TraceSample) -> f64| window.iter().map(|s| f(s)).collect::<Vec<f64>>();
    let pos = col(|s| s.pos_err_m);
    let w = scenario.score.pickdrop_window_s;
    let pickdrop: Vec<f64> = trace
        .iter()
        .filter(|s| events.iter().any(|e| s.t_s >= e.t_s && s.t_s < e.t_s + w))
        .map(|s| s.pos_err_m)
        .collect();
    let masses: Vec<(f64, f64, f64)> = trace
        .iter()
        .filter_map(|s| s.mass_est_kg.map(|m| (s.t_s, m, s.mass_true_kg)))
        .collect();
    let (settle, step_settle) = if masses.is_empty() {
        (None, None)
    } else {
        scorecard::settle_times(&masses, events)
    };
    let final_rel = trace.last().and_then(|s| {
        s.mass_est_kg
            .map(|m| (m - s.mass_true_kg).abs() / s.mass_true_kg)
    });
    let name = controller.name().to_string();
    let gains = if name == registry::PRIMARY {
        opts.gains.name().to_string()
    } else {
        name.clone()
    };
    Scorecard {
        scenario: scenario.name.clone(),
        controller: name,
        gains,
        attitude: path.name().to_string(),
        autopilot: "fast".into(),
        mode: Mode::Fast,
        seed,
        sim_s,
        wall_s,
        pos_rms_m: scorecard::rms(&pos),
        pos_max_m: pos.iter().copied().fold(0.0, f64::max),
        pos_rms_pickdrop_m: (!events.is_empty()).then(|| scorecard::rms(&pickdrop)),
        att_rms_rad: scorecard::rms(&col(|s| s.att_err_rad)),
        pitch_arm_rms_rad: scorecard::rms(&col(|s| s.pitch_err_rad)),
        ee_rms_m: scorecard::rms(&col(|s| s.ee_err_m)),
        mass_final_rel_err: final_rel,
        mass_settle_s: settle,
        mass_step_settle_s: step_settle,
        touchdown_m_s: scorecard::touchdown_speed(
            &trace
                .iter()
                .map(|s| (s.t_s, s.pos_w_m.z))
                .collect::<Vec<_>>(),
        ),
        latency_p50_us: None,
        latency_p99_us: None,
        mocap_age_p50_ms: None,
        mocap_age_p99_ms: None,
        queue_delay_p99_us: None,
        frames_rx,
        frames_dropped,
        setpoints_tx,
        failsafes,
        crashed,
        baselines: None,
    }
}

/// Fly the chosen controller and, with `compare`, every other registered controller (the
/// baselines) on the same scenario and seed, in parallel threads; the baselines' cards go
/// into `baselines`.
pub fn run_compare(
    scenario: &Scenario,
    cfg: &Config,
    primary: &str,
    compare: bool,
    opts: &RunOptions,
) -> Result<(Flight, Vec<Flight>), FastError> {
    let mut names = vec![primary.to_string()];
    if compare {
        names.extend(
            registry::controllers()
                .into_iter()
                .map(|(n, _)| n.to_string())
                .filter(|n| n != primary),
        );
    }
    // Build every controller first so a bad name fails before any flight.
    let mut built = Vec::new();
    for n in &names {
        built.push(registry::build(n, cfg)?);
    }
    let results: Vec<Result<Flight, FastError>> = std::thread::scope(|sc| {
        let handles: Vec<_> = built
            .into_iter()
            .map(|c| sc.spawn(move || run(scenario, cfg, c, opts)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(FastError::Setup {
                        scenario: scenario.name.clone(),
                        message: "a flight thread panicked".into(),
                    })
                })
            })
            .collect()
    });
    let mut flights = Vec::new();
    for r in results {
        flights.push(r?);
    }
    let mut it = flights.into_iter();
    let Some(mut main) = it.next() else {
        return Err(FastError::Setup {
            scenario: scenario.name.clone(),
            message: "no controller".into(),
        });
    };
    let others: Vec<Flight> = it.collect();
    if compare {
        main.card.baselines = Some(
            others
                .iter()
                .map(|f| (f.card.controller.clone(), f.card.clone()))
                .collect(),
        );
    }
    Ok((main, others))
}

#[cfg(test)]
mod tests;
