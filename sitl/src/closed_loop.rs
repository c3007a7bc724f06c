//! The one closed loop of the in-process worlds: the fast SITL ([`crate::fast::run`]) and the
//! DDPG training environment ([`crate::train::env`]) both fly it.
//!
//! ```text
//!  World::mission ─▶ Companion::tick (the code `fly` runs) ─▶ attitude + thrust ─▶ setpoint
//!        ▲               ▲ one tick per arrived mocap frame                      latency queue
//!        │         mocap delivery queue ◀── truth at the frame's time                 ▼
//!        │         (latency, noise, drops)    of validity          emulated autopilot inner loop
//!  arm goal (tick output) ─▶ servo model ─▶ joint torques ─▶ coupled plant ◀── motor speeds
//! ```
//!
//! One [`ClosedLoop::step`] is one physics step (1 kHz): a mocap frame is taken when one is
//! due (position and attitude noise, then the drop draw), every frame whose latency has passed
//! is delivered to [`Companion::tick`], the setpoints whose latency has passed reach the
//! autopilot, which measures its own attitude and gyro rates (truth + gyro noise, drawn after
//! the frame's noise) and flies the plant with the servos on the arm. What differs between the
//! worlds is a [`World`]: the mission (reference and arm goal), faults in the tick's inputs,
//! and what to keep of each tick; the caller does everything else between steps (payload
//! events, the agent's arm set-points, crash rules, rewards) on [`ClosedLoop::plant`].
//!
//! The emulated autopilot answers the companion's LAND with its own descent (level, 0.5 m/s
//! on its vertical-speed estimate) and, at `pilot_takeover_s`, leaves the companion's mode
//! for a level hover of its own (an RC "altitude hold" in spirit).
//!
//! **Copies.** Training restarts every episode from one settled hover: a [`ClosedLoop`] is
//! `Clone`, companion included (every position controller is, `CloneController`), and a
//! copy flies on exactly as the original would (tested below).

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::Config;
use osprey::control::registry;
use osprey::estimate::{Estimate, MocapSample};
use osprey::runtime::guards::servo::ServoSample;
use osprey::runtime::tick::{
    ArmInput, AutopilotInput, Companion, FlightCommand, MissionInput, TickInputs, TickOutputs,
};
use osprey::time::Stamp;

use crate::fast::scenario::MocapSpec;
use crate::fast::servo::ArmServos;
use crate::inner::{AttitudeTarget, InnerLoop, Measured};
use crate::motive::rng::Rng;
use crate::plant::{Contact, Plant, PlantError, PlantInput, RotorParams, euler_zxy, rotors};

/// Descent rate of the emulated autopilot's LAND.
pub const LAND_SPEED_M_S: f64 = 0.5;

/// What a world gives the companion and keeps of it; the loop does the rest.
pub trait World {
    /// The mission at `t_s` (the frame's arrival): the position reference and the arm goal.
    fn mission(&mut self, t_s: f64, plant: &Plant) -> Mission;
    /// Change the healthy inputs the loop built (faults: a mocap blackout sets `mocap` to
    /// `None`, and the frame counts as dropped).
    fn perturb(&mut self, _t_s: f64, _inputs: &mut TickInputs) {}
    /// What the tick answered; `lp` is the loop after the tick's command was applied.
    fn ticked(&mut self, _t_s: f64, _lp: &ClosedLoop, _out: &TickOutputs) {}
}

/// The mission's part of a tick's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mission {
    pub reference: osprey::control::position::PositionSetpoint,
    pub arm_goal_rad: Option<[f64; 2]>,
}

/// Everything a loop starts from.
#[derive(Debug, Clone)]
pub struct LoopSetup {
    pub plant: Plant,
    pub inner: InnerLoop,
    pub servos: ArmServos,
    /// The rotors as the autopilot knows them (its mixer's; the plant's may differ): its
    /// LAND's hover thrust and the base wrench the servo model sees.
    pub rotors: RotorParams,
    pub mocap: MocapSpec,
    pub setpoint_latency_s: f64,
    pub gyro_sigma_rad_s: f64,
    pub plant_rate_hz: f64,
    /// Every noise draw of the loop comes from it.
    pub rng: Rng,
    /// What the autopilot flies before the first setpoint arrives.
    pub target: AttitudeTarget,
    pub arm_goal_rad: [f64; 2],
    /// The pilot switches the autopilot out of the companion's mode at this time.
    pub pilot_takeover_s: Option<f64>,
}

