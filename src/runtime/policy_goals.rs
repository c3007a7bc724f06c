//! The DDPG arm policy in the loop (paper Sec. III, Fig. 3): an [`ArmGoalSource`] that,
//! every tick of a `reach` task, builds ξ from the estimated pitch, the measured joint
//! angles (and rates for the extended observation) and the target in the body x–z plane
//! ([`Observation::build`]), runs the actor ([`ArmPolicy::act`]) and passes the proposal
//! through the [`Shield`] (angle and rate limits; hold the pose on an error or a
//! non-finite output). The tick's policy guard is fed the outcome
//! ([`PolicyOutcome`]) through [`PolicyRun`]; once it latches, the mission benches the
//! source and the arm holds its last (shielded, finite) goal.
//!
//! Unlike the inverse kinematics, which computes one goal when the task starts, the policy
//! is closed-loop: its observation contains the arm's present pose and the pitch the arm's
//! motion causes, so it is asked again and again — once per the period it was trained at
//! (`action.period_s` in its spec, 50 ms), on the first tick at or after that period; the
//! ticks in between keep its last goal. Running it faster than it was trained would change
//! what an action means for an increment model (a bounded step per period) and present
//! the network with a loop it never saw. An increment model moves from the last goal it
//! produced; a new reach (or a gap of more than a few periods) starts from the present pose.
//!
//! [`load`] is the start-up check: a config that names a policy gets it loaded and checked
//! against its spec (file present, sha256, names, shapes) before any device is opened, and
//! every failure is a [`PolicyGoalsError`] with the library's message.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::arm::kinematics::{ArmGeometry, JointAngles};
use crate::arm::observation::{ArmState, Observation};
use crate::arm::policy::{ArmPolicy, PolicyError};
use crate::arm::shield::{Shield, ShieldError, ShieldLimits};
use crate::config::Config;
use crate::time::Stamp;

use super::guards::policy::PolicyOutcome;
use super::mission::{ArmGoalSource, ArmSense, PolicyRun, TrackStep};

/// The command that produces the shipped model, for messages.
pub const TRAIN_COMMAND: &str =
    "cargo run --release --features train -- train --out models/arm_policy.onnx";

/// Why the configured policy cannot fly.
#[derive(Debug, thiserror::Error)]
pub enum PolicyGoalsError {
    #[error("arm.policy_onnx = {onnx}: {source}")]
    Load {
        onnx: PathBuf,
        #[source]
        source: PolicyError,
    },
    #[error("arm policy limits: {0}")]
    Limits(#[from] ShieldError),
}

/// The `arm.policy_onnx` / `arm.policy_json` paths, if a policy is configured.
pub fn configured_paths(cfg: &Config) -> Option<(PathBuf, PathBuf)> {
    let onnx = PathBuf::from(cfg.arm.policy_onnx.as_ref()?);
    let json = match &cfg.arm.policy_json {
        Some(j) => PathBuf::from(j),
        None => onnx.with_extension("json"),
    };
    Some((onnx, json))
}

/// Loads the configured policy (`None` when the config names none).
pub fn load(cfg: &Config) -> Result<Option<PolicyGoals>, PolicyGoalsError> {
    let Some((onnx, json)) = configured_paths(cfg) else {
        return Ok(None);
    };
    let policy = ArmPolicy::load(&onnx, &json).map_err(|source| PolicyGoalsError::Load {
        onnx: onnx.clone(),
        source,
    })?;
    PolicyGoals::new(policy, cfg).map(Some)
}

/// The policy as the mission's goal source for `reach`.
pub struct PolicyGoals {
    policy: ArmPolicy,
    shield: Shield,
    geometry: ArmGeometry,
    shoulder_b_m: Vector3<f64>,
    /// The last tick of a reach this source saw.
    last_tick: Option<Stamp>,
    /// When the policy last ran, and the set-points it (through the shield) produced.
    last_run: Option<(Stamp, [f64; 2])>,
    benched: bool,
}

impl std::fmt::Debug for PolicyGoals {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyGoals")
            .field("benched", &self.benched)
            .finish_non_exhaustive()
    }
}

