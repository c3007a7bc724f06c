//! Acceptance tests of the MAVLink link against the emulated flight controller, over real UDP
//! sockets on loopback. Every test binds its own ephemeral ports (port 0), so tests run in
//! parallel without colliding.
//!
//! Where a test depends on the autopilot's timing (its stream rule, COM_OF_LOSS_T,
//! GUID_TIMEOUT, FS_GCS_TIMEOUT), the emulator runs on its simulated clock and the test moves
//! it ([`Sim`]); everything else waits, bounded, only for messages to arrive. No test sleeps
//! to let time pass.
//!
//! # Sign conventions, with numbers
//!
//! World W is z up with x_W = the autopilot's north; NED = (x, −y, −z) of world, so y_W points
//! *west* and a rotation that is counter-clockwise seen from above in W is clockwise-negative
//! in NED. Body FLU vs FRD likewise differ by a rotation of π about x.
//!
//! * Nose-down pitch: in W/FLU a positive rotation about y_W (left) by θ = 0.2 rad takes the
//!   nose x_B to (cos θ, 0, −sin θ): down. q_W = (cos 0.1, 0, sin 0.1, 0) =
//!   (0.99500, 0, 0.09983, 0). The MAVLink quaternion is (w, x, −y, −z) =
//!   (0.99500, 0, −0.09983, 0), and MAVLink pitch = asin(2(w·y − z·x)) = asin(−0.19867) =
//!   −0.2 rad: nose down is negative pitch, as PX4 and ArduPilot define it.
//! * Yaw +90° about z-up: q_W = (cos 45°, 0, 0, sin 45°) = (0.70711, 0, 0, 0.70711), nose from
//!   north towards +y_W = west. MAVLink q = (0.70711, 0, 0, −0.70711), yaw =
//!   atan2(2(w·z + x·y), 1 − 2(y² + z²)) = atan2(−1, 0) = −90°: heading west, which is what
//!   PX4 expects for a vehicle facing west (NED yaw is positive clockwise, north → east).

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavType};
use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::AutopilotProfile;
use osprey::frames::EulerZxy;
use osprey::io::mavlink::setpoint::{self, AttitudeSetpoint, VisionPose};
use osprey::io::mavlink::{
    Endpoint, FlightMode, GcsOptions, Link, LinkError, LinkEvent, LinkOptions, SigningKey,
    SigningOptions,
};
use osprey_sitl::fc::vehicle::{KinematicStandIn, ThrustCommand};
use osprey_sitl::fc::{FcConfig, FcSigning, FlightController, Personality};

const T: Duration = Duration::from_secs(3);

/// Wait (bounded) until `cond` holds: UDP delivery is asynchronous.
fn wait_until(what: &str, cond: impl Fn() -> bool) {
    let deadline = Instant::now() + T;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn spawn_fc(cfg: FcConfig) -> FlightController {
    FlightController::spawn(cfg, Box::new(KinematicStandIn::default())).unwrap()
}

fn fc_cfg(p: Personality) -> FcConfig {
    FcConfig::new(p, "127.0.0.1:0".parse().unwrap())
}

fn link_to(fc: &FlightController, profile: AutopilotProfile) -> Link {
    let opts = LinkOptions::new(
        Endpoint::UdpOut {
            peer: fc.local_addr(),
        },
        profile,
    );
    Link::open(opts).unwrap()
}

fn vision(link: &Link, pos_w: Vector3<f64>) {
    let pose = VisionPose {
        capture: osprey::time::Clock::now(link.options().clock.as_ref()),
        pos_w_m: pos_w,
        q_w_flu: UnitQuaternion::identity(),
        pos_var_m2: 1e-4,
        att_var_rad2: 1e-3,
        reset_counter: 0,
        quality_pct: 100,
    };
    link.send_vision(&pose).unwrap();
}

/// The k-th setpoint of a test stream: a slowly varying attitude and thrust, all distinct.
fn setpoint_k(k: usize) -> AttitudeSetpoint {
    let a = k as f64 * 0.01;
    AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.05 * a.sin(), 0.1 * a.cos(), a).to_quaternion(),
        thrust_norm: 0.4 + 0.1 * (a * 0.5).sin(),
    }
}

