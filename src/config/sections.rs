//! The config sections, one struct per module that reads it.
//!
//! Units are in the field names (`_kg`, `_m`, `_hz`, `_ms`, `_rad`); the allowed ranges and
//! one-line docs of every field are in [`super::reference`], which `validate()` enforces.

use serde::{Deserialize, Serialize};

pub use crate::control::projection::ProjectionKind;
pub use crate::frames::UpAxis;

use super::Violation;
use super::reference::{self, check_section};

/// Nominal vehicle: what the controller may know. The plant's true parameters are in the
/// simulator's vehicle file and are deliberately not readable from here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    pub name: String,
    pub quad_mass_kg: f64,
    pub arm_mass_kg: f64,
    pub link1_m: f64,
    pub link2_m: f64,
    /// Arm shoulder joint position in the body frame (FLU), metres.
    pub arm_mount_b_m: [f64; 3],
}

impl Default for VehicleConfig {
    fn default() -> Self {
        // The paper's experimental vehicle (Sec. IV-B): F450 ~1.25 kg, arm ~0.4 kg.
        Self {
            name: "f450-xh430".into(),
            quad_mass_kg: 1.25,
            arm_mass_kg: 0.4,
            link1_m: 0.13,
            link2_m: 0.105,
            arm_mount_b_m: [0.0, 0.0, -0.06],
        }
    }
}

impl VehicleConfig {
    /// Nominal total mass the controller starts from, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.quad_mass_kg + self.arm_mass_kg
    }

    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("vehicle", self, out);
    }
}

/// How Motive sends frames: to the multicast group, or unicast to the client that connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MocapTransport {
    Multicast,
    Unicast,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocapConfig {
    /// Address of the Motive PC (frames from any other source are ignored).
    pub server_addr: std::net::Ipv4Addr,
    /// Local interface to receive on (0.0.0.0 = any).
    pub local_addr: std::net::Ipv4Addr,
    pub transport: MocapTransport,
    pub multicast_group: std::net::Ipv4Addr,
    pub data_port: u16,
    pub command_port: u16,
    pub up_axis: UpAxis,
    /// Motive rigid-body name of the vehicle.
    pub vehicle_body: String,
    /// Motive rigid-body name of the object the arm reaches for, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_body: Option<String>,
    /// NatNet version ("X.Y") for servers whose command channel is blocked; normally asked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub natnet_version: Option<String>,
    pub expected_rate_hz: f64,
}

impl Default for MocapConfig {
    fn default() -> Self {
        Self {
            server_addr: std::net::Ipv4Addr::LOCALHOST,
            local_addr: std::net::Ipv4Addr::UNSPECIFIED,
            transport: MocapTransport::Multicast,
            multicast_group: std::net::Ipv4Addr::new(239, 255, 42, 99),
            data_port: 1511,
            command_port: 1510,
            up_axis: UpAxis::Y,
            vehicle_body: "osprey".into(),
            target_body: None,
            natnet_version: None,
            expected_rate_hz: 120.0,
        }
    }
}

impl MocapConfig {
    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("mocap", self, out);
        if !self.multicast_group.is_multicast() {
            out.push(Violation {
                key: "mocap.multicast_group".into(),
                value: format!("\"{}\"", self.multicast_group),
                allowed:
                    "an IPv4 multicast address (224.0.0.0/4); Motive's default is 239.255.42.99"
                        .into(),
                line: None,
            });
        }
        if self.data_port == self.command_port {
            out.push(Violation {
                key: "mocap.command_port".into(),
                value: self.command_port.to_string(),
                allowed: "a port different from mocap.data_port (Motive: data 1511, commands 1510)"
                    .into(),
                line: None,
            });
        }
        if self.vehicle_body.trim().is_empty() {
            out.push(reference::text_violation(
                "mocap.vehicle_body",
                &self.vehicle_body,
                "the Motive rigid-body name of the vehicle",
            ));
        }
        if let Some(v) = &self.natnet_version {
            let ok = v
                .split_once('.')
                .is_some_and(|(a, b)| a.parse::<u8>().is_ok() && b.parse::<u8>().is_ok());
            if !ok {
                out.push(reference::text_violation(
                    "mocap.natnet_version",
                    v,
                    "a version written MAJOR.MINOR, e.g. \"3.0\" or \"4.1\"",
                ));
            }
        }
    }
}

