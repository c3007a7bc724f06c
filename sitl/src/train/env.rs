//! The DDPG training environment (paper Sec. III-A, IV-A): the quadrotor hovering at
//! ζd = [0.5, 0, 1] m under the companion's own tick (`osprey::runtime::tick::Companion`:
//! mocap estimator, the adaptive/robust position law of eqs. 20, 23, 27, 30, guards), the
//! emulated autopilot inner loop ([`crate::inner`]) and the coupled plant ([`crate::plant`],
//! eqs. 2–3); the arm moves through the XH430 servo model of the fast SITL
//! ([`crate::fast::servo`]: profile generator + position loop + torque limits). The loop is
//! the fast SITL's ([`crate::closed_loop`]), cut into control periods so an agent can act
//! between them; a LAND the companion decides ends the episode as a crash does.
//!
//! * **Step.** Every `control_period_s` (50 ms: V-REP's default simulation step, the paper's
//!   training platform) the agent gives an action in [−1, 1]²; the environment turns it into
//!   the two joint set-points the servos' position control receives (bounded to the joint
//!   limits, [`ActionMode`]), runs the plant at 1 kHz, mocap and the controller at 120 Hz for
//!   one period, and returns the observation, the reward and whether the episode ended.
//! * **Reward**, eq. (16): `r = β1 ‖(x_ed − x_e, z_ed − z_e)‖ + β2 |θ|` with β1 = −95,
//!   β2 = −50 (paper Sec. IV-A), from the plant's truth (joint angles → end effector, pitch θ
//!   of eq. 1's z-x-y angles). The observation uses what the companion has in flight instead:
//!   θ from the mocap estimate, the arm from the joint angles.
//! * **Episodes** of 500 steps (paper Sec. IV-A). A random reachable target per episode
//!   ([`sample_training_target`]: joint-uniform as [`sample_target`], which the evaluation
//!   always uses, or with a share of folded-elbow targets); optionally a random payload and a
//!   random start pose.
//! * **Reset without take-off.** The vehicle is put in the air at ζd, level, and flown for
//!   `warmup_s` (the paper hovers 160 s before training the arm) with the arm hanging until
//!   the mass estimate and the inner loop's integrators have settled; that state is kept and
//!   every reset starts from a copy of it (with fresh noise: [`ClosedLoop::fork`], which
//!   replays the warm-up's ticks into a new companion). A random start pose or a payload
//!   adds `settle_s` of hover with the servos holding it.
//!
//! Everything random (targets, noise, payload, start pose) comes from the seed: the same seed
//! gives the same episodes, bit for bit.

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use osprey::arm::observation::{ArmState, Observation, ObservationError, ObservationKind};
use osprey::arm::{ArmGeometry, JointAngles, JointLimits};
use osprey::config::Config;
use osprey::control::position::PositionSetpoint;
use osprey::control::registry;

use super::targets::lerp;
pub use super::targets::{TargetSampling, ik_setpoint, sample_target, sample_training_target};
use crate::closed_loop::{ClosedLoop, LoopSetup, Mission, World};
use crate::fast::scenario::{
    ArmSpec, AutopilotSpec, FigureSpec, MocapSpec, Scenario, ScoreSpec, TakeoffSpec,
};
use crate::fast::servo::ArmServos;
use crate::fast::{GainSet, companion_config};
use crate::inner::{AttitudeTarget, InnerConfig, InnerLoop, locked_arm_inertia};
use crate::motive::rng::Rng;
use crate::plant::{EnvironmentParams, PayloadParams, Plant, PlantState, euler_zxy, rotors};

/// The paper's hover point for training, world frame, m (Sec. IV-A).
pub const HOVER_W_M: [f64; 3] = [0.5, 0.0, 1.0];
/// The paper's reward gains of eq. (16) (Sec. IV-A).
pub const PAPER_BETA: [f64; 2] = [-95.0, -50.0];
/// The paper's episode length, steps (Sec. IV-A).
pub const PAPER_EPISODE_STEPS: usize = 500;

/// How an action in [−1, 1]² becomes the servos' joint set-points: the model's spec records
/// it, so the flight runtime maps actions as training did.
pub use osprey::arm::spec::ActionMode;

/// Where the arm starts an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartPose {
    /// Hanging straight down (the paper's η(0) = [4.71, 0]).
    Hanging,
    /// A random reachable pose (as targets are drawn), settled for `settle_s` first.
    Random,
}