/// The control step of the tests on the emulator's simulated clock (50 Hz), s, and the
/// emulator's sub-step within it (its rules are judged to this resolution).
const STEP_S: f64 = 0.02;
const SUBSTEP_S: f64 = 0.0025;

/// The emulator on a simulated clock that moves only when the test advances it
/// (`FlightController::advance_to`); it still answers commands and parameter reads at once.
fn spawn_sim(cfg: FcConfig) -> FlightController {
    FlightController::spawn_simulated(cfg, Box::new(KinematicStandIn::default())).unwrap()
}

/// The companion's stream against an emulator on its simulated clock: each step sends a
/// vision pose and the next setpoint of [`setpoint_k`], waits until the emulator has the
/// setpoint (one socket, in order: the vision pose too), then moves the emulator's clock one
/// step on. Every rule timed by the autopilot (its stream-rate rule, COM_OF_LOSS_T,
/// GUID_TIMEOUT, FS_GCS_TIMEOUT, vision freshness, message intervals) runs on that clock, so
/// a run is the same run however loaded or paused the host is: no wall-clock pacing, no
/// sleep, no host-pause retry.
struct Sim<'a> {
    link: &'a Link,
    fc: &'a FlightController,
    steps: u64,
    /// Every setpoint sent, in order.
    sent: Vec<AttitudeSetpoint>,
}

impl<'a> Sim<'a> {
    fn new(link: &'a Link, fc: &'a FlightController) -> Self {
        Self {
            link,
            fc,
            steps: 0,
            sent: Vec::new(),
        }
    }

    /// The emulator's clock, s.
    fn t_s(&self) -> f64 {
        self.steps as f64 * STEP_S
    }

    /// One step with the stream running.
    fn step(&mut self) {
        vision(self.link, Vector3::new(1.0, 2.0, 0.5));
        let sp = setpoint_k(self.sent.len());
        let n = self.fc.setpoints_received();
        self.link.send_attitude_target(&sp).unwrap();
        assert!(
            self.fc.wait_for_setpoint(n, T),
            "setpoint {} not received within {T:?}",
            self.sent.len()
        );
        self.sent.push(sp);
        self.idle();
    }

    /// One step without a setpoint (the stream has stopped).
    fn idle(&mut self) {
        self.steps += 1;
        self.fc.advance_to(self.t_s(), SUBSTEP_S).unwrap();
    }

    /// Stream for `secs` of the emulator's time.
    fn stream_for(&mut self, secs: f64) {
        for _ in 0..(secs / STEP_S).round() as usize {
            self.step();
        }
    }

    /// Stream until `done`, for at most `secs` of the emulator's time.
    fn stream_until(&mut self, secs: f64, what: &str, done: impl Fn(&Self) -> bool) {
        let end = self.t_s() + secs;
        while !done(self) {
            assert!(self.t_s() < end, "{what}: not within {secs} s of streaming");
            self.step();
        }
    }

    /// Idle until `done`, for at most `secs` of the emulator's time.
    fn idle_until(&mut self, secs: f64, what: &str, done: impl Fn(&Self) -> bool) {
        let end = self.t_s() + secs;
        while !done(self) {
            assert!(self.t_s() < end, "{what}: not within {secs} s");
            self.idle();
        }
    }
}

/// When the emulator received the newest SET_ATTITUDE_TARGET, on its clock, s.
fn last_setpoint_s(fc: &FlightController) -> f64 {
    fc.received()
        .iter()
        .rev()
        .find(|r| matches!(r.msg, MavMessage::SET_ATTITUDE_TARGET(_)))
        .expect("a setpoint was received")
        .t_s
}

