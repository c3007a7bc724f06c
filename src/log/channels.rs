//! The log's channels: topics, JSON Schemas and the JSON messages, shared by the writer and
//! the reader so the two cannot disagree.
//!
//! Every channel is `json` with a `jsonschema` schema. Foxglove plots JSON channels as they
//! are and renders `foxglove.PoseInFrame` / `foxglove.Log` (JSON Schema is one of the
//! well-known encodings of its schemas); PlotJuggler's MCAP loader picks its parser by the
//! channel's message encoding, and its JSON parser turns every number into a series
//! (`/estimate/pos_w_m/x`). Protobuf would be smaller, but the `foxglove` crate's derive only
//! encodes, and a reader (`osprey review`) would need its own decoder; JSON with serde reads
//! back in a few lines and compresses well in zstd chunks.
//!
//! Vectors are `{x, y, z}` objects rather than arrays so that plot tools name the series by
//! axis. Each per-tick message carries `t_s` (flight clock, s) and `seq` (tick number): the
//! MCAP log time is the same instant mapped onto UTC (see `writer`), so Foxglove shows a
//! date while replays keep the exact flight-clock stamps. Non-finite numbers are written as
//! JSON `null` (serde_json's choice; JSON has no NaN) and read back as NaN.
//!
//! This file holds the messages, the channel list and the schemas; `channels/encode.rs`
//! fills the messages from the runtime's records.

use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Value, json};

use crate::frames::EulerZxy;

mod encode;
pub use encode::{ClockMap, encode_event, encode_tick};

/// Deserialize a JSON number, or `null` (a logged NaN or infinity), as `f64`.
fn num<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    #[serde(deserialize_with = "num")]
    pub x: f64,
    #[serde(deserialize_with = "num")]
    pub y: f64,
    #[serde(deserialize_with = "num")]
    pub z: f64,
}

impl From<nalgebra::Vector3<f64>> for Xyz {
    fn from(v: nalgebra::Vector3<f64>) -> Self {
        Self {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    #[serde(deserialize_with = "num")]
    pub x: f64,
    #[serde(deserialize_with = "num")]
    pub y: f64,
    #[serde(deserialize_with = "num")]
    pub z: f64,
    #[serde(deserialize_with = "num")]
    pub w: f64,
}

impl From<nalgebra::UnitQuaternion<f64>> for Quat {
    fn from(q: nalgebra::UnitQuaternion<f64>) -> Self {
        Self {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }
    }
}

/// The paper's z-x-y Euler angles (eq. 1), for plotting; the quaternion is the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rpy {
    #[serde(deserialize_with = "num")]
    pub roll: f64,
    #[serde(deserialize_with = "num")]
    pub pitch: f64,
    #[serde(deserialize_with = "num")]
    pub yaw: f64,
}

impl From<nalgebra::UnitQuaternion<f64>> for Rpy {
    fn from(q: nalgebra::UnitQuaternion<f64>) -> Self {
        let e = EulerZxy::from_quaternion(&q);
        Self {
            roll: e.roll_rad,
            pitch: e.pitch_rad,
            yaw: e.yaw_rad,
        }
    }
}

/// One value per axis of the paper's robust terms: ζ (along thrust), φ, θ, ψ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Axes {
    #[serde(deserialize_with = "num")]
    pub zeta: f64,
    #[serde(deserialize_with = "num")]
    pub phi: f64,
    #[serde(deserialize_with = "num")]
    pub theta: f64,
    #[serde(deserialize_with = "num")]
    pub psi: f64,
}

impl From<[f64; 4]> for Axes {
    fn from([zeta, phi, theta, psi]: [f64; 4]) -> Self {
        Self {
            zeta,
            phi,
            theta,
            psi,
        }
    }
}

/// Arm joints η1 (shoulder), η2 (elbow, relative to link 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Joints {
    #[serde(deserialize_with = "num")]
    pub eta1: f64,
    #[serde(deserialize_with = "num")]
    pub eta2: f64,
}