/// A tick's `dt` when there was no previous policy run: one nominal mocap period.
const FIRST_DT_S: f64 = 1.0 / 120.0;
/// A gap between reach ticks longer than this many policy periods starts a new reach.
const NEW_REACH_PERIODS: f64 = 4.0;
/// Ticks run the policy when the period has elapsed within this margin (tick stamps jitter;
/// at 120 Hz a 50 ms period is six ticks, not seven).
const PERIOD_MARGIN_S: f64 = 1e-3;

impl PolicyGoals {
    /// The shield's limits are the tighter of the config's joints and the model's spec.
    pub fn new(policy: ArmPolicy, cfg: &Config) -> Result<Self, PolicyGoalsError> {
        let limits =
            ShieldLimits::from_arm_config(&cfg.arm)?.intersect(&policy.spec().joint_limits)?;
        Ok(Self {
            policy,
            shield: Shield::new(limits),
            geometry: ArmGeometry::from_vehicle(&cfg.vehicle),
            shoulder_b_m: Vector3::from(cfg.vehicle.arm_mount_b_m),
            last_tick: None,
            last_run: None,
            benched: false,
        })
    }

    pub fn policy(&self) -> &ArmPolicy {
        &self.policy
    }

    pub fn model_path_hint(path: &Path) -> String {
        format!(
            "train a model with `{TRAIN_COMMAND}`, or fix arm.policy_onnx ({})",
            path.display()
        )
    }
}

impl ArmGoalSource for PolicyGoals {
    /// Not used for `reach` (the policy is [`ArmGoalSource::closed_loop`]).
    fn goal(&mut self, _target_b_m: &Vector3<f64>) -> Option<[f64; 2]> {
        None
    }

    fn closed_loop(&self) -> bool {
        true
    }

    fn track(&mut self, now: Stamp, target_b_m: &Vector3<f64>, arm: &ArmSense) -> TrackStep {
        if self.benched {
            // The guard latched: the arm keeps its last goal, the policy is not run.
            return TrackStep {
                goal_rad: None,
                policy: None,
            };
        }
        let period = self.policy.spec().action.period_s;
        if self
            .last_tick
            .is_none_or(|l| now.secs_since(l) > NEW_REACH_PERIODS * period)
        {
            // A new reach: the shield's rate limit starts from the present pose too.
            self.last_run = None;
            self.shield.reset();
        }
        self.last_tick = Some(now);
        if let Some((at, _)) = self.last_run {
            if now.secs_since(at) < period - PERIOD_MARGIN_S {
                // Between policy periods: the servos keep the last goal.
                return TrackStep {
                    goal_rad: None,
                    policy: None,
                };
            }
        }
        let dt = self
            .last_run
            .map_or(FIRST_DT_S, |(at, _)| now.secs_since(at));
        let previous = self.last_run.map_or(arm.present_rad, |(_, q)| q);
        let rel = target_b_m - self.shoulder_b_m;
        let state = ArmState {
            pitch_rad: arm.pitch_rad,
            pitch_rate_rad_s: arm.pitch_rate_rad_s,
            joints: JointAngles::new(arm.present_rad[0], arm.present_rad[1]),
            joint_rates_rad_s: arm.present_vel_rad_s,
            target_xz_m: [rel.x, rel.z],
            joint_limits: self.policy.spec().joint_limits.limits(),
        };
        let kind = self.policy.spec().observation.kind;
        let (obs, proposal) = match Observation::build(kind, &self.geometry, &state) {
            Ok(obs) => (Some(obs), self.policy.act(&obs, previous)),
            Err(e) => (
                None,
                Err(PolicyError::Inference {
                    message: e.to_string(),
                }),
            ),
        };
        let out = self
            .shield
            .step(proposal.as_ref().copied(), arm.present_rad, dt);
        self.last_run = Some((now, out.goal_rad.unwrap_or(previous)));
        let outcome = match (&proposal, &out.fallback) {
            (Ok(q), None) => PolicyOutcome::Action([q[0] as f32, q[1] as f32]),
            _ => PolicyOutcome::Failed,
        };
        TrackStep {
            goal_rad: out.goal_rad,
            policy: Some(PolicyRun {
                outcome,
                obs,
                fallback: out.fallback,
            }),
        }
    }