/// Which autopilot firmware is on the Pixhawk: decides the mode (OFFBOARD or GUIDED_NOGPS)
/// and what the `thrust` field of SET_ATTITUDE_TARGET means to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AutopilotProfile {
    Px4,
    Ardupilot,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutopilotConfig {
    pub profile: AutopilotProfile,
    /// `serial:/dev/ttyACM0:921600`, `udpin:0.0.0.0:14540`, `udpout:127.0.0.1:14580`, `tcpout:host:port`.
    pub connection: String,
    pub target_system: u8,
    pub target_component: u8,
    pub companion_system: u8,
    pub companion_component: u8,
    /// Rate of mocap pose forwarded to the autopilot's EKF.
    pub vision_rate_hz: f64,
    /// A mocap pose older than this (now − camera mid-exposure) is never forwarded.
    pub vision_max_age_ms: f64,
    /// Optional GCS endpoint (e.g. QGroundControl) that Osprey routes the autopilot link to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gcs: Option<String>,
    /// Let the GCS's setpoint / manual-control messages through to the autopilot.
    pub gcs_allow_setpoints: bool,
    /// Let the GCS arm, take off, start a mission or select the external mode.
    pub gcs_allow_commands: bool,
    /// MAVLink 2 signing key (32 raw bytes or 64 hex digits, mode 0600); unset = no signing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signing_key_file: Option<String>,
    /// Drop (and count) unsigned frames from the autopilot; needs `signing_key_file`.
    pub require_signing: bool,
    /// The EKF origin Osprey gives ArduPilot (SET_GPS_GLOBAL_ORIGIN): latitude, °.
    pub ekf_origin_lat_deg: f64,
    /// … longitude, °.
    pub ekf_origin_lon_deg: f64,
    /// … altitude above mean sea level, m. ArduPilot takes it as the barometer's field
    /// elevation and scales its motor output for the air density there: the lab's real
    /// elevation on a vehicle, 0 in SITL (the plant flies in sea-level air).
    pub ekf_origin_alt_m: f64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            profile: AutopilotProfile::Px4,
            connection: "serial:/dev/ttyACM0:921600".into(),
            target_system: 1,
            target_component: 1,
            companion_system: 1,
            // MAV_COMP_ID_ONBOARD_COMPUTER
            companion_component: 191,
            vision_rate_hz: 50.0,
            vision_max_age_ms: 50.0,
            gcs: None,
            gcs_allow_setpoints: false,
            gcs_allow_commands: false,
            signing_key_file: None,
            require_signing: false,
            ekf_origin_lat_deg: crate::io::mavlink::link::EKF_ORIGIN.0,
            ekf_origin_lon_deg: crate::io::mavlink::link::EKF_ORIGIN.1,
            ekf_origin_alt_m: crate::io::mavlink::link::EKF_ORIGIN.2,
        }
    }
}

/// The connection-string schemes the MAVLink link understands.
pub const CONNECTION_SCHEMES: [&str; 4] = ["serial", "udpin", "udpout", "tcpout"];

fn connection_ok(s: &str) -> bool {
    let Some((scheme, rest)) = s.split_once(':') else {
        return false;
    };
    if !CONNECTION_SCHEMES.contains(&scheme) {
        return false;
    }
    // Every scheme ends in ":<number>" (baud rate or port).
    rest.rsplit_once(':')
        .is_some_and(|(head, n)| !head.is_empty() && n.parse::<u32>().is_ok_and(|n| n > 0))
}

impl AutopilotConfig {
    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("autopilot", self, out);
        if !connection_ok(&self.connection) {
            out.push(reference::text_violation(
                "autopilot.connection",
                &self.connection,
                "serial:DEVICE:BAUD, udpin:ADDR:PORT, udpout:ADDR:PORT or tcpout:HOST:PORT",
            ));
        }
        if let Some(gcs) = &self.gcs
            && !connection_ok(gcs)
        {
            out.push(reference::text_violation(
                "autopilot.gcs",
                gcs,
                "udpout:ADDR:PORT (e.g. udpout:127.0.0.1:14550), udpin:ADDR:PORT or tcpout:HOST:PORT",
            ));
        }
        if self.require_signing && self.signing_key_file.is_none() {
            out.push(Violation {
                key: "autopilot.require_signing".into(),
                value: "true".into(),
                allowed: "false unless autopilot.signing_key_file is set".into(),
                line: None,
            });
        }
    }
}