/// Everything that defines the environment (recorded in the model's JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    pub control_period_s: f64,
    pub episode_steps: usize,
    /// β1 (per metre of end-effector error) and β2 (per radian of |θ|) of eq. (16).
    pub beta: [f64; 2],
    pub action: ActionMode,
    /// Not in the paper (0 = eq. 16 exactly): reward per radian of set-point change in a step
    /// (|Δη1d| + |Δη2d|), ≤ 0. Eq. (16) alone let the policy chatter its set-points.
    #[serde(default)]
    pub beta_setpoint_per_rad: f64,
    pub start: StartPose,
    /// Hover with the arm hanging before the first episode, s.
    pub warmup_s: f64,
    /// Hover with a random start pose or a new payload before an episode, s.
    pub settle_s: f64,
    /// Probability that an episode carries a payload at the end effector.
    pub payload_prob: f64,
    /// Payload mass range, kg.
    pub payload_kg: [f64; 2],
    /// Joint limits the set-points are bounded to (`arm.joint1/2.min_rad/max_rad`), rad.
    pub joint1_rad: [f64; 2],
    pub joint2_rad: [f64; 2],
    /// Targets: end effector at most this high relative to the shoulder (keeps the arm out of
    /// the frame and rotors), m; and at least this far from the shoulder.
    pub target_max_z_m: f64,
    pub target_min_reach_m: f64,
    /// How training draws targets (never the evaluation's).
    #[serde(default)]
    pub target_sampling: TargetSampling,
    pub profile_velocity_rad_s: f64,
    pub profile_accel_rad_s2: f64,
    pub mocap: MocapSpec,
    pub autopilot: AutopilotSpec,
}

impl Default for EnvConfig {
    fn default() -> Self {
        let arm = osprey::config::ArmConfig::default();
        Self {
            control_period_s: 0.05,
            episode_steps: PAPER_EPISODE_STEPS,
            beta: PAPER_BETA,
            action: ActionMode::Absolute,
            beta_setpoint_per_rad: 0.0,
            start: StartPose::Hanging,
            warmup_s: 30.0,
            settle_s: 3.0,
            payload_prob: 0.0,
            payload_kg: [0.0, 0.1],
            joint1_rad: [arm.joint1.min_rad, arm.joint1.max_rad],
            joint2_rad: [arm.joint2.min_rad, arm.joint2.max_rad],
            target_max_z_m: -0.05,
            target_min_reach_m: 0.06,
            target_sampling: TargetSampling::Joint,
            profile_velocity_rad_s: arm.profile_velocity_rad_s,
            profile_accel_rad_s2: arm.profile_accel_rad_s2,
            mocap: MocapSpec::default(),
            autopilot: AutopilotSpec::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("training environment: {0}")]
    Setup(String),
    #[error("training environment: invalid {key} = {value}: {allowed}")]
    Invalid {
        key: &'static str,
        value: String,
        allowed: &'static str,
    },
}

impl EnvConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |key, value: String, allowed| {
            Err(EnvError::Invalid {
                key,
                value,
                allowed,
            })
        };
        if !(self.control_period_s >= 0.005 && self.control_period_s <= 0.5) {
            return bad(
                "control_period_s",
                self.control_period_s.to_string(),
                "0.005..=0.5 s",
            );
        }
        if self.episode_steps == 0 {
            return bad("episode_steps", "0".into(), "at least 1");
        }
        if !(self.beta_setpoint_per_rad.is_finite() && self.beta_setpoint_per_rad <= 0.0) {
            return bad(
                "beta_setpoint_per_rad",
                self.beta_setpoint_per_rad.to_string(),
                "finite and ≤ 0",
            );
        }
        if !self.beta.iter().all(|b| b.is_finite() && *b <= 0.0) {
            return bad(
                "beta",
                format!("{:?}", self.beta),
                "finite and ≤ 0 (eq. 16's gains are negative)",
            );
        }
        for (key, r) in [
            ("joint1_rad", self.joint1_rad),
            ("joint2_rad", self.joint2_rad),
        ] {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] < r[1]) {
                return bad(key, format!("{r:?}"), "finite [min, max] with min < max");
            }
        }
        if !(0.0..=1.0).contains(&self.payload_prob) {
            return bad(
                "payload_prob",
                self.payload_prob.to_string(),
                "a probability in [0, 1]",
            );
        }
        if !(self.payload_kg[0] >= 0.0 && self.payload_kg[0] <= self.payload_kg[1]) {
            return bad(
                "payload_kg",
                format!("{:?}", self.payload_kg),
                "0 ≤ min ≤ max",
            );
        }
        if let TargetSampling::Folded { prob, min_rad } = self.target_sampling {
            if !((0.0..=1.0).contains(&prob)
                && min_rad >= 0.0
                && min_rad < self.joint2_rad[1].max(-self.joint2_rad[0]))
            {
                return bad(
                    "target_sampling",
                    self.target_sampling.name(),
                    "folded: prob in [0, 1], 0 ≤ min_rad < the elbow's limit",
                );
            }
        }
        if !(self.warmup_s >= 0.0 && self.settle_s >= 0.0) {
            return bad(
                "warmup_s/settle_s",
                format!("{}/{}", self.warmup_s, self.settle_s),
                "≥ 0 s",
            );
        }
        Ok(())
    }

    pub fn joint_limits(&self) -> JointLimits {
        JointLimits {
            min_rad: [self.joint1_rad[0], self.joint2_rad[0]],
            max_rad: [self.joint1_rad[1], self.joint2_rad[1]],
        }
    }

    /// Bound a set-point to the joint limits.
    pub fn clamp_joints(&self, q: [f64; 2]) -> [f64; 2] {
        [
            q[0].clamp(self.joint1_rad[0], self.joint1_rad[1]),
            q[1].clamp(self.joint2_rad[0], self.joint2_rad[1]),
        ]
    }
}

