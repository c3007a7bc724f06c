//! The link over each transport and its bounded protocols, against plain sockets and a
//! pseudo-terminal playing the autopilot: TCP and serial byte streams (frames split at
//! arbitrary points), bounded command retries, heartbeat rate, heartbeat loss.

use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavType};
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use osprey::config::AutopilotProfile;
use osprey::io::mavlink::{Endpoint, Link, LinkError, LinkEvent, LinkOptions};

fn heartbeat_frame(seq: u8) -> Vec<u8> {
    let mut out = Vec::new();
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        custom_mode: 3 << 16,
        ..HEARTBEAT_DATA::DEFAULT
    });
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: seq,
    };
    mavlink::write_v2_msg(&mut out, h, &msg).unwrap();
    out
}

/// Write frames in awkward pieces: 1, 2, 3, … bytes at a time, so frames span reads.
fn write_in_pieces(w: &mut impl Write, frames: &[u8]) {
    let mut i = 0;
    let mut k = 1;
    while i < frames.len() {
        let end = (i + k).min(frames.len());
        w.write_all(&frames[i..end]).unwrap();
        w.flush().unwrap();
        i = end;
        k = k % 7 + 1;
        std::thread::sleep(Duration::from_micros(300));
    }
}

#[test]
fn tcpout_reassembles_frames_split_across_reads() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let link = Link::open(LinkOptions::new(
        Endpoint::TcpOut { peer: addr },
        AutopilotProfile::Px4,
    ))
    .unwrap();
    let (mut s, _) = l.accept().unwrap();
    let mut all = Vec::new();
    for seq in 0..20 {
        all.extend(heartbeat_frame(seq));
    }
    write_in_pieces(&mut s, &all);
    let deadline = Instant::now() + Duration::from_secs(3);
    while link.status().heartbeats < 20 {
        assert!(Instant::now() < deadline, "{:?}", link.stats());
        std::thread::sleep(Duration::from_millis(2));
    }
    let st = link.stats();
    assert_eq!(st.rx.frames_ok, 20);
    assert_eq!(st.rx.truncated + st.rx.bad_crc + st.rx.bytes_skipped, 0);
    // And our heartbeat reached the "autopilot" over the same stream.
    s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut buf = [0u8; 64];
    let n = s.read(&mut buf).unwrap();
    let mut r = MavlinkReader::new(&buf[..n]);
    let (h, m) = r.read_message::<MavMessage>(MavlinkVersion::V2).unwrap();
    assert_eq!(h.component_id, 191);
    assert!(
        matches!(m, MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER)
    );
}

#[test]
fn serial_over_a_pseudo_terminal() {
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&slave).unwrap();
    let link = Link::open(LinkOptions::new(
        Endpoint::parse(&format!("serial:{path}:921600")).unwrap(),
        AutopilotProfile::Px4,
    ))
    .unwrap();
    let mut all = Vec::new();
    for seq in 0..10 {
        all.extend(heartbeat_frame(seq));
    }
    write_in_pieces(&mut master, &all);
    let deadline = Instant::now() + Duration::from_secs(3);
    while link.status().heartbeats < 10 {
        assert!(Instant::now() < deadline, "{:?}", link.stats());
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_eq!(link.status().mode.unwrap().name(), "POSCTL");
    drop(slave);
}

#[test]
fn commands_are_retried_a_bounded_number_of_times_then_fail_clearly() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut o = LinkOptions::new(
        Endpoint::UdpOut {
            peer: ap.local_addr().unwrap(),
        },
        AutopilotProfile::Px4,
    );
    o.command_timeout = Duration::from_millis(100);
    o.command_attempts = 3;
    let link = Link::open(o).unwrap();
    let e = link
        .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0; 7], "arming")
        .unwrap_err();
    assert!(matches!(e, LinkError::NoAck { attempts: 3, .. }), "{e}");
    assert_eq!(
        e.to_string(),
        "no COMMAND_ACK for arming after 3 attempts of 0.1 s"
    );
    // Exactly three COMMAND_LONGs went out, confirmation 0, 1, 2.
    let mut confirmations = Vec::new();
    let mut buf = [0u8; 512];
    while let Ok(n) = ap.recv(&mut buf) {
        let mut r = MavlinkReader::new(&buf[..n]);
        while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
            if let MavMessage::COMMAND_LONG(c) = m {
                confirmations.push(c.confirmation);
            }
        }
    }
    assert_eq!(confirmations, vec![0, 1, 2]);
}

#[test]
fn heartbeat_is_1_hz_and_silence_is_reported_as_lost() {
    // Timing against the wall clock: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "heartbeat_is_1_hz_and_silence_is_reported_as_lost",
        3,
        heartbeat_is_1_hz_and_silence_is_reported_as_lost_once,
    );
}

