//! Missions from TOML (`hw/missions/*.toml`): what the companion flies.
//!
//! [`Mission::step`] is called once per control tick with the time, the phase the
//! supervisor ([`super::supervisor`]) has the flight in and what the vehicle reports; it
//! returns the reference for [`super::tick::Companion::tick`] and the arm goal. Whether the
//! flight starts, goes on and how it ends (engage, land, disarm, operator stop) is the
//! supervisor's; [`Mission::progress`] tells it how far the trajectory is. Like the tick it
//! reads no clock and touches no device.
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

pub use super::supervisor::{Phase, Progress, StopOutcome};

/// What the vehicle reports to the mission this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionContext {
    /// The vehicle's estimated position, once there is one.
    pub pos_w_m: Option<Vector3<f64>>,
    /// Body FLU → world.
    pub att_w_flu: Option<UnitQuaternion<f64>>,
    pub target: Option<BodyPose>,
    /// Pitch and joints, for a closed-loop `reach` (the DDPG policy).
    pub arm: Option<ArmSense>,
}

/// One tick of the mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionOutput {
    pub reference: PositionSetpoint,
    pub arm_goal_rad: Option<[f64; 2]>,
    /// Between a `pick` task and the next `drop`.
    pub payload_held: bool,
    /// Arm tasks, for the log.
    pub events: Vec<(Level, String)>,
    /// The policy's step, on the ticks it ran (a closed-loop `reach`).
    pub policy: Option<PolicyRun>,
}

/// What the mission flies: the reference and the arm's goals. Whether it flies, and how the
/// flight ends, is the supervisor's ([`super::supervisor`]): [`Mission::step`] is told the
/// phase.
pub struct Mission {
    file: MissionFile,
    traj: Option<(Sequence, f64)>,
    invalid: bool,
    t0: Option<Stamp>,
    start: Vector3<f64>,
    next_task: usize,
    arm_goal: Option<[f64; 2]>,
    /// Between a `pick` task and the next `drop` (for the log's 3-D scene).
    payload_held: bool,
    goals: Box<dyn ArmGoalSource>,
    /// The offset of the `reach` under way with a closed-loop source.
    reach: Option<[f64; 3]>,
    /// Where and when the companion-driven descent began.
    descent_from: Option<(Stamp, Vector3<f64>)>,
    descent_m_s: f64,
}

/// How far below the take-off point the companion-driven descent aims, m: the vehicle is
/// pressed onto the ground (thrust below its weight) rather than hovering just above it.
const DESCENT_BELOW_M: f64 = 0.1;

