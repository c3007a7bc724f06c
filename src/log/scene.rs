//! The flight's 3-D scene, in the log and on the live stream: `foxglove.FrameTransforms` on
//! `/tf` every tick and `foxglove.SceneUpdate` on `/scene` (the crate's own protobuf schemas,
//! so Foxglove's 3-D panel draws them with no configuration).
//!
//! # Frames
//!
//! ```text
//! world ─┬─ base ── link1 ── link2 ── end_effector      (vehicle, arm: paper Fig. 1, eq. 2)
//!        ├─ setpoint                                   (base position, attitude setpoint)
//!        ├─ reference                                  (ζd, ψd)
//!        └─ target                                     (the target rigid body, when tracked)
//! ```
//!
//! `world` is z-up and `base` is body FLU (DESIGN.md). `base → link1` sits at
//! `vehicle.arm_mount_b_m` and turns by η₁ about −y_b: the arm's angles are measured from +x_b
//! toward +z_b (`arm::kinematics`), a right-handed turn about −y. So link 1 lies along its
//! frame's +x, η₁ = 3π/2 hangs it straight down, and `link1 → link2` is the same turn by η₂
//! at x = l₁; `end_effector` is at x = l₂ of `link2`. The arm's frames follow the angles read
//! back from the servos (present, not goal): the scene shows where the arm is.
//!
//! # Scene
//!
//! Entities are locked to their frames, so they move with `/tf` between updates: the vehicle
//! (body, rotors, a nose arrow), the two links, the end effector, the payload while the
//! mission holds one, the target body, the reference point; in `world`, the reference path
//! flown so far, the vehicle's track and the geofence box. An update is written on the first
//! tick, every [`SCENE_PERIOD_S`] of flight time after it (a Foxglove client that connects
//! late, or a playback that seeks, has the whole scene within that time) and whenever the
//! payload or the target appears or goes.

use foxglove::Encode;
use foxglove::schemas::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms,
    LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate,
    SpherePrimitive, Timestamp, line_primitive, scene_entity_deletion,
};
use nalgebra::{UnitQuaternion, Vector3};

use super::record::Tick;
use crate::config::Config;

pub const TOPIC_TF: &str = "/tf";
pub const TOPIC_SCENE: &str = "/scene";

pub const FRAME_WORLD: &str = "world";
pub const FRAME_BASE: &str = "base";
pub const FRAME_LINK1: &str = "link1";
pub const FRAME_LINK2: &str = "link2";
pub const FRAME_EE: &str = "end_effector";
pub const FRAME_SETPOINT: &str = "setpoint";
pub const FRAME_REFERENCE: &str = "reference";
pub const FRAME_TARGET: &str = "target";

/// Flight time between scene updates, s.
pub const SCENE_PERIOD_S: f64 = 1.0;
/// A path point is kept once the path has moved this far from the last one, m.
const PATH_STEP_M: f64 = 0.02;
/// Longest path kept (points); past it every other point is dropped, so a long flight keeps
/// its whole shape at half the resolution.
const PATH_MAX_POINTS: usize = 4000;

/// The geometry the scene needs, from the configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    /// Shoulder joint in the body frame (FLU), m.
    pub arm_mount_b_m: [f64; 3],
    pub link1_m: f64,
    pub link2_m: f64,
    pub geofence_min_m: [f64; 3],
    pub geofence_max_m: [f64; 3],
}

impl SceneSpec {
    pub fn from_config(cfg: &Config) -> Self {
        Self {
            arm_mount_b_m: cfg.vehicle.arm_mount_b_m,
            link1_m: cfg.vehicle.link1_m,
            link2_m: cfg.vehicle.link2_m,
            geofence_min_m: cfg.guards.geofence_min_m,
            geofence_max_m: cfg.guards.geofence_max_m,
        }
    }
}

/// `foxglove.Timestamp` of a UTC time in nanoseconds (saturating at the protobuf's u32 range).
pub fn timestamp(unix_ns: u64) -> Timestamp {
    let sec = u32::try_from(unix_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (unix_ns % 1_000_000_000) as u32)
}

fn v3(v: Vector3<f64>) -> foxglove::schemas::Vector3 {
    foxglove::schemas::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quat(q: UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

/// A finite vector, or zero: a NaN in a transform makes Foxglove drop the whole tree.
fn finite_v(v: Vector3<f64>) -> Vector3<f64> {
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        Vector3::zeros()
    }
}

fn finite_q(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if q.coords.iter().all(|x| x.is_finite()) {
        q
    } else {
        UnitQuaternion::identity()
    }
}

/// Rotation of an arm joint: η about −y (see the module docs).
fn joint(eta_rad: f64) -> UnitQuaternion<f64> {
    let eta = if eta_rad.is_finite() { eta_rad } else { 0.0 };
    UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), eta)
}