impl From<nalgebra::Vector2<f64>> for Joints {
    fn from(v: nalgebra::Vector2<f64>) -> Self {
        Self {
            eta1: v.x,
            eta2: v.y,
        }
    }
}

/// `foxglove.Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_unix_ns(ns: u64) -> Self {
        Self {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (ns % 1_000_000_000) as u32,
        }
    }

    pub fn unix_ns(&self) -> u64 {
        u64::from(self.sec) * 1_000_000_000 + u64::from(self.nsec)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Xyz,
    pub orientation: Quat,
}

/// `foxglove.PoseInFrame`, plus `t_s` and Motive's `tracked` flag (extra fields, which
/// Foxglove ignores).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseInFrame {
    pub timestamp: Time,
    pub frame_id: String,
    pub pose: Pose,
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub tracked: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateEstimateMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub pos_w_m: Xyz,
    pub vel_w_m_s: Xyz,
    pub att_w_flu: Quat,
    pub euler_zxy_rad: Rpy,
    pub rate_b_rad_s: Xyz,
    #[serde(deserialize_with = "num")]
    pub age_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub pos_w_m: Xyz,
    pub vel_w_m_s: Xyz,
    pub acc_w_m_s2: Xyz,
    #[serde(deserialize_with = "num")]
    pub yaw_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingErrorsMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub e1_m: Xyz,
    pub e2_m_s: Xyz,
    #[serde(deserialize_with = "num")]
    pub e3_rad: f64,
    #[serde(deserialize_with = "num")]
    pub e4_rad_s: f64,
    #[serde(deserialize_with = "num")]
    pub e5_rad: f64,
    #[serde(deserialize_with = "num")]
    pub e6_rad_s: f64,
    #[serde(deserialize_with = "num")]
    pub e7_rad: f64,
    #[serde(deserialize_with = "num")]
    pub e8_rad_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptiveMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    #[serde(deserialize_with = "num")]
    pub mass_kg: f64,
    pub inertia_kg_m2: Xyz,
    pub omega_hat: Axes,
    pub delta_omega: Axes,
    /// Absent in logs written before they were.
    #[serde(default = "nan", deserialize_with = "num")]
    pub mass_min_kg: f64,
    #[serde(default = "nan", deserialize_with = "num")]
    pub mass_max_kg: f64,
}

fn nan() -> f64 {
    f64::NAN
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetpointMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub att_w_flu: Quat,
    pub euler_zxy_rad: Rpy,
    #[serde(deserialize_with = "num")]
    pub thrust_n: f64,
    #[serde(deserialize_with = "num")]
    pub thrust_norm: f64,
    #[serde(deserialize_with = "num")]
    pub sent_t_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutopilotMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub att_w_flu: Quat,
    pub euler_zxy_rad: Rpy,
    pub custom_mode: u32,
    pub base_mode: u8,
    pub armed: bool,
    pub mode: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmJointsMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub goal_rad: Joints,
    pub present_rad: Joints,
    pub present_vel_rad_s: Joints,
    /// Absent in logs written before it existed.
    #[serde(default)]
    pub payload_held: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    pub observation: Vec<Option<f32>>,
    pub action: Vec<Option<f32>>,
    pub shielded: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingMsg {
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
    pub seq: u64,
    #[serde(deserialize_with = "num")]
    pub compute_us: f64,
    /// Absent when no setpoint went out this tick.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mocap_to_setpoint_us: Option<f64>,
    /// Absent when no setpoint went out this tick.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mocap_age_ms: Option<f64>,
    /// Absent on a tick without a frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue_delay_us: Option<f64>,
    /// Absent before the first vehicle frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<i32>,
    /// Ticks the logger had dropped (queue full) before this one.
    pub log_dropped: u64,
}

/// `foxglove.Log`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogMsg {
    pub timestamp: Time,
    pub level: u8,
    pub message: String,
    pub name: String,
    pub file: String,
    pub line: u32,
    #[serde(deserialize_with = "num")]
    pub t_s: f64,
}

