//! The config reference: every key's unit, allowed range and meaning, written once.
//!
//! `validate()` enforces the numeric ranges from this table, `osprey config reference`
//! prints it as the Markdown table that docs/src/configuration.md carries, and a test checks that the
//! table and the structs name exactly the same keys — so the docs cannot go stale.

use serde::Serialize;

use super::{Config, Violation};

/// What values a key accepts.
#[derive(Debug, Clone, Copy)]
pub enum Allowed {
    /// Closed interval `[lo, hi]`; arrays are checked element by element.
    Range(f64, f64),
    /// Half-open interval `(lo, hi]`: strictly positive quantities such as masses.
    AboveTo(f64, f64),
    /// One of a set of words (enforced by serde when parsing).
    OneOf(&'static [&'static str]),
    /// Free text, checked (if at all) by the section's own rules.
    Text,
}

impl Allowed {
    fn accepts(self, x: f64) -> bool {
        match self {
            Allowed::Range(lo, hi) => lo <= x && x <= hi,
            Allowed::AboveTo(lo, hi) => lo < x && x <= hi,
            Allowed::OneOf(_) | Allowed::Text => true,
        }
    }

    fn describe(self, unit: &str) -> String {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        match self {
            Allowed::Range(lo, hi) => format!("{lo} ..= {hi}{unit}"),
            Allowed::AboveTo(lo, hi) => format!("> {lo} and ≤ {hi}{unit}"),
            Allowed::OneOf(words) => words
                .iter()
                .map(|w| format!("\"{w}\""))
                .collect::<Vec<_>>()
                .join(" | "),
            Allowed::Text => "text".into(),
        }
    }
}

/// One documented key.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    /// Dotted path from the file's root, e.g. `vehicle.quad_mass_kg`.
    pub key: &'static str,
    pub unit: &'static str,
    pub allowed: Allowed,
    pub doc: &'static str,
}

const fn f(key: &'static str, unit: &'static str, allowed: Allowed, doc: &'static str) -> Field {
    Field {
        key,
        unit,
        allowed,
        doc,
    }
}

use Allowed::{AboveTo, OneOf, Range, Text};

const U8: Allowed = Range(0.0, 255.0);
const PORT: Allowed = Range(1.0, 65535.0);