fn tf(
    ts: Timestamp,
    parent: &str,
    child: &str,
    t: Vector3<f64>,
    r: UnitQuaternion<f64>,
) -> FrameTransform {
    FrameTransform {
        timestamp: Some(ts),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(v3(finite_v(t))),
        rotation: Some(quat(finite_q(r))),
    }
}

/// The transforms of one tick (see the module docs for the tree).
pub fn transforms(tick: &Tick, spec: &SceneSpec, ts: Timestamp) -> FrameTransforms {
    let e = &tick.estimate;
    let mut out = vec![tf(ts, FRAME_WORLD, FRAME_BASE, e.pos_w_m, e.att_w_flu)];
    if let Some(arm) = &tick.arm {
        let x = Vector3::x();
        out.push(tf(
            ts,
            FRAME_BASE,
            FRAME_LINK1,
            Vector3::from(spec.arm_mount_b_m),
            joint(arm.present_rad.x),
        ));
        out.push(tf(
            ts,
            FRAME_LINK1,
            FRAME_LINK2,
            x * spec.link1_m,
            joint(arm.present_rad.y),
        ));
        out.push(tf(
            ts,
            FRAME_LINK2,
            FRAME_EE,
            x * spec.link2_m,
            UnitQuaternion::identity(),
        ));
    }
    if let Some(s) = &tick.setpoint {
        out.push(tf(ts, FRAME_WORLD, FRAME_SETPOINT, e.pos_w_m, s.att_w_flu));
    }
    let r = &tick.reference;
    out.push(tf(
        ts,
        FRAME_WORLD,
        FRAME_REFERENCE,
        r.pos_w_m,
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), finite_or_zero(r.yaw_rad)),
    ));
    if let Some(t) = tick.mocap_target.as_ref().filter(|t| t.tracked) {
        out.push(tf(ts, FRAME_WORLD, FRAME_TARGET, t.pos_w_m, t.att_w_b));
    }
    FrameTransforms { transforms: out }
}

fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// Encode a schema message for a raw channel (the writer's channels carry bytes).
pub fn encode<T: Encode>(msg: &T) -> Result<Vec<u8>, T::Error> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut buf)?;
    Ok(buf)
}

/// A polyline that keeps a point once it has moved [`PATH_STEP_M`] and halves itself when
/// it reaches [`PATH_MAX_POINTS`].
#[derive(Debug, Default, Clone)]
struct Trail {
    points: Vec<[f64; 3]>,
}

impl Trail {
    fn push(&mut self, p: Vector3<f64>) {
        if !p.iter().all(|x| x.is_finite()) {
            return;
        }
        let far = self
            .points
            .last()
            .is_none_or(|q| (p - Vector3::from(*q)).norm() >= PATH_STEP_M);
        if far {
            if self.points.len() >= PATH_MAX_POINTS {
                let last = self.points.last().copied();
                let kept: Vec<[f64; 3]> = self.points.iter().step_by(2).copied().collect();
                self.points = kept;
                if let Some(l) = last.filter(|l| self.points.last() != Some(l)) {
                    self.points.push(l);
                }
            }
            self.points.push([p.x, p.y, p.z]);
        }
    }

    fn line(&self, color: Color, thickness: f64) -> LinePrimitive {
        LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(identity_pose()),
            thickness,
            scale_invariant: true,
            points: self
                .points
                .iter()
                .map(|p| Point3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                })
                .collect(),
            color: Some(color),
            colors: Vec::new(),
            indices: Vec::new(),
        }
    }
}

/// The scene's state on the writer thread: what has been seen, and when it last wrote.
#[derive(Debug, Clone)]
pub struct Scene {
    spec: SceneSpec,
    reference: Trail,
    track: Trail,
    payload_held: bool,
    target_seen: bool,
    last_update_s: Option<f64>,
}

impl Scene {
    pub fn new(spec: SceneSpec) -> Self {
        Self {
            spec,
            reference: Trail::default(),
            track: Trail::default(),
            payload_held: false,
            target_seen: false,
            last_update_s: None,
        }
    }