/// One arm joint: which servo drives it and how servo ticks map to the paper's joint angle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointConfig {
    pub servo_id: u8,
    /// Servo position (ticks, 4096 per revolution) at which the joint angle is `zero_angle_rad`.
    pub zero_ticks: i32,
    /// Joint angle at `zero_ticks`, in the paper's convention (η1 = 4.71 rad hangs down).
    pub zero_angle_rad: f64,
    /// +1 if increasing ticks increase the joint angle, −1 if the servo is mounted reversed.
    pub direction: i8,
    pub min_rad: f64,
    pub max_rad: f64,
}

impl JointConfig {
    fn joint(servo_id: u8, zero_angle_rad: f64, min_rad: f64, max_rad: f64) -> Self {
        Self {
            servo_id,
            zero_ticks: 2048,
            zero_angle_rad,
            direction: 1,
            min_rad,
            max_rad,
        }
    }
}

impl Default for JointConfig {
    fn default() -> Self {
        Self::joint(1, 0.0, -1.0, 1.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Serial device of the U2D2 (a udev rule in hw/ gives it a stable name).
    pub port: String,
    pub baud: u32,
    /// Longest wait for a whole exchange (instruction and every status packet), ms.
    pub timeout_ms: u32,
    /// Return Delay Time written to each servo (factory 500 µs wastes half the bus), µs.
    pub return_delay_us: u32,
    /// Profile Velocity for flight; also written as the servos' Velocity Limit.
    pub profile_velocity_rad_s: f64,
    /// Profile Acceleration for flight.
    pub profile_accel_rad_s2: f64,
    /// Profile Velocity of `osprey arm move` (bench use: slow).
    pub bench_velocity_rad_s: f64,
    /// Supply voltage below which `arm check` and the health monitor warn.
    pub min_voltage_v: f64,
    /// Servo temperature above which `arm check` and the health monitor warn.
    pub max_temperature_c: f64,
    /// Shoulder joint η1.
    pub joint1: JointConfig,
    /// Elbow joint η2 (relative to link 1).
    pub joint2: JointConfig,
    /// DDPG arm policy (ONNX) that drives `reach` tasks; not set: the arm's inverse
    /// kinematics does. The model must match its spec (`policy_json`) or Osprey refuses
    /// to start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_onnx: Option<String>,
    /// The policy's spec (`arm_policy.json`); not set: `policy_onnx` with `.json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_json: Option<String>,
    /// Fastest change of a joint set-point the policy's safety shield lets through, rad/s.
    pub shield_max_rate_rad_s: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyUSB0".into(),
            baud: 1_000_000,
            timeout_ms: 20,
            return_delay_us: 0,
            // Well under the XH430's ~3.1 rad/s no-load speed: leaves torque for the load.
            profile_velocity_rad_s: 2.0,
            profile_accel_rad_s2: 15.0,
            bench_velocity_rad_s: 0.3,
            // 3S LiPo: 11.1 V nominal, warn before the servos' 9.5 V cut-off.
            min_voltage_v: 10.5,
            // The XH430 shuts down at its 80 °C Temperature Limit.
            max_temperature_c: 70.0,
            // 4.71 rad (3π/2) is the arm hanging straight down; the shoulder swings a
            // half-turn forward/back from there, the elbow folds ±~150°.
            joint1: JointConfig::joint(1, 4.71, 3.15, 6.25),
            joint2: JointConfig::joint(2, 0.0, -2.6, 2.6),
            policy_onnx: None,
            policy_json: None,
            // Just under the XH430's no-load speed: never binds while the servos follow,
            // but a wild policy output becomes a bounded step, not a jump.
            shield_max_rate_rad_s: 3.0,
        }
    }
}

/// Baud rates the XH430 accepts (control table address 8).
pub const XH430_BAUDS: [u32; 8] = [
    9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
];