/// Every key of [`Config`], in file order.
pub const FIELDS: &[Field] = &[
    f(
        "vehicle.name",
        "",
        Text,
        "Vehicle name, written into every flight log.",
    ),
    f(
        "vehicle.quad_mass_kg",
        "kg",
        AboveTo(0.0, 20.0),
        "Nominal quadrotor mass with battery (paper Sec. IV-B: ~1.25 kg).",
    ),
    f(
        "vehicle.arm_mass_kg",
        "kg",
        Range(0.0, 10.0),
        "Nominal arm mass, both servos and links (paper: ~0.4 kg).",
    ),
    f(
        "vehicle.link1_m",
        "m",
        AboveTo(0.0, 2.0),
        "Shoulder-to-elbow length l1.",
    ),
    f(
        "vehicle.link2_m",
        "m",
        AboveTo(0.0, 2.0),
        "Elbow-to-end-effector length l2.",
    ),
    f(
        "vehicle.arm_mount_b_m",
        "m",
        Range(-1.0, 1.0),
        "Shoulder joint position in the body frame (FLU: x forward, y left, z up).",
    ),
    f(
        "mocap.server_addr",
        "",
        Text,
        "IPv4 address of the Motive PC; NatNet packets from elsewhere are ignored.",
    ),
    f(
        "mocap.local_addr",
        "",
        Text,
        "Local IPv4 interface to receive on (0.0.0.0 = any).",
    ),
    f(
        "mocap.transport",
        "",
        OneOf(&["multicast", "unicast"]),
        "Motive → Streaming → Transmission Type.",
    ),
    f(
        "mocap.multicast_group",
        "",
        Text,
        "Multicast group (Motive default 239.255.42.99).",
    ),
    f(
        "mocap.data_port",
        "",
        PORT,
        "NatNet data port (Motive default 1511).",
    ),
    f(
        "mocap.command_port",
        "",
        PORT,
        "NatNet command port (Motive default 1510).",
    ),
    f(
        "mocap.up_axis",
        "",
        OneOf(&["y", "z"]),
        "Motive → Streaming → Up Axis (Motive's default is Y); positions and orientations are both converted.",
    ),
    f(
        "mocap.vehicle_body",
        "",
        Text,
        "Motive rigid-body name of the vehicle.",
    ),
    f(
        "mocap.target_body",
        "",
        Text,
        "Motive rigid-body name of the object to reach (optional).",
    ),
    f(
        "mocap.natnet_version",
        "",
        Text,
        "Force the NatNet version (\"MAJOR.MINOR\") when the command channel is blocked (optional).",
    ),
    f(
        "mocap.expected_rate_hz",
        "Hz",
        AboveTo(0.0, 1000.0),
        "Motive frame rate (the paper's experiment: 120 Hz).",
    ),
    f(
        "autopilot.profile",
        "",
        OneOf(&["px4", "ardupilot"]),
        "Autopilot firmware: PX4 (OFFBOARD) or ArduPilot Copter (GUIDED_NOGPS, needs GUID_OPTIONS bit 3).",
    ),
    f(
        "autopilot.connection",
        "",
        Text,
        "MAVLink link: serial:DEVICE:BAUD, udpin:ADDR:PORT, udpout:ADDR:PORT or tcpout:HOST:PORT.",
    ),
    f(
        "autopilot.target_system",
        "",
        U8,
        "Autopilot MAVLink system id (0 = lock on to the first autopilot heard).",
    ),
    f(
        "autopilot.target_component",
        "",
        U8,
        "Autopilot MAVLink component id (1 = autopilot).",
    ),
    f(
        "autopilot.companion_system",
        "",
        U8,
        "Osprey's own MAVLink system id (normally the autopilot's).",
    ),
    f(
        "autopilot.companion_component",
        "",
        U8,
        "Osprey's MAVLink component id (191 = onboard computer).",
    ),
    f(
        "autopilot.vision_rate_hz",
        "Hz",
        Range(30.0, 200.0),
        "Rate of mocap pose forwarded to the EKF (PX4 wants 30–50 Hz).",
    ),
    f(
        "autopilot.vision_max_age_ms",
        "ms",
        AboveTo(0.0, 1000.0),
        "A mocap pose older than this (now − camera mid-exposure) is never forwarded to the EKF.",
    ),
    f(
        "autopilot.gcs",
        "",
        Text,
        "GCS endpoint to route the autopilot link to, e.g. udpout:127.0.0.1:14550 (optional).",
    ),
    f(
        "autopilot.gcs_allow_setpoints",
        "",
        OneOf(&["true", "false"]),
        "Let the GCS's setpoint and manual-control messages through to the autopilot (normally blocked).",
    ),
    f(
        "autopilot.gcs_allow_commands",
        "",
        OneOf(&["true", "false"]),
        "Let the GCS arm, take off, start a mission or select OFFBOARD / GUIDED_NOGPS (normally blocked; disarm, LAND, RTL always pass).",
    ),
    f(
        "autopilot.signing_key_file",
        "",
        Text,
        "MAVLink 2 signing key: 32 raw bytes or 64 hex digits, file mode 0600 (optional; unset = unsigned).",
    ),
    f(
        "autopilot.require_signing",
        "",
        OneOf(&["true", "false"]),
        "Drop and count unsigned frames from the autopilot (needs signing_key_file).",
    ),
    f(
        "autopilot.ekf_origin_lat_deg",
        "°",
        Range(-90.0, 90.0),
        "Latitude of the EKF origin Osprey sets on ArduPilot without GPS (any fixed point serves indoors).",
    ),
    f(
        "autopilot.ekf_origin_lon_deg",
        "°",
        Range(-180.0, 180.0),
        "Longitude of that EKF origin.",
    ),
    f(
        "autopilot.ekf_origin_alt_m",
        "m",
        Range(-500.0, 9000.0),
        "Altitude of that EKF origin above sea level: ArduPilot scales its motor output for the air density there. The lab's elevation on a vehicle; 0 in SITL (sea-level air).",
    ),
    f("arm.port", "", Text, "Serial device of the U2D2."),
    f(
        "arm.baud",
        "baud",
        Range(9600.0, 4_500_000.0),
        "Dynamixel bus rate; must match the servos' Baud Rate register.",
    ),
    f(
        "arm.timeout_ms",
        "ms",
        Range(1.0, 1000.0),
        "Longest wait for one bus exchange (instruction + all replies); a silent servo is named after this.",
    ),
    f(
        "arm.return_delay_us",
        "µs",
        Range(0.0, 508.0),
        "Return Delay Time written to the servos (factory 500 µs; 0 lets the bus run fastest).",
    ),
    f(
        "arm.profile_velocity_rad_s",
        "rad/s",
        AboveTo(0.0, 3.1),
        "Profile Velocity in flight, also written as the Velocity Limit (XH430 no-load ≈ 3.1 rad/s at 12 V).",
    ),
    f(
        "arm.profile_accel_rad_s2",
        "rad/s²",
        AboveTo(0.0, 200.0),
        "Profile Acceleration in flight.",
    ),
    f(
        "arm.bench_velocity_rad_s",
        "rad/s",
        AboveTo(0.0, 1.0),
        "Profile Velocity of `osprey arm move` (slow, for the bench).",
    ),
    f(
        "arm.min_voltage_v",
        "V",
        Range(9.5, 16.0),
        "Warn when a servo's input voltage is below this.",
    ),
    f(
        "arm.max_temperature_c",
        "°C",
        Range(0.0, 80.0),
        "Warn when a servo is hotter than this (it shuts down at 80 °C).",
    ),
    f(
        "arm.joint1.servo_id",
        "",
        Range(0.0, 252.0),
        "Dynamixel id of the shoulder servo.",
    ),
    f(
        "arm.joint1.zero_ticks",
        "ticks",
        Range(0.0, 4095.0),
        "Servo position at which the shoulder angle is zero_angle_rad.",
    ),
    f(
        "arm.joint1.zero_angle_rad",
        "rad",
        Range(-7.0, 7.0),
        "Shoulder angle η1 at zero_ticks (4.71 rad = hanging down).",
    ),
    f(
        "arm.joint1.direction",
        "",
        Range(-1.0, 1.0),
        "+1, or −1 if the servo is mounted reversed.",
    ),
    f(
        "arm.joint1.min_rad",
        "rad",
        Range(-7.0, 7.0),
        "Lowest shoulder angle ever commanded.",
    ),
    f(
        "arm.joint1.max_rad",
        "rad",
        Range(-7.0, 7.0),
        "Highest shoulder angle ever commanded.",
    ),
    f(
        "arm.joint2.servo_id",
        "",
        Range(0.0, 252.0),
        "Dynamixel id of the elbow servo.",
    ),
    f(
        "arm.joint2.zero_ticks",
        "ticks",
        Range(0.0, 4095.0),
        "Servo position at which the elbow angle is zero_angle_rad.",
    ),
    f(
        "arm.joint2.zero_angle_rad",
        "rad",
        Range(-7.0, 7.0),
        "Elbow angle η2 at zero_ticks (0 = in line with link 1).",
    ),
    f(
        "arm.joint2.direction",
        "",
        Range(-1.0, 1.0),
        "+1, or −1 if the servo is mounted reversed.",
    ),
    f(
        "arm.joint2.min_rad",
        "rad",
        Range(-7.0, 7.0),
        "Lowest elbow angle ever commanded.",
    ),
    f(
        "arm.joint2.max_rad",
        "rad",
        Range(-7.0, 7.0),
        "Highest elbow angle ever commanded.",
    ),
    f(
        "arm.policy_onnx",
        "",
        Text,
        "DDPG arm policy (ONNX) for `reach` tasks (optional; not set: inverse kinematics). Checked against its spec at start-up.",
    ),
    f(
        "arm.policy_json",
        "",
        Text,
        "The policy's spec, arm_policy.json (optional; default: policy_onnx with .json).",
    ),
    f(
        "arm.shield_max_rate_rad_s",
        "rad/s",
        AboveTo(0.0, 10.0),
        "Safety shield: fastest change of a policy joint set-point passed to the servos.",
    ),
    f(
        "position.mass_min_kg",
        "kg",
        AboveTo(0.0, 50.0),
        "Lower projection bound of the mass estimate m̂ (experiment, Sec. IV-B: 0.8 kg).",
    ),
    f(
        "position.mass_max_kg",
        "kg",
        AboveTo(0.0, 50.0),
        "Upper projection bound of m̂ (experiment: 1.8 kg).",
    ),
    f(
        "position.mass_initial_kg",
        "kg",
        AboveTo(0.0, 50.0),
        "m̂(0); must lie within the bounds (paper simulation: 0.02 kg).",
    ),
    f(
        "position.c1_per_s",
        "1/s",
        AboveTo(0.0, 100.0),
        "c1 = diag(x, y, z) of e2 = ė1 + c1 e1, eq. (20) (paper: [0.63, 0.54, 0.03]).",
    ),
    f(
        "position.c2_per_s",
        "1/s",
        AboveTo(0.0, 100.0),
        "c2 = diag(x, y, z), the gain on e2 in eq. (23) (paper: [11.97, 12.06, 6.97]).",
    ),
    f(
        "position.rho_m",
        "kg·s²/m²",
        Range(0.0, 100.0),
        "ρm of the mass adaptation (27); 0 freezes m̂ (paper: 7.07, which rings with 120 Hz mocap velocity).",
    ),
    f(
        "position.projection",
        "",
        OneOf(&["discontinuous", "smooth"]),
        "Projection of m̂ onto its bounds: stop outward updates (ref. [38]) or fade them across a band.",
    ),
    f(
        "position.projection_band_kg",
        "kg",
        Range(0.0, 10.0),
        "Band of the smooth projection inside each bound (unused when discontinuous).",
    ),
    f(
        "position.robust_d_m_s2",
        "m/s²",
        Range(0.0, 20.0),
        "d_ζ of the robust term (30): bound on unmodelled acceleration along thrust (paper: 0.01).",
    ),
    f(
        "position.robust_eps_m_s",
        "m/s",
        AboveTo(0.0, 100.0),
        "ε_ζ(0) = a: boundary layer of (30) on s_ζ (paper: 3).",
    ),
    f(
        "position.robust_eps_decay_per_s",
        "1/s",
        Range(0.0, 10.0),
        "b of ε(t) = a·e^(−bt) (Theorem 1); 0 keeps ε constant (paper: constant).",
    ),
    f(
        "position.robust_w0_m_s2",
        "m/s²",
        Range(-20.0, 20.0),
        "ω_ζ0: nominal disturbance along thrust in (30).",
    ),
    f(
        "position.max_tilt_rad",
        "rad",
        AboveTo(0.0, 1.4),
        "Largest tilt of the thrust direction from vertical.",
    ),
    f(
        "position.thrust_min_n",
        "N",
        Range(0.0, 1000.0),
        "Lowest collective thrust commanded (keeps attitude authority).",
    ),
    f(
        "position.thrust_max_n",
        "N",
        AboveTo(0.0, 1000.0),
        "Highest collective thrust commanded; above the weight at mass_max_kg, at most thrust_full_scale_n.",
    ),
    f(
        "position.thrust_full_scale_n",
        "N",
        AboveTo(0.0, 1000.0),
        "Collective thrust at normalised thrust 1 (from a hover: m g / (k u_h² + (1 − k) u_h)).",
    ),
    f(
        "position.thrust_curve",
        "",
        Range(0.0, 1.0),
        "k of F = F_fs (k u² + (1 − k) u); 0 = linear (PX4 with THR_MDL_FAC set), 1 = quadratic.",
    ),
    f(
        "guards.mocap_stale_ms",
        "ms",
        AboveTo(0.0, 10_000.0),
        "Vehicle mocap older than this is stale: level attitude, descend at stale_descent_m_s.",
    ),
    f(
        "guards.mocap_lost_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "Vehicle mocap older than this is lost: LAND through MAVLink (kept when mocap returns).",
    ),
    f(
        "guards.stale_descent_m_s",
        "m/s",
        AboveTo(0.0, 3.0),
        "Descent rate while mocap is stale.",
    ),
    f(
        "guards.heartbeat_timeout_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "No autopilot HEARTBEAT for this long: link lost (LAND is sent once it is back).",
    ),
    f(
        "guards.link_quiet_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "Nothing from the autopilot for this long while in Osprey's mode (at most PX4's COM_OF_LOSS_T, once read): it has taken its own offboard-loss failsafe; LAND once the link is back, no resume.",
    ),
    f(
        "guards.geofence_min_m",
        "m",
        Range(-1000.0, 1000.0),
        "Geofence box, low corner (world frame, z up); leaving the box lands.",
    ),
    f(
        "guards.geofence_max_m",
        "m",
        Range(-1000.0, 1000.0),
        "Geofence box, high corner; each coordinate above geofence_min_m.",
    ),
    f(
        "guards.setpoint_tilt_max_rad",
        "rad",
        AboveTo(0.0, 1.4),
        "Steeper attitude setpoints are clamped to this tilt (yaw kept).",
    ),
    f(
        "guards.tilt_max_rad",
        "rad",
        AboveTo(0.0, 3.2),
        "Measured tilt above this for tilt_time_ms lands.",
    ),
    f(
        "guards.tilt_time_ms",
        "ms",
        Range(0.0, 10_000.0),
        "How long the measured tilt may exceed tilt_max_rad.",
    ),
    f(
        "guards.thrust_min_norm",
        "",
        Range(0.0, 1.0),
        "Lowest normalised thrust sent (setpoints are clamped).",
    ),
    f(
        "guards.thrust_max_norm",
        "",
        Range(0.0, 1.0),
        "Highest normalised thrust sent (setpoints are clamped).",
    ),
    f(
        "guards.thrust_saturated_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "Thrust pinned at thrust_max_norm this long raises a warning (overweight, weak motor).",
    ),
    f(
        "guards.nonfinite_land_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "Non-finite controller output is replaced by level-and-descend; persisting this long, LAND.",
    ),
    f(
        "guards.servo_timeout_ms",
        "ms",
        AboveTo(0.0, 60_000.0),
        "No good servo read for this long: hold the arm (a hardware error stows it).",
    ),
    f(
        "guards.policy_failures_to_latch",
        "",
        Range(1.0, 1000.0),
        "Consecutive policy failures after which the shield flies the arm for the rest of the flight.",
    ),
    f(
        "guards.mass_pinned_tol_kg",
        "kg",
        AboveTo(0.0, 1.0),
        "m̂ within this of a projection bound counts as pinned.",
    ),
    f(
        "guards.mass_pinned_s",
        "s",
        AboveTo(0.0, 600.0),
        "m̂ pinned at a bound this long raises a warning event.",
    ),
    f(
        "guards.loop_stall_ms",
        "ms",
        AboveTo(0.0, 10_000.0),
        "Two control ticks further apart than this: the loop stalled (host starved of CPU?); a warning.",
    ),
    f(
        "guards.loop_stalls_to_land",
        "",
        Range(1.0, 1000.0),
        "This many loop stalls within 10 s: the companion cannot keep its loop; LAND.",
    ),
    f(
        "guards.shutdown_disarm_wait_s",
        "s",
        Range(0.0, 600.0),
        "After Ctrl-C / SIGTERM and its LAND, wait at most this long for the disarm (not at all once the autopilot is silent), then exit 1.",
    ),
    f(
        "runtime.control_rate_hz",
        "Hz",
        Range(10.0, 1000.0),
        "Control ticks per second, each on the newest mocap frame; a faster stream does not speed the loop up.",
    ),
];