    pub fn spec(&self) -> &SceneSpec {
        &self.spec
    }

    /// Take in one tick; returns the scene update to write now, if one is due.
    pub fn observe(&mut self, tick: &Tick, ts: Timestamp) -> Option<SceneUpdate> {
        self.reference.push(tick.reference.pos_w_m);
        self.track.push(tick.estimate.pos_w_m);
        let held = tick.arm.is_some_and(|a| a.payload_held);
        let target = tick.mocap_target.is_some_and(|t| t.tracked);
        let t = tick.stamp.as_secs_f64();
        let due = self
            .last_update_s
            .is_none_or(|last| t - last >= SCENE_PERIOD_S || t < last);
        let changed = held != self.payload_held || target != self.target_seen;
        self.payload_held = held;
        self.target_seen = target;
        if !(due || changed) {
            return None;
        }
        self.last_update_s = Some(t);
        Some(self.update(ts, tick.arm.is_some()))
    }

    fn update(&self, ts: Timestamp, has_arm: bool) -> SceneUpdate {
        let s = &self.spec;
        let mut entities = vec![vehicle(ts)];
        let mut deletions = Vec::new();
        let mut gone = |id: &str| {
            deletions.push(SceneEntityDeletion {
                timestamp: Some(ts),
                r#type: scene_entity_deletion::Type::MatchingId as i32,
                id: id.into(),
            })
        };
        if has_arm {
            entities.push(link(ts, "link1", FRAME_LINK1, s.link1_m));
            entities.push(link(ts, "link2", FRAME_LINK2, s.link2_m));
            entities.push(sphere_entity(ts, "end_effector", FRAME_EE, 0.03, RED));
        }
        if self.payload_held {
            let mut p = sphere_entity(ts, "payload", FRAME_EE, 0.06, YELLOW);
            if let Some(pose) = p.spheres.first_mut().and_then(|s| s.pose.as_mut()) {
                pose.position = Some(v3(Vector3::new(0.0, 0.0, -0.04)));
            }
            entities.push(p);
        } else {
            gone("payload");
        }
        if self.target_seen {
            entities.push(sphere_entity(ts, "target", FRAME_TARGET, 0.05, GREEN));
        } else {
            gone("target");
        }
        entities.push(sphere_entity(ts, "reference", FRAME_REFERENCE, 0.04, BLUE));
        let mut paths = entity(ts, "paths", FRAME_WORLD);
        paths.lines.push(self.reference.line(BLUE, 2.0));
        paths.lines.push(self.track.line(GREY, 1.5));
        entities.push(paths);
        entities.push(geofence(ts, s.geofence_min_m, s.geofence_max_m));
        SceneUpdate {
            deletions,
            entities,
        }
    }
}

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}
const GREY: Color = rgba(0.75, 0.75, 0.78, 1.0);
const DARK: Color = rgba(0.25, 0.25, 0.28, 1.0);
const ORANGE: Color = rgba(1.0, 0.55, 0.1, 1.0);
const RED: Color = rgba(0.9, 0.15, 0.15, 1.0);
const GREEN: Color = rgba(0.2, 0.8, 0.3, 0.9);
const BLUE: Color = rgba(0.2, 0.45, 1.0, 0.9);
const YELLOW: Color = rgba(1.0, 0.85, 0.1, 1.0);
const FENCE: Color = rgba(1.0, 0.3, 0.3, 0.6);

fn identity_pose() -> Pose {
    at(Vector3::zeros())
}

fn at(p: Vector3<f64>) -> Pose {
    Pose {
        position: Some(v3(p)),
        orientation: Some(quat(UnitQuaternion::identity())),
    }
}

fn entity(ts: Timestamp, id: &str, frame: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(ts),
        frame_id: frame.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    }
}

fn sphere_entity(ts: Timestamp, id: &str, frame: &str, d: f64, color: Color) -> SceneEntity {
    let mut e = entity(ts, id, frame);
    e.spheres.push(SpherePrimitive {
        pose: Some(identity_pose()),
        size: Some(v3(Vector3::repeat(d))),
        color: Some(color),
    });
    e
}