/// The fly-and-failsafe scenario, same steps for both personalities, on the emulator's
/// simulated clock.
fn connect_mode_arm_stream_failsafe(p: Personality, profile: AutopilotProfile) {
    let mut cfg = fc_cfg(p);
    cfg = match p {
        Personality::Px4 => cfg.with_param("COM_OF_LOSS_T", 0.5),
        Personality::Ardupilot => cfg
            .with_param("GUID_OPTIONS", 8.0)
            .with_param("GUID_TIMEOUT", 0.5),
    };
    let fc = spawn_sim(cfg);
    let link = link_to(&fc, profile);

    // Connect: the emulator learns our address from our heartbeat and greets us at once (its
    // clock need not move for that).
    let st = link.wait_for_autopilot(T).unwrap();
    assert_eq!(st.sysid, 1);
    link.request_streams().unwrap();

    // Stream 0.3 s (PX4 enters OFFBOARD only with a stream already running), switch mode and
    // arm, stream 0.5 s more, then stop.
    let mut sim = Sim::new(&link, &fc);
    sim.stream_for(0.3);
    link.engage().unwrap();
    link.arm().unwrap();
    sim.stream_for(0.5);
    let sent = sim.sent.clone();
    assert_eq!(sent.len(), 40);

    // The emulator received exactly what was sent, in order, bit for bit (each step waited
    // for its setpoint).
    let expected: Vec<([f32; 4], f32)> = sent
        .iter()
        .map(|sp| {
            let m = setpoint::attitude_target(sp, 1, 1, 0).unwrap();
            (m.q, m.thrust)
        })
        .collect();
    let received: Vec<([f32; 4], f32)> = fc
        .attitude_targets()
        .iter()
        .map(|m| (m.q, m.thrust))
        .collect();
    assert_eq!(received, expected);
    // ...and read the thrust as thrust (PX4 always, ArduPilot because GUID_OPTIONS = 8).
    assert!(
        fc.interpreted()
            .iter()
            .all(|i| matches!(i.thrust, ThrustCommand::Normalised(_)))
    );

    // What else it received: our heartbeat as an onboard controller, component 191.
    let rx = fc.received();
    let hb = rx
        .iter()
        .find(|r| matches!(r.msg, MavMessage::HEARTBEAT(_)))
        .unwrap();
    assert_eq!(hb.compid, 191);
    let MavMessage::HEARTBEAT(h) = &hb.msg else {
        unreachable!()
    };
    assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    let commands: Vec<MavCmd> = rx
        .iter()
        .filter_map(|r| match &r.msg {
            MavMessage::COMMAND_LONG(c) => Some(c.command),
            _ => None,
        })
        .collect();
    assert_eq!(
        commands,
        vec![
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        ]
    );
    let vision_msgs = || {
        fc.received()
            .iter()
            .filter(|r| match p {
                Personality::Px4 => matches!(r.msg, MavMessage::ODOMETRY(_)),
                Personality::Ardupilot => {
                    matches!(r.msg, MavMessage::VISION_POSITION_ESTIMATE(_))
                }
            })
            .count()
    };
    // Each vision pose went out before its step's setpoint, on the same socket.
    assert_eq!(vision_msgs(), sent.len());

    // Telemetry came back: position from our vision input, in NED; attitude = last command.
    // The emulator sent its streams as its clock moved; they reach the link over the socket.
    wait_until(
        "LOCAL_POSITION_NED, ATTITUDE_QUATERNION and SYS_STATUS",
        || {
            let tel = link.telemetry();
            tel.local_position.is_some() && tel.attitude.is_some() && link.message_count(1) > 0
        },
    );
    let lp = link.telemetry().local_position.unwrap();
    assert_eq!(lp.pos_ned_m, Vector3::new(1.0, -2.0, -0.5));

    // Stopping the stream triggers the emulator's failsafe, COM_OF_LOSS_T / GUID_TIMEOUT
    // (0.5 s) after the last setpoint by the emulator's clock, to its sub-step. PX4 falls
    // back to COM_OBL_RC_ACT's mode (default Position, as PX4 SITL did) and the companion
    // reports the change; ArduPilot levels and holds its altitude in GUIDED_NOGPS after
    // GUID_TIMEOUT, saying nothing (`ModeGuided::angle_control_run`).
    let stopped_s = last_setpoint_s(&fc);
    sim.idle_until(5.0, "the setpoint-loss failsafe", |s| {
        !s.fc.failsafes().is_empty()
    });
    let after = fc.failsafes()[0].t_s - stopped_s;
    assert!(
        after > 0.5 - 1e-9 && after <= 0.5 + SUBSTEP_S + 1e-9,
        "failsafe came {after} s after the last setpoint (timeout 0.5 s)"
    );
    if p == Personality::Px4 {
        link.wait_event(0, T, |e| {
            matches!(e, LinkEvent::ModeChanged { from: Some(from), to }
                if from.kind() == FlightMode::External && to.name() == "POSCTL")
        })
        .expect("companion reports the failsafe mode change");
    } else {
        assert_eq!(fc.custom_mode(), 20, "still GUIDED_NOGPS");
    }
    let fs = fc.failsafes();
    assert_eq!(fs.len(), 1, "{fs:?}");
    // The STATUSTEXT that says so arrived as an event too (PX4's says only "Failsafe
    // activated"; the emulator's record says why).
    let said = match p {
        Personality::Px4 => {
            assert!(
                fs[0].reason.contains("offboard control lost: Position"),
                "{fs:?}"
            );
            "Failsafe activated".to_string()
        }
        Personality::Ardupilot => {
            assert!(fs[0].reason.contains("GUID_TIMEOUT"), "{fs:?}");
            String::new()
        }
    };
    if p == Personality::Px4 {
        link.wait_event(
            0,
            T,
            |e| matches!(e, LinkEvent::StatusText { text, .. } if text == &said),
        )
        .expect("companion reports the failsafe's STATUSTEXT");
    }
    // And the earlier mode/arming changes were reported in order.
    let changes: Vec<String> = link
        .events_since(0)
        .iter()
        .filter_map(|e| match &e.event {
            LinkEvent::ModeChanged { to, .. } => Some(to.name()),
            LinkEvent::ArmedChanged { armed } => Some(format!("armed={armed}")),
            _ => None,
        })
        .collect();
    let expect: Vec<String> = match p {
        Personality::Px4 => &["AUTO.LOITER", "OFFBOARD", "armed=true", "POSCTL"][..],
        Personality::Ardupilot => &["STABILIZE", "GUIDED_NOGPS", "armed=true"][..],
    }
    .iter()
    .map(|s| s.to_string())
    .collect();
    assert_eq!(changes, expect);
}