impl ArmConfig {
    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("arm", self, out);
        if !XH430_BAUDS.contains(&self.baud) {
            out.push(Violation {
                key: "arm.baud".into(),
                value: self.baud.to_string(),
                allowed: format!("one of the XH430's rates {XH430_BAUDS:?}"),
                line: None,
            });
        }
        // An empty path is a typo, not "no policy" (leave the key out for the IK).
        for (key, path) in [
            ("arm.policy_onnx", &self.policy_onnx),
            ("arm.policy_json", &self.policy_json),
        ] {
            if let Some(p) = path.as_deref().filter(|p| p.trim().is_empty()) {
                out.push(reference::text_violation(
                    key,
                    p,
                    "a file path (leave the key out to reach with the inverse kinematics)",
                ));
            }
        }
        for (name, j) in [("arm.joint1", &self.joint1), ("arm.joint2", &self.joint2)] {
            if j.direction != 1 && j.direction != -1 {
                out.push(Violation {
                    key: format!("{name}.direction"),
                    value: j.direction.to_string(),
                    allowed: "1 or -1".into(),
                    line: None,
                });
            }
            if j.min_rad.partial_cmp(&j.max_rad) != Some(std::cmp::Ordering::Less) {
                out.push(Violation {
                    key: format!("{name}.max_rad"),
                    value: j.max_rad.to_string(),
                    allowed: format!("greater than {name}.min_rad = {}", j.min_rad),
                    line: None,
                });
            }
            // Position mode covers one turn: both limits must land on ticks 0..=4095.
            for (key, angle) in [("min_rad", j.min_rad), ("max_rad", j.max_rad)] {
                let ticks = f64::from(j.zero_ticks)
                    + f64::from(j.direction) * (angle - j.zero_angle_rad) * 4096.0
                        / std::f64::consts::TAU;
                if !(0.0..=4095.0).contains(&ticks.round()) {
                    out.push(Violation {
                        key: format!("{name}.{key}"),
                        value: angle.to_string(),
                        allowed: format!(
                            "an angle whose servo position is within 0..=4095 ticks \
                             (this one maps to {:.0} with zero_ticks = {} at {} rad)",
                            ticks, j.zero_ticks, j.zero_angle_rad
                        ),
                        line: None,
                    });
                }
            }
        }
        if self.return_delay_us % 2 != 0 {
            out.push(Violation {
                key: "arm.return_delay_us".into(),
                value: self.return_delay_us.to_string(),
                allowed: "an even number of µs (the register counts 2 µs)".into(),
                line: None,
            });
        }
        if self.bench_velocity_rad_s > self.profile_velocity_rad_s {
            out.push(Violation {
                key: "arm.bench_velocity_rad_s".into(),
                value: self.bench_velocity_rad_s.to_string(),
                allowed: format!(
                    "at most arm.profile_velocity_rad_s = {} (it is also the servos' velocity limit)",
                    self.profile_velocity_rad_s
                ),
                line: None,
            });
        }
        if self.joint1.servo_id == self.joint2.servo_id {
            out.push(Violation {
                key: "arm.joint2.servo_id".into(),
                value: self.joint2.servo_id.to_string(),
                allowed: "an id different from arm.joint1.servo_id (both servos share one bus)"
                    .into(),
                line: None,
            });
        }
    }
}

/// The adaptive/robust position law (paper eqs. 20, 23, 27, 30; `control::position`).
///
/// The defaults are the project's own gains; [`PositionConfig::paper`] is the paper's
/// Sec. IV-A1 set (c1, c2, ρm, m̂(0), ε, d) with the same limits and thrust model. Why the
/// defaults differ: the paper's z gains (c1 = 0.03, c2 = 6.97) put a closed-loop pole at
/// −0.18 rad/s (a 5.6 s time constant in height), and its ρm = 7.07 makes the mass loop ring
/// at ~20 rad/s, which oscillates once the velocity comes from 120 Hz mocap (DESIGN.md). With
/// the defaults every axis has the double pole (s + 3)² (c1 + c2 = 6, 1 + c1 c2 = 9), and ρm
/// puts the mass-adaptation pole near −c1 with the remaining pair well damped (see
/// `control::position` tests and docs/src/architecture.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PositionConfig {
    pub mass_min_kg: f64,
    pub mass_max_kg: f64,
    /// Initial mass estimate m̂(0); must lie within the bounds.
    pub mass_initial_kg: f64,
    /// c1 = diag(x, y, z), 1/s: e2 = ė1 + c1 e1.
    pub c1_per_s: [f64; 3],
    /// c2 = diag(x, y, z), 1/s: gain on e2.
    pub c2_per_s: [f64; 3],
    /// ρm, kg·s²/m²: mass adaptation gain of eq. (27); 0 freezes m̂.
    pub rho_m: f64,
    pub projection: ProjectionKind,
    /// Width of the smooth projection's band inside each bound, kg.
    pub projection_band_kg: f64,
    /// d_ζ of eq. (30): bound on the unmodelled acceleration along thrust, m/s².
    pub robust_d_m_s2: f64,
    /// ε_ζ(0) = a of eq. (30): boundary layer on s_ζ, m/s.
    pub robust_eps_m_s: f64,
    /// b of ε(t) = a·e^{−bt}, 1/s; 0 = constant ε.
    pub robust_eps_decay_per_s: f64,
    /// ω_ζ0: nominal disturbance along thrust, m/s².
    pub robust_w0_m_s2: f64,
    pub max_tilt_rad: f64,
    pub thrust_min_n: f64,
    pub thrust_max_n: f64,
    /// Collective thrust at normalised thrust 1, N (`control::thrust_model`).
    pub thrust_full_scale_n: f64,
    /// Thrust curve k: F = F_fs (k u² + (1 − k) u); 0 = linear (PX4 with THR_MDL_FAC set).
    pub thrust_curve: f64,
}