/// The documented field for a dotted key.
pub fn field(key: &str) -> Option<&'static Field> {
    FIELDS.iter().find(|f| f.key == key)
}

pub(super) fn text_violation(key: &str, value: &str, allowed: &str) -> Violation {
    Violation {
        key: key.into(),
        value: format!("{value:?}"),
        allowed: allowed.into(),
        line: None,
    }
}

/// Check every numeric key of a section against its documented range.
pub(super) fn check_section<T: Serialize>(section: &str, value: &T, out: &mut Vec<Violation>) {
    let table = match toml::Table::try_from(value) {
        Ok(t) => t,
        Err(e) => {
            // Only reachable if a section grows a field TOML cannot represent.
            out.push(text_violation(section, &e.to_string(), "a TOML table"));
            return;
        }
    };
    check_table(section, &table, out);
}

fn check_table(prefix: &str, table: &toml::Table, out: &mut Vec<Violation>) {
    for (name, v) in table {
        let key = format!("{prefix}.{name}");
        if let toml::Value::Table(t) = v {
            check_table(&key, t, out);
            continue;
        }
        let Some(field) = field(&key) else { continue };
        let numbers: Vec<f64> = match v {
            toml::Value::Integer(i) => vec![*i as f64],
            toml::Value::Float(x) => vec![*x],
            toml::Value::Array(a) => a
                .iter()
                .filter_map(|e| match e {
                    toml::Value::Integer(i) => Some(*i as f64),
                    toml::Value::Float(x) => Some(*x),
                    _ => None,
                })
                .collect(),
            _ => Vec::new(),
        };
        if numbers.iter().any(|x| !field.allowed.accepts(*x)) {
            out.push(Violation {
                key,
                value: v.to_string(),
                allowed: field.allowed.describe(field.unit),
                line: None,
            });
        }
    }
}