#[test]
fn px4_connect_offboard_arm_stream_and_offboard_loss_falls_back_to_position() {
    connect_mode_arm_stream_failsafe(Personality::Px4, AutopilotProfile::Px4);
}

#[test]
fn ardupilot_connect_guided_nogps_arm_stream_and_guid_timeout_levels_and_stays() {
    connect_mode_arm_stream_failsafe(Personality::Ardupilot, AutopilotProfile::Ardupilot);
}

#[test]
fn px4_offboard_needs_a_setpoint_stream_first() {
    let fc = spawn_fc(fc_cfg(Personality::Px4));
    let link = link_to(&fc, AutopilotProfile::Px4);
    link.wait_for_autopilot(T).unwrap();
    // The companion refuses on its own...
    let e = link.engage().unwrap_err();
    assert!(
        matches!(e, LinkError::NoSetpointStream { recent: 0, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("no setpoint stream"), "{e}");
    // ...and so does the autopilot if asked anyway, with its STATUSTEXT in the error.
    let e = link
        .command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "OFFBOARD",
        )
        .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.starts_with("autopilot refused OFFBOARD (MAV_RESULT_TEMPORARILY_REJECTED)"),
        "{msg}"
    );
    assert!(msg.contains("no setpoint stream"), "{msg}");
    assert_eq!(
        fc.custom_mode(),
        (4 << 16) | (3 << 24),
        "still in Hold, where PX4 boots"
    );
    // Arming without vision: refused by the autopilot's arming check, reason surfaced.
    let e = link.arm().unwrap_err();
    assert!(e.to_string().contains("no vision position"), "{e}");
    assert!(!fc.armed());
}

#[test]
fn px4_engage_reads_com_of_loss_t() {
    let fc = spawn_sim(fc_cfg(Personality::Px4).with_param("COM_OF_LOSS_T", 0.7));
    let link = link_to(&fc, AutopilotProfile::Px4);
    link.wait_for_autopilot(T).unwrap();
    // OFFBOARD needs a running stream: 0.2 s of it on the emulator's clock, then engage.
    let mut sim = Sim::new(&link, &fc);
    sim.stream_for(0.2);
    link.engage().unwrap();
    // PX4 sends this FLOAT parameter as is; 0.7 survives f32.
    assert_eq!(link.offboard_loss_timeout_s(), Some(f64::from(0.7f32)));
}