/// The shape of a field, for the JSON Schema.
#[derive(Debug, Clone, Copy)]
pub enum Ty {
    Num,
    Int,
    Bool,
    Str,
    Xyz,
    Quat,
    Rpy,
    Axes,
    Joints,
    Time,
    NumArray,
    Pose,
}

/// One channel of the log.
#[derive(Debug)]
pub struct ChannelSpec {
    pub topic: &'static str,
    pub schema_name: &'static str,
    /// Written once per tick (as opposed to events, written when they happen).
    pub per_tick: bool,
    pub doc: &'static str,
    /// Field, shape, description; all listed fields but `optional` ones are required.
    pub fields: &'static [(&'static str, Ty, &'static str)],
    pub optional: &'static [&'static str],
}

const T: (&str, Ty, &str) = ("t_s", Ty::Num, "flight-clock time of validity, s");
const SEQ: (&str, Ty, &str) = ("seq", Ty::Int, "tick number since the log opened");

pub const MOCAP_VEHICLE: usize = 0;
pub const MOCAP_TARGET: usize = 1;
pub const ESTIMATE: usize = 2;
pub const REFERENCE: usize = 3;
pub const ERRORS: usize = 4;
pub const ADAPTIVE: usize = 5;
pub const SETPOINT: usize = 6;
pub const AUTOPILOT: usize = 7;
pub const ARM: usize = 8;
pub const POLICY: usize = 9;
pub const TIMING: usize = 10;
pub const EVENTS: usize = 11;

const POSE_FIELDS: &[(&str, Ty, &str)] = &[
    ("timestamp", Ty::Time, "time of validity, UTC"),
    ("frame_id", Ty::Str, "always \"world\" (z up)"),
    ("pose", Ty::Pose, "position m, orientation body → world"),
    T,
    ("tracked", Ty::Bool, "Motive's tracking-valid flag"),
];

