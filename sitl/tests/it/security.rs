//! Security of the autopilot link, end to end: real MAVLink bytes over real UDP sockets
//! between Osprey's link and the emulated flight controller, with a rogue socket on loopback
//! playing the attacker (README "Security").
//!
//! * Signing: both ends sign; unsigned, wrongly signed and replayed frames are dropped and
//!   counted by both; the key file must be 0600.
//! * Ids: the link takes acks, parameters and telemetry only from the autopilot's system
//!   and component; the emulator takes setpoints and vision only from the companion's.
//! * The GCS route cannot fly the vehicle nor start a flight unless the config allows it.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavlink::MavHeader;
#[allow(deprecated)] // SET_MODE: superseded, but QGroundControl still sends it.
use mavlink::dialects::ardupilotmega::SET_MODE_DATA;
use mavlink::dialects::ardupilotmega::{
    ATTITUDE_QUATERNION_DATA, COMMAND_LONG_DATA, MavCmd, MavMessage, NAMED_VALUE_FLOAT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use osprey::config::AutopilotConfig;
use osprey::frames::EulerZxy;
use osprey::io::mavlink::frame::{FrameEncoder, MAX_FRAME_LEN};
use osprey::io::mavlink::setpoint::{self, AttitudeSetpoint};
use osprey::io::mavlink::signing::{SIGNATURE_LEN, Signer, SigningKey};
use osprey::io::mavlink::{Endpoint, Link, LinkOptions};
use osprey_sitl::fc::vehicle::KinematicStandIn;
use osprey_sitl::fc::{FcConfig, FcSigning, FlightController, Personality};

/// Generous: several builders share two cores.
const T: Duration = Duration::from_secs(10);

fn wait_until(what: &str, cond: impl Fn() -> bool) {
    let deadline = Instant::now() + T;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn spawn_fc(cfg: FcConfig) -> FlightController {
    FlightController::spawn(cfg, Box::new(KinematicStandIn::default())).unwrap()
}

fn key_file(name: &str, key: &[u8], mode: u32) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = std::env::temp_dir().join(format!("osprey-sec-{}-{name}.key", std::process::id()));
    std::fs::write(&p, key).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p
}

/// Osprey on `udpin:` (the attackable set-up: a connected `udpout:` socket takes datagrams
/// from its peer only, by the kernel) and the emulator sending to it, as PX4 SITL does.
fn udpin_pair(mut fc_cfg: FcConfig, ac: AutopilotConfig) -> (Link, FlightController) {
    let mut opts = LinkOptions::from_config(&ac).unwrap();
    // Port 0 (any free port) is for tests only: a config names a real port.
    opts.endpoint = Endpoint::UdpIn {
        bind: "127.0.0.1:0".parse().unwrap(),
    };
    let link = Link::open(opts).unwrap();
    fc_cfg.peer = link.local_addr();
    let fc = spawn_fc(fc_cfg);
    link.wait_for_autopilot(T).unwrap();
    assert_eq!(link.peer(), Some(fc.local_addr()));
    (link, fc)
}

fn rogue() -> UdpSocket {
    UdpSocket::bind("127.0.0.1:0").unwrap()
}

/// An unsigned MAVLink 2 frame from (sys, comp).
fn unsigned(sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = FrameEncoder::new(sys, comp, None).encode(msg, &mut buf);
    buf[..n].to_vec()
}

/// A frame from (1, 1) whose CRC is wrong: the link counts it (`bad_crc`) and uses nothing
/// of it. Sent by the rogue after its other frames, it marks their end: the link reads one
/// socket in order, so once it has counted the marker it has handled everything before it.
fn bad_crc_marker() -> Vec<u8> {
    let mut f = unsigned(1, 1, &named_value(999));
    let last = f.len() - 1;
    f[last] ^= 0xFF;
    f
}

/// A frame signed with `key` on `link_id` at the current time.
fn signed(key: [u8; 32], link_id: u8, sys: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let signer = Signer::new(SigningKey::from_bytes(key), link_id);
    let n = FrameEncoder::new(sys, comp, Some(signer)).encode(msg, &mut buf);
    buf[..n].to_vec()
}

/// The same frame re-signed, correctly, with the signing timestamp `ts` (10 µs units since
/// 2015): what a recording of an old session would carry.
fn with_timestamp(key: [u8; 32], mut frame: Vec<u8>, ts: u64) -> Vec<u8> {
    let body = frame.len() - SIGNATURE_LEN;
    let link_id = frame[body];
    let sig = SigningKey::from_bytes(key).signature(&frame[..body], link_id, ts);
    frame[body + 1..body + 7].copy_from_slice(&ts.to_le_bytes()[..6]);
    frame[body + 7..].copy_from_slice(&sig);
    frame
}

fn named_value(i: u32) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms: i,
        value: i as f32,
        name: [0u8; 10].into(),
    })
}