/// What happened in one step that a world may want to flag.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepReport {
    /// The pilot took the vehicle in this step (first time only).
    pub pilot_took_over: bool,
    /// The inner loop refused this step's input (the motors kept their speeds).
    pub autopilot_error: bool,
    /// The plant refused the step: the flight is over.
    pub plant_error: Option<PlantError>,
}

/// Frame and setpoint counts (the scorecard's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounts {
    pub frames_rx: u64,
    pub frames_dropped: u64,
    pub setpoints_tx: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error("closed loop: {0}")]
    Companion(#[from] osprey::runtime::tick::TickError),
    #[error("closed loop: {0}")]
    Controller(#[from] registry::RegistryError),
}

/// Everything of the loop but the companion (plain data, `Clone`).
#[derive(Debug, Clone)]
struct Rig {
    plant: Plant,
    inner: InnerLoop,
    servos: ArmServos,
    rotors: RotorParams,
    mocap: MocapSpec,
    setpoint_latency_s: f64,
    gyro_sigma_rad_s: f64,
    dt_s: f64,
    rng: Rng,
    /// Plant steps taken; time = k · dt (no drift from summing).
    k: u64,
    next_frame_s: f64,
    frames: VecDeque<(f64, MocapSample)>,
    setpoints: VecDeque<(f64, AttitudeTarget)>,
    target: AttitudeTarget,
    arm_goal_rad: [f64; 2],
    last_joint_torque_nm: [f64; 2],
    pilot_takeover_s: Option<f64>,
    pilot: bool,
    landing: bool,
    land_commanded_s: Option<f64>,
    last_tick: Option<Stamp>,
    counts: LinkCounts,
}

/// The plant, the mocap and setpoint queues, the emulated autopilot, the servos and the
/// companion, stepped one physics step at a time (see the module docs).
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    rig: Rig,
    companion: Companion,
}

impl ClosedLoop {
    /// A loop around `companion` (built from its config, started at [`Stamp::ZERO`]).
    pub fn new(setup: LoopSetup, companion: Companion) -> Self {
        let LoopSetup {
            plant,
            inner,
            servos,
            rotors,
            mocap,
            setpoint_latency_s,
            gyro_sigma_rad_s,
            plant_rate_hz,
            rng,
            target,
            arm_goal_rad,
            pilot_takeover_s,
        } = setup;
        Self {
            rig: Rig {
                plant,
                inner,
                servos,
                rotors,
                mocap,
                setpoint_latency_s,
                gyro_sigma_rad_s,
                dt_s: 1.0 / plant_rate_hz,
                rng,
                k: 0,
                next_frame_s: 0.0,
                frames: VecDeque::new(),
                setpoints: VecDeque::new(),
                target,
                arm_goal_rad,
                last_joint_torque_nm: [0.0; 2],
                pilot_takeover_s,
                pilot: false,
                landing: false,
                land_commanded_s: None,
                last_tick: None,
                counts: LinkCounts::default(),
            },
            companion,
        }
    }

    /// A loop whose companion flies the registry's `controller` with `cfg`.
    pub fn flying(setup: LoopSetup, cfg: &Config, controller: &str) -> Result<Self, LoopError> {
        let c = Companion::new(cfg, registry::build(controller, cfg)?, Stamp::ZERO)?;
        Ok(Self::new(setup, c))
    }

    pub fn plant(&self) -> &Plant {
        &self.rig.plant
    }

