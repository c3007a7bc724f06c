//! Missions from TOML (`hw/missions/*.toml`) and the pure mission state machine.
//!
//! ```text
//! Preflight ─▶ Engage (mode + arm) ─▶ Flying (take-off, then the trajectory legs, arm tasks
//! on their times) ─▶ Landing (MAVLink LAND) ─▶ Done (disarmed)
//! ```
//!
//! [`Mission::step`] is called once per control tick with the time and what the vehicle
//! reports; it returns the reference for [`super::tick::Companion::tick`], the arm goal and
//! the one action the shell must perform this tick (engage, arm, land, disarm). Like the
//! tick it reads no clock and touches no device: the shell (`runtime::run`) does the
//! blocking MAVLink exchanges it asks for and reports back through [`MissionContext`].
//!
//! Arm tasks (`[[arm]]`, times from the take-off start): `joints` (explicit η1, η2),
//! `reach` (the end effector to a Motive rigid body — `mocap.target_body` — expressed in the
//! body frame, through the arm's inverse kinematics, or — with `arm.policy_onnx` — the DDPG
//! policy behind [`ArmGoalSource`], asked on every tick until the next task), `pick` (close
//! on the object: hold the reach pose, logged), `carry` (the carry pose: the arm folded under the body), `drop` (release, logged), `stow`.
//!
//! Trajectory legs (`[[trajectory]]`) start where the previous one ends: `hover`
//! (`duration_s`), `lemniscate` (centred on the previous end point; choose `duration_s` as
//! the ramp plus whole periods so it ends where it began, at rest), `minsnap` (waypoints
//! relative to the previous end point, the first being `[0, 0, 0]`).

use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::arm::kinematics::{ArmGeometry, ElbowBranch};
use crate::arm::observation::Observation;
use crate::arm::shield::Fallback;
use crate::config::Config;
use crate::control::position::PositionSetpoint;
use crate::log::Level;
use crate::log::record::BodyPose;
use crate::time::Stamp;
use crate::traj::{Hover, Lemniscate, MinSnap, Reference, Sequence, Takeoff, Trajectory};

use super::guards::policy::PolicyOutcome;
use super::tick::STOW_RAD;

/// The carry pose: the arm folded under the body (η1 hanging, elbow bent forward).
pub const CARRY_RAD: [f64; 2] = [3.0 * std::f64::consts::FRAC_PI_2 + 0.3, 1.2];

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub preflight: PreflightSpec,
    pub takeoff: TakeoffSpec,
    #[serde(default)]
    pub trajectory: Vec<LegSpec>,
    #[serde(default)]
    pub arm: Vec<ArmTask>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreflightSpec {
    /// The arm must answer on its bus (ping, model, no hardware error).
    pub require_arm: bool,
    /// Lowest vehicle-body frame rate accepted from Motive, Hz.
    pub min_mocap_rate_hz: f64,
    /// How long to measure it, s.
    pub mocap_window_s: f64,
}