/// What the companion knows at the end of a step: the raw material of the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmObservation {
    /// θ of eq. (1) from the mocap estimate, rad.
    pub pitch_rad: f64,
    /// Body pitch rate (about y, FLU) from the estimate, rad/s.
    pub pitch_rate_rad_s: f64,
    /// Joint angles and rates as the servos report them.
    pub eta_rad: [f64; 2],
    pub eta_rate_rad_s: [f64; 2],
    /// Elbow and end effector in the body x–z plane relative to the shoulder (the paper's
    /// x1, z1, xe, ze), m.
    pub elbow_xz_m: [f64; 2],
    pub ee_xz_m: [f64; 2],
    /// The target (x_ed, z_ed), same frame, m.
    pub target_xz_m: [f64; 2],
    /// The joint set-points the servos are holding now.
    pub setpoint_rad: [f64; 2],
    /// The joint limits (the model's spec records them; the `extended-ik` observation's IK
    /// solution lies inside them).
    pub joint_limits: JointLimits,
}

impl ArmObservation {
    /// The policy's input vector (`osprey::arm::observation`: the paper's ξ, extended or
    /// extended-ik),
    /// built exactly as the flight code builds it.
    pub fn vector(
        &self,
        kind: ObservationKind,
        geom: &ArmGeometry,
    ) -> Result<Observation, ObservationError> {
        Observation::build(
            kind,
            geom,
            &ArmState {
                pitch_rad: self.pitch_rad,
                pitch_rate_rad_s: self.pitch_rate_rad_s,
                joints: JointAngles::new(self.eta_rad[0], self.eta_rad[1]),
                joint_rates_rad_s: self.eta_rate_rad_s,
                target_xz_m: self.target_xz_m,
                joint_limits: self.joint_limits,
            },
        )
    }
}

/// What one step measured of the plant's truth (for the reward and the evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepTruth {
    /// θ at the end of the step, rad.
    pub pitch_rad: f64,
    /// Σ θ² over the plant steps of the period and their count (RMS over episodes).
    pub pitch_sq_sum: f64,
    pub samples: u64,
    pub max_abs_pitch_rad: f64,
    /// End-effector error at the end of the step, m.
    pub ee_err_m: f64,
    pub crashed: bool,
}

/// One environment step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub obs: ArmObservation,
    pub reward: f64,
    /// The episode ended (its length reached, or the vehicle crashed).
    pub done: bool,
    /// The vehicle crashed (a true terminal state, unlike the time limit).
    pub terminal: bool,
    pub truth: StepTruth,
}

/// Eq. (16): `β1 ‖e_ee‖ + β2 |θ|`.
pub fn reward_eq16(beta: [f64; 2], ee_err_m: f64, pitch_rad: f64) -> f64 {
    beta[0] * ee_err_m + beta[1] * pitch_rad.abs()
}

/// The training world: the hover at ζd, the arm going where the agent says.
#[derive(Debug, Clone, Copy)]
struct HoverWorld {
    sp: PositionSetpoint,
    goal_rad: [f64; 2],
}

impl World for HoverWorld {
    fn mission(&mut self, _t_s: f64, _plant: &Plant) -> Mission {
        Mission {
            reference: self.sp,
            arm_goal_rad: Some(self.goal_rad),
        }
    }
}

/// The fast SITL's closed loop ([`crate::closed_loop`]: mocap → `Companion::tick` →
/// autopilot → plant, servos on the arm) hovering at ζd; every episode flies a copy of the
/// settled hover.
#[derive(Debug, Clone)]
struct HoverSim {
    lp: ClosedLoop,
    world: HoverWorld,
    crashed: bool,
}