    /// For changes between steps (a payload picked or dropped, the arm placed).
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.rig.plant
    }

    pub fn servos(&self) -> &ArmServos {
        &self.rig.servos
    }

    pub fn set_servos(&mut self, servos: ArmServos) {
        self.rig.servos = servos;
    }

    pub fn inner(&self) -> &InnerLoop {
        &self.rig.inner
    }

    pub fn companion(&self) -> &Companion {
        &self.companion
    }

    pub fn set_rng(&mut self, rng: Rng) {
        self.rig.rng = rng;
    }

    /// Send the servos to `goal` now (the next tick's arm goal replaces it).
    pub fn set_arm_goal(&mut self, goal_rad: [f64; 2]) {
        self.rig.arm_goal_rad = goal_rad;
    }

    pub fn dt_s(&self) -> f64 {
        self.rig.dt_s
    }

    /// Time of the next step, s.
    pub fn time_s(&self) -> f64 {
        self.rig.k as f64 * self.rig.dt_s
    }

    /// What the autopilot is flying now.
    pub fn target(&self) -> &AttitudeTarget {
        &self.rig.target
    }

    /// Joint torques applied in the last plant step, N·m.
    pub fn last_joint_torque_nm(&self) -> [f64; 2] {
        self.rig.last_joint_torque_nm
    }

    /// The companion asked for LAND and the autopilot is landing.
    pub fn landing(&self) -> bool {
        self.rig.landing
    }

    pub fn land_commanded_s(&self) -> Option<f64> {
        self.rig.land_commanded_s
    }

    pub fn counts(&self) -> LinkCounts {
        self.rig.counts
    }

    /// The companion's estimate at its last tick.
    pub fn estimate(&self) -> Option<Estimate> {
        self.rig
            .last_tick
            .and_then(|now| self.companion.estimate_at(now))
    }

    /// One physics step (see the module docs).
    pub fn step(&mut self, world: &mut impl World) -> StepReport {
        let mut report = StepReport::default();
        let t = self.time_s();
        self.take_frame(t);
        // The companion: one tick per frame that has arrived.
        while self
            .rig
            .frames
            .front()
            .is_some_and(|(due, _)| *due <= t + 1e-9)
        {
            let Some((_, sample)) = self.rig.frames.pop_front() else {
                break;
            };
            self.tick(t, sample, world);
        }
        let r = &mut self.rig;
        while r.setpoints.front().is_some_and(|(due, _)| *due <= t + 1e-9) {
            if let Some((_, sp)) = r.setpoints.pop_front() {
                r.target = sp;
            }
        }
        if r.pilot_takeover_s.is_some_and(|at| t >= at) && !r.landing {
            report.pilot_took_over = !r.pilot;
            r.pilot = true;
            r.target = autopilot_land(&r.plant, &r.rotors, 0.0);
        }
        if r.landing {
            r.target = autopilot_land(&r.plant, &r.rotors, LAND_SPEED_M_S);
        }
        let s = *r.plant.state();
        let rng = &mut r.rng;
        let gyro =
            Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * r.gyro_sigma_rad_s;
        let meas = Measured {
            att_w_flu: s.att_bw,
            rate_b_rad_s: s.rate_b_rad_s + gyro,
        };
        let motors = match r.inner.step(&r.target, &meas, r.dt_s) {
            Ok(c) => c.motor_rad_s,
            Err(_) => {
                report.autopilot_error = true;
                s.motor_rad_s
            }
        };
        let g = r.plant.env().gravity_m_s2;
        let q = s.configuration();
        // One evaluation of the dynamics blocks for the servo model (the sweep of `osprey
        // tune` flies hundreds of these loops; identical to mass_matrix + bias bit for bit).
        let (m, b) = r.plant.model().mass_matrix_and_bias(&q, &s.nu(), g);
        let rw = rotors::wrench(&r.rotors, &s.motor_rad_s);
        let f_w = s.att_bw * Vector3::new(0.0, 0.0, rw.thrust_n);
        let base_force = nalgebra::SVector::<f64, 6>::from_iterator(
            f_w.iter().chain(rw.torque_b_nm.iter()).copied(),
        );
        let joint_torque_nm = r.servos.torques(
            r.arm_goal_rad,
            &s.eta_rad,
            &s.eta_rate_rad_s,
            &m,
            &b,
            &base_force,
            r.plant.contact() == Contact::Grounded,
            r.dt_s,
        );
        r.last_joint_torque_nm = joint_torque_nm;
        let input = PlantInput {
            motor_cmd_rad_s: motors,
            joint_torque_nm,
        };
        r.k += 1;
        report.plant_error = r.plant.step(&input, r.dt_s).err();
        report
    }

    /// Motive: a frame of the truth at its time of validity, delivered after the latency.
    fn take_frame(&mut self, t: f64) {
        let r = &mut self.rig;
        if t + 1e-9 < r.next_frame_s {
            return;
        }
        r.next_frame_s += 1.0 / r.mocap.rate_hz;
        let s = r.plant.state();
        let m = &r.mocap;
        let rng = &mut r.rng;
        let noise_p = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * m.pos_sigma_m;
        let noise_a =
            Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * m.att_sigma_rad;
        let lost = m.drop_prob > 0.0 && rng.uniform() < m.drop_prob;
        if lost {
            r.counts.frames_dropped += 1;
        } else {
            r.frames.push_back((
                t + m.latency_s,
                MocapSample {
                    stamp: Stamp::from_secs_f64(t),
                    pos_w_m: s.pos_w_m + noise_p,
                    att_w_flu: s.att_bw * UnitQuaternion::from_scaled_axis(noise_a),
                },
            ));
        }
    }

    /// One companion tick on an arrived frame: the world stands in for a healthy autopilot
    /// link (alive, in the companion's mode until the pilot takes over) and servo bus.
    fn tick(&mut self, t: f64, sample: MocapSample, world: &mut impl World) {
        let now = Stamp::from_secs_f64(t);
        let r = &self.rig;
        let mission = world.mission(t, &r.plant);
        let s = r.plant.state();
        let mut inputs = TickInputs {
            mocap: Some(sample),
            target: None,
            autopilot: AutopilotInput {
                heartbeat_last: Some(now),
                // An in-process world has no attitude stream to find a hole in.
                stream_hole_s: None,
                state: Some(autopilot_state(&s.att_bw, r.pilot)),
                in_companion_mode: !r.pilot,
            },
            arm: Some(ArmInput {
                present_rad: [s.eta_rad.x, s.eta_rad.y],
                present_vel_rad_s: [s.eta_rate_rad_s.x, s.eta_rate_rad_s.y],
                servo: ServoSample::healthy(now),
            }),
            mission: MissionInput {
                reference: mission.reference,
                arm_goal_rad: mission.arm_goal_rad,
                engaged: true,
                payload_held: r.plant.payload().is_some(),
            },
            policy: None,
            policy_obs: None,
        };
        world.perturb(t, &mut inputs);
        let r = &mut self.rig;
        if inputs.mocap.is_some() {
            r.counts.frames_rx += 1;
        } else {
            r.counts.frames_dropped += 1;
        }
        let out = self.companion.tick(now, &inputs);
        r.last_tick = Some(now);
        if let Some(goal) = out.arm_goal_rad {
            r.arm_goal_rad = goal;
        }
        match out.command {
            FlightCommand::Attitude(c) => {
                r.setpoints.push_back((
                    t + r.setpoint_latency_s,
                    AttitudeTarget {
                        att_w_flu: c.att_w_flu,
                        thrust_norm: c.thrust_norm,
                    },
                ));
                r.counts.setpoints_tx += 1;
            }
            FlightCommand::Land => {
                if !r.landing {
                    r.land_commanded_s = Some(t);
                }
                r.landing = true;
            }
            FlightCommand::Idle => {}
        }
        world.ticked(t, self, &out);
    }
}

