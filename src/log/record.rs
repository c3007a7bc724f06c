//! What the flight path hands the logger: one [`Tick`] per control tick and the odd
//! [`Event`].
//!
//! These are plain `Copy` data with fixed-size fields (no `Vec`, no `String` in a tick), so
//! enqueueing a tick is a bounded memcpy into a preallocated queue slot: no allocation, no
//! lock held across I/O, never a wait. Turning them into messages (JSON, Euler angles for
//! plotting) happens on the writer thread.
//!
//! Frames follow DESIGN.md: world z-up, body FLU, quaternions body → world; `Stamp`s are on
//! the flight clock (`crate::time`).

use std::borrow::Cow;

use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::time::Stamp;

/// A rigid body as Motive reported it, already in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// Time of validity (camera mid-exposure) on the flight clock.
    pub stamp: Stamp,
    pub pos_w_m: Vector3<f64>,
    /// Body → world.
    pub att_w_b: UnitQuaternion<f64>,
    /// Motive's tracking-valid flag.
    pub tracked: bool,
}

/// The state estimate the controllers used this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateEstimate {
    pub pos_w_m: Vector3<f64>,
    pub vel_w_m_s: Vector3<f64>,
    /// Body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    pub rate_b_rad_s: Vector3<f64>,
    /// Age of the newest mocap sample behind the estimate, s.
    pub age_s: f64,
}

/// The trajectory reference ζd and its derivatives, ψd.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub pos_w_m: Vector3<f64>,
    pub vel_w_m_s: Vector3<f64>,
    pub acc_w_m_s2: Vector3<f64>,
    pub yaw_rad: f64,
}

/// Tracking errors of paper eqs. (20)–(22): e1 = ζ − ζd, e2 = ė1 + c1 e1, e3 = φ − φd,
/// e4 = ė3 + c3 e3, e5 = θ − θd, e6 = ė5 + c5 e5, e7 = ψ − ψd, e8 = ė7 + c7 e7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingErrors {
    pub e1_m: Vector3<f64>,
    pub e2_m_s: Vector3<f64>,
    pub e3_rad: f64,
    pub e4_rad_s: f64,
    pub e5_rad: f64,
    pub e6_rad_s: f64,
    pub e7_rad: f64,
    pub e8_rad_s: f64,
}

/// Adaptive and robust terms: m̂ (27), Î (28), ω̂ = ω0 − δω and δω (30)–(31), per axis
/// ζ (along thrust), φ, θ, ψ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveEstimates {
    pub mass_kg: f64,
    pub inertia_kg_m2: Vector3<f64>,
    /// ω̂ for ζ, φ, θ, ψ.
    pub omega_hat: [f64; 4],
    /// δω for ζ, φ, θ, ψ.
    pub delta_omega: [f64; 4],
    /// The projection's bounds on m̂ (`position.mass_min_kg`, `mass_max_kg`), kg.
    pub mass_bounds_kg: [f64; 2],
}

/// What was sent to the autopilot (SET_ATTITUDE_TARGET), in Osprey's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointSent {
    /// Body FLU → world attitude setpoint.
    pub att_w_flu: UnitQuaternion<f64>,
    pub thrust_n: f64,
    /// The 0..1 value on the wire.
    pub thrust_norm: f64,
    /// Flight-clock time the message left.
    pub sent: Stamp,
}

/// What the autopilot last reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotState {
    /// ATTITUDE, converted to body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    /// HEARTBEAT custom_mode and base_mode.
    pub custom_mode: u32,
    pub base_mode: u8,
    pub armed: bool,
    /// Osprey's name for the mode (`"OFFBOARD"`, `"GUIDED_NOGPS"`, `"LAND"`, …).
    pub mode: &'static str,
}

/// Arm joints: goal sent and position read back, paper convention (η1, η2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmJoints {
    pub goal_rad: Vector2<f64>,
    pub present_rad: Vector2<f64>,
    pub present_vel_rad_s: Vector2<f64>,
    /// The mission holds a payload (between its `pick` and `drop` tasks).
    pub payload_held: bool,
}

/// Longest policy observation the log carries (the arm policy's is 7).
pub const POLICY_OBS_MAX: usize = 16;

/// One policy step: observation in, action out, and whether the shield replaced it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyStep {
    obs: [f32; POLICY_OBS_MAX],
    obs_len: u8,
    pub action: [f32; 2],
    pub shielded: bool,
}

impl PolicyStep {
    /// `None` if the observation is longer than [`POLICY_OBS_MAX`].
    pub fn new(obs: &[f32], action: [f32; 2], shielded: bool) -> Option<Self> {
        let mut buf = [0.0; POLICY_OBS_MAX];
        buf.get_mut(..obs.len())?.copy_from_slice(obs);
        Some(Self {
            obs: buf,
            obs_len: u8::try_from(obs.len()).ok()?,
            action,
            shielded,
        })
    }

    pub fn obs(&self) -> &[f32] {
        self.obs.get(..usize::from(self.obs_len)).unwrap_or(&[])
    }
}