fn heartbeat_is_1_hz_and_silence_is_reported_as_lost_once() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut o = LinkOptions::new(
        Endpoint::UdpOut {
            peer: ap.local_addr().unwrap(),
        },
        AutopilotProfile::Px4,
    );
    o.heartbeat_timeout = Duration::from_millis(300);
    let link = Link::open(o).unwrap();
    // One autopilot heartbeat, then silence.
    let mut buf = [0u8; 512];
    let (_, companion) = loop {
        if let Ok(x) = ap.recv_from(&mut buf) {
            break x;
        }
    };
    let t0 = Instant::now();
    ap.send_to(&heartbeat_frame(0), companion).unwrap();
    let lost = link
        .wait_event(0, Duration::from_secs(2), |e| {
            matches!(e, LinkEvent::HeartbeatLost { .. })
        })
        .expect("heartbeat loss reported");
    let after = lost.at.duration_since(t0).as_secs_f64();
    assert!((0.3..1.0).contains(&after), "lost after {after} s");
    assert!(link.status().lost);
    // Our own heartbeats: count them over ~2.1 s after the first one.
    let start = Instant::now();
    let mut times = vec![];
    while start.elapsed() < Duration::from_millis(2100) {
        if let Ok(n) = ap.recv(&mut buf) {
            let mut r = MavlinkReader::new(&buf[..n]);
            if let Ok((_, MavMessage::HEARTBEAT(_))) =
                r.read_message::<MavMessage>(MavlinkVersion::V2)
            {
                times.push(Instant::now());
            }
        }
    }
    assert_eq!(times.len(), 2, "two heartbeats in 2.1 s at 1 Hz");
    let gap = times[1].duration_since(times[0]).as_secs_f64();
    // Receive times: a heartbeat read late by a busy test machine (seen: 112 ms, CI at full
    // load) shortens or stretches the gap; the 1 Hz schedule itself is what is checked.
    assert!((0.75..1.25).contains(&gap), "heartbeat period {gap} s");
}

/// PX4 maps the companion's ODOMETRY stamps onto its own clock through TIMESYNC: it sends
/// `tc1 = 0, ts1 = its time`, the companion answers `tc1 = its time` with `ts1` echoed, and
/// PX4 applies the offset to every `time_usec`. So the reply and the vision stamps must be on
/// one clock — the flight clock, on which the stamp is the camera's mid-exposure.
#[test]
fn timesync_answers_on_the_clock_of_the_vision_stamps() {
    use mavlink::dialects::ardupilotmega::TIMESYNC_DATA;
    use nalgebra::{UnitQuaternion, Vector3};
    use osprey::io::mavlink::VisionPose;
    use osprey::time::{SimClock, Stamp};
    use std::sync::Arc;

    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let clock = SimClock::new();
    clock.set(Stamp::from_secs_f64(12.345));
    let mut o = LinkOptions::new(
        Endpoint::UdpOut {
            peer: ap.local_addr().unwrap(),
        },
        AutopilotProfile::Px4,
    );
    o.clock = Arc::new(clock.clone());
    let link = Link::open(o).unwrap();
    let mut buf = [0u8; 1024];
    let (_, companion) = loop {
        if let Ok(x) = ap.recv_from(&mut buf) {
            break x;
        }
    };
    ap.send_to(&heartbeat_frame(0), companion).unwrap();
    let mut req = Vec::new();
    mavlink::write_v2_msg(
        &mut req,
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 1,
        },
        &MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 987_654_321,
            ..TIMESYNC_DATA::DEFAULT
        }),
    )
    .unwrap();
    ap.send_to(&req, companion).unwrap();
    // A pose seen by the cameras 8 ms before "now" on the same clock.
    let capture = Stamp::from_secs_f64(12.337);
    link.send_vision(&VisionPose {
        capture,
        pos_w_m: Vector3::new(0.0, 0.0, 1.0),
        q_w_flu: UnitQuaternion::identity(),
        pos_var_m2: 1e-6,
        att_var_rad2: 1e-4,
        reset_counter: 0,
        quality_pct: 100,
    })
    .unwrap();
    let (mut tc1, mut odom_usec) = (None, None);
    let until = Instant::now() + Duration::from_secs(3);
    while (tc1.is_none() || odom_usec.is_none()) && Instant::now() < until {
        let Ok(n) = ap.recv(&mut buf) else { continue };
        let mut r = MavlinkReader::new(&buf[..n]);
        while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
            match m {
                MavMessage::TIMESYNC(t) if t.ts1 == 987_654_321 => tc1 = Some(t.tc1),
                MavMessage::ODOMETRY(od) => odom_usec = Some(od.time_usec),
                _ => {}
            }
        }
    }
    // The reply carries the flight clock in ns; the pose its capture on that clock in µs.
    assert_eq!(tc1, Some(12_345_000_000), "TIMESYNC reply");
    assert_eq!(odom_usec, Some(12_337_000), "ODOMETRY time_usec");
}

/// Lockstep runs the flight clock faster than the wall, and the autopilot ages our
/// heartbeat on its clock (real ArduPilot with a GCS failsafe on the companion refused to
/// arm: "GCS failsafe on"). 1 Hz of the flight clock: 8 s of it in under a second of wall
/// time carries about 8 heartbeats, where a wall-clock heartbeat would send one.
#[test]
fn given_a_flight_clock_faster_than_the_wall_then_the_heartbeat_keeps_1_hz_of_it() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let clock = osprey::time::SimClock::new();
    let mut o = LinkOptions::new(
        Endpoint::UdpOut {
            peer: ap.local_addr().unwrap(),
        },
        AutopilotProfile::Ardupilot,
    );
    o.clock = std::sync::Arc::new(clock.clone());
    let _link = Link::open(o).unwrap();
    let mut heartbeats = 0;
    let mut buf = [0u8; 512];
    let start = Instant::now();
    // 8 s of flight clock in 0.8 s of wall time.
    while start.elapsed() < Duration::from_millis(800) {
        let t = start.elapsed().as_secs_f64() * 10.0;
        clock.set(osprey::time::Stamp::from_secs_f64(t));
        if let Ok(n) = ap.recv(&mut buf) {
            let mut r = MavlinkReader::new(&buf[..n]);
            while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                heartbeats += u32::from(matches!(m, MavMessage::HEARTBEAT(_)));
            }
        }
    }
    assert!(
        (6..=10).contains(&heartbeats),
        "{heartbeats} heartbeats in 8 s of flight clock"
    );
}