impl Default for PreflightSpec {
    fn default() -> Self {
        Self {
            require_arm: true,
            min_mocap_rate_hz: 100.0,
            mocap_window_s: 1.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeoffSpec {
    /// Height above the take-off point, m.
    pub height_m: f64,
    pub duration_s: f64,
    #[serde(default)]
    pub yaw_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum LegSpec {
    Hover {
        duration_s: f64,
    },
    Lemniscate {
        half_x_m: f64,
        half_y_m: f64,
        period_s: f64,
        #[serde(default)]
        ramp_s: f64,
        duration_s: f64,
    },
    Minsnap {
        waypoints: Vec<[f64; 3]>,
        segment_s: Vec<f64>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    Joints,
    Reach,
    Pick,
    Carry,
    Drop,
    Stow,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmTask {
    /// Seconds from the take-off start.
    pub t_s: f64,
    pub task: TaskKind,
    /// `joints`: η1, η2.
    #[serde(default)]
    pub goal_rad: Option<[f64; 2]>,
    /// `reach`: an offset from the target body's origin, in the target's frame, m.
    #[serde(default)]
    pub offset_m: [f64; 3],
}

#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error("cannot read mission {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("mission {path}: {message}")]
    Parse { path: String, message: String },
    #[error("mission {name}: {message}")]
    Invalid { name: String, message: String },
}

impl MissionFile {
    pub fn load(path: &Path) -> Result<Self, MissionError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| MissionError::Read {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, &p)
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, MissionError> {
        let m: MissionFile = toml::from_str(text).map_err(|e| MissionError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        m.validate()?;
        Ok(m)
    }

    fn invalid(&self, message: impl Into<String>) -> MissionError {
        MissionError::Invalid {
            name: self.name.clone(),
            message: message.into(),
        }
    }

    pub fn validate(&self) -> Result<(), MissionError> {
        let t = &self.takeoff;
        if !(t.height_m > 0.1 && t.height_m <= 3.0) {
            return Err(self.invalid(format!(
                "takeoff.height_m = {} must be in (0.1, 3] m",
                t.height_m
            )));
        }
        if !(t.duration_s >= 1.0 && t.duration_s <= 60.0) {
            return Err(self.invalid(format!(
                "takeoff.duration_s = {} must be in [1, 60] s",
                t.duration_s
            )));
        }
        let mut last = f64::NEG_INFINITY;
        for (i, a) in self.arm.iter().enumerate() {
            if !(a.t_s.is_finite() && a.t_s >= 0.0 && a.t_s >= last) {
                return Err(self.invalid(format!(
                    "arm[{i}].t_s = {} must be ≥ 0 and not before the previous task",
                    a.t_s
                )));
            }
            last = a.t_s;
            if a.task == TaskKind::Joints && a.goal_rad.is_none() {
                return Err(self.invalid(format!("arm[{i}]: task `joints` needs goal_rad")));
            }
        }
        // Building the trajectory from a nominal start checks every leg.
        self.trajectory(Vector3::zeros()).map(|_| ())
    }

    /// The whole reference from the take-off point `start`: take-off, then the legs.
    /// Returns it with its end time.
    pub fn trajectory(&self, start: Vector3<f64>) -> Result<(Sequence, f64), MissionError> {
        let bad = |i: usize, e: crate::traj::TrajError| self.invalid(format!("leg {i}: {e}"));
        let yaw = self.takeoff.yaw_rad;
        let top = start + Vector3::new(0.0, 0.0, self.takeoff.height_m);
        let takeoff =
            Takeoff::between(start, top, self.takeoff.duration_s, yaw).map_err(|e| bad(0, e))?;
        let mut legs = vec![(0.0, Reference::Takeoff(takeoff))];
        let mut t = self.takeoff.duration_s;
        let mut at = top;
        for (i, leg) in self.trajectory.iter().enumerate() {
            let n = i + 1;
            let (r, d) = match leg {
                LegSpec::Hover { duration_s } => (
                    Reference::Hover(Hover::new(at, yaw).map_err(|e| bad(n, e))?),
                    *duration_s,
                ),
                LegSpec::Lemniscate {
                    half_x_m,
                    half_y_m,
                    period_s,
                    ramp_s,
                    duration_s,
                } => (
                    // A leg ends at rest (the ramp mirrored), so the next leg or the
                    // landing starts without a velocity step.
                    Reference::Lemniscate(
                        Lemniscate::new(at, *half_x_m, *half_y_m, *period_s, *ramp_s, yaw)
                            .and_then(|l| l.stopping_at(*duration_s))
                            .map_err(|e| bad(n, e))?,
                    ),
                    *duration_s,
                ),
                LegSpec::Minsnap {
                    waypoints,
                    segment_s,
                } => {
                    let pts: Vec<Vector3<f64>> =
                        waypoints.iter().map(|w| at + Vector3::from(*w)).collect();
                    let ms = MinSnap::new(&pts, segment_s, yaw).map_err(|e| bad(n, e))?;
                    let d = ms.total_s();
                    (Reference::MinSnap(ms), d)
                }
            };
            if !(d.is_finite() && d > 0.0) {
                return Err(self.invalid(format!("leg {n}: duration {d} s must be > 0")));
            }
            at = r.sample(d).pos_w_m;
            legs.push((t, r));
            t += d;
        }
        let seq = Sequence::new(legs).map_err(|e| bad(0, e))?;
        Ok((seq, t))
    }
}

/// The vehicle's and the arm's measured state, for closed-loop goal sources.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSense {
    /// θ (paper eq. 1, z-x-y Euler angles) of the estimate, rad.
    pub pitch_rad: f64,
    /// Body y rate of the estimate, rad/s.
    pub pitch_rate_rad_s: f64,
    pub present_rad: [f64; 2],
    pub present_vel_rad_s: [f64; 2],
}

/// What the policy did this tick (for the tick's policy guard and the `/policy` log).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyRun {
    pub outcome: PolicyOutcome,
    /// The observation it was given (`None` when none could be built).
    pub obs: Option<Observation>,
    /// Set when the shield held the pose instead of following the policy.
    pub fallback: Option<Fallback>,
}

/// One tick of a closed-loop goal source.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackStep {
    /// The goal to send (finite, within the limits), or `None`: keep the last one.
    pub goal_rad: Option<[f64; 2]>,
    pub policy: Option<PolicyRun>,
}

/// Where arm goals come from for `reach`: the IK ([`IkGoals`], one goal when the task
/// starts) or the DDPG policy (`super::policy_goals::PolicyGoals`, closed-loop: asked on
/// every tick while the reach lasts).
pub trait ArmGoalSource: Send {
    /// Joint goals that put the end effector at `target_b_m` (body FLU, from the shoulder).
    fn goal(&mut self, target_b_m: &Vector3<f64>) -> Option<[f64; 2]>;

    /// Asked every tick (through [`ArmGoalSource::track`]) instead of once.
    fn closed_loop(&self) -> bool {
        false
    }

    /// One tick of a reach towards `target_b_m` (body FLU, vehicle origin) from `arm`.
    fn track(&mut self, _now: Stamp, _target_b_m: &Vector3<f64>, _arm: &ArmSense) -> TrackStep {
        TrackStep {
            goal_rad: None,
            policy: None,
        }
    }

    /// Stop trusting the source for the rest of the flight (the policy guard latched).
    fn bench(&mut self) {}
}

/// The arm's inverse kinematics as the goal source (elbow-down branch).
#[derive(Debug, Clone)]
pub struct IkGoals {
    pub geometry: ArmGeometry,
    pub shoulder_b_m: Vector3<f64>,
}

impl ArmGoalSource for IkGoals {
    fn goal(&mut self, target_b_m: &Vector3<f64>) -> Option<[f64; 2]> {
        let rel = target_b_m - self.shoulder_b_m;
        self.geometry
            .inverse(rel.x, rel.z, ElbowBranch::Positive)
            .ok()
            .map(|q| q.to_array())
    }
}

/// Where the mission is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the first vehicle estimate (the take-off point).
    Preflight,
    /// Streaming the hold setpoint; the shell switches the mode and arms.
    Engage,
    Flying,
    Landing,
    Done,
}

/// What the shell must do this tick (at most one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionAction {
    None,
    /// Switch to the companion's mode (OFFBOARD / GUIDED_NOGPS) and arm.
    EngageAndArm,
    /// Command LAND.
    Land,
    Disarm,
}

/// What the vehicle reports to the mission this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionContext {
    /// The vehicle's estimated position, once there is one.
    pub pos_w_m: Option<Vector3<f64>>,
    /// Body FLU → world.
    pub att_w_flu: Option<UnitQuaternion<f64>>,
    pub target: Option<BodyPose>,
    /// The autopilot is armed and in the companion's mode.
    pub engaged: bool,
    pub armed: bool,
    /// The operator asked to stop (Ctrl-C / SIGTERM): land now.
    pub stop_requested: bool,
    /// A guard has latched LAND.
    pub guard_landing: bool,
    /// Pitch and joints, for a closed-loop `reach` (the DDPG policy).
    pub arm: Option<ArmSense>,
    /// The autopilot refused LAND: the companion flies the descent itself (the reference
    /// then sinks from where the descent began at `guards.stale_descent_m_s` to just below
    /// the take-off point, and the mission disarms on the ground as after a LAND).
    pub companion_descent: bool,
    /// Age of `pos_w_m` (now − the newest mocap sample in it), s; `f64::INFINITY` if unknown.
    pub pos_age_s: f64,
    /// No autopilot heartbeat for `guards.heartbeat_timeout_ms`: after an operator stop the
    /// mission then ends at once (nobody will confirm a disarm).
    pub autopilot_silent: bool,
}