impl HoverSim {
    fn new(cfg: &EnvConfig, rng: Rng) -> Result<Self, EnvError> {
        let setup = |e: String| EnvError::Setup(e);
        let scenario = hover_scenario(cfg);
        let params = scenario
            .vehicle_params()
            .map_err(|e| setup(e.to_string()))?;
        let companion = companion_config(&scenario, &Config::default(), GainSet::Default)
            .map_err(|e| setup(e.to_string()))?;
        let env = EnvironmentParams::default();
        let g = env.gravity_m_s2;
        let hover = Vector3::from(HOVER_W_M);
        let mut state = PlantState::at_rest(hover);
        let w = rotors::hover_speed_rad_s(&params.rotors, params.total_mass_kg(), g);
        state.motor_rad_s = [w; 4];
        let plant =
            Plant::with_state(params.clone(), env, state).map_err(|e| setup(e.to_string()))?;
        let eta0 = plant.state().eta_rad;
        // Osprey's tune, not PX4's defaults: the shipped policies were trained with it
        // (retraining against `InnerConfig::for_vehicle` is a change of the training setup).
        let inner_cfg = InnerConfig::osprey_tune_for_vehicle(
            &params.rotors,
            locked_arm_inertia(plant.model(), &eta0),
        );
        let inner = InnerLoop::new(inner_cfg, &params.rotors).map_err(|e| setup(e.to_string()))?;
        let servos = ArmServos::new(
            [eta0.x, eta0.y],
            cfg.profile_velocity_rad_s,
            cfg.profile_accel_rad_s2,
        );
        let thrust_norm = inner.thrust_model().normalised(params.total_mass_kg() * g);
        let hang = [eta0.x, eta0.y];
        let lp = ClosedLoop::flying(
            LoopSetup {
                plant,
                inner,
                servos,
                rotors: params.rotors.clone(),
                mocap: cfg.mocap.clone(),
                setpoint_latency_s: cfg.autopilot.setpoint_latency_s,
                gyro_sigma_rad_s: cfg.autopilot.gyro_sigma_rad_s,
                plant_rate_hz: scenario.plant_rate_hz,
                rng,
                target: AttitudeTarget {
                    att_w_flu: UnitQuaternion::identity(),
                    thrust_norm,
                },
                arm_goal_rad: hang,
                pilot_takeover_s: None,
            },
            &companion,
            registry::PRIMARY,
        )
        .map_err(|e| setup(e.to_string()))?;
        Ok(Self {
            lp,
            world: HoverWorld {
                sp: PositionSetpoint::hold(hover, 0.0),
                goal_rad: hang,
            },
            crashed: false,
        })
    }

    fn time_s(&self) -> f64 {
        self.lp.time_s()
    }

    fn plant(&self) -> &Plant {
        self.lp.plant()
    }

    /// Run for `duration_s` with the servos sent to `goal_rad` now (and the companion's arm
    /// goal with them); accumulate the truth's pitch. A companion LAND ends the episode as a
    /// crash does.
    fn advance(&mut self, goal_rad: [f64; 2], duration_s: f64, truth: &mut StepTruth) {
        let n = (duration_s / self.lp.dt_s()).round() as u64;
        self.world.goal_rad = goal_rad;
        self.lp.set_arm_goal(goal_rad);
        for _ in 0..n {
            if self.crashed {
                truth.crashed = true;
                return;
            }
            if self.lp.step(&mut self.world).plant_error.is_some() {
                self.crashed = true;
                truth.crashed = true;
                return;
            }
            let st = self.lp.plant().state();
            let pitch = euler_zxy(&st.att_bw).pitch_rad;
            truth.pitch_sq_sum += pitch * pitch;
            truth.samples += 1;
            truth.max_abs_pitch_rad = truth.max_abs_pitch_rad.max(pitch.abs());
            truth.pitch_rad = pitch;
            let tilt = osprey::frames::tilt_rad(&st.att_bw);
            let low = st.pos_w_m.z < 0.3;
            if tilt > 1.0 || low || !st.pos_w_m.iter().all(|x| x.is_finite()) || self.lp.landing() {
                self.crashed = true;
                truth.crashed = true;
                return;
            }
        }
    }

    /// Move the arm to `eta_rad` at rest (a new start pose) with the servos holding it.
    fn place_arm(&mut self, eta_rad: [f64; 2]) -> Result<(), EnvError> {
        let mut s = *self.lp.plant().state();
        s.eta_rad = Vector2::from(eta_rad);
        s.eta_rate_rad_s = Vector2::zeros();
        self.lp
            .plant_mut()
            .set_state(s)
            .map_err(|e| EnvError::Setup(e.to_string()))?;
        let sv = self.lp.servos();
        let servos = ArmServos::new(
            eta_rad,
            sv.profile_velocity_rad_s(),
            sv.profile_accel_rad_s2(),
        );
        self.lp.set_servos(servos);
        Ok(())
    }
}

/// The scenario the environment's companion config is derived from (a hover at 1 m; only
/// its vehicle and config overrides matter here).
fn hover_scenario(cfg: &EnvConfig) -> Scenario {
    Scenario {
        name: "train-hover".into(),
        description: "DDPG training: hover at [0.5, 0, 1] m".into(),
        duration_s: 1.0,
        seed: 1,
        vehicle: "f450-xh430".into(),
        plant_rate_hz: 1000.0,
        takeoff: TakeoffSpec {
            height_m: HOVER_W_M[2],
            duration_s: 1.0,
        },
        figure: FigureSpec::Hover,
        end_hold_s: 0.0,
        arm: ArmSpec {
            knots: vec![],
            profile_velocity_rad_s: cfg.profile_velocity_rad_s,
            profile_accel_rad_s2: cfg.profile_accel_rad_s2,
        },
        payload: vec![],
        wind: Default::default(),
        plant: Default::default(),
        randomize: Default::default(),
        mocap: cfg.mocap.clone(),
        autopilot: cfg.autopilot.clone(),
        score: ScoreSpec::default(),
        // Room in the mass projection for the heaviest payload the environment may attach.
        config: toml::toml! {
            [position]
            mass_max_kg = 2.2
        },
        expect: Default::default(),
    }
}