impl Default for PositionConfig {
    fn default() -> Self {
        Self {
            mass_min_kg: 0.8,
            mass_max_kg: 1.8,
            mass_initial_kg: 1.65,
            c1_per_s: [2.0, 2.0, 2.0],
            c2_per_s: [4.0, 4.0, 4.0],
            rho_m: 0.3,
            projection: ProjectionKind::Discontinuous,
            projection_band_kg: 0.05,
            robust_d_m_s2: 0.2,
            robust_eps_m_s: 0.5,
            robust_eps_decay_per_s: 0.0,
            robust_w0_m_s2: 0.0,
            max_tilt_rad: 0.5,
            thrust_min_n: 2.0,
            thrust_max_n: 30.0,
            thrust_full_scale_n: 34.0,
            thrust_curve: 0.0,
        }
    }
}

impl PositionConfig {
    /// The paper's Sec. IV-A1 gains: c1 = diag(0.63, 0.54, 0.03), c2 = diag(11.97, 12.06,
    /// 6.97), ρm = 7.07, m̂(0) = 0.02 kg, ε = 3, d = 0.01. The simulation had no projection;
    /// the lower bound is put at m̂(0) so that the set is valid, the upper bound is the
    /// experiment's 1.8 kg. Limits and thrust model are the project's.
    pub fn paper() -> Self {
        Self {
            mass_min_kg: 0.02,
            mass_max_kg: 1.8,
            mass_initial_kg: 0.02,
            c1_per_s: [0.63, 0.54, 0.03],
            c2_per_s: [11.97, 12.06, 6.97],
            rho_m: 7.07,
            robust_d_m_s2: 0.01,
            robust_eps_m_s: 3.0,
            ..Self::default()
        }
    }

    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("position", self, out);
        let lt = |a: f64, b: f64| a.partial_cmp(&b) == Some(std::cmp::Ordering::Less);
        if !lt(self.mass_min_kg, self.mass_max_kg) {
            out.push(Violation {
                key: "position.mass_max_kg".into(),
                value: self.mass_max_kg.to_string(),
                allowed: format!(
                    "greater than position.mass_min_kg = {} kg",
                    self.mass_min_kg
                ),
                line: None,
            });
        } else if !(self.mass_min_kg..=self.mass_max_kg).contains(&self.mass_initial_kg) {
            out.push(Violation {
                key: "position.mass_initial_kg".into(),
                value: self.mass_initial_kg.to_string(),
                allowed: format!(
                    "within the projection bounds [{}, {}] kg",
                    self.mass_min_kg, self.mass_max_kg
                ),
                line: None,
            });
        } else if self.projection == ProjectionKind::Smooth
            && !(self.projection_band_kg > 0.0
                && self.projection_band_kg <= (self.mass_max_kg - self.mass_min_kg) / 2.0)
        {
            out.push(Violation {
                key: "position.projection_band_kg".into(),
                value: self.projection_band_kg.to_string(),
                allowed: format!(
                    "> 0 and at most half the bounds' width, {} kg, for the smooth projection",
                    (self.mass_max_kg - self.mass_min_kg) / 2.0
                ),
                line: None,
            });
        }
        if !lt(self.thrust_min_n, self.thrust_max_n) {
            out.push(Violation {
                key: "position.thrust_max_n".into(),
                value: self.thrust_max_n.to_string(),
                allowed: format!(
                    "greater than position.thrust_min_n = {} N",
                    self.thrust_min_n
                ),
                line: None,
            });
        } else if self.thrust_max_n > self.thrust_full_scale_n {
            out.push(Violation {
                key: "position.thrust_max_n".into(),
                value: self.thrust_max_n.to_string(),
                allowed: format!(
                    "at most position.thrust_full_scale_n = {} N",
                    self.thrust_full_scale_n
                ),
                line: None,
            });
        } else if !lt(
            self.mass_max_kg * crate::control::GRAVITY_M_S2,
            self.thrust_max_n,
        ) {
            out.push(Violation {
                key: "position.thrust_max_n".into(),
                value: self.thrust_max_n.to_string(),
                allowed: format!(
                    "more than the weight at position.mass_max_kg, {:.2} N, or the vehicle cannot hover at its upper mass bound",
                    self.mass_max_kg * crate::control::GRAVITY_M_S2
                ),
                line: None,
            });
        }
    }
}