fn attitude_sp() -> AttitudeSetpoint {
    AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.0, 0.1, 0.3).to_quaternion(),
        thrust_norm: 0.45,
    }
}

fn sat_msg() -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(setpoint::attitude_target(&attitude_sp(), 1, 1, 0).unwrap())
}

#[test]
fn given_both_ends_signing_when_a_rogue_sends_unsigned_forged_and_replayed_frames_then_both_drop_and_count_them()
 {
    // Waits on the wall clock for the emulated autopilot's thread: judged on an attempt the
    // host ran through.
    osprey_sitl::host::unless_host_paused("given_both_ends_signing_when_a_rogue_sends_unsigned_forged_and_replayed_frames_then_both_drop_and_count_them", 3, given_both_ends_signing_when_a_rogue_sends_unsigned_forged_and_replayed_frames_then_both_drop_and_count_them_once);
}

fn given_both_ends_signing_when_a_rogue_sends_unsigned_forged_and_replayed_frames_then_both_drop_and_count_them_once()
 {
    // Given: the emulated autopilot and Osprey share a key; Osprey reads it from a 0600 file.
    let key = [0x5Au8; 32];
    let path = key_file("e2e", &key, 0o600);
    let mut cfg = FcConfig::new(Personality::Px4, "127.0.0.1:0".parse().unwrap());
    cfg.signing = Some(FcSigning {
        key,
        require: true,
        sign_outgoing: true,
    });
    let ac = AutopilotConfig {
        signing_key_file: Some(path.display().to_string()),
        require_signing: true,
        ..Default::default()
    };
    let (link, fc) = udpin_pair(cfg, ac.clone());
    // A command and its ACK: both directions verified a signature.
    link.request_streams().unwrap();
    assert!(fc.received().iter().all(|r| r.signed) && !fc.received().is_empty());
    let before = link.stats();
    assert_eq!(
        (
            before.rx.unsigned_rejected,
            before.rx.bad_signature,
            before.rx.replayed
        ),
        (0, 0, 0)
    );

    // When: a rogue on the same network sends Osprey frames as the autopilot (1, 1).
    let r = rogue();
    let to_link: SocketAddr = link.local_addr().unwrap();
    let wrong_key = [0xA5u8; 32];
    let (n_unsigned, n_forged, n_old) = (7u64, 5u64, 4u64);
    for i in 0..n_unsigned {
        r.send_to(&unsigned(1, 1, &named_value(i as u32)), to_link)
            .unwrap();
    }
    for i in 0..n_forged {
        r.send_to(
            &signed(wrong_key, 0, 1, 1, &named_value(100 + i as u32)),
            to_link,
        )
        .unwrap();
    }
    // Correctly signed but old: the autopilot's own stream (link 0) with a timestamp from
    // 2015, as a recording would carry it.
    for i in 0..n_old {
        let f = signed(key, 0, 1, 1, &named_value(200 + i as u32));
        r.send_to(&with_timestamp(key, f, 1 + i), to_link).unwrap();
    }
    r.send_to(&bad_crc_marker(), to_link).unwrap();
    let refused = (n_unsigned, n_forged, n_old);
    wait_until(
        "the link to count the refused frames and the marker after them",
        || {
            let s = link.stats().rx;
            s.bad_crc >= 1
                && s.unsigned_rejected >= refused.0
                && s.bad_signature >= refused.1
                && s.replayed >= refused.2
        },
    );
    let s = link.stats().rx;
    assert_eq!((s.unsigned_rejected, s.bad_signature, s.replayed), refused);
    // A refused frame redirects nothing: Osprey still answers the autopilot.
    assert_eq!(link.peer(), Some(fc.local_addr()));
    assert_eq!(link.message_count(251), 0);

    // A fresh, valid frame on a new stream is accepted once; sent again, it is a replay.
    let fresh = signed(key, 7, 1, 1, &named_value(300));
    for _ in 0..3 {
        r.send_to(&fresh, to_link).unwrap();
    }
    r.send_to(&bad_crc_marker(), to_link).unwrap();

    // Then: Osprey drops every one of them, counts each kind, and takes only the fresh one.
    let want = (n_unsigned, n_forged, n_old + 2);
    wait_until(
        "the link to count the replays and the marker after them",
        || {
            let s = link.stats().rx;
            s.bad_crc >= 2 && s.replayed >= want.2
        },
    );
    let s = link.stats().rx;
    assert_eq!((s.unsigned_rejected, s.bad_signature, s.replayed), want);
    assert_eq!(link.message_count(251), 1);
    // Correctly signed, the fresh frame made its sender the link's peer (ids and the key are
    // all there is to tell the autopilot by), until the autopilot's next frame — it streams
    // at 50 Hz — took the peer back.
    wait_until("the autopilot's next frame to take the peer back", || {
        link.peer() == Some(fc.local_addr())
    });

    // When: the rogue sends the autopilot setpoints as Osprey (1, 191), unsigned, forged and
    // replayed.
    let to_fc = fc.local_addr();
    let sat = sat_msg();
    r.send_to(&unsigned(1, 191, &sat), to_fc).unwrap();
    r.send_to(&signed(wrong_key, 0, 1, 191, &sat), to_fc)
        .unwrap();
    let old = with_timestamp(key, signed(key, 0, 1, 191, &sat), 5);
    r.send_to(&old, to_fc).unwrap();
    // Then: the autopilot counts all three and flies none.
    wait_until("the emulator to count the rogue frames", || {
        fc.security_counts().signing_rejected >= 3
    });
    assert_eq!(fc.security_counts().signing_rejected, 3);
    assert_eq!(fc.setpoints_received(), 0);

    // And the real session is intact: Osprey answers the autopilot, a signed setpoint flies
    // and a command still gets its ACK.
    assert_eq!(link.peer(), Some(fc.local_addr()));
    link.send_attitude_target(&attitude_sp()).unwrap();
    assert!(fc.wait_for_setpoint(0, T), "Osprey's own setpoint arrives");
    assert_eq!(fc.setpoints_received(), 1);
    link.request_message_rate(147, 1.0).unwrap();
    assert_eq!(fc.security_counts().signing_rejected, 3);

    // The key file must be the owner's alone: group- or world-readable is refused by name.
    for mode in [0o640, 0o604, 0o644] {
        let open = key_file(&format!("open-{mode:o}"), &key, mode);
        let ac = AutopilotConfig {
            signing_key_file: Some(open.display().to_string()),
            ..ac.clone()
        };
        let e = LinkOptions::from_config(&ac).err().unwrap().to_string();
        assert!(
            e.contains(&format!("{mode:04o}")) && e.contains("chmod 600"),
            "{e}"
        );
        std::fs::remove_file(open).unwrap();
    }
    std::fs::remove_file(path).unwrap();
}