/// How a flight the operator stopped ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopOutcome {
    /// Landed and disarmed within `guards.shutdown_disarm_wait_s`.
    Disarmed,
    /// Left to the autopilot's own failsafes: still armed when the wait ran out, or the
    /// autopilot went silent. The text says which, for the operator.
    Abandoned(String),
}

/// One tick of the mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionOutput {
    pub phase: Phase,
    pub reference: PositionSetpoint,
    pub arm_goal_rad: Option<[f64; 2]>,
    /// Between a `pick` task and the next `drop`.
    pub payload_held: bool,
    pub action: MissionAction,
    /// Osprey has the vehicle (for the pilot-override rule in the tick).
    pub engaged: bool,
    /// Phase changes and arm tasks, for the log.
    pub events: Vec<(Level, String)>,
    /// The policy's step, on the ticks it ran (a closed-loop `reach`).
    pub policy: Option<PolicyRun>,
}

/// The mission state machine.
pub struct Mission {
    file: MissionFile,
    phase: Phase,
    traj: Option<(Sequence, f64)>,
    t0: Option<Stamp>,
    start: Vector3<f64>,
    next_task: usize,
    arm_goal: Option<[f64; 2]>,
    /// Between a `pick` task and the next `drop` (for the log's 3-D scene).
    payload_held: bool,
    goals: Box<dyn ArmGoalSource>,
    /// The offset of the `reach` under way with a closed-loop source.
    reach: Option<[f64; 3]>,
    engage_asked: bool,
    land_asked: bool,
    disarm_asked: bool,
    /// When the last disarm was asked, and how many times in all.
    disarm_asked_at: Option<Stamp>,
    disarm_asks: u32,
    landed_since: Option<Stamp>,
    engage_from: Option<Stamp>,
    engage_asked_at: Option<Stamp>,
    engage_failed: bool,
    /// Where and when the companion-driven descent began.
    descent_from: Option<(Stamp, Vector3<f64>)>,
    descent_m_s: f64,
    /// The last fresh height, and when: a blind companion-driven descent (mocap lost too)
    /// disarms once the vehicle must be down.
    descent_seen: Option<(Stamp, f64)>,
    /// When the operator asked to stop.
    stop_at: Option<Stamp>,
    shutdown_wait_s: f64,
    stop_outcome: Option<StopOutcome>,
}

/// A position older than this is not used to see the ground, s (`guards.mocap_stale_ms`).
const FRESH_S: f64 = 0.1;
/// A blind companion-driven descent disarms this long after the last fresh height says the
/// vehicle reached the ground at the descent rate, s: at 0.3 m/s, 0.6 m of margin for a
/// descent slower than commanded (the open-loop level descent has no height feedback).
pub const BLIND_TOUCHDOWN_MARGIN_S: f64 = 2.0;

/// How far below the take-off point the companion-driven descent aims, m: the vehicle is
/// pressed onto the ground (thrust below its weight) rather than hovering just above it.
const DESCENT_BELOW_M: f64 = 0.1;

impl std::fmt::Debug for Mission {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mission")
            .field("name", &self.file.name)
            .field("phase", &self.phase)
            .finish_non_exhaustive()
    }
}

/// Setpoints stream this long (the hold at the take-off point) before the mission asks to
/// engage: PX4 accepts OFFBOARD only with a stream already running.
const ENGAGE_STREAM_S: f64 = 0.5;

/// Longest wait for the autopilot to be armed in the companion's mode after asking. The
/// exchange (mode, then arm, each with ACK retries) takes well under a second; an autopilot
/// that refuses the mode or the arming (a failing pre-flight check, a denied mode) would
/// otherwise leave the mission streaming a hold on the ground for ever. After this the
/// mission aborts: disarmed it ends, armed it lands and disarms.
pub const ENGAGE_TIMEOUT_S: f64 = 5.0;

/// Height above the take-off point under which a landing vehicle counts as down.
const DOWN_M: f64 = 0.08;
/// …for this long before disarming.
const DOWN_FOR_S: f64 = 1.0;
/// A disarm the autopilot refused (both firmwares refuse one until their land detector says
/// landed: PX4 SITL refused the first ask 1 s after the touchdown and would take one from
/// ≈ 1.4 s) is asked again this often, s…
pub const DISARM_RETRY_S: f64 = 1.0;
/// …at most this many times in all (the autopilot's own auto-disarm covers the rest: PX4
/// `COM_DISARM_LAND`, ArduPilot's LAND).
pub const DISARM_ASKS_MAX: u32 = 5;