#[test]
fn ardupilot_with_guid_options_0_refuses_to_arm_and_says_set_8() {
    let fc = spawn_fc(fc_cfg(Personality::Ardupilot));
    let link = link_to(&fc, AutopilotProfile::Ardupilot);
    link.wait_for_autopilot(T).unwrap();
    vision(&link, Vector3::zeros());
    let e = link.arm().unwrap_err();
    assert!(
        matches!(
            e,
            LinkError::GuidOptionsThrust {
                value: 0,
                suggest: 8
            }
        ),
        "{e}"
    );
    let msg = e.to_string();
    assert!(msg.contains("set GUID_OPTIONS to 8"), "{msg}");
    assert!(msg.contains("climb rate"), "{msg}");
    let e = link.engage().unwrap_err();
    assert!(matches!(e, LinkError::GuidOptionsThrust { .. }), "{e}");
    // It was the companion that refused: no arm command ever reached the autopilot.
    assert!(!fc.received().iter().any(|r| matches!(
        &r.msg,
        MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
    )));
    assert!(!fc.armed());
    // With another bit set but not bit 3, the suggestion keeps it: 1 → 9.
    let fc = spawn_fc(fc_cfg(Personality::Ardupilot).with_param("GUID_OPTIONS", 1.0));
    let link = link_to(&fc, AutopilotProfile::Ardupilot);
    link.wait_for_autopilot(T).unwrap();
    let e = link.arm().unwrap_err();
    assert!(
        matches!(
            e,
            LinkError::GuidOptionsThrust {
                value: 1,
                suggest: 9
            }
        ),
        "{e}"
    );
}

#[test]
fn ardupilot_without_bit_3_would_read_thrust_as_climb_rate() {
    // What the refusal protects against, shown on the emulator: same message, other meaning.
    let fc = spawn_sim(fc_cfg(Personality::Ardupilot));
    let link = link_to(&fc, AutopilotProfile::Ardupilot);
    link.wait_for_autopilot(T).unwrap();
    // Three steps of the stream on the emulator's clock (each waits for its setpoint).
    let mut sim = Sim::new(&link, &fc);
    sim.stream_for(3.0 * STEP_S);
    let i = fc.interpreted();
    assert_eq!(i.len(), 3);
    assert!(
        i.iter()
            .all(|i| matches!(i.thrust, ThrustCommand::ClimbRate(_)))
    );
}

#[test]
fn sign_nose_down_pitch_is_negative_mavlink_pitch_and_yaw_90_is_ned_minus_90() {
    let fc = spawn_fc(fc_cfg(Personality::Px4));
    let link = link_to(&fc, AutopilotProfile::Px4);
    link.wait_for_autopilot(T).unwrap();
    // World nose-down pitch of 0.2 rad (positive rotation about y_W, see the module docs).
    let down = AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.0, 0.2, 0.0).to_quaternion(),
        thrust_norm: 0.5,
    };
    // World yaw +90° about z up.
    let yaw = AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.0, 0.0, std::f64::consts::FRAC_PI_2).to_quaternion(),
        thrust_norm: 0.5,
    };
    link.send_attitude_target(&down).unwrap();
    link.send_attitude_target(&yaw).unwrap();
    wait_until("both setpoints", || fc.attitude_targets().len() >= 2);
    let got = fc.attitude_targets();
    let [w, x, y, z] = got[0].q.map(f64::from);
    assert!((w - 0.995_004).abs() < 1e-6 && x.abs() < 1e-7 && z.abs() < 1e-7);
    assert!((y + 0.099_833).abs() < 1e-6, "y = {y}");
    let pitch = (2.0 * (w * y - z * x)).asin();
    assert!((pitch + 0.2).abs() < 1e-6, "MAVLink pitch {pitch}");

    let [w, x, y, z] = got[1].q.map(f64::from);
    // (0.70711, 0, 0, −0.70711): 1/√2 each.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    assert!((w - h).abs() < 1e-6 && (z + h).abs() < 1e-6);
    let yaw_ned = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    assert!(
        (yaw_ned + std::f64::consts::FRAC_PI_2).abs() < 1e-6,
        "NED yaw {yaw_ned}"
    );
}

fn key_file(name: &str, key: &[u8; 32], mode: u32) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = std::env::temp_dir().join(format!("osprey-fc-{}-{name}.key", std::process::id()));
    std::fs::write(&p, key).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p
}