#[test]
fn given_frames_from_other_ids_then_the_link_and_the_autopilot_count_and_ignore_them() {
    // Waits on the wall clock for the emulated autopilot's thread: judged on an attempt the
    // host ran through.
    osprey_sitl::host::unless_host_paused(
        "given_frames_from_other_ids_then_the_link_and_the_autopilot_count_and_ignore_them",
        3,
        given_frames_from_other_ids_then_the_link_and_the_autopilot_count_and_ignore_them_once,
    );
}

fn given_frames_from_other_ids_then_the_link_and_the_autopilot_count_and_ignore_them_once() {
    // Given: an unsigned link (ids are all that tells senders apart) to a PX4 emulator that
    // knows the companion as (1, 191), Osprey's defaults.
    let (link, fc) = udpin_pair(
        FcConfig::new(Personality::Px4, "127.0.0.1:0".parse().unwrap()),
        AutopilotConfig::default(),
    );
    let r = rogue();
    let to_link = link.local_addr().unwrap();

    // When: telemetry arrives from another component of the autopilot's system (a spoofer
    // or a camera), and from another system.
    let rolled = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        q1: std::f32::consts::FRAC_1_SQRT_2,
        q2: std::f32::consts::FRAC_1_SQRT_2,
        ..ATTITUDE_QUATERNION_DATA::DEFAULT
    });
    let ack = MavMessage::COMMAND_ACK(Default::default());
    for (sys, comp) in [(1, 100), (1, 191), (9, 1)] {
        r.send_to(&unsigned(sys, comp, &rolled), to_link).unwrap();
        r.send_to(&unsigned(sys, comp, &ack), to_link).unwrap();
    }
    r.send_to(&bad_crc_marker(), to_link).unwrap();
    // Then: none of it is used, and each is counted by kind.
    wait_until(
        "the link to count foreign frames and the marker after them",
        || {
            let s = link.stats();
            s.unexpected_component >= 4 && s.unexpected_sysid >= 2 && s.rx.bad_crc >= 1
        },
    );
    let s = link.stats();
    assert_eq!((s.unexpected_component, s.unexpected_sysid), (4, 2));
    assert!(link.telemetry().attitude.is_none());
    assert_eq!(link.message_count(31), 0);
    assert_eq!(link.message_count(77), 0);
    // Nor did the rogue's datagrams redirect Osprey's stream to it.
    assert_eq!(link.peer(), Some(fc.local_addr()));

    // When: setpoints and vision reach the autopilot from a GCS id, a foreign system and a
    // wrong component.
    let to_fc = fc.local_addr();
    let sat = sat_msg();
    let vision = MavMessage::VISION_POSITION_ESTIMATE(Default::default());
    for (sys, comp) in [(255, 190), (42, 191), (1, 190)] {
        r.send_to(&unsigned(sys, comp, &sat), to_fc).unwrap();
        r.send_to(&unsigned(sys, comp, &vision), to_fc).unwrap();
    }
    // Then: it takes none of them and counts all six; Osprey's own setpoint is taken.
    wait_until("the emulator to count foreign inputs", || {
        fc.security_counts().foreign_inputs >= 6
    });
    assert_eq!(fc.security_counts().foreign_inputs, 6);
    assert_eq!(fc.setpoints_received(), 0);
    link.send_attitude_target(&attitude_sp()).unwrap();
    assert!(fc.wait_for_setpoint(0, T), "Osprey's own setpoint arrives");
    assert_eq!(fc.setpoints_received(), 1);
    assert_eq!(fc.security_counts().foreign_inputs, 6);

    // The same attitude frame from (1, 1) is taken: the filter, not the frame, made the
    // difference. Unsigned, ids are all there is: a sender with the autopilot's ids *is* the
    // autopilot, and even becomes Osprey's peer — what signing (above) is for.
    r.send_to(&unsigned(1, 1, &rolled), to_link).unwrap();
    wait_until("the (1, 1) frame", || link.telemetry().attitude.is_some());
    // The real autopilot keeps streaming from its own address and takes the peer back with
    // its next frame, so the rogue holds it only between two of those: keep sending, and
    // look right after each send.
    let rogue_addr = r.local_addr().unwrap();
    let deadline = Instant::now() + T;
    loop {
        r.send_to(&unsigned(1, 1, &rolled), to_link).unwrap();
        std::thread::sleep(Duration::from_millis(1));
        if link.peer() == Some(rogue_addr) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "a sender with the autopilot's ids never became the peer"
        );
    }
}