impl Mission {
    pub fn new(file: MissionFile, cfg: &Config, goals: Option<Box<dyn ArmGoalSource>>) -> Self {
        let goals = goals.unwrap_or_else(|| {
            Box::new(IkGoals {
                geometry: ArmGeometry::from_vehicle(&cfg.vehicle),
                shoulder_b_m: Vector3::from(cfg.vehicle.arm_mount_b_m),
            })
        });
        Self {
            file,
            phase: Phase::Preflight,
            traj: None,
            t0: None,
            start: Vector3::zeros(),
            next_task: 0,
            arm_goal: None,
            payload_held: false,
            goals,
            reach: None,
            engage_asked: false,
            land_asked: false,
            disarm_asked: false,
            disarm_asked_at: None,
            disarm_asks: 0,
            landed_since: None,
            engage_from: None,
            engage_asked_at: None,
            engage_failed: false,
            descent_from: None,
            descent_m_s: cfg.guards.stale_descent_m_s.max(0.05),
            descent_seen: None,
            stop_at: None,
            shutdown_wait_s: cfg.guards.shutdown_disarm_wait_s.max(0.0),
            stop_outcome: None,
        }
    }

    pub fn file(&self) -> &MissionFile {
        &self.file
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The mission's time since the take-off started, s.
    /// A disarm may be asked: never asked yet, or the last ask was refused (still armed
    /// [`DISARM_RETRY_S`] later) and fewer than [`DISARM_ASKS_MAX`] were made.
    fn may_ask_disarm(&self, now: Stamp, armed: bool) -> bool {
        match self.disarm_asked_at {
            None => true,
            Some(at) => {
                armed && self.disarm_asks < DISARM_ASKS_MAX && now.secs_since(at) >= DISARM_RETRY_S
            }
        }
    }

    fn ask_disarm(&mut self, now: Stamp) {
        self.disarm_asked = true;
        self.disarm_asked_at = Some(now);
        self.disarm_asks += 1;
    }

    pub fn elapsed_s(&self, now: Stamp) -> Option<f64> {
        self.t0.map(|t0| now.secs_since(t0))
    }

    /// The autopilot did not engage within [`ENGAGE_TIMEOUT_S`]: the mission was aborted.
    pub fn engage_failed(&self) -> bool {
        self.engage_failed
    }

    /// After an operator stop, once the mission is done: how it ended.
    pub fn stop_outcome(&self) -> Option<&StopOutcome> {
        self.stop_outcome.as_ref()
    }

    /// The policy guard latched: the goal source is not asked again this flight.
    pub fn bench_goal_source(&mut self) {
        self.goals.bench();
    }

    pub fn step(&mut self, now: Stamp, ctx: &MissionContext) -> MissionOutput {
        let mut events = Vec::new();
        let mut policy = None;
        let mut action = MissionAction::None;
        let yaw = self.file.takeoff.yaw_rad;
        let hold = |p: Vector3<f64>| PositionSetpoint::hold(p, yaw);

        if (ctx.stop_requested || ctx.guard_landing)
            && matches!(self.phase, Phase::Engage | Phase::Flying)
        {
            let why = if ctx.stop_requested {
                "operator stop: landing"
            } else {
                "guard latched LAND"
            };
            events.push((Level::Warning, why.to_string()));
            self.phase = if ctx.armed {
                Phase::Landing
            } else {
                Phase::Done
            };
        }
        if ctx.stop_requested && self.phase == Phase::Preflight {
            self.phase = Phase::Done;
        }
        if ctx.stop_requested && self.stop_at.is_none() {
            self.stop_at = Some(now);
        }
        // An operator stop is bounded: land, wait for the disarm so long, then hand the
        // vehicle to the autopilot's failsafes rather than hang on (its LAND may never
        // complete on a corrupted estimate, and a silent autopilot will never say).
        // (LAND is always asked first: a link that lost its heartbeats may still carry it.)
        if let (Some(at), Phase::Landing, true) = (self.stop_at, self.phase, self.land_asked) {
            let waited = now.secs_since(at);
            let why = if ctx.autopilot_silent {
                Some(format!(
                    "the autopilot is silent ({waited:.1} s after the stop): left to its \
                     own failsafes"
                ))
            } else if waited >= self.shutdown_wait_s && ctx.armed {
                Some(format!(
                    "still armed {waited:.1} s after the stop \
                     (guards.shutdown_disarm_wait_s = {} s): left to the autopilot's own \
                     failsafes",
                    self.shutdown_wait_s
                ))
            } else {
                None
            };
            if let Some(why) = why {
                events.push((Level::Error, format!("operator stop: {why}")));
                self.stop_outcome = Some(StopOutcome::Abandoned(why));
                self.phase = Phase::Done;
            }
        }

        match self.phase {
            Phase::Preflight => {
                if let Some(p) = ctx.pos_w_m {
                    self.start = p;
                    match self.file.trajectory(p) {
                        Ok(t) => {
                            self.traj = Some(t);
                            self.phase = Phase::Engage;
                            events.push((
                                Level::Info,
                                format!(
                                    "take-off point ({:.2}, {:.2}, {:.2}); engaging",
                                    p.x, p.y, p.z
                                ),
                            ));
                        }
                        Err(e) => {
                            events.push((Level::Error, e.to_string()));
                            self.phase = Phase::Done;
                        }
                    }
                }
            }
            Phase::Engage => {
                let streamed = self.engage_from.get_or_insert(now);
                let streamed_s = now.secs_since(*streamed);
                if ctx.engaged && ctx.armed {
                    self.phase = Phase::Flying;
                    self.t0 = Some(now);
                    events.push((
                        Level::Info,
                        "armed in the companion's mode: take-off".into(),
                    ));
                } else if !self.engage_asked && streamed_s >= ENGAGE_STREAM_S {
                    self.engage_asked = true;
                    self.engage_asked_at = Some(now);
                    action = MissionAction::EngageAndArm;
                } else if let Some(asked) = self.engage_asked_at {
                    if now.secs_since(asked) >= ENGAGE_TIMEOUT_S {
                        self.engage_failed = true;
                        events.push((
                            Level::Error,
                            format!(
                                "the autopilot did not engage (mode {}, armed {}) within \
                                 {ENGAGE_TIMEOUT_S} s: mission aborted",
                                if ctx.engaged { "ours" } else { "not ours" },
                                ctx.armed
                            ),
                        ));
                        if ctx.armed {
                            self.phase = Phase::Landing;
                        } else {
                            self.phase = Phase::Done;
                        }
                    }
                }
            }
            Phase::Flying => {
                let t = self.elapsed_s(now).unwrap_or(0.0);
                let end = self.traj.as_ref().map_or(0.0, |(_, e)| *e);
                self.run_arm_tasks(t, ctx, &mut events);
                if let Some(offset) = self.reach {
                    policy = self.track_reach(now, offset, ctx);
                }
                if t >= end {
                    self.phase = Phase::Landing;
                    events.push((Level::Info, "mission complete: landing".into()));
                }
            }
            Phase::Landing | Phase::Done => {}
        }

        let fresh = ctx.pos_w_m.filter(|_| ctx.pos_age_s <= FRESH_S);
        if let Some(p) = fresh {
            self.descent_seen = Some((now, p.z));
        }
        if self.phase == Phase::Landing {
            if !self.land_asked {
                self.land_asked = true;
                action = MissionAction::Land;
            } else if let (None, true, Some((seen, z)), true) = (
                fresh,
                ctx.companion_descent,
                self.descent_seen,
                self.may_ask_disarm(now, ctx.armed),
            ) {
                // Flying the descent blind: no height to see the ground by. Down by now at
                // the descent rate, with a margin: disarm.
                let due = (z - self.start.z).max(0.0) / self.descent_m_s + BLIND_TOUCHDOWN_MARGIN_S;
                if now.secs_since(seen) >= due {
                    let first = !self.disarm_asked;
                    self.ask_disarm(now);
                    action = MissionAction::Disarm;
                    if first {
                        events.push((
                            Level::Warning,
                            format!(
                                "blind descent: {:.2} m at {:.2} m/s was down {BLIND_TOUCHDOWN_MARGIN_S} s \
                                 ago: disarming",
                                z - self.start.z,
                                self.descent_m_s
                            ),
                        ));
                    }
                }
            } else if let Some(p) = fresh.or(ctx.pos_w_m.filter(|_| !ctx.companion_descent)) {
                if p.z - self.start.z < DOWN_M {
                    let since = *self.landed_since.get_or_insert(now);
                    if now.secs_since(since) >= DOWN_FOR_S && self.may_ask_disarm(now, ctx.armed) {
                        self.ask_disarm(now);
                        action = MissionAction::Disarm;
                    }
                } else {
                    self.landed_since = None;
                }
            }
            // Disarmed after our LAND — by our request, or by the autopilot's land detector
            // (which also covers a landing without mocap, when our height is not known).
            if (self.disarm_asked || (self.land_asked && action != MissionAction::Land))
                && !ctx.armed
            {
                self.phase = Phase::Done;
                events.push((Level::Info, "disarmed: mission done".into()));
                if self.stop_at.is_some() {
                    self.stop_outcome = Some(StopOutcome::Disarmed);
                }
            }
        }

        let reference = match (&self.traj, self.phase) {
            (Some((seq, _)), Phase::Flying) => {
                seq.sample(self.elapsed_s(now).unwrap_or(0.0)).setpoint()
            }
            (_, Phase::Landing) if ctx.companion_descent => {
                let (t0, p0) = *self
                    .descent_from
                    .get_or_insert((now, ctx.pos_w_m.unwrap_or(self.start)));
                let floor = self.start.z - DESCENT_BELOW_M;
                let z = p0.z - self.descent_m_s * now.secs_since(t0).max(0.0);
                let mut sp = hold(Vector3::new(p0.x, p0.y, z.max(floor)));
                if z > floor {
                    sp.vel_w_m_s.z = -self.descent_m_s;
                }
                sp
            }
            _ => hold(self.start),
        };
        MissionOutput {
            phase: self.phase,
            reference,
            arm_goal_rad: self.arm_goal,
            payload_held: self.payload_held,
            action,
            engaged: matches!(self.phase, Phase::Flying),
            events,
            policy,
        }
    }

    fn run_arm_tasks(&mut self, t: f64, ctx: &MissionContext, events: &mut Vec<(Level, String)>) {
        while let Some(task) = self.file.arm.get(self.next_task).cloned() {
            let task = &task;
            if task.t_s > t {
                break;
            }
            self.next_task += 1;
            self.reach = None;
            match task.task {
                TaskKind::Pick => self.payload_held = true,
                TaskKind::Drop => self.payload_held = false,
                _ => {}
            }
            if task.task == TaskKind::Reach && self.goals.closed_loop() {
                self.reach = Some(task.offset_m);
                events.push((
                    Level::Info,
                    format!("arm Reach at {t:.2} s: the policy drives the arm"),
                ));
                continue;
            }
            let goal = match task.task {
                TaskKind::Joints => task.goal_rad,
                TaskKind::Stow => Some(STOW_RAD),
                TaskKind::Carry => Some(CARRY_RAD),
                TaskKind::Reach => self.reach_goal(task, ctx),
                // Pick and drop keep the pose; the gripper (or the payload's magnet) acts here.
                TaskKind::Pick | TaskKind::Drop => self.arm_goal,
            };
            match goal {
                Some(g) => {
                    self.arm_goal = Some(g);
                    events.push((
                        Level::Info,
                        format!(
                            "arm {:?} at {t:.2} s: goal ({:.3}, {:.3}) rad",
                            task.task, g[0], g[1]
                        ),
                    ));
                }
                None => events.push((
                    Level::Warning,
                    format!(
                        "arm {:?} at {t:.2} s: no goal (target not seen or out of reach); holding",
                        task.task
                    ),
                )),
            }
        }
    }

    /// The target body's point (plus `offset_m` in its frame) in the vehicle's body frame.
    fn target_b(offset_m: [f64; 3], ctx: &MissionContext) -> Option<Vector3<f64>> {
        let target = ctx.target.filter(|t| t.tracked)?;
        let (p, q) = (ctx.pos_w_m?, ctx.att_w_flu?);
        let point_w = target.pos_w_m + target.att_w_b * Vector3::from(offset_m);
        Some(q.inverse() * (point_w - p))
    }

    /// The target through the (one-shot) goal source.
    fn reach_goal(&mut self, task: &ArmTask, ctx: &MissionContext) -> Option<[f64; 2]> {
        let point_b = Self::target_b(task.offset_m, ctx)?;
        self.goals.goal(&point_b)
    }

    /// One tick of a closed-loop reach. Without a tracked target, a position or the arm's
    /// state there is no observation: the arm keeps its last goal and the policy is not run.
    fn track_reach(
        &mut self,
        now: Stamp,
        offset_m: [f64; 3],
        ctx: &MissionContext,
    ) -> Option<PolicyRun> {
        let point_b = Self::target_b(offset_m, ctx)?;
        let arm = ctx.arm?;
        let step = self.goals.track(now, &point_b, &arm);
        if let Some(g) = step.goal_rad {
            self.arm_goal = Some(g);
        }
        step.policy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
name = "t"
[takeoff]
height_m = 1.0
duration_s = 4.0
[[trajectory]]
kind = "hover"
duration_s = 2.0
[[trajectory]]
kind = "minsnap"
waypoints = [[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0]]
segment_s = [2.0, 2.0]
[[arm]]
t_s = 5.0
task = "joints"
goal_rad = [4.9, 0.3]
[[arm]]
t_s = 6.0
task = "reach"
[[arm]]
t_s = 7.0
task = "stow"
"#;

    fn ctx(z: f64) -> MissionContext {
        MissionContext {
            pos_w_m: Some(Vector3::new(0.0, 0.0, z)),
            att_w_flu: Some(UnitQuaternion::identity()),
            target: None,
            engaged: false,
            armed: false,
            stop_requested: false,
            guard_landing: false,
            companion_descent: false,
            pos_age_s: 0.0,
            arm: None,
            autopilot_silent: false,
        }
    }

    fn at(s: f64) -> Stamp {
        Stamp::from_secs_f64(s)
    }

    #[test]
    fn given_a_mission_file_then_it_flies_preflight_engage_takeoff_legs_land_disarm() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let (_, end) = f.trajectory(Vector3::zeros()).unwrap();
        assert!((end - 10.0).abs() < 1e-12);
        let mut m = Mission::new(f, &Config::default(), None);
        assert_eq!(m.step(at(0.0), &ctx(0.0)).phase, Phase::Engage);
        assert_eq!(m.step(at(0.1), &ctx(0.0)).action, MissionAction::None);
        let out = m.step(at(0.6), &ctx(0.0));
        assert_eq!(out.action, MissionAction::EngageAndArm);
        assert!(!out.engaged);
        let mut c = ctx(0.0);
        c.engaged = true;
        c.armed = true;
        let out = m.step(at(1.0), &c);
        assert_eq!(out.phase, Phase::Flying);
        // Mid take-off the reference climbs; after it, the minsnap leg moves in x.
        let mid = m.step(at(3.0), &c).reference.pos_w_m.z;
        assert!(mid > 0.1 && mid < 0.9, "{mid}");
        let out = m.step(at(6.05), &c);
        assert_eq!(out.arm_goal_rad, Some([4.9, 0.3]));
        // `reach` without a seen target holds the last goal, with a warning.
        let out = m.step(at(7.05), &c);
        assert!(out.events.iter().any(|(l, _)| *l == Level::Warning));
        assert_eq!(out.arm_goal_rad, Some([4.9, 0.3]));
        assert_eq!(m.step(at(8.05), &c).arm_goal_rad, Some(STOW_RAD));
        let x = m.step(at(9.0), &c).reference.pos_w_m.x;
        assert!(x > 0.1, "{x}");
        let out = m.step(at(11.1), &c);
        assert_eq!(out.phase, Phase::Landing);
        assert_eq!(out.action, MissionAction::Land);
        // Still high: no disarm. Down for a second: disarm once.
        let mut high = ctx(0.5);
        high.armed = true;
        assert_eq!(m.step(at(11.2), &high).action, MissionAction::None);
        let mut down = ctx(0.02);
        down.armed = true;
        assert_eq!(m.step(at(12.0), &down).action, MissionAction::None);
        assert_eq!(m.step(at(13.1), &down).action, MissionAction::Disarm);
        down.armed = false;
        assert_eq!(m.step(at(13.2), &down).phase, Phase::Done);
    }

    #[test]
    fn given_a_refused_disarm_then_it_is_asked_again_each_second_at_most_five_times() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, &Config::default(), None);
        m.step(at(0.0), &ctx(0.0));
        m.step(at(0.6), &ctx(0.0));
        let mut c = ctx(0.0);
        c.engaged = true;
        c.armed = true;
        m.step(at(1.0), &c);
        assert_eq!(m.step(at(11.1), &c).action, MissionAction::Land);
        let mut down = ctx(0.02);
        down.armed = true;
        m.step(at(12.0), &down);
        // Asked at 13.1 s; still armed (refused): again from 14.1 s, every second, five in all.
        let asks: Vec<f64> = (0..200)
            .map(|i| 13.0 + 0.05 * f64::from(i))
            .filter(|&t| m.step(at(t), &down).action == MissionAction::Disarm)
            .collect();
        assert_eq!(asks.len(), DISARM_ASKS_MAX as usize, "{asks:?}");
        for w in asks.windows(2) {
            assert!((w[1] - w[0] - DISARM_RETRY_S).abs() < 0.051, "{asks:?}");
        }
        // Once the autopilot disarms, done, and nothing more is asked.
        down.armed = false;
        let out = m.step(at(30.0), &down);
        assert_eq!(out.phase, Phase::Done);
        assert_eq!(out.action, MissionAction::None);
    }

    #[test]
    fn given_an_autopilot_that_never_engages_then_after_the_timeout_the_mission_aborts() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, &Config::default(), None);
        m.step(at(0.0), &ctx(0.0));
        m.step(at(0.1), &ctx(0.0));
        assert_eq!(
            m.step(at(0.6), &ctx(0.0)).action,
            MissionAction::EngageAndArm
        );
        // Refused: never engaged, never armed. Still waiting just before the timeout…
        let t_abort = 0.6 + ENGAGE_TIMEOUT_S;
        let out = m.step(at(t_abort - 0.01), &ctx(0.0));
        assert_eq!(out.phase, Phase::Engage);
        assert!(!m.engage_failed());
        // …then it gives up, on the ground and disarmed: done, with an error event.
        let out = m.step(at(t_abort), &ctx(0.0));
        assert_eq!(out.phase, Phase::Done);
        assert!(m.engage_failed());
        assert!(
            out.events
                .iter()
                .any(|(l, t)| *l == Level::Error && t.contains("aborted"))
        );
        assert_eq!(out.action, MissionAction::None);

        // Armed but the mode refused: it lands (and then disarms) instead.
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, &Config::default(), None);
        m.step(at(0.0), &ctx(0.0));
        m.step(at(0.1), &ctx(0.0));
        m.step(at(0.6), &ctx(0.0));
        let mut armed = ctx(0.0);
        armed.armed = true;
        let out = m.step(at(t_abort), &armed);
        assert_eq!(out.phase, Phase::Landing);
        assert_eq!(out.action, MissionAction::Land);
    }

    #[test]
    fn given_a_target_body_ahead_when_reach_runs_then_the_ik_goal_puts_the_hand_there() {
        let cfg = Config::default();
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, &cfg, None);
        let geo = ArmGeometry::from_vehicle(&cfg.vehicle);
        let shoulder = Vector3::from(cfg.vehicle.arm_mount_b_m);
        // A point the arm can reach: the forward kinematics of a known pose, in the world.
        let q = crate::arm::kinematics::JointAngles::new(4.9, 0.6);
        let ee = geo.forward(q).ee_xz_m;
        let vehicle = Vector3::new(1.0, 2.0, 1.0);
        let target = BodyPose {
            stamp: at(0.0),
            pos_w_m: vehicle + shoulder + Vector3::new(ee[0], 0.0, ee[1]),
            att_w_b: UnitQuaternion::identity(),
            tracked: true,
        };
        let mut c = ctx(1.0);
        c.pos_w_m = Some(vehicle);
        c.target = Some(target);
        let task = ArmTask {
            t_s: 0.0,
            task: TaskKind::Reach,
            goal_rad: None,
            offset_m: [0.0; 3],
        };
        let g = m.reach_goal(&task, &c).unwrap();
        let back = geo.forward(crate::arm::kinematics::JointAngles::new(g[0], g[1]));
        assert!((back.ee_xz_m[0] - ee[0]).abs() < 1e-9 && (back.ee_xz_m[1] - ee[1]).abs() < 1e-9);
    }

    #[test]
    fn given_landing_without_a_position_when_the_autopilot_disarms_itself_then_the_mission_ends() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, &Config::default(), None);
        m.step(at(0.0), &ctx(0.0));
        let mut c = ctx(0.0);
        c.engaged = true;
        c.armed = true;
        m.step(at(0.1), &c);
        c.guard_landing = true;
        c.pos_w_m = None; // mocap lost
        assert_eq!(m.step(at(2.0), &c).action, MissionAction::Land);
        assert_eq!(m.step(at(3.0), &c).phase, Phase::Landing);
        c.armed = false;
        assert_eq!(m.step(at(6.0), &c).phase, Phase::Done);
    }

    #[test]
    fn given_land_refused_then_the_reference_sinks_at_the_descent_rate_to_below_the_ground_and_it_disarms()
     {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let cfg = Config::default();
        let v = cfg.guards.stale_descent_m_s;
        let mut m = Mission::new(f, &cfg, None);
        m.step(at(0.0), &ctx(0.0));
        let mut c = ctx(0.0);
        c.engaged = true;
        c.armed = true;
        m.step(at(0.1), &c);
        // A guard lands it at 1 m; the autopilot refuses, so the shell says descend.
        c.guard_landing = true;
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 1.0));
        assert_eq!(m.step(at(2.0), &c).action, MissionAction::Land);
        c.companion_descent = true;
        let r0 = m.step(at(2.5), &c).reference;
        assert_eq!(r0.pos_w_m, Vector3::new(0.2, -0.1, 1.0));
        assert_eq!(r0.vel_w_m_s, Vector3::new(0.0, 0.0, -v));
        // One second later: v lower, same place, still descending.
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 1.0 - v));
        let r1 = m.step(at(3.5), &c).reference;
        assert!((r1.pos_w_m.z - (1.0 - v)).abs() < 1e-9, "{:?}", r1.pos_w_m);
        assert_eq!((r1.pos_w_m.x, r1.pos_w_m.y), (0.2, -0.1));
        // Long after: held 10 cm below the take-off point, not descending further.
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 0.01));
        let r2 = m.step(at(20.0), &c).reference;
        assert!(
            (r2.pos_w_m.z + DESCENT_BELOW_M).abs() < 1e-9,
            "{:?}",
            r2.pos_w_m
        );
        assert_eq!(r2.vel_w_m_s, Vector3::zeros());
        // On the ground for DOWN_FOR_S: disarm, then done once the autopilot says so.
        let out = m.step(at(21.1), &c);
        assert_eq!(out.action, MissionAction::Disarm);
        c.armed = false;
        assert_eq!(m.step(at(21.2), &c).phase, Phase::Done);
    }

    #[test]
    fn given_land_refused_and_mocap_lost_then_the_blind_descent_disarms_once_it_must_be_down() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let cfg = Config::default();
        let v = cfg.guards.stale_descent_m_s;
        let mut m = Mission::new(f, &cfg, None);
        m.step(at(0.0), &ctx(0.0));
        let mut c = ctx(0.0);
        c.engaged = true;
        c.armed = true;
        m.step(at(0.1), &c);
        // Last fresh height 0.9 m at 2 s; then mocap is lost, a guard lands, LAND refused.
        c.pos_w_m = Some(Vector3::new(0.0, 0.0, 0.9));
        m.step(at(2.0), &c);
        c.pos_age_s = 5.0;
        c.guard_landing = true;
        assert_eq!(m.step(at(2.2), &c).action, MissionAction::Land);
        c.companion_descent = true;
        let due = 2.0 + 0.9 / v + BLIND_TOUCHDOWN_MARGIN_S;
        // A stale estimate is not taken for the ground, however low it reads.
        c.pos_w_m = Some(Vector3::new(0.0, 0.0, 0.0));
        assert_eq!(m.step(at(due - 0.05), &c).action, MissionAction::None);
        let out = m.step(at(due + 0.01), &c);
        assert_eq!(out.action, MissionAction::Disarm);
        assert!(out.events.iter().any(|(_, e)| e.contains("blind descent")));
        c.armed = false;
        assert_eq!(m.step(at(due + 0.1), &c).phase, Phase::Done);
    }

    #[test]
    fn given_an_operator_stop_while_flying_then_the_mission_lands() {
        let (mut m, mut c) = engaged_at(&Config::default(), 0.0);
        c.stop_requested = true;
        let out = m.step(at(2.0), &c);
        assert_eq!(out.phase, Phase::Landing);
        assert_eq!(out.action, MissionAction::Land);
    }

    /// A mission past its engage: armed in the companion's mode at `z`, at 0.1 s.
    fn engaged_at(cfg: &Config, z: f64) -> (Mission, MissionContext) {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let mut m = Mission::new(f, cfg, None);
        m.step(at(0.0), &ctx(0.0));
        let mut c = ctx(z);
        c.engaged = true;
        c.armed = true;
        m.step(at(0.1), &c);
        (m, c)
    }

    /// The flight of the duplicated stream: SIGTERM while the autopilot's LAND never
    /// completes. The mission waits `shutdown_disarm_wait_s`, then ends, saying why.
    #[test]
    fn given_an_operator_stop_when_the_vehicle_never_disarms_then_the_wait_is_bounded() {
        let cfg = Config::default();
        let wait = cfg.guards.shutdown_disarm_wait_s;
        let (mut m, mut c) = engaged_at(&cfg, 1.0);
        c.stop_requested = true;
        assert_eq!(m.step(at(240.0), &c).action, MissionAction::Land);
        // Still armed and up: it keeps waiting until the bound…
        assert_eq!(m.step(at(240.0 + wait - 0.01), &c).phase, Phase::Landing);
        assert_eq!(m.stop_outcome(), None);
        // …then ends, naming why.
        let out = m.step(at(240.0 + wait), &c);
        assert_eq!(out.phase, Phase::Done);
        let Some(StopOutcome::Abandoned(why)) = m.stop_outcome() else {
            panic!("{:?}", m.stop_outcome())
        };
        assert!(
            why.contains("still armed") && why.contains("shutdown_disarm_wait_s"),
            "{why}"
        );
        assert!(
            out.events
                .iter()
                .any(|(l, e)| *l == Level::Error && e.contains("still armed"))
        );
    }

    #[test]
    fn given_an_operator_stop_when_the_autopilot_is_silent_then_the_mission_ends_at_once() {
        let (mut m, mut c) = engaged_at(&Config::default(), 1.0);
        c.stop_requested = true;
        c.autopilot_silent = true;
        assert_eq!(m.step(at(5.0), &c).action, MissionAction::Land);
        assert_eq!(m.step(at(5.01), &c).phase, Phase::Done);
        let Some(StopOutcome::Abandoned(why)) = m.stop_outcome() else {
            panic!("{:?}", m.stop_outcome())
        };
        assert!(why.contains("silent"), "{why}");
    }

    #[test]
    fn given_an_operator_stop_when_it_lands_and_disarms_then_the_outcome_says_so() {
        let (mut m, mut c) = engaged_at(&Config::default(), 1.0);
        c.stop_requested = true;
        m.step(at(2.0), &c);
        c.armed = false;
        assert_eq!(m.step(at(8.0), &c).phase, Phase::Done);
        assert_eq!(m.stop_outcome(), Some(&StopOutcome::Disarmed));
    }

    #[test]
    fn bad_missions_are_refused_naming_the_problem() {
        let e = MissionFile::parse(
            "name = \"x\"\n[takeoff]\nheight_m = 9.0\nduration_s = 4.0\n",
            "x",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("takeoff.height_m"), "{e}");
        let e = MissionFile::parse("name = \"x\"\nfoo = 1\n", "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("foo"), "{e}");
        let bad_arm = format!("{FILE}\n[[arm]]\nt_s = 1.0\ntask = \"drop\"\n");
        let e = MissionFile::parse(&bad_arm, "x").unwrap_err().to_string();
        assert!(e.contains("arm[3]"), "{e}");
    }
}

#[cfg(test)]
mod shipped {
    use super::*;

    #[test]
    fn every_mission_in_hw_missions_parses_and_builds() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../hw/missions");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                let m = MissionFile::load(&p).unwrap_or_else(|e| panic!("{e}"));
                assert!(m.trajectory(Vector3::zeros()).is_ok());
                n += 1;
            }
        }
        assert!(n >= 3, "{n} missions in {}", dir.display());
    }
}