impl std::fmt::Debug for Mission {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mission")
            .field("name", &self.file.name)
            .field("t0", &self.t0)
            .finish_non_exhaustive()
    }
}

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
            traj: None,
            invalid: false,
            t0: None,
            start: Vector3::zeros(),
            next_task: 0,
            arm_goal: None,
            payload_held: false,
            goals,
            reach: None,
            descent_from: None,
            descent_m_s: cfg.guards.stale_descent_m_s.max(0.05),
        }
    }

    pub fn file(&self) -> &MissionFile {
        &self.file
    }

    /// The mission's time since the take-off started, s.
    pub fn elapsed_s(&self, now: Stamp) -> Option<f64> {
        self.t0.map(|t0| now.secs_since(t0))
    }

    /// The policy guard latched: the goal source is not asked again this flight.
    pub fn bench_goal_source(&mut self) {
        self.goals.bench();
    }

    /// How far the mission is, for the supervisor. The first position seen is the take-off
    /// point: the trajectory is built from it (an error is returned once, then the mission
    /// stays [`Progress::Invalid`]).
    pub fn progress(
        &mut self,
        now: Stamp,
        pos_w_m: Option<Vector3<f64>>,
    ) -> Result<Progress, MissionError> {
        if self.invalid {
            return Ok(Progress::Invalid);
        }
        if self.traj.is_none() {
            let Some(p) = pos_w_m else {
                return Ok(Progress::NotReady);
            };
            match self.file.trajectory(p) {
                Ok(t) => {
                    self.start = p;
                    self.traj = Some(t);
                }
                Err(e) => {
                    self.invalid = true;
                    return Err(e);
                }
            }
        }
        let end = self.traj.as_ref().map_or(0.0, |(_, e)| *e);
        Ok(match self.elapsed_s(now) {
            Some(t) if t >= end => Progress::Complete,
            _ => Progress::Ready {
                start_w_m: self.start,
            },
        })
    }

    /// One tick in `phase`: the reference (the trajectory while flying; the companion's own
    /// descent when `companion_descent`; else a hold at the take-off point) and the arm.
    pub fn step(
        &mut self,
        now: Stamp,
        phase: Phase,
        companion_descent: bool,
        ctx: &MissionContext,
    ) -> MissionOutput {
        let mut events = Vec::new();
        let mut policy = None;
        let yaw = self.file.takeoff.yaw_rad;
        let hold = |p: Vector3<f64>| PositionSetpoint::hold(p, yaw);
        if phase == Phase::Flying {
            let t = now.secs_since(*self.t0.get_or_insert(now));
            self.run_arm_tasks(t, ctx, &mut events);
            if let Some(offset) = self.reach {
                policy = self.track_reach(now, offset, ctx);
            }
        }
        let reference = match (&self.traj, phase) {
            (Some((seq, _)), Phase::Flying) => {
                seq.sample(self.elapsed_s(now).unwrap_or(0.0)).setpoint()
            }
            (_, Phase::Landing) if companion_descent => {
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
            reference,
            arm_goal_rad: self.arm_goal,
            payload_held: self.payload_held,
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
            arm: None,
        }
    }

    fn at(s: f64) -> Stamp {
        Stamp::from_secs_f64(s)
    }

    #[test]
    fn given_a_mission_file_then_it_starts_at_the_first_position_flies_its_legs_and_completes() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let (_, end) = f.trajectory(Vector3::zeros()).unwrap();
        assert!((end - 10.0).abs() < 1e-12);
        let mut m = Mission::new(f, &Config::default(), None);
        assert_eq!(m.progress(at(0.0), None).unwrap(), Progress::NotReady);
        let start = Vector3::new(0.5, -0.5, 0.0);
        assert_eq!(
            m.progress(at(0.1), Some(start)).unwrap(),
            Progress::Ready { start_w_m: start }
        );
        // Before the flight, the reference holds the take-off point.
        let hold = m.step(at(0.2), Phase::Engage, false, &ctx(0.0)).reference;
        assert_eq!(hold.pos_w_m, start);
        // Flying from 1 s: mid take-off the reference climbs; after it, the minsnap leg
        // moves in x; the arm tasks come on their times.
        let c = ctx(0.0);
        m.step(at(1.0), Phase::Flying, false, &c);
        let mid = m
            .step(at(3.0), Phase::Flying, false, &c)
            .reference
            .pos_w_m
            .z;
        assert!(mid > 0.1 && mid < 0.9, "{mid}");
        let out = m.step(at(6.05), Phase::Flying, false, &c);
        assert_eq!(out.arm_goal_rad, Some([4.9, 0.3]));
        // `reach` without a seen target holds the last goal, with a warning.
        let out = m.step(at(7.05), Phase::Flying, false, &c);
        assert!(out.events.iter().any(|(l, _)| *l == Level::Warning));
        assert_eq!(out.arm_goal_rad, Some([4.9, 0.3]));
        let out = m.step(at(8.05), Phase::Flying, false, &c);
        assert_eq!(out.arm_goal_rad, Some(STOW_RAD));
        let x = m
            .step(at(9.0), Phase::Flying, false, &c)
            .reference
            .pos_w_m
            .x;
        assert!(x - start.x > 0.1, "{x}");
        assert_eq!(
            m.progress(at(10.99), Some(start)).unwrap(),
            Progress::Ready { start_w_m: start }
        );
        assert_eq!(
            m.progress(at(11.0), Some(start)).unwrap(),
            Progress::Complete
        );
        // Landing on the autopilot's LAND: the reference holds the take-off point.
        let r = m.step(at(11.1), Phase::Landing, false, &c).reference;
        assert_eq!(r.pos_w_m, start);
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
    fn given_land_refused_then_the_reference_sinks_at_the_descent_rate_to_below_the_ground() {
        let f = MissionFile::parse(FILE, "t.toml").unwrap();
        let cfg = Config::default();
        let v = cfg.guards.stale_descent_m_s;
        let mut m = Mission::new(f, &cfg, None);
        m.progress(at(0.0), Some(Vector3::zeros())).unwrap();
        let mut c = ctx(0.0);
        m.step(at(0.1), Phase::Flying, false, &c);
        // LAND refused at 1 m: the companion descends from where it is.
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 1.0));
        let r0 = m.step(at(2.5), Phase::Landing, true, &c).reference;
        assert_eq!(r0.pos_w_m, Vector3::new(0.2, -0.1, 1.0));
        assert_eq!(r0.vel_w_m_s, Vector3::new(0.0, 0.0, -v));
        // One second later: v lower, same place, still descending.
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 1.0 - v));
        let r1 = m.step(at(3.5), Phase::Landing, true, &c).reference;
        assert!((r1.pos_w_m.z - (1.0 - v)).abs() < 1e-9, "{:?}", r1.pos_w_m);
        assert_eq!((r1.pos_w_m.x, r1.pos_w_m.y), (0.2, -0.1));
        // Long after: held 10 cm below the take-off point, not descending further.
        c.pos_w_m = Some(Vector3::new(0.2, -0.1, 0.01));
        let r2 = m.step(at(20.0), Phase::Landing, true, &c).reference;
        assert!(
            (r2.pos_w_m.z + DESCENT_BELOW_M).abs() < 1e-9,
            "{:?}",
            r2.pos_w_m
        );
        assert_eq!(r2.vel_w_m_s, Vector3::zeros());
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