/// Sends `msg` from the GCS (255, 190) to Osprey's GCS port.
fn gcs_send(gcs: &UdpSocket, to: SocketAddr, msg: &MavMessage) {
    let mut out = Vec::new();
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut out, h, msg).unwrap();
    gcs.send_to(&out, to).unwrap();
}

/// A ground station's HEARTBEAT.
fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(mavlink::dialects::ardupilotmega::HEARTBEAT_DATA {
        mavtype: mavlink::dialects::ardupilotmega::MavType::MAV_TYPE_GCS,
        ..mavlink::dialects::ardupilotmega::HEARTBEAT_DATA::DEFAULT
    })
}

fn command(cmd: MavCmd, p1: f32, p2: f32, p3: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: cmd,
        param1: p1,
        param2: p2,
        param3: p3,
        target_system: 1,
        target_component: 1,
        ..COMMAND_LONG_DATA::DEFAULT
    })
}

#[test]
#[allow(deprecated)] // SET_MODE: QGroundControl still sends it.
fn given_a_gcs_route_then_arming_offboard_and_setpoints_pass_only_when_the_config_allows() {
    // Waits on the wall clock for the emulated autopilot's thread: judged on an attempt the
    // host ran through.
    osprey_sitl::host::unless_host_paused(
        "given_a_gcs_route_then_arming_offboard_and_setpoints_pass_only_when_the_config_allows",
        3,
        given_a_gcs_route_then_arming_offboard_and_setpoints_pass_only_when_the_config_allows_once,
    );
}