/// What the in-process autopilot reports: its attitude, armed, in the companion's mode
/// (PX4 OFFBOARD) until the pilot takes over (POSCTL).
fn autopilot_state(
    att_w_flu: &UnitQuaternion<f64>,
    pilot: bool,
) -> osprey::log::record::AutopilotState {
    osprey::log::record::AutopilotState {
        att_w_flu: *att_w_flu,
        custom_mode: if pilot { 3 << 16 } else { 6 << 16 },
        base_mode: 0x81 | 0x08,
        armed: true,
        mode: if pilot { "POSCTL" } else { "OFFBOARD" },
    }
}

/// The emulated autopilot's own LAND (what PX4's and ArduPilot's land modes do once the
/// companion asks for it): level attitude, descend at `speed_m_s` on its own vertical-speed
/// estimate (the truth here), with the thrust it knows hovers the vehicle.
fn autopilot_land(plant: &Plant, rotors: &RotorParams, speed_m_s: f64) -> AttitudeTarget {
    const GAIN_PER_M_S: f64 = 0.6;
    let g = plant.env().gravity_m_s2;
    let full_scale = 4.0 * rotors.k_f * rotors.speed_max_rad_s.powi(2);
    let hover = plant.total_mass_kg() * g / full_scale;
    let vz = plant.state().vel_w_m_s.z;
    let yaw = euler_zxy(&plant.state().att_bw).yaw_rad;
    AttitudeTarget {
        att_w_flu: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        thrust_norm: (hover * (1.0 + GAIN_PER_M_S * (-speed_m_s - vz))).clamp(0.0, 1.0),
    }
}