#[cfg(test)]
mod arm_tests {
    use super::*;

    fn violations(arm: ArmConfig) -> Vec<String> {
        let mut out = Vec::new();
        arm.validate(&mut out);
        out.into_iter().map(|v| v.key).collect()
    }

    #[test]
    fn joint_limits_must_map_inside_one_servo_turn() {
        let mut arm = ArmConfig::default();
        // 1.0 rad maps to 2048 + (1.0 − 4.71)·4096/2π ≈ −371 ticks: below the turn.
        arm.joint1.min_rad = 1.0;
        assert_eq!(violations(arm), ["arm.joint1.min_rad"]);
    }

    #[test]
    fn odd_return_delay_and_fast_bench_velocity_are_refused() {
        let arm = ArmConfig {
            return_delay_us: 3,
            bench_velocity_rad_s: 0.9,
            profile_velocity_rad_s: 0.5,
            ..ArmConfig::default()
        };
        assert_eq!(
            violations(arm),
            ["arm.return_delay_us", "arm.bench_velocity_rad_s"]
        );
    }
}

/// Thresholds of the guards (`runtime::guards`): when each one fires and how hard it acts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuardsConfig {
    /// Vehicle mocap older than this: level attitude, descend at `stale_descent_m_s`.
    pub mocap_stale_ms: f64,
    /// Vehicle mocap older than this: LAND through MAVLink (not undone when mocap returns).
    pub mocap_lost_ms: f64,
    /// Descent rate while flying blind on stale mocap.
    pub stale_descent_m_s: f64,
    /// No autopilot HEARTBEAT for this long: the link is lost (LAND once it is back).
    pub heartbeat_timeout_ms: f64,
    /// Nothing at all from the autopilot for this long while it flies in Osprey's mode (at
    /// most PX4's `COM_OF_LOSS_T`, as read): it has taken its own offboard-loss failsafe;
    /// LAND once the link is back, no resume.
    pub link_quiet_ms: f64,
    /// Geofence box corners in the world frame (z up); leaving it lands.
    pub geofence_min_m: [f64; 3],
    pub geofence_max_m: [f64; 3],
    /// Largest attitude-setpoint tilt sent; steeper setpoints are clamped.
    pub setpoint_tilt_max_rad: f64,
    /// Measured tilt above this for `tilt_time_ms` lands.
    pub tilt_max_rad: f64,
    pub tilt_time_ms: f64,
    /// Normalised thrust sent is clamped to [min, max].
    pub thrust_min_norm: f64,
    pub thrust_max_norm: f64,
    /// Thrust pinned at `thrust_max_norm` this long: warning (overweight, or a motor out).
    pub thrust_saturated_ms: f64,
    /// Non-finite controller output is replaced by level-and-descend; for this long, LAND.
    pub nonfinite_land_ms: f64,
    /// No good servo read for this long: hold the arm where it is.
    pub servo_timeout_ms: f64,
    /// Consecutive policy failures after which the shield takes over for the rest of the flight.
    pub policy_failures_to_latch: u32,
    /// m̂ this close to a projection bound counts as pinned.
    pub mass_pinned_tol_kg: f64,
    /// m̂ pinned for this long: warning event (the bounds or the thrust model are wrong).
    pub mass_pinned_s: f64,
    /// Two control ticks further apart than this: the loop stalled (warning).
    pub loop_stall_ms: f64,
    /// This many stalls within 10 s: the companion cannot keep its loop; LAND.
    pub loop_stalls_to_land: u32,
    /// After Ctrl-C / SIGTERM and the LAND it sends, wait at most this long for the disarm
    /// (not at all once the autopilot is silent), then exit and leave the vehicle to the
    /// autopilot's own failsafes.
    pub shutdown_disarm_wait_s: f64,
}