/// The environment.
#[derive(Debug)]
pub struct ArmEnv {
    cfg: EnvConfig,
    geom: ArmGeometry,
    settled: HoverSim,
    sim: HoverSim,
    rng: Rng,
    target_xz_m: [f64; 2],
    setpoint_rad: [f64; 2],
    steps: usize,
    episodes: u64,
}

impl ArmEnv {
    /// Build the environment and fly the warm-up hover once (`warmup_s`).
    pub fn new(cfg: EnvConfig, seed: u64) -> Result<Self, EnvError> {
        cfg.validate()?;
        let mut settled = HoverSim::new(&cfg, Rng::new(seed ^ 0x7761_726d_7570))?;
        let mut truth = StepTruth::default();
        let hang = [
            settled.plant().state().eta_rad.x,
            settled.plant().state().eta_rad.y,
        ];
        settled.advance(hang, cfg.warmup_s, &mut truth);
        if truth.crashed {
            return Err(EnvError::Setup(
                "the vehicle crashed during the warm-up hover".into(),
            ));
        }
        let p = settled.plant().params();
        let geom = ArmGeometry::new(p.arm.link1.length_m, p.arm.link2.length_m);
        Ok(Self {
            sim: settled.clone(),
            settled,
            geom,
            rng: Rng::new(seed),
            target_xz_m: [0.0, -0.2],
            setpoint_rad: hang,
            steps: 0,
            episodes: 0,
            cfg,
        })
    }

    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The arm's true geometry (the vehicle file's link lengths).
    pub fn geometry(&self) -> ArmGeometry {
        self.geom
    }

    pub fn target_xz_m(&self) -> [f64; 2] {
        self.target_xz_m
    }

    /// Sim time since the start of the episode, s.
    pub fn episode_time_s(&self) -> f64 {
        self.steps as f64 * self.cfg.control_period_s
    }

    /// Start an episode with a random target (and payload / start pose as configured).
    pub fn reset(&mut self) -> Result<ArmObservation, EnvError> {
        let (target, _) = sample_training_target(&self.cfg, &self.geom, &mut self.rng);
        self.reset_to(target)
    }

    /// Start an episode toward a given target.
    pub fn reset_to(&mut self, target_xz_m: [f64; 2]) -> Result<ArmObservation, EnvError> {
        self.sim = self.settled.clone();
        self.sim.lp.set_rng(Rng::new(self.rng.next_u64()));
        self.episodes += 1;
        let mut settle = false;
        if self.cfg.start == StartPose::Random {
            let (_, q) = sample_target(&self.cfg, &self.geom, &mut self.rng);
            self.sim.place_arm(q)?;
            settle = true;
        }
        if self.cfg.payload_prob > 0.0 && self.rng.uniform() < self.cfg.payload_prob {
            let mass_kg = lerp(self.cfg.payload_kg, self.rng.uniform());
            if mass_kg > 0.0 {
                let side = 0.05f64;
                let p = PayloadParams {
                    mass_kg,
                    inertia_kg_m2: [mass_kg * side * side / 6.0; 3],
                };
                self.sim
                    .lp
                    .plant_mut()
                    .attach_payload(&p, &Vector3::zeros(), &Vector3::zeros())
                    .map_err(|e| EnvError::Setup(e.to_string()))?;
                settle = true;
            }
        }
        let s = self.sim.plant().state().eta_rad;
        self.setpoint_rad = [s.x, s.y];
        if settle {
            let mut truth = StepTruth::default();
            self.sim
                .advance(self.setpoint_rad, self.cfg.settle_s, &mut truth);
            if truth.crashed {
                return Err(EnvError::Setup(
                    "the vehicle crashed while settling an episode's start".into(),
                ));
            }
        }
        self.target_xz_m = target_xz_m;
        self.steps = 0;
        Ok(self.observe())
    }

    /// The noise-free variant of a config (the evaluation's: see [`super::eval`]).
    pub fn noise_free(cfg: &EnvConfig) -> EnvConfig {
        let mut c = cfg.clone();
        c.mocap.pos_sigma_m = 0.0;
        c.mocap.att_sigma_rad = 0.0;
        c.mocap.drop_prob = 0.0;
        c.autopilot.gyro_sigma_rad_s = 0.0;
        c
    }

    /// Map an action in [−1, 1]² to the joint set-points ([`ActionMode`]).
    pub fn setpoint_for(&self, action: [f64; 2]) -> [f64; 2] {
        let a = [
            sanitize(action[0]).clamp(-1.0, 1.0),
            sanitize(action[1]).clamp(-1.0, 1.0),
        ];
        match self.cfg.action {
            ActionMode::Absolute => {
                let map = |r: [f64; 2], u: f64| r[0] + 0.5 * (u + 1.0) * (r[1] - r[0]);
                [
                    map(self.cfg.joint1_rad, a[0]),
                    map(self.cfg.joint2_rad, a[1]),
                ]
            }
            ActionMode::Increment { max_rate_rad_s } => {
                let d = max_rate_rad_s * self.cfg.control_period_s;
                self.cfg.clamp_joints([
                    self.setpoint_rad[0] + a[0] * d,
                    self.setpoint_rad[1] + a[1] * d,
                ])
            }
        }
    }

    /// The action that asks for set-point `q` (inverse of [`Self::setpoint_for`] where it
    /// can be: exact for [`ActionMode::Absolute`], saturating for increments).
    pub fn action_for(&self, q: [f64; 2]) -> [f64; 2] {
        match self.cfg.action {
            ActionMode::Absolute => {
                let inv = |r: [f64; 2], x: f64| 2.0 * (x - r[0]) / (r[1] - r[0]) - 1.0;
                [
                    inv(self.cfg.joint1_rad, q[0]),
                    inv(self.cfg.joint2_rad, q[1]),
                ]
            }
            ActionMode::Increment { max_rate_rad_s } => {
                let d = max_rate_rad_s * self.cfg.control_period_s;
                [
                    ((q[0] - self.setpoint_rad[0]) / d).clamp(-1.0, 1.0),
                    ((q[1] - self.setpoint_rad[1]) / d).clamp(-1.0, 1.0),
                ]
            }
        }
    }

    /// One control period with the servos sent to the action's set-points.
    pub fn step(&mut self, action: [f64; 2]) -> Step {
        let q = self.setpoint_for(action);
        self.step_setpoint(q)
    }

    /// One control period with the servos sent to `q` (bounded to the joint limits): the
    /// IK baseline drives the environment through this.
    pub fn step_setpoint(&mut self, q: [f64; 2]) -> Step {
        let q = self.cfg.clamp_joints([
            sanitize_or(q[0], self.setpoint_rad[0]),
            sanitize_or(q[1], self.setpoint_rad[1]),
        ]);
        let moved = (q[0] - self.setpoint_rad[0]).abs() + (q[1] - self.setpoint_rad[1]).abs();
        self.setpoint_rad = q;
        let mut truth = StepTruth::default();
        self.sim.advance(q, self.cfg.control_period_s, &mut truth);
        self.steps += 1;
        let s = self.sim.plant().state();
        let ee = self
            .geom
            .forward(JointAngles::new(s.eta_rad.x, s.eta_rad.y))
            .ee_xz_m;
        truth.ee_err_m = (ee[0] - self.target_xz_m[0]).hypot(ee[1] - self.target_xz_m[1]);
        let terminal = truth.crashed;
        let reward = if terminal {
            // Crashing ends the episode; give it the worst reward a step can have so that
            // ending early never pays.
            reward_eq16(self.cfg.beta, 0.5, 1.0)
        } else {
            reward_eq16(self.cfg.beta, truth.ee_err_m, truth.pitch_rad)
                + self.cfg.beta_setpoint_per_rad * moved
        };
        Step {
            obs: self.observe(),
            reward,
            done: terminal || self.steps >= self.cfg.episode_steps,
            terminal,
            truth,
        }
    }

    /// The observation now.
    pub fn observe(&self) -> ArmObservation {
        let s = self.sim.plant().state();
        let (pitch, rate) = match &self.sim.lp.estimate() {
            Some(e) => (
                euler_zxy(&e.state.att_w_flu).pitch_rad,
                e.state.rate_b_rad_s.y,
            ),
            None => (euler_zxy(&s.att_bw).pitch_rad, s.rate_b_rad_s.y),
        };
        let pose = self
            .geom
            .forward(JointAngles::new(s.eta_rad.x, s.eta_rad.y));
        ArmObservation {
            pitch_rad: pitch,
            pitch_rate_rad_s: rate,
            eta_rad: [s.eta_rad.x, s.eta_rad.y],
            eta_rate_rad_s: [s.eta_rate_rad_s.x, s.eta_rate_rad_s.y],
            elbow_xz_m: pose.elbow_xz_m,
            ee_xz_m: pose.ee_xz_m,
            target_xz_m: self.target_xz_m,
            setpoint_rad: self.setpoint_rad,
            joint_limits: self.cfg.joint_limits(),
        }
    }

    /// The truth's joint angles now (for tests and the evaluation).
    pub fn joint_angles_rad(&self) -> [f64; 2] {
        let s = self.sim.plant().state().eta_rad;
        [s.x, s.y]
    }

    /// Sim time since the environment was built (warm-up included), s.
    pub fn sim_time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// The settled hover's mass estimate, kg, and the plant's true mass (a sanity check).
    pub fn mass_estimate_kg(&self) -> (f64, f64) {
        (
            self.sim
                .lp
                .companion()
                .controller()
                .mass_estimate_kg()
                .unwrap_or(f64::NAN),
            self.sim.plant().total_mass_kg(),
        )
    }

    /// The vehicle's position now (world, m).
    pub fn position_w_m(&self) -> [f64; 3] {
        let p = self.sim.plant().state().pos_w_m;
        [p.x, p.y, p.z]
    }
}