/// A quadrotor in X: body, four rotor discs, and an arrow along +x (forward).
fn vehicle(ts: Timestamp) -> SceneEntity {
    let mut e = entity(ts, "vehicle", FRAME_BASE);
    e.cubes.push(CubePrimitive {
        pose: Some(identity_pose()),
        size: Some(v3(Vector3::new(0.16, 0.16, 0.05))),
        color: Some(DARK),
    });
    let arm = 0.25 / std::f64::consts::SQRT_2;
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        e.cylinders.push(CylinderPrimitive {
            pose: Some(at(Vector3::new(sx * arm, sy * arm, 0.035))),
            size: Some(v3(Vector3::new(0.2, 0.2, 0.01))),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(rgba(0.6, 0.6, 0.65, 0.5)),
        });
    }
    e.arrows.push(ArrowPrimitive {
        pose: Some(identity_pose()),
        shaft_length: 0.2,
        shaft_diameter: 0.015,
        head_length: 0.06,
        head_diameter: 0.04,
        color: Some(RED),
    });
    e
}

/// A link of length `len` along its frame's +x.
fn link(ts: Timestamp, id: &str, frame: &str, len: f64) -> SceneEntity {
    let mut e = entity(ts, id, frame);
    e.cubes.push(CubePrimitive {
        pose: Some(at(Vector3::new(len / 2.0, 0.0, 0.0))),
        size: Some(v3(Vector3::new(len.max(0.0), 0.02, 0.02))),
        color: Some(ORANGE),
    });
    e
}