impl Default for GuardsConfig {
    fn default() -> Self {
        Self {
            mocap_stale_ms: 100.0,
            mocap_lost_ms: 1000.0,
            stale_descent_m_s: 0.3,
            // MAVLink's usual link-loss time for a 1 Hz heartbeat (as the MAVLink link's).
            heartbeat_timeout_ms: 3000.0,
            // PX4's default COM_OF_LOSS_T; the vehicle files set 0.5 s (PX4 COM_OF_LOSS_T,
            // ArduPilot GUID_TIMEOUT), and PX4's value, once read, lowers it.
            link_quiet_ms: 1000.0,
            geofence_min_m: [-4.0, -4.0, -0.5],
            geofence_max_m: [4.0, 4.0, 3.0],
            setpoint_tilt_max_rad: 0.6,
            tilt_max_rad: 0.9,
            tilt_time_ms: 300.0,
            thrust_min_norm: 0.05,
            thrust_max_norm: 0.95,
            thrust_saturated_ms: 1000.0,
            nonfinite_land_ms: 500.0,
            servo_timeout_ms: 200.0,
            policy_failures_to_latch: 3,
            mass_pinned_tol_kg: 0.005,
            mass_pinned_s: 5.0,
            // A LAND from a lab ceiling (3 m at PX4's 0.7 m/s, ArduPilot's 0.5 m/s) and the
            // land detector take well under 15 s.
            shutdown_disarm_wait_s: 30.0,
            // As long as mocap may age before it is stale: what the autopilot flies on
            // between two ticks is as old as the gap.
            loop_stall_ms: 100.0,
            loop_stalls_to_land: 3,
        }
    }
}

impl GuardsConfig {
    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("guards", self, out);
        let lt = |a: f64, b: f64| a.partial_cmp(&b) == Some(std::cmp::Ordering::Less);
        if !lt(self.mocap_stale_ms, self.mocap_lost_ms) {
            out.push(Violation {
                key: "guards.mocap_lost_ms".into(),
                value: self.mocap_lost_ms.to_string(),
                allowed: format!(
                    "greater than guards.mocap_stale_ms = {} ms (stale comes before lost)",
                    self.mocap_stale_ms
                ),
                line: None,
            });
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let (lo, hi) = (self.geofence_min_m[i], self.geofence_max_m[i]);
            if !lt(lo, hi) {
                out.push(Violation {
                    key: "guards.geofence_max_m".into(),
                    value: format!("{:?}", self.geofence_max_m),
                    allowed: format!("each corner above geofence_min_m ({axis}: {hi} ≤ {lo})"),
                    line: None,
                });
            }
        }
        if !lt(self.thrust_min_norm, self.thrust_max_norm) {
            out.push(Violation {
                key: "guards.thrust_max_norm".into(),
                value: self.thrust_max_norm.to_string(),
                allowed: format!(
                    "greater than guards.thrust_min_norm = {}",
                    self.thrust_min_norm
                ),
                line: None,
            });
        }
    }
}

/// The companion's control loop (`runtime::run`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Ticks per second: each acts on the newest mocap frame. A faster stream (Motive at
    /// 240 or 360 Hz) does not make the loop faster; a slower one makes it tick per frame.
    pub control_rate_hz: f64,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            // The paper's experiment: 120 Hz mocap, one tick per frame.
            control_rate_hz: 120.0,
        }
    }
}

impl RuntimeConfig {
    pub fn validate(&self, out: &mut Vec<Violation>) {
        check_section("runtime", self, out);
    }
}