#[allow(deprecated)] // SET_MODE: QGroundControl still sends it.
fn given_a_gcs_route_then_arming_offboard_and_setpoints_pass_only_when_the_config_allows_once() {
    for allow in [false, true] {
        // Given: Osprey routes the autopilot to a GCS, configured as a user would.
        let fc = spawn_fc(FcConfig::new(
            Personality::Px4,
            "127.0.0.1:0".parse().unwrap(),
        ));
        let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
        gcs.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let ac = AutopilotConfig {
            connection: format!("udpout:{}", fc.local_addr()),
            gcs: Some(format!("udpout:{}", gcs.local_addr().unwrap())),
            gcs_allow_setpoints: allow,
            gcs_allow_commands: allow,
            ..Default::default()
        };
        let link = Link::open(LinkOptions::from_config(&ac).unwrap()).unwrap();
        link.wait_for_autopilot(T).unwrap();
        // The GCS learns Osprey's address from the forwarded heartbeat.
        let mut buf = [0u8; 2048];
        let deadline = Instant::now() + T;
        let osprey = loop {
            assert!(Instant::now() < deadline, "nothing reached the GCS");
            if let Ok((_, from)) = gcs.recv_from(&mut buf) {
                break from;
            }
        };

        // When: the GCS tries to fly (setpoints) and to start a flight (arm, take off,
        // OFFBOARD by COMMAND_LONG and by SET_MODE), and also disarms and lands.
        let flying = [
            sat_msg(),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system: 1,
                target_component: 1,
                z: -2.0,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
            }),
        ];
        let starting = [
            command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
            command(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0),
            command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0),
            MavMessage::SET_MODE(SET_MODE_DATA {
                custom_mode: 6 << 16,
                target_system: 1,
                base_mode:
                    mavlink::dialects::ardupilotmega::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            }),
        ];
        let taking_over = [
            command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, 0.0),
            command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0, 6.0),
        ];
        for m in flying.iter().chain(&starting).chain(&taking_over) {
            gcs_send(&gcs, osprey, m);
        }
        // Then the GCS's heartbeat, which always passes: the router handles the GCS's
        // datagrams in order on one thread and the link forwards them in order on one
        // socket, so once the emulator has it, it has everything let through before it.
        gcs_send(&gcs, osprey, &gcs_heartbeat());

        // Then: take-over always reaches the autopilot; the rest only when allowed, and
        // what is blocked is counted by kind.
        let from_gcs = || -> Vec<MavMessage> {
            fc.received()
                .into_iter()
                .filter(|r| r.sysid == 255 && !matches!(r.msg, MavMessage::HEARTBEAT(_)))
                .map(|r| r.msg)
                .collect()
        };
        let expect = taking_over.len()
            + if allow {
                flying.len() + starting.len()
            } else {
                0
            };
        wait_until("the GCS's heartbeat, forwarded after the rest", || {
            fc.received()
                .iter()
                .any(|r| r.sysid == 255 && matches!(r.msg, MavMessage::HEARTBEAT(_)))
        });
        let got = from_gcs();
        assert_eq!(got.len(), expect, "allow = {allow}: {got:?}");
        for m in &taking_over {
            assert!(got.contains(m), "take-over {m:?} must always pass");
        }
        for m in flying.iter().chain(&starting) {
            assert_eq!(got.contains(m), allow, "allow = {allow}: {m:?}");
        }
        let st = link.stats().gcs.unwrap();
        let blocked = if allow { (0, 0) } else { (2, 4) };
        assert_eq!((st.setpoints_blocked, st.commands_blocked), blocked);
        // LAND went through: the vehicle is in AUTO.LAND whatever the filter.
        assert_eq!(fc.custom_mode(), (4 << 16) | (6 << 24));
    }
}