/// Every leaf key of the default configuration, dotted, in file order. Optional keys that
/// default to "not set" are absent here; [`FIELDS`] lists them too.
pub fn default_keys() -> Vec<(String, String)> {
    let mut out = Vec::new();
    if let Ok(t) = toml::Table::try_from(Config::default()) {
        flatten("", &t, &mut out);
    }
    out
}

fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<(String, String)>) {
    for (name, v) in table {
        let key = if prefix.is_empty() {
            name.clone()
        } else {
            format!("{prefix}.{name}")
        };
        match v {
            toml::Value::Table(t) => flatten(&key, t, out),
            other => out.push((key, other.to_string())),
        }
    }
}

/// The config reference of docs/src/configuration.md, as a Markdown table.
pub fn markdown() -> String {
    let defaults = default_keys();
    let mut s = String::from("| key | default | allowed | meaning |\n|---|---|---|---|\n");
    for f in FIELDS {
        let default = defaults
            .iter()
            .find(|(k, _)| k == f.key)
            .map(|(_, v)| format!("`{v}`"))
            .unwrap_or_else(|| "(not set)".into());
        let allowed = f.allowed.describe(f.unit).replace('|', "\\|");
        s.push_str(&format!(
            "| `{}` | {} | {} | {} |\n",
            f.key,
            default.replace('|', "\\|"),
            allowed,
            f.doc
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_struct_key_is_documented_and_every_documented_key_exists() {
        // Set the optional keys so that they appear when serialised.
        let mut c = Config::default();
        c.mocap.target_body = Some("object".into());
        c.mocap.natnet_version = Some("4.1".into());
        c.autopilot.gcs = Some("udpout:127.0.0.1:14550".into());
        c.autopilot.signing_key_file = Some("/etc/osprey/mavlink.key".into());
        c.arm.policy_onnx = Some("models/arm_policy.onnx".into());
        c.arm.policy_json = Some("models/arm_policy.json".into());
        let mut keys = Vec::new();
        flatten("", &toml::Table::try_from(&c).unwrap(), &mut keys);
        let keys: Vec<&str> = keys.iter().map(|(k, _)| k.as_str()).collect();
        let documented: Vec<&str> = FIELDS.iter().map(|f| f.key).collect();
        assert_eq!(
            keys, documented,
            "FIELDS must list the structs' keys, in file order"
        );
    }

    #[test]
    fn defaults_pass_their_own_ranges() {
        assert_eq!(Config::default().validate(), vec![]);
    }

    #[test]
    fn given_an_empty_policy_path_then_validation_names_the_key() {
        let mut c = Config::default();
        c.arm.policy_onnx = Some(" ".into());
        c.arm.policy_json = Some(String::new());
        let keys: Vec<String> = c.validate().into_iter().map(|v| v.key).collect();
        assert_eq!(keys, ["arm.policy_onnx", "arm.policy_json"]);
    }
}