#[test]
fn signed_link_end_to_end_and_key_file_mode_checked() {
    let key = [0x42u8; 32];
    let path = key_file("e2e", &key, 0o600);
    let mut cfg = fc_cfg(Personality::Px4);
    cfg.signing = Some(FcSigning {
        key,
        require: true,
        sign_outgoing: true,
    });
    let fc = spawn_fc(cfg);
    let mut opts = LinkOptions::new(
        Endpoint::UdpOut {
            peer: fc.local_addr(),
        },
        AutopilotProfile::Px4,
    );
    opts.signing = Some(SigningOptions {
        key: SigningKey::load(&path).unwrap(),
        link_id: 1,
        require_signed: true,
    });
    let link = Link::open(opts).unwrap();
    link.wait_for_autopilot(T).unwrap();
    link.request_streams().unwrap();
    let st = link.stats();
    assert_eq!(st.rx.unsigned_rejected, 0);
    assert!(fc.received().iter().all(|r| r.signed));

    // The config path refuses a key file others can read, naming the fix.
    let open = key_file("open", &key, 0o644);
    let ac = osprey::config::AutopilotConfig {
        connection: format!("udpout:{}", fc.local_addr()),
        signing_key_file: Some(open.display().to_string()),
        ..Default::default()
    };
    let e = LinkOptions::from_config(&ac).err().unwrap();
    assert!(e.to_string().contains("chmod 600"), "{e}");
    std::fs::remove_file(path).unwrap();
    std::fs::remove_file(open).unwrap();
}

#[test]
fn gcs_routing_passes_commands_and_blocks_setpoints_unless_allowed() {
    // On the emulator's simulated clock: nothing here needs its time to pass (it greets the
    // link at once and handles what arrives at once).
    for allow in [false, true] {
        let fc = spawn_sim(fc_cfg(Personality::Px4));
        let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
        gcs.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut opts = LinkOptions::new(
            Endpoint::UdpOut {
                peer: fc.local_addr(),
            },
            AutopilotProfile::Px4,
        );
        opts.gcs = Some(GcsOptions {
            endpoint: Endpoint::UdpOut {
                peer: gcs.local_addr().unwrap(),
            },
            allow_setpoints: allow,
            allow_commands: false,
            profile: AutopilotProfile::Px4,
        });
        let link = Link::open(opts).unwrap();
        link.wait_for_autopilot(T).unwrap();

        // The GCS sees the autopilot's heartbeat, forwarded, and learns where Osprey is.
        let mut buf = [0u8; 2048];
        let deadline = Instant::now() + T;
        let osprey_addr = loop {
            assert!(
                Instant::now() < deadline,
                "no autopilot heartbeat reached the GCS"
            );
            let Ok((n, from)) = gcs.recv_from(&mut buf) else {
                continue;
            };
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            if let Ok((h, MavMessage::HEARTBEAT(hb))) =
                r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
                && h.system_id == 1
                && h.component_id == 1
            {
                assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
                break from;
            }
        };
        let send = |msg: &MavMessage| {
            let mut out = Vec::new();
            let h = mavlink::MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            };
            mavlink::write_v2_msg(&mut out, h, msg).unwrap();
            gcs.send_to(&out, osprey_addr).unwrap();
        };
        send(&MavMessage::COMMAND_LONG(
            mavlink::dialects::ardupilotmega::COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                param1: 1.0,
                param2: 4.0,
                param3: 6.0,
                target_system: 1,
                target_component: 1,
                ..mavlink::dialects::ardupilotmega::COMMAND_LONG_DATA::DEFAULT
            },
        ));
        let sp = setpoint::attitude_target(&setpoint_k(3), 1, 1, 0).unwrap();
        send(&MavMessage::SET_ATTITUDE_TARGET(sp.clone()));
        // Then the GCS's heartbeat, which the router always forwards: the router handles the
        // GCS's datagrams in order on one thread and the link forwards them in order on one
        // socket, so once the emulator has the heartbeat it has everything that was let
        // through before it, and the router has counted what it blocked.
        send(&gcs_heartbeat_msg());
        wait_until("the GCS's heartbeat, forwarded after the rest", || {
            fc.received()
                .iter()
                .any(|r| r.sysid == 255 && matches!(r.msg, MavMessage::HEARTBEAT(_)))
        });
        let from_gcs: Vec<_> = fc
            .received()
            .into_iter()
            .filter(|r| r.sysid == 255 && !matches!(r.msg, MavMessage::HEARTBEAT(_)))
            .collect();
        assert_eq!(from_gcs.len(), 1 + usize::from(allow), "{from_gcs:?}");
        assert!(
            from_gcs
                .iter()
                .any(|r| matches!(r.msg, MavMessage::COMMAND_LONG(_)))
        );
        // The GCS's LAND command went through: the GCS can always take over.
        assert_eq!(fc.custom_mode(), (4 << 16) | (6 << 24));
        let sp_arrived = from_gcs
            .iter()
            .any(|r| matches!(r.msg, MavMessage::SET_ATTITUDE_TARGET(_)));
        let stats = link.stats().gcs.unwrap();
        assert_eq!(sp_arrived, allow, "allow_setpoints = {allow}");
        assert_eq!(stats.setpoints_blocked, u64::from(!allow));
        assert!(stats.to_gcs > 0 && stats.from_gcs >= 1);
    }
}