/// The geofence box's twelve edges.
fn geofence(ts: Timestamp, lo: [f64; 3], hi: [f64; 3]) -> SceneEntity {
    let mut e = entity(ts, "geofence", FRAME_WORLD);
    let corner = |i: usize| Point3 {
        x: if i & 1 == 0 { lo[0] } else { hi[0] },
        y: if i & 2 == 0 { lo[1] } else { hi[1] },
        z: if i & 4 == 0 { lo[2] } else { hi[2] },
    };
    let mut points = Vec::with_capacity(24);
    for i in 0..8usize {
        for bit in [1usize, 2, 4] {
            if i & bit == 0 {
                points.push(corner(i));
                points.push(corner(i | bit));
            }
        }
    }
    e.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineList as i32,
        pose: Some(identity_pose()),
        thickness: 1.0,
        scale_invariant: true,
        points,
        color: Some(FENCE),
        colors: Vec::new(),
        indices: Vec::new(),
    });
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematics::{ArmGeometry, JointAngles};
    use crate::time::Stamp;

    fn spec() -> SceneSpec {
        SceneSpec::from_config(&Config::default())
    }

    /// Compose the tree's transforms from `world` down to `frame`.
    fn world_pose(tf: &FrameTransforms, frame: &str) -> nalgebra::Isometry3<f64> {
        let mut chain = Vec::new();
        let mut f = frame.to_string();
        while f != FRAME_WORLD {
            let t = tf
                .transforms
                .iter()
                .find(|t| t.child_frame_id == f)
                .unwrap_or_else(|| panic!("no transform to {f}"));
            chain.push(t.clone());
            f = t.parent_frame_id.clone();
        }
        chain
            .iter()
            .rev()
            .fold(nalgebra::Isometry3::identity(), |acc, t| {
                let p = t.translation.unwrap();
                let q = t.rotation.unwrap();
                acc * nalgebra::Isometry3::from_parts(
                    nalgebra::Translation3::new(p.x, p.y, p.z),
                    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
                )
            })
    }

    #[test]
    fn the_end_effector_frame_sits_where_the_kinematics_put_it() {
        let s = spec();
        let geo = ArmGeometry::new(s.link1_m, s.link2_m);
        let mut tick = Tick::example(1, Stamp::from_secs_f64(2.0));
        tick.estimate.pos_w_m = Vector3::new(1.0, -0.5, 1.2);
        tick.estimate.att_w_flu = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
        for (eta1, eta2) in [(1.5 * std::f64::consts::PI, 0.0), (5.32, 0.6), (4.0, -1.1)] {
            if let Some(a) = tick.arm.as_mut() {
                a.present_rad = nalgebra::Vector2::new(eta1, eta2);
            }
            let tf = transforms(&tick, &s, timestamp(0));
            let ee_w = world_pose(&tf, FRAME_EE).translation.vector;
            // The kinematics' (x_e, z_e) in the body x–z plane, from the shoulder.
            let pose = geo.forward(JointAngles::new(eta1, eta2));
            let ee_b = Vector3::from(s.arm_mount_b_m)
                + Vector3::new(pose.ee_xz_m[0], 0.0, pose.ee_xz_m[1]);
            let want = tick.estimate.pos_w_m + tick.estimate.att_w_flu * ee_b;
            assert!(
                (ee_w - want).norm() < 1e-9,
                "η = ({eta1}, {eta2}): frame at {ee_w:?}, kinematics say {want:?}"
            );
        }
    }

    #[test]
    fn a_hanging_arm_points_down_and_a_nan_does_not_reach_the_tree() {
        let s = spec();
        let mut tick = Tick::example(1, Stamp::ZERO);
        tick.estimate.att_w_flu = UnitQuaternion::identity();
        tick.estimate.pos_w_m = Vector3::zeros();
        if let Some(a) = tick.arm.as_mut() {
            a.present_rad = nalgebra::Vector2::new(1.5 * std::f64::consts::PI, 0.0);
        }
        let ee = world_pose(&transforms(&tick, &s, timestamp(0)), FRAME_EE);
        let down = ee.translation.vector - Vector3::from(s.arm_mount_b_m);
        assert!((down - Vector3::new(0.0, 0.0, -(s.link1_m + s.link2_m))).norm() < 1e-9);

        tick.estimate.pos_w_m.x = f64::NAN;
        let tf = transforms(&tick, &s, timestamp(0));
        for t in &tf.transforms {
            let p = t.translation.unwrap();
            let q = t.rotation.unwrap();
            assert!(
                [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
                    .iter()
                    .all(|v| v.is_finite())
            );
        }
    }

    #[test]
    fn updates_come_every_period_and_when_the_payload_changes() {
        let mut scene = Scene::new(spec());
        let mut tick = Tick::example(0, Stamp::ZERO);
        let mut at_s = Vec::new();
        for k in 0..360u64 {
            tick.seq = k;
            tick.stamp = Stamp::from_secs_f64(k as f64 / 120.0);
            tick.reference.pos_w_m = Vector3::new(k as f64 * 0.0125, 0.0, 1.0);
            if let Some(a) = tick.arm.as_mut() {
                a.payload_held = (150..200).contains(&k);
            }
            if let Some(u) = scene.observe(&tick, timestamp(0)) {
                at_s.push(k);
                let has = |id: &str| u.entities.iter().any(|e| e.id == id);
                let deleted = |id: &str| u.deletions.iter().any(|d| d.id == id);
                assert_eq!(has("payload"), (150..200).contains(&k), "tick {k}");
                assert_eq!(deleted("payload"), !has("payload"));
                assert!(has("vehicle") && has("link1") && has("geofence"));
            }
        }
        // First tick, 1 s (120 ticks) later, the payload picked (150) and dropped (200), and
        // 1 s after the last update.
        assert_eq!(at_s, vec![0, 120, 150, 200, 320]);
        // The reference moved 1.25 cm a tick: a point every other tick (2 cm apart at least).
        let n = scene.reference.points.len();
        assert!((179..=181).contains(&n), "{n} path points");
    }

    #[test]
    fn a_long_path_halves_instead_of_growing_without_bound() {
        let mut t = Trail::default();
        for k in 0..(3 * PATH_MAX_POINTS) {
            t.push(Vector3::new(k as f64 * 0.05, 0.0, 0.0));
        }
        assert!(t.points.len() <= PATH_MAX_POINTS);
        assert_eq!(t.points.first().map(|p| p[0]), Some(0.0));
        let last = (3 * PATH_MAX_POINTS - 1) as f64 * 0.05;
        assert!((t.points.last().unwrap()[0] - last).abs() < 1e-9);
    }

    #[test]
    fn the_geofence_has_twelve_edges_on_its_corners() {
        let e = geofence(timestamp(0), [-1.0, -2.0, 0.0], [1.0, 2.0, 3.0]);
        let pts = &e.lines[0].points;
        assert_eq!(pts.len(), 24);
        for p in pts {
            assert!(p.x.abs() == 1.0 && p.y.abs() == 2.0 && (p.z == 0.0 || p.z == 3.0));
        }
    }

    #[test]
    fn messages_decode_with_the_crate_schemas() {
        use foxglove::Decode;
        let tick = Tick::example(1, Stamp::from_secs_f64(1.0));
        let tf = transforms(&tick, &spec(), timestamp(1_000_000_123));
        let back = FrameTransforms::decode(encode(&tf).unwrap().as_slice()).unwrap();
        assert_eq!(back, tf);
        let mut scene = Scene::new(spec());
        let u = scene.observe(&tick, timestamp(5)).unwrap();
        let back = SceneUpdate::decode(encode(&u).unwrap().as_slice()).unwrap();
        assert_eq!(back, u);
    }
}