/// Every channel, indexed by the constants above.
pub const CHANNELS: &[ChannelSpec] = &[
    ChannelSpec {
        topic: "/mocap/vehicle",
        schema_name: "foxglove.PoseInFrame",
        per_tick: true,
        doc: "vehicle rigid body from Motive, world frame",
        fields: POSE_FIELDS,
        optional: &[],
    },
    ChannelSpec {
        topic: "/mocap/target",
        schema_name: "foxglove.PoseInFrame",
        per_tick: true,
        doc: "target rigid body from Motive (only with mocap.target_body)",
        fields: POSE_FIELDS,
        optional: &[],
    },
    ChannelSpec {
        topic: "/estimate",
        schema_name: "osprey.StateEstimate",
        per_tick: true,
        doc: "state estimate the controllers used",
        fields: &[
            T,
            SEQ,
            ("pos_w_m", Ty::Xyz, "position, m"),
            ("vel_w_m_s", Ty::Xyz, "velocity, m/s"),
            ("att_w_flu", Ty::Quat, "attitude, body FLU → world"),
            ("euler_zxy_rad", Ty::Rpy, "paper z-x-y Euler angles, rad"),
            ("rate_b_rad_s", Ty::Xyz, "body rate FLU, rad/s"),
            ("age_s", Ty::Num, "age of the newest mocap sample, s"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/reference",
        schema_name: "osprey.Reference",
        per_tick: true,
        doc: "trajectory reference ζd, ζ̇d, ζ̈d, ψd",
        fields: &[
            T,
            SEQ,
            ("pos_w_m", Ty::Xyz, "ζd, m"),
            ("vel_w_m_s", Ty::Xyz, "ζ̇d, m/s"),
            ("acc_w_m_s2", Ty::Xyz, "ζ̈d, m/s²"),
            ("yaw_rad", Ty::Num, "ψd, rad"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/control/errors",
        schema_name: "osprey.TrackingErrors",
        per_tick: true,
        doc: "tracking errors e1..e8, paper eqs. (20)–(22)",
        fields: &[
            T,
            SEQ,
            ("e1_m", Ty::Xyz, "e1 = ζ − ζd, m"),
            ("e2_m_s", Ty::Xyz, "e2 = ė1 + c1 e1, m/s"),
            ("e3_rad", Ty::Num, "e3 = φ − φd"),
            ("e4_rad_s", Ty::Num, "e4 = ė3 + c3 e3"),
            ("e5_rad", Ty::Num, "e5 = θ − θd"),
            ("e6_rad_s", Ty::Num, "e6 = ė5 + c5 e5"),
            ("e7_rad", Ty::Num, "e7 = ψ − ψd"),
            ("e8_rad_s", Ty::Num, "e8 = ė7 + c7 e7"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/control/adaptive",
        schema_name: "osprey.AdaptiveEstimates",
        per_tick: true,
        doc: "m̂ (27), Î (28), ω̂ and δω (30)–(31)",
        fields: &[
            T,
            SEQ,
            ("mass_kg", Ty::Num, "m̂, kg"),
            ("inertia_kg_m2", Ty::Xyz, "Î, kg·m²"),
            ("omega_hat", Ty::Axes, "ω̂ per axis"),
            ("delta_omega", Ty::Axes, "δω per axis"),
            (
                "mass_min_kg",
                Ty::Num,
                "projection lower bound on m̂ (position.mass_min_kg), kg",
            ),
            (
                "mass_max_kg",
                Ty::Num,
                "projection upper bound on m̂ (position.mass_max_kg), kg",
            ),
        ],
        optional: &["mass_min_kg", "mass_max_kg"],
    },
    ChannelSpec {
        topic: "/setpoint",
        schema_name: "osprey.AttitudeSetpoint",
        per_tick: true,
        doc: "SET_ATTITUDE_TARGET as sent, in world/FLU",
        fields: &[
            T,
            SEQ,
            ("att_w_flu", Ty::Quat, "attitude setpoint, body FLU → world"),
            (
                "euler_zxy_rad",
                Ty::Rpy,
                "the same as z-x-y Euler angles, rad",
            ),
            ("thrust_n", Ty::Num, "collective thrust, N"),
            (
                "thrust_norm",
                Ty::Num,
                "normalised thrust on the wire, 0..1",
            ),
            ("sent_t_s", Ty::Num, "flight-clock time it left, s"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/autopilot",
        schema_name: "osprey.AutopilotState",
        per_tick: true,
        doc: "autopilot attitude (ATTITUDE) and mode (HEARTBEAT)",
        fields: &[
            T,
            SEQ,
            ("att_w_flu", Ty::Quat, "attitude, body FLU → world"),
            ("euler_zxy_rad", Ty::Rpy, "z-x-y Euler angles, rad"),
            ("custom_mode", Ty::Int, "HEARTBEAT custom_mode"),
            ("base_mode", Ty::Int, "HEARTBEAT base_mode"),
            ("armed", Ty::Bool, "motors armed"),
            ("mode", Ty::Str, "mode name"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/arm/joints",
        schema_name: "osprey.ArmJoints",
        per_tick: true,
        doc: "arm joint goal and present position/velocity",
        fields: &[
            T,
            SEQ,
            ("goal_rad", Ty::Joints, "goal η1, η2, rad"),
            ("present_rad", Ty::Joints, "present η1, η2, rad"),
            ("present_vel_rad_s", Ty::Joints, "present η̇1, η̇2, rad/s"),
            (
                "payload_held",
                Ty::Bool,
                "the mission holds a payload (pick → drop)",
            ),
        ],
        optional: &["payload_held"],
    },
    ChannelSpec {
        topic: "/policy",
        schema_name: "osprey.PolicyStep",
        per_tick: true,
        doc: "arm policy observation and action",
        fields: &[
            T,
            SEQ,
            ("observation", Ty::NumArray, "policy input"),
            (
                "action",
                Ty::NumArray,
                "the policy's proposed joint set-points, rad (0 when it failed)",
            ),
            ("shielded", Ty::Bool, "the shield replaced the action"),
        ],
        optional: &[],
    },
    ChannelSpec {
        topic: "/timing",
        schema_name: "osprey.TickTiming",
        per_tick: true,
        doc: "per-tick compute time, read → setpoint latency, mocap age and queue delay",
        fields: &[
            T,
            SEQ,
            ("compute_us", Ty::Num, "tick compute time, µs"),
            (
                "mocap_to_setpoint_us",
                Ty::Num,
                "NatNet datagram read → SET_ATTITUDE_TARGET written, µs",
            ),
            (
                "mocap_age_ms",
                Ty::Num,
                "camera mid-exposure of the newest vehicle frame → SET_ATTITUDE_TARGET written, ms",
            ),
            (
                "queue_delay_us",
                Ty::Num,
                "longest wait of a NatNet datagram in the socket queue (kernel arrival → read) since the last tick, µs",
            ),
            (
                "frame",
                Ty::Int,
                "Motive frame number of the newest vehicle frame in the estimator",
            ),
            ("log_dropped", Ty::Int, "ticks dropped by the logger so far"),
        ],
        optional: &[
            "mocap_to_setpoint_us",
            "mocap_age_ms",
            "queue_delay_us",
            "frame",
        ],
    },
    ChannelSpec {
        topic: "/events",
        schema_name: "foxglove.Log",
        per_tick: false,
        doc: "guards, mode changes, mission phases",
        fields: &[
            ("timestamp", Ty::Time, "UTC"),
            (
                "level",
                Ty::Int,
                "1 debug, 2 info, 3 warning, 4 error, 5 fatal",
            ),
            ("message", Ty::Str, "what happened"),
            ("name", Ty::Str, "who says so"),
            ("file", Ty::Str, "unused (empty)"),
            ("line", Ty::Int, "unused (0)"),
            T,
        ],
        optional: &[],
    },
];

fn obj(props: &[(&str, Value)]) -> Value {
    let mut p = Map::new();
    let mut req = Vec::new();
    for (k, v) in props {
        p.insert((*k).to_string(), v.clone());
        req.push(Value::from(*k));
    }
    json!({"type": "object", "properties": p, "required": req})
}

fn ty_schema(t: Ty) -> Value {
    let num = || json!({"type": ["number", "null"]});
    match t {
        Ty::Num => num(),
        Ty::Int => json!({"type": "integer"}),
        Ty::Bool => json!({"type": "boolean"}),
        Ty::Str => json!({"type": "string"}),
        Ty::NumArray => json!({"type": "array", "items": {"type": ["number", "null"]}}),
        Ty::Xyz => obj(&[("x", num()), ("y", num()), ("z", num())]),
        Ty::Quat => obj(&[("x", num()), ("y", num()), ("z", num()), ("w", num())]),
        Ty::Rpy => obj(&[("roll", num()), ("pitch", num()), ("yaw", num())]),
        Ty::Axes => obj(&[
            ("zeta", num()),
            ("phi", num()),
            ("theta", num()),
            ("psi", num()),
        ]),
        Ty::Joints => obj(&[("eta1", num()), ("eta2", num())]),
        Ty::Time => obj(&[
            ("sec", json!({"type": "integer"})),
            ("nsec", json!({"type": "integer"})),
        ]),
        Ty::Pose => obj(&[
            ("position", ty_schema(Ty::Xyz)),
            ("orientation", ty_schema(Ty::Quat)),
        ]),
    }
}

impl ChannelSpec {
    /// The channel's JSON Schema.
    pub fn json_schema(&self) -> Value {
        let mut props = Map::new();
        let mut req = Vec::new();
        for (name, t, doc) in self.fields {
            let mut s = ty_schema(*t);
            if let Value::Object(m) = &mut s {
                m.insert("description".into(), Value::from(*doc));
            }
            props.insert((*name).to_string(), s);
            if !self.optional.contains(name) {
                req.push(Value::from(*name));
            }
        }
        json!({
            "title": self.schema_name,
            "description": self.doc,
            "type": "object",
            "properties": props,
            "required": req,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::record::{Event, Level, Tick};
    use crate::time::Stamp;

    /// Each message's JSON has exactly the schema's properties (recursively), and carries
    /// every required one: the schema cannot drift from the structs.
    fn check(value: &Value, schema: &Value, path: &str) {
        match schema.get("type") {
            Some(Value::String(s)) if s == "object" => {
                let props = schema["properties"].as_object().unwrap();
                let obj = value
                    .as_object()
                    .unwrap_or_else(|| panic!("{path} is not an object"));
                for k in obj.keys() {
                    assert!(props.contains_key(k), "{path}.{k} not in the schema");
                }
                for r in schema["required"].as_array().unwrap() {
                    let r = r.as_str().unwrap();
                    assert!(obj.contains_key(r), "{path}.{r} required but missing");
                }
                for (k, v) in obj {
                    check(v, &props[k], &format!("{path}.{k}"));
                }
            }
            Some(Value::String(s)) if s == "integer" => assert!(value.is_u64(), "{path}"),
            Some(Value::String(s)) if s == "boolean" => assert!(value.is_boolean(), "{path}"),
            Some(Value::String(s)) if s == "string" => assert!(value.is_string(), "{path}"),
            Some(Value::String(s)) if s == "array" => assert!(value.is_array(), "{path}"),
            Some(Value::Array(_)) => assert!(value.is_number() || value.is_null(), "{path}"),
            other => panic!("{path}: unexpected schema type {other:?}"),
        }
    }

    #[test]
    fn every_message_matches_its_schema() {
        let tick = Tick::example(3, Stamp::from_secs_f64(1.5));
        let mut out = Vec::new();
        encode_tick(&tick, ClockMap { offset_ns: 0 }, 0, &mut out).unwrap();
        let ev = Event {
            stamp: tick.stamp,
            level: Level::Warning,
            source: "test",
            message: "hello".into(),
        };
        out.push((
            EVENTS,
            encode_event(&ev, ClockMap { offset_ns: 0 }).unwrap(),
        ));
        let mut seen: Vec<usize> = out.iter().map(|(c, _)| *c).collect();
        seen.sort();
        assert_eq!(seen, (0..CHANNELS.len()).collect::<Vec<_>>());
        for (ch, bytes) in &out {
            let v: Value = serde_json::from_slice(bytes).unwrap();
            check(&v, &CHANNELS[*ch].json_schema(), CHANNELS[*ch].topic);
        }
    }

    #[test]
    fn nan_is_written_as_null_and_read_back_as_nan() {
        let mut tick = Tick::example(0, Stamp::ZERO);
        tick.adaptive.mass_kg = f64::NAN;
        tick.estimate.pos_w_m.x = f64::INFINITY;
        let mut out = Vec::new();
        encode_tick(&tick, ClockMap { offset_ns: 0 }, 0, &mut out).unwrap();
        let (_, a) = out.iter().find(|(c, _)| *c == ADAPTIVE).unwrap();
        assert!(String::from_utf8_lossy(a).contains("\"mass_kg\":null"));
        let a: AdaptiveMsg = serde_json::from_slice(a).unwrap();
        assert!(a.mass_kg.is_nan());
        let (_, e) = out.iter().find(|(c, _)| *c == ESTIMATE).unwrap();
        let e: StateEstimateMsg = serde_json::from_slice(e).unwrap();
        assert!(e.pos_w_m.x.is_nan());
    }

    #[test]
    fn optional_parts_skip_their_channels() {
        let mut tick = Tick::example(0, Stamp::ZERO);
        tick.mocap_target = None;
        tick.arm = None;
        tick.policy = None;
        let mut out = Vec::new();
        encode_tick(&tick, ClockMap { offset_ns: 0 }, 0, &mut out).unwrap();
        let chans: Vec<usize> = out.iter().map(|(c, _)| *c).collect();
        assert!(!chans.contains(&MOCAP_TARGET) && !chans.contains(&ARM));
        assert!(!chans.contains(&POLICY));
        assert_eq!(chans.len(), CHANNELS.len() - 4);
    }
}