/// PX4 fuses ODOMETRY as external vision only for the UNKNOWN, NAIVE, VISION and VIO
/// estimator types (its receiver routes MOCAP to a topic EKF2 never reads). The companion's
/// vision is fused; a MOCAP-typed frame is counted and leaves the vehicle without a position,
/// so arming is refused. Found flying real PX4: the companion had sent MOCAP.
#[test]
fn px4_fuses_vision_odometry_and_ignores_mocap_typed_odometry() {
    use mavlink::dialects::ardupilotmega::{MavEstimatorType, ODOMETRY_DATA};
    let fc = spawn_fc(fc_cfg(Personality::Px4));
    let link = link_to(&fc, AutopilotProfile::Px4);
    link.wait_for_autopilot(T).unwrap();
    link.request_streams().unwrap();

    // A MOCAP-typed ODOMETRY, as the companion used to send it.
    let pose = VisionPose {
        capture: osprey::time::Clock::now(link.options().clock.as_ref()),
        pos_w_m: Vector3::new(0.1, 0.2, 0.3),
        q_w_flu: UnitQuaternion::identity(),
        pos_var_m2: 1e-4,
        att_var_rad2: 1e-3,
        reset_counter: 0,
        quality_pct: 100,
    };
    let mocap = ODOMETRY_DATA {
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
        ..setpoint::odometry(&pose).unwrap()
    };
    for _ in 0..5 {
        link.send(&MavMessage::ODOMETRY(mocap.clone())).unwrap();
    }
    wait_until("five MOCAP frames counted as not fused", || {
        fc.vision_not_fused() == 5
    });
    assert!(link.arm().is_err(), "armed without a fused vision pose");
    assert!(link.telemetry().local_position.is_none());

    // What the companion sends: fused, and it may arm.
    assert_eq!(
        setpoint::odometry(&pose).unwrap().estimator_type,
        MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
    );
    vision(&link, Vector3::new(0.1, 0.2, 0.3));
    wait_until("the vision pose reported back", || {
        link.telemetry().local_position.is_some()
    });
    assert_eq!(fc.vision_not_fused(), 5);
}

/// A ground station's HEARTBEAT.
fn gcs_heartbeat_msg() -> MavMessage {
    MavMessage::HEARTBEAT(mavlink::dialects::ardupilotmega::HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        ..mavlink::dialects::ardupilotmega::HEARTBEAT_DATA::DEFAULT
    })
}

/// One HEARTBEAT from system `sysid` (a GCS), from its own socket.
fn gcs_heartbeat(fc: &FlightController, sysid: u8) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut out = Vec::new();
    let h = mavlink::MavHeader {
        system_id: sysid.into(),
        component_id: 190,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut out, h, &gcs_heartbeat_msg()).unwrap();
    sock.send_to(&out, fc.local_addr()).unwrap();
}