    fn bench(&mut self) {
        self.benched = true;
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::UnitQuaternion;

    use super::*;
    use crate::arm::onnx::{self, Activation, Dense};
    use crate::arm::spec::{PolicySpec, sha256_hex, tests::example};
    use crate::control::registry;
    use crate::estimate::MocapSample;
    use crate::log::record::BodyPose;
    use crate::runtime::guards::servo::ServoSample;
    use crate::runtime::guards::{EventKind, GuardId};
    use crate::runtime::mission::{Mission, MissionContext, MissionFile, Phase, Progress};
    use crate::runtime::tick::{
        ArmInput, AutopilotInput, Companion, FlightCommand, MissionInput, TickInputs,
    };

    /// A 7→2 actor with zero weights: its output is `tanh(bias)` whatever it sees.
    fn constant_actor(bias: [f32; 2]) -> (Vec<u8>, PolicySpec) {
        let layers = vec![(
            Dense {
                n_in: 7,
                n_out: 2,
                weight: vec![0.0; 14],
                bias: bias.to_vec(),
            },
            Activation::Tanh,
        )];
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let spec = example(sha256_hex(&bytes));
        (bytes, spec)
    }

    fn nan_actor() -> (Vec<u8>, PolicySpec) {
        let mut layers = onnx::random_mlp(&[7, 16, 2], 3);
        layers[0].0.weight[0] = f32::NAN;
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let spec = example(sha256_hex(&bytes));
        (bytes, spec)
    }

    const MISSION: &str = r#"
name = "reach"
[takeoff]
height_m = 1.0
duration_s = 2.0
[[trajectory]]
kind = "hover"
duration_s = 6.0
[[arm]]
t_s = 3.0
task = "reach"
"#;

    struct Flight {
        goals_sent: Vec<[f64; 2]>,
        policy_ticks: u64,
        logged_obs_len: Vec<usize>,
        guard_kinds: Vec<EventKind>,
        commands_attitude: u64,
        commands_land: u64,
        present_end: [f64; 2],
    }

    /// Given a mission with a `reach` at 3 s and the policy as its goal source, fly the pure
    /// loop (mission → tick) for 6 s with the vehicle holding its hover and the servos as a
    /// first-order lag (τ = 50 ms) behind the goal they were sent.
    fn fly(bytes: &[u8], spec: PolicySpec) -> Flight {
        let cfg = Config::default();
        let policy = ArmPolicy::from_bytes(bytes, spec, Path::new("mem.onnx")).unwrap();
        let goals = PolicyGoals::new(policy, &cfg).unwrap();
        let file = MissionFile::parse(MISSION, "reach.toml").unwrap();
        let mut mission = Mission::new(file, &cfg, Some(Box::new(goals)));
        let ctrl = registry::build(registry::PRIMARY, &cfg).unwrap();
        let mut comp = Companion::new(&cfg, ctrl, Stamp::ZERO).unwrap();
        let hover = Vector3::new(0.0, 0.0, 1.0);
        let mut present = [4.71, 0.0];
        let mut goal = present;
        let mut f = Flight {
            goals_sent: Vec::new(),
            policy_ticks: 0,
            logged_obs_len: Vec::new(),
            guard_kinds: Vec::new(),
            commands_attitude: 0,
            commands_land: 0,
            present_end: present,
        };
        let target = BodyPose {
            stamp: Stamp::ZERO,
            pos_w_m: hover + Vector3::new(0.15, 0.0, -0.2),
            att_w_b: UnitQuaternion::identity(),
            tracked: true,
        };
        let dt = 1.0 / 120.0;
        for k in 0..(120 * 6) {
            let now = Stamp::from_secs_f64(f64::from(k) * dt);
            let est = comp.estimate_at(now);
            let arm = ArmInput {
                present_rad: present,
                present_vel_rad_s: [0.0; 2],
                servo: ServoSample::healthy(now),
            };
            let ctx = MissionContext {
                pos_w_m: est.map(|e| e.state.pos_w_m),
                att_w_flu: est.map(|e| e.state.att_w_flu),
                target: Some(target),
                arm: est.map(|e| ArmSense {
                    pitch_rad: crate::frames::EulerZxy::from_quaternion(&e.state.att_w_flu)
                        .pitch_rad,
                    pitch_rate_rad_s: e.state.rate_b_rad_s.y,
                    present_rad: present,
                    present_vel_rad_s: [0.0; 2],
                }),
            };
            // Armed in the companion's mode from the first estimate on.
            let phase = match mission.progress(now, ctx.pos_w_m).unwrap() {
                Progress::NotReady => Phase::Preflight,
                _ => Phase::Flying,
            };
            let m = mission.step(now, phase, false, &ctx);
            let inputs = TickInputs {
                mocap: Some(MocapSample {
                    stamp: now,
                    pos_w_m: hover,
                    att_w_flu: UnitQuaternion::identity(),
                }),
                target: Some(target),
                autopilot: AutopilotInput {
                    heartbeat_last: Some(now),
                    stream_hole_s: None,
                    state: None,
                    in_companion_mode: true,
                },
                arm: Some(arm),
                mission: MissionInput {
                    reference: m.reference,
                    arm_goal_rad: m.arm_goal_rad,
                    engaged: phase == Phase::Flying,
                    payload_held: m.payload_held,
                },
                policy: m.policy.as_ref().map(|p| p.outcome),
                policy_obs: m.policy.as_ref().and_then(|p| p.obs),
            };
            let out = comp.tick(now, &inputs);
            if m.policy.is_some() {
                f.policy_ticks += 1;
                f.logged_obs_len
                    .push(out.record.policy.map_or(0, |p| p.obs().len()));
                if comp.policy_latched() {
                    mission.bench_goal_source();
                }
            }
            f.guard_kinds.extend(
                out.guard_events
                    .iter()
                    .filter(|e| e.guard == GuardId::Policy)
                    .map(|e| e.kind),
            );
            match out.command {
                FlightCommand::Attitude(_) => f.commands_attitude += 1,
                FlightCommand::Land => f.commands_land += 1,
                FlightCommand::Idle => {}
            }
            if let Some(g) = out.arm_goal_rad {
                f.goals_sent.push(g);
                goal = g;
            }
            let a = dt / 0.05;
            for j in 0..2 {
                present[j] += a * (goal[j] - present[j]);
            }
        }
        f.present_end = present;
        f
    }

    #[test]
    fn given_a_nan_policy_when_reaching_then_the_shield_holds_the_pose_and_the_guard_fires() {
        let (bytes, spec) = nan_actor();
        let f = fly(&bytes, spec);
        // Then: the guard triggered and latched (3 failures in a row by default) ...
        assert_eq!(f.guard_kinds, [EventKind::Triggered, EventKind::Escalated]);
        // ... the policy was benched after the latch (it ran only until then) ...
        assert_eq!(f.policy_ticks, 3, "{}", f.policy_ticks);
        // ... every goal the servos got was finite, the arm held its pose ...
        assert!(f.goals_sent.iter().flatten().all(|x| x.is_finite()));
        assert!(
            (f.present_end[0] - 4.71).abs() < 1e-6 && f.present_end[1].abs() < 1e-6,
            "{:?}",
            f.present_end
        );
        // ... and the vehicle kept flying: a setpoint every tick, no LAND.
        assert_eq!(f.commands_land, 0);
        assert_eq!(f.commands_attitude, 720);
        // The failing ticks are logged with their observation (ξ, 7 values).
        assert_eq!(f.logged_obs_len, [7, 7, 7]);
    }

    #[test]
    fn given_a_finite_policy_when_reaching_then_the_arm_moves_to_its_output_rate_limited() {
        let (bytes, spec) = constant_actor([0.5, -0.5]);
        let want = spec.setpoint_rad([0.5f32.tanh(), (-0.5f32).tanh()], [0.0; 2]);
        let f = fly(&bytes, spec);
        assert!(f.guard_kinds.is_empty(), "{:?}", f.guard_kinds);
        // Runs once per its 50 ms period (every sixth 120 Hz tick) from 3 s (mission time;
        // take-off starts at once) to the end: 3 s / 50 ms = 60 runs.
        assert!((59..=61).contains(&f.policy_ticks), "{}", f.policy_ticks);
        assert!(f.logged_obs_len.iter().all(|&n| n == 7));
        let err = [
            (f.present_end[0] - want[0]).abs(),
            (f.present_end[1] - want[1]).abs(),
        ];
        println!("policy set-point {want:?}, arm at {:?}", f.present_end);
        assert!(err[0] < 0.01 && err[1] < 0.01, "{err:?}");
        // The shield's rate limit: no step between consecutive goals above 3 rad/s · 50 ms
        // (the goal changes only when the policy runs, once per period).
        let max_step = f
            .goals_sent
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).abs().max((w[1][1] - w[0][1]).abs()))
            .fold(0.0, f64::max);
        assert!(max_step <= 3.0 * 0.05 + 1e-6, "{max_step}");
        assert!(max_step > 0.1, "the limit was reached: {max_step}");
        assert_eq!(f.commands_land, 0);
    }

    #[test]
    fn given_an_increment_policy_when_reaching_then_each_run_moves_the_goal_by_rate_times_period() {
        // A constant actor (tanh(0.5) ≈ 0.46, tanh(−0.5)) with a 0.4 rad/s increment mapping.
        let (bytes, mut spec) = constant_actor([0.5, -0.5]);
        spec.action.mode = crate::arm::spec::ActionMode::Increment {
            max_rate_rad_s: 0.4,
        };
        let per_run = [0.4 * 0.05 * 0.5f64.tanh(), -0.4 * 0.05 * 0.5f64.tanh()];
        let f = fly(&bytes, spec);
        assert!(f.guard_kinds.is_empty(), "{:?}", f.guard_kinds);
        assert!((59..=61).contains(&f.policy_ticks), "{}", f.policy_ticks);
        // Every change of goal is one run's increment (from the last goal, not from the
        // lagging arm), and the goal walks on: ≈ 60 runs from the hanging pose.
        let mut changes = 0;
        for w in f.goals_sent.windows(2) {
            let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
            if d != [0.0, 0.0] {
                changes += 1;
                assert!(
                    (d[0] - per_run[0]).abs() < 1e-6 && (d[1] - per_run[1]).abs() < 1e-6,
                    "{d:?} vs {per_run:?}"
                );
            }
        }
        let last = f.goals_sent.last().copied().unwrap();
        let runs = f.policy_ticks as f64;
        assert!(
            (last[0] - (4.71 + runs * per_run[0])).abs() < 1e-6
                && (last[1] - runs * per_run[1]).abs() < 1e-6,
            "{last:?} after {runs} runs"
        );
        assert!(changes + 1 >= f.policy_ticks, "{changes}");
    }

    #[test]
    fn given_a_gap_between_reaches_then_an_increment_policy_starts_from_the_present_pose() {
        let (bytes, mut spec) = constant_actor([0.5, -0.5]);
        spec.action.mode = crate::arm::spec::ActionMode::Increment {
            max_rate_rad_s: 0.4,
        };
        let cfg = Config::default();
        let policy = ArmPolicy::from_bytes(&bytes, spec, Path::new("inc.onnx")).unwrap();
        let mut g = PolicyGoals::new(policy, &cfg).unwrap();
        let target = Vector3::new(0.2, 0.0, -0.3);
        let sense = |present_rad| ArmSense {
            pitch_rad: 0.0,
            pitch_rate_rad_s: 0.0,
            present_rad,
            present_vel_rad_s: [0.0; 2],
        };
        let t = Stamp::from_secs_f64;
        let a = g
            .track(t(1.0), &target, &sense([4.71, 0.0]))
            .goal_rad
            .unwrap();
        // Within the period: no run, the goal is held.
        let between = g.track(t(1.02), &target, &sense([4.71, 0.0]));
        assert!(between.goal_rad.is_none() && between.policy.is_none());
        let b = g
            .track(t(1.05), &target, &sense([4.71, 0.0]))
            .goal_rad
            .unwrap();
        assert!(b[0] > a[0], "moves on from its last goal: {a:?} → {b:?}");
        // Ten seconds later (another reach): from the present pose, wherever the arm is.
        let c = g
            .track(t(11.0), &target, &sense([5.5, 1.0]))
            .goal_rad
            .unwrap();
        assert!(
            (c[0] - 5.5).abs() < 0.03 && (c[1] - 1.0).abs() < 0.03,
            "{c:?}"
        );
    }

    #[test]
    fn given_an_extended_policy_then_track_feeds_it_joints_rates_and_pitch_rate() {
        let layers = onnx::random_mlp(&[12, 8, 2], 9);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let mut spec = example(sha256_hex(&bytes));
        spec.input.shape = vec![-1, 12];
        spec.observation.kind = crate::arm::ObservationKind::Extended;
        spec.observation.offset = vec![0.0; 12];
        spec.observation.scale = vec![1.0; 12];
        let cfg = Config::default();
        let policy = ArmPolicy::from_bytes(&bytes, spec, Path::new("ext.onnx")).unwrap();
        let mut g = PolicyGoals::new(policy, &cfg).unwrap();
        let arm = ArmSense {
            pitch_rad: 0.02,
            pitch_rate_rad_s: -0.1,
            present_rad: [4.8, 0.2],
            present_vel_rad_s: [0.3, -0.4],
        };
        let step = g.track(
            Stamp::from_secs_f64(1.0),
            &Vector3::new(0.2, 0.0, -0.3),
            &arm,
        );
        let run = step.policy.unwrap();
        assert!(matches!(run.outcome, PolicyOutcome::Action(_)), "{run:?}");
        let obs = run.obs.unwrap();
        assert_eq!(&obs.as_slice()[7..], &[4.8, 0.2, 0.3, -0.4, -0.1]);
        assert!(step.goal_rad.unwrap().iter().all(|x| x.is_finite()));
        // A NaN joint reading (at the next policy period) is not an observation: the shield
        // holds the last goal.
        let mut bad = arm;
        bad.present_rad[0] = f64::NAN;
        let step2 = g.track(
            Stamp::from_secs_f64(1.05),
            &Vector3::new(0.2, 0.0, -0.3),
            &bad,
        );
        let run = step2.policy.unwrap();
        assert_eq!(run.outcome, PolicyOutcome::Failed);
        assert!(run.obs.is_none() && run.fallback.is_some());
        assert_eq!(step2.goal_rad, step.goal_rad);
    }
    #[test]
    fn given_an_extended_ik_policy_then_track_feeds_it_the_joint_error_to_the_specs_ik() {
        let layers = onnx::random_mlp(&[14, 8, 2], 9);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let mut spec = example(sha256_hex(&bytes));
        spec.input.shape = vec![-1, 14];
        spec.observation.kind = crate::arm::ObservationKind::ExtendedIk;
        spec.observation.offset = vec![0.0; 14];
        spec.observation.scale = vec![1.0; 14];
        let limits = spec.joint_limits.limits();
        let cfg = Config::default();
        let policy = ArmPolicy::from_bytes(&bytes, spec, Path::new("ik.onnx")).unwrap();
        let mut g = PolicyGoals::new(policy, &cfg).unwrap();
        let arm = ArmSense {
            pitch_rad: 0.0,
            pitch_rate_rad_s: 0.0,
            present_rad: [4.8, 0.2],
            present_vel_rad_s: [0.0; 2],
        };
        let target = Vector3::new(0.12, 0.0, -0.2);
        let run = g
            .track(Stamp::from_secs_f64(1.0), &target, &arm)
            .policy
            .unwrap();
        assert!(matches!(run.outcome, PolicyOutcome::Action(_)), "{run:?}");
        let obs = run.obs.unwrap();
        let v = obs.as_slice();
        assert_eq!(v.len(), 14);
        // The target from the shoulder, the nearest in-limit branch: what training computed.
        let rel = target - g.shoulder_b_m;
        let ik = g
            .geometry
            .inverse_nearest_or_closest([rel.x, rel.z], arm.present_rad, &limits)
            .unwrap();
        let p = g.geometry.forward(ik).ee_xz_m;
        assert!(
            (p[0] - rel.x).hypot(p[1] - rel.z) < 1e-9,
            "reachable: {p:?}"
        );
        assert!(limits.contains(ik.to_array()));
        let want = [ik.eta1_rad - 4.8, ik.eta2_rad - 0.2];
        for k in 0..2 {
            assert!(
                (f64::from(v[12 + k]) - want[k]).abs() < 1e-6,
                "{v:?} vs {want:?}"
            );
        }
        assert!(
            want.iter().any(|d| d.abs() > 0.05),
            "a reach still to do: {want:?}"
        );
    }
}