fn sanitize(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

fn sanitize_or(x: f64, or: f64) -> f64 {
    if x.is_finite() { x } else { or }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick() -> EnvConfig {
        EnvConfig {
            warmup_s: 8.0,
            episode_steps: 30,
            ..EnvConfig::default()
        }
    }

    #[test]
    fn given_a_copy_when_both_fly_on_then_they_agree_bit_for_bit() {
        // The companion's controller is a trait object, copied through `clone_box`: the copy
        // must still be the same loop, or episodes would not start from the settled hover.
        let cfg = quick();
        let mut a = HoverSim::new(&cfg, Rng::new(5)).unwrap();
        let hang = [ARM_DOWN, 0.0];
        a.advance(hang, 2.0, &mut StepTruth::default());
        let mut b = a.clone();
        let (mut ta, mut tb) = (StepTruth::default(), StepTruth::default());
        for goal in [[ARM_DOWN + 0.4, 0.3], [ARM_DOWN - 0.2, -0.5]] {
            a.advance(goal, 0.5, &mut ta);
            b.advance(goal, 0.5, &mut tb);
        }
        assert_eq!(ta, tb);
        assert_eq!(a.plant().state(), b.plant().state());
        assert_eq!(a.lp.estimate(), b.lp.estimate());
        assert_eq!(a.lp.target(), b.lp.target());
        assert_eq!(a.lp.counts(), b.lp.counts());
        let m = |h: &HoverSim| h.lp.companion().controller().mass_estimate_kg();
        assert_eq!(m(&a), m(&b));
        assert_eq!(a.lp.companion().counters(), b.lp.companion().counters());
    }

    #[test]
    fn reward_eq16_by_hand() {
        // 3-4-5: a 5 cm error and 0.02 rad of pitch (either sign).
        let e = (0.03f64).hypot(0.04);
        assert!((reward_eq16(PAPER_BETA, e, 0.02) - (-95.0 * 0.05 - 50.0 * 0.02)).abs() < 1e-12);
        assert_eq!(
            reward_eq16(PAPER_BETA, e, -0.02),
            reward_eq16(PAPER_BETA, e, 0.02)
        );
        assert_eq!(reward_eq16(PAPER_BETA, 0.0, 0.0), 0.0);
        assert!((reward_eq16([-1.0, -2.0], 0.1, -0.3) - (-0.1 - 0.6)).abs() < 1e-12);
    }

    #[test]
    fn given_a_step_when_rewarded_then_the_reward_is_eq16_of_that_steps_truth() {
        let mut env = ArmEnv::new(quick(), 3).unwrap();
        env.reset().unwrap();
        let s = env.step([0.3, -0.2]);
        let want = reward_eq16(PAPER_BETA, s.truth.ee_err_m, s.truth.pitch_rad);
        assert_eq!(s.reward, want);
        // The error is the truth's end effector against the target.
        let q = env.joint_angles_rad();
        let ee = env.geometry().forward(JointAngles::new(q[0], q[1])).ee_xz_m;
        let t = env.target_xz_m();
        assert!(((ee[0] - t[0]).hypot(ee[1] - t[1]) - s.truth.ee_err_m).abs() < 1e-12);
    }

    #[test]
    fn given_a_setpoint_penalty_when_the_setpoint_moves_then_the_reward_drops_by_it() {
        let cfg = EnvConfig {
            beta_setpoint_per_rad: -5.0,
            ..quick()
        };
        let mut env = ArmEnv::new(cfg, 3).unwrap();
        let o = env.reset().unwrap();
        let q = [o.setpoint_rad[0] + 0.1, o.setpoint_rad[1] - 0.05];
        let s = env.step_setpoint(q);
        let want = reward_eq16(PAPER_BETA, s.truth.ee_err_m, s.truth.pitch_rad) - 5.0 * 0.15;
        assert!((s.reward - want).abs() < 1e-9, "{} vs {want}", s.reward);
        // Holding the set-point costs nothing extra.
        let s = env.step_setpoint(q);
        let want = reward_eq16(PAPER_BETA, s.truth.ee_err_m, s.truth.pitch_rad);
        assert!((s.reward - want).abs() < 1e-12);
    }

    #[test]
    fn given_one_seed_when_run_twice_then_the_episodes_are_identical() {
        let run = |seed: u64| {
            let mut env = ArmEnv::new(quick(), seed).unwrap();
            let mut out = Vec::new();
            for _ in 0..2 {
                let o = env.reset().unwrap();
                out.push((o.target_xz_m[0], o.pitch_rad));
                for k in 0..30 {
                    let a = [((k as f64) * 0.3).sin(), -0.5];
                    let s = env.step(a);
                    out.push((s.reward, s.obs.pitch_rad));
                    if s.done {
                        assert_eq!(k, 29, "the episode ends at its length");
                        break;
                    }
                }
            }
            out
        };
        let a = run(11);
        assert_eq!(a, run(11));
        assert_ne!(a, run(12));
    }

    #[test]
    fn sampled_targets_are_reachable_within_the_limits_and_below_the_frame() {
        let cfg = EnvConfig::default();
        let geom = ArmGeometry::new(0.135, 0.105);
        let mut rng = Rng::new(4);
        for _ in 0..500 {
            let (t, q) = sample_target(&cfg, &geom, &mut rng);
            assert_eq!(cfg.clamp_joints(q), q);
            assert!(t[1] <= cfg.target_max_z_m);
            let ik = ik_setpoint(&cfg, &geom, t, [ARM_DOWN, 0.0]).expect("an IK solution");
            let p = geom.forward(JointAngles::new(ik[0], ik[1])).ee_xz_m;
            assert!((p[0] - t[0]).hypot(p[1] - t[1]) < 1e-9);
        }
    }

    #[test]
    fn given_folded_sampling_then_that_share_of_targets_needs_the_elbow_folded() {
        let cfg = EnvConfig {
            target_sampling: "folded:0.5:1.5".parse().unwrap(),
            ..EnvConfig::default()
        };
        cfg.validate().unwrap();
        let geom = ArmGeometry::new(0.135, 0.105);
        let mut rng = Rng::new(4);
        let n = 2000;
        let mut folded = 0;
        for _ in 0..n {
            let (t, q) = sample_training_target(&cfg, &geom, &mut rng);
            assert_eq!(cfg.clamp_joints(q), q);
            assert!(t[1] <= cfg.target_max_z_m);
            folded += usize::from(q[1].abs() >= 1.5);
        }
        // Half drawn folded, plus the joint-uniform draws that happen to be.
        let joint_share = {
            let mut rng = Rng::new(5);
            (0..n)
                .filter(|_| sample_target(&EnvConfig::default(), &geom, &mut rng).1[1].abs() >= 1.5)
                .count() as f64
                / n as f64
        };
        let share = folded as f64 / n as f64;
        let want = 0.5 + 0.5 * joint_share;
        assert!((share - want).abs() < 0.05, "{share} vs {want}");
        // The default draws exactly as the evaluation does.
        let (mut a, mut b) = (Rng::new(9), Rng::new(9));
        let d = EnvConfig::default();
        for _ in 0..50 {
            assert_eq!(
                sample_training_target(&d, &geom, &mut a),
                sample_target(&d, &geom, &mut b)
            );
        }
        assert!("folded:1.5:1".parse::<TargetSampling>().is_err());
        assert!("folded:0.3".parse::<TargetSampling>().is_err());
        assert_eq!("joint".parse::<TargetSampling>(), Ok(TargetSampling::Joint));
    }

    const ARM_DOWN: f64 = crate::plant::ARM_DOWN_RAD;

    #[test]
    fn absolute_actions_span_the_joint_limits_like_the_policy_spec() {
        let env = ArmEnv::new(quick(), 1).unwrap();
        let cfg = env.config().clone();
        let limits = osprey::arm::spec::JointLimitsSpec {
            min_rad: [cfg.joint1_rad[0], cfg.joint2_rad[0]],
            max_rad: [cfg.joint1_rad[1], cfg.joint2_rad[1]],
        };
        let spec = osprey::arm::spec::ActionSpec::spanning(&limits);
        for a in [[-1.0, 1.0], [0.0, 0.0], [0.37, -0.81], [5.0, f64::NAN]] {
            let q = env.setpoint_for(a);
            let s = spec.map([a[0] as f32, if a[1].is_nan() { 0.0 } else { a[1] as f32 }]);
            assert!(
                (q[0] - s[0]).abs() < 1e-6 && (q[1] - s[1]).abs() < 1e-6,
                "{a:?}"
            );
            assert_eq!(cfg.clamp_joints(q), q);
            let back = env.action_for(q);
            assert!((back[0] - a[0].clamp(-1.0, 1.0)).abs() < 1e-9 || a[0].is_nan());
        }
    }

    #[test]
    fn the_warm_up_settles_the_hover_and_the_mass_estimate() {
        let env = ArmEnv::new(EnvConfig::default(), 1).unwrap();
        let (m_hat, m) = env.mass_estimate_kg();
        assert!((m_hat - m).abs() / m < 0.02, "m̂ {m_hat} vs {m}");
        let p = env.position_w_m();
        assert!((p[0] - 0.5).abs() < 0.01 && p[1].abs() < 0.01 && (p[2] - 1.0).abs() < 0.01);
    }

    #[test]
    fn bad_configs_are_refused_by_name() {
        let e = ArmEnv::new(
            EnvConfig {
                beta: [95.0, -50.0],
                ..EnvConfig::default()
            },
            1,
        )
        .unwrap_err();
        assert!(e.to_string().contains("beta"), "{e}");
        assert!("increment:0".parse::<ActionMode>().is_err());
        assert_eq!(
            "increment:0.5".parse::<ActionMode>(),
            Ok(ActionMode::Increment {
                max_rate_rad_s: 0.5
            })
        );
    }
}