/// The HEARTBEATs the emulator has received from system `sysid`, with its clock at each, s.
fn heartbeats_from(fc: &FlightController, sysid: u8) -> Vec<f64> {
    fc.received()
        .iter()
        .filter(|r| r.sysid == sysid && matches!(r.msg, MavMessage::HEARTBEAT(_)))
        .map(|r| r.t_s)
        .collect()
}

/// ArduPilot's GCS failsafe as real ArduPilot SITL showed it with `hw/ardupilot.parm`
/// (FS_GCS_ENABLE 5): off until the GCS (MAV_GCS_SYSID) has been seen, then FS_GCS_TIMEOUT
/// without its heartbeat lands an armed vehicle; arming is refused while it is on ("Arm: GCS
/// failsafe on"); the GCS's next heartbeat clears it. Other systems' heartbeats (the
/// companion's, system 1) do not count.
#[test]
fn ardupilot_gcs_failsafe_lands_when_its_gcs_heartbeat_stops_and_refuses_arming_until_it_returns() {
    // On the emulator's simulated clock: FS_GCS_TIMEOUT is judged on it, to its sub-step.
    let gcs_failsafe_said = |fc: &FlightController| {
        fc.statustexts_sent()
            .iter()
            .any(|t| t.contains("GCS Failsafe"))
    };
    // Disabled (ArduPilot's default): a GCS seen and gone does nothing, however long gone.
    let fc = spawn_sim(
        fc_cfg(Personality::Ardupilot)
            .with_param("MAV_GCS_SYSID", 7.0)
            .with_param("FS_GCS_TIMEOUT", 0.3),
    );
    gcs_heartbeat(&fc, 7);
    wait_until("the GCS's heartbeat", || heartbeats_from(&fc, 7).len() == 1);
    // Ten times FS_GCS_TIMEOUT without another.
    fc.advance_to(3.0, SUBSTEP_S).unwrap();
    assert!(!gcs_failsafe_said(&fc), "{:?}", fc.statustexts_sent());

    let fc = spawn_sim(
        fc_cfg(Personality::Ardupilot)
            .with_param("GUID_OPTIONS", 8.0)
            .with_param("GUID_TIMEOUT", 30.0)
            .with_param("FS_GCS_ENABLE", 5.0)
            .with_param("FS_GCS_TIMEOUT", 1.5)
            .with_param("MAV_GCS_SYSID", 7.0),
    );
    gcs_heartbeat(&fc, 7);
    wait_until("the GCS's heartbeat", || heartbeats_from(&fc, 7).len() == 1);
    let seen_s = heartbeats_from(&fc, 7)[0];
    let link = link_to(&fc, AutopilotProfile::Ardupilot);
    link.wait_for_autopilot(T).unwrap();
    let mut sim = Sim::new(&link, &fc);
    sim.stream_for(0.2);
    link.engage().unwrap();
    link.arm().unwrap();
    // The companion's own heartbeats (system 1) go on meanwhile: they do not count.
    sim.stream_until(5.0, "the GCS failsafe", |s| !s.fc.failsafes().is_empty());
    let f = fc.failsafes();
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].reason, "GCS Failsafe - Landing");
    assert_eq!(fc.custom_mode(), 9, "LAND");
    let after = f[0].t_s - seen_s;
    assert!(
        after > 1.5 && after <= 1.5 + SUBSTEP_S + 1e-9,
        "{after} s after the GCS's heartbeat (FS_GCS_TIMEOUT 1.5 s)"
    );
    // On the ground (disarmed), arming is refused while the failsafe is on…
    link.disarm().unwrap();
    assert!(link.arm().is_err());
    assert!(!fc.armed());
    assert!(
        fc.statustexts_sent()
            .iter()
            .any(|t| t == "Arm: GCS failsafe on"),
        "{:?}",
        fc.statustexts_sent()
    );
    // …and the GCS's next heartbeat clears it, at the emulator's next step.
    let cleared = |fc: &FlightController| {
        fc.statustexts_sent()
            .iter()
            .any(|t| t == "GCS Failsafe Cleared")
    };
    sim.idle();
    assert!(!cleared(&fc), "cleared without a heartbeat");
    gcs_heartbeat(&fc, 7);
    wait_until("the GCS's second heartbeat", || {
        heartbeats_from(&fc, 7).len() == 2
    });
    sim.idle();
    assert!(cleared(&fc), "{:?}", fc.statustexts_sent());
}