/// Timing of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickTiming {
    /// Time spent computing the tick, µs.
    pub compute_us: f64,
    /// NatNet datagram read → SET_ATTITUDE_TARGET written, µs (`None` if nothing was sent
    /// or the tick had no frame).
    pub mocap_to_setpoint_us: Option<f64>,
    /// Camera mid-exposure of the newest vehicle frame → SET_ATTITUDE_TARGET written, ms
    /// (`None` if nothing was sent): the age of the data the command came from.
    pub mocap_age_ms: Option<f64>,
    /// The longest any NatNet datagram waited in the socket queue (kernel arrival → read)
    /// since the last tick, µs (`None` on a tick without a frame).
    pub queue_delay_us: Option<f64>,
    /// Motive's frame number of the newest vehicle frame the estimator holds (the one
    /// `mocap_age_ms` is the age of).
    pub frame: Option<i32>,
}

/// Everything logged for one control tick. Optional parts are absent when that device is
/// not in use (no target body, no arm, no policy this tick); the channel is then skipped
/// for this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Tick number since the log was opened.
    pub seq: u64,
    /// Time of validity of the tick (the vehicle mocap frame that triggered it).
    pub stamp: Stamp,
    pub mocap_vehicle: BodyPose,
    pub mocap_target: Option<BodyPose>,
    pub estimate: StateEstimate,
    pub reference: Reference,
    pub errors: TrackingErrors,
    pub adaptive: AdaptiveEstimates,
    pub setpoint: Option<SetpointSent>,
    pub autopilot: Option<AutopilotState>,
    pub arm: Option<ArmJoints>,
    pub policy: Option<PolicyStep>,
    pub timing: TickTiming,
}

impl Tick {
    /// A level vehicle at the origin with everything present and zero errors: a base for
    /// tests and benchmarks to modify.
    pub fn example(seq: u64, stamp: Stamp) -> Self {
        let level = UnitQuaternion::identity();
        let pose = BodyPose {
            stamp,
            pos_w_m: Vector3::zeros(),
            att_w_b: level,
            tracked: true,
        };
        Self {
            seq,
            stamp,
            mocap_vehicle: pose,
            mocap_target: Some(pose),
            estimate: StateEstimate {
                pos_w_m: Vector3::zeros(),
                vel_w_m_s: Vector3::zeros(),
                att_w_flu: level,
                rate_b_rad_s: Vector3::zeros(),
                age_s: 0.0,
            },
            reference: Reference {
                pos_w_m: Vector3::zeros(),
                vel_w_m_s: Vector3::zeros(),
                acc_w_m_s2: Vector3::zeros(),
                yaw_rad: 0.0,
            },
            errors: TrackingErrors {
                e1_m: Vector3::zeros(),
                e2_m_s: Vector3::zeros(),
                e3_rad: 0.0,
                e4_rad_s: 0.0,
                e5_rad: 0.0,
                e6_rad_s: 0.0,
                e7_rad: 0.0,
                e8_rad_s: 0.0,
            },
            adaptive: AdaptiveEstimates {
                mass_kg: 1.65,
                inertia_kg_m2: Vector3::new(0.02, 0.02, 0.04),
                omega_hat: [0.0; 4],
                delta_omega: [0.0; 4],
                mass_bounds_kg: [0.8, 1.8],
            },
            setpoint: Some(SetpointSent {
                att_w_flu: level,
                thrust_n: 16.2,
                thrust_norm: 0.48,
                sent: stamp,
            }),
            autopilot: Some(AutopilotState {
                att_w_flu: level,
                custom_mode: 6 << 16,
                base_mode: 0x81 | 0x08,
                armed: true,
                mode: "OFFBOARD",
            }),
            arm: Some(ArmJoints {
                goal_rad: Vector2::new(4.71, 0.0),
                present_rad: Vector2::new(4.71, 0.0),
                present_vel_rad_s: Vector2::zeros(),
                payload_held: false,
            }),
            policy: PolicyStep::new(&[0.0; 7], [0.0, 0.0], false),
            timing: TickTiming {
                compute_us: 50.0,
                mocap_to_setpoint_us: Some(120.0),
                mocap_age_ms: Some(6.2),
                queue_delay_us: Some(35.0),
                frame: Some(4711),
            },
        }
    }
}

/// Severity of an event, with the values of `foxglove.Log`'s `level` enum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
    Fatal = 5,
}

impl Level {
    pub fn from_foxglove(n: u8) -> Option<Self> {
        Some(match n {
            1 => Level::Debug,
            2 => Level::Info,
            3 => Level::Warning,
            4 => Level::Error,
            5 => Level::Fatal,
            _ => return None,
        })
    }
}

/// Something that happened: a guard firing, a mode change, a mission phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub stamp: Stamp,
    pub level: Level,
    /// Who says so (`"guard.mocap"`, `"mission"`, `"autopilot"`).
    pub source: &'static str,
    /// Static text costs nothing to enqueue; formatted text allocates once.
    pub message: Cow<'static, str>,
}
