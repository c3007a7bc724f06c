//! The emulated Motive and the real NatNet client, over real UDP sockets on loopback.
//!
//! Every test uses its own ports and multicast group, so they run in parallel. Multicast
//! works on `lo` here: the server sets IP_MULTICAST_IF 127.0.0.1 and IP_MULTICAST_LOOP, the
//! client joins on 127.0.0.1.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::{MocapConfig, MocapTransport, UpAxis};
use osprey::io::natnet::{
    ClientError, ClientOptions, NatNetClient, NatNetVersion, Received, world_pose,
};
use osprey::time::MonotonicClock;
use osprey_sitl::motive::{
    Body, ChannelSource, MotiveConfig, MotiveServer, PoseUpdate, SourcePose, Transport,
};

/// A motion that exercises every axis: a helix with roll, pitch and yaw all changing.
fn truth(t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let pos = Vector3::new(
        0.8 * (0.9 * t).cos(),
        0.5 * (1.3 * t).sin(),
        1.0 + 0.2 * t.sin(),
    );
    let q = UnitQuaternion::from_euler_angles(0.3 * (2.0 * t).sin(), -0.2 * t.cos(), 0.7 * t);
    (pos, q)
}

fn source(t: f64, out: &mut Vec<SourcePose>) {
    let (pos_w_m, q_w_flu) = truth(t);
    out.push(SourcePose {
        name: "osprey".into(),
        pos_w_m,
        q_w_flu,
    });
    out.push(SourcePose {
        name: "object".into(),
        pos_w_m: Vector3::new(1.0, -0.5, 0.3),
        q_w_flu: UnitQuaternion::identity(),
    });
}

fn bodies() -> Vec<Body> {
    vec![
        Body {
            name: "osprey".into(),
            id: 1,
        },
        Body {
            name: "object".into(),
            id: 7,
        },
    ]
}

/// Each test's fixed ports (`port`, `port + 1`) lie below Linux's ephemeral range (32768–60999):
/// a socket another test binds to port 0 is never handed one of them (at 48230 one was, and
/// the server's bind failed with AddrInUse in a CI run).
fn server_cfg(port: u16, transport: Transport) -> MotiveConfig {
    MotiveConfig {
        command_port: port,
        data_port: port + 1,
        transport,
        bodies: bodies(),
        ..MotiveConfig::default()
    }
}

fn multicast(n: u8) -> Transport {
    Transport::Multicast {
        group: Ipv4Addr::new(239, 255, 42, n),
        interface: Ipv4Addr::LOCALHOST,
    }
}

fn client_cfg(s: &MotiveConfig) -> MocapConfig {
    let mut c = MocapConfig {
        server_addr: Ipv4Addr::LOCALHOST,
        local_addr: Ipv4Addr::LOCALHOST,
        command_port: s.command_port,
        data_port: s.data_port,
        up_axis: s.up_axis,
        ..MocapConfig::default()
    };
    match s.transport {
        Transport::Multicast { group, .. } => {
            c.transport = MocapTransport::Multicast;
            c.multicast_group = group;
        }
        Transport::Unicast => c.transport = MocapTransport::Unicast,
    }
    c
}

fn connect(c: &MocapConfig, opts: ClientOptions) -> Result<NatNetClient, ClientError> {
    NatNetClient::connect(c, opts, Arc::new(MonotonicClock::new()))
}

/// A client connected to a server that streams only when told (`send_next_frame`): the
/// handshake is answered on a thread, then the server is handed back.
fn connect_by_hand(scfg: &MotiveConfig) -> (NatNetClient, MotiveServer) {
    let mut server = MotiveServer::bind(scfg.clone(), source).unwrap();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let answering = std::thread::spawn(move || {
        let until = Instant::now() + Duration::from_secs(3);
        while stop_rx.try_recv().is_err() && Instant::now() < until {
            server.serve_commands(Duration::from_millis(5)).unwrap();
        }
        server
    });
    let client = connect(&client_cfg(scfg), ClientOptions::default()).unwrap();
    stop_tx.send(()).unwrap();
    (client, answering.join().unwrap())
}

/// Wait until the client's sockets hold at least `bytes`, by the kernel's accounting
/// (`SO_MEMINFO`): loopback usually queues a datagram before `send_to` returns, but a busy
/// host can leave that to its softirq thread.
fn wait_queued_bytes(client: &NatNetClient, bytes: u64, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let q = client
            .queued_bytes()
            .expect("the kernel reports queued bytes (Linux)");
        if q >= bytes {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: {q} of {bytes} bytes queued after 5 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Send the next frame, which must go out as exactly one datagram, onto the client's empty
/// sockets, and return the bytes the kernel charges for it: every datagram of a frame
/// (frames of these bodies are all one length) is charged the same, so N of them queued
/// show as N times this.
fn datagram_charge(client: &NatNetClient, server: &mut MotiveServer) -> u64 {
    assert_eq!(client.queued_bytes(), Some(0), "the sockets start empty");
    assert!(server.send_next_frame().unwrap());
    wait_queued_bytes(client, 1, "the first frame");
    client.queued_bytes().unwrap()
}

fn frames(client: &mut NatNetClient, n: usize) -> Vec<Received> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut out = Vec::new();
    while out.len() < n && Instant::now() < deadline {
        if let Some(r) = client.recv_frame(Duration::from_millis(200)).unwrap() {
            out.push(r);
        }
    }
    assert_eq!(
        out.len(),
        n,
        "frames received; counters {:?}",
        client.counters()
    );
    out
}

fn check_stream(transport: Transport, port: u16, version: NatNetVersion) {
    let scfg = MotiveConfig {
        version,
        ..server_cfg(port, transport)
    };
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut ccfg = client_cfg(&scfg);
    ccfg.target_body = Some("object".into());
    let mut client = connect(&ccfg, ClientOptions::default()).unwrap();
    assert_eq!(client.version(), version);
    let info = client.server_info().unwrap().clone();
    assert_eq!(info.app_name, "Motive");
    assert_eq!(info.clock_hz, Some(scfg.clock_hz));
    assert_eq!(client.models().rigid_body_id("osprey"), Some(1));
    assert_eq!(client.models().rigid_body_id("object"), Some(7));
    for r in frames(&mut client, 30) {
        let t = r.frame.suffix.timestamp_s;
        let (pos, q) = truth(t);
        assert_eq!(r.frame.rigid_bodies.len(), 2);
        let p = world_pose(&r.frame.rigid_bodies[0], UpAxis::Y).unwrap();
        assert_eq!(p.id, 1);
        assert!(p.tracking_valid);
        assert!(
            (p.pos_w_m - pos).norm() < 1e-5,
            "{version}: {:?} vs {pos:?}",
            p.pos_w_m
        );
        assert!(p.q_w_flu.angle_to(&q) < 1e-5);
        let timing = r.timing.unwrap();
        assert!((timing.system_latency_s - scfg.system_latency_s).abs() < 1e-6);
        assert!((timing.software_latency_s - scfg.software_latency_s).abs() < 1e-6);
        // By name from the config: vehicle "osprey" (id 1) and target "object" (id 7).
        let sample = client.sample(&r);
        let v = sample.vehicle.unwrap();
        assert_eq!((v.id, v.pos_w_m), (1, p.pos_w_m));
        let target = sample.target.unwrap().unwrap();
        assert_eq!(target.id, 7);
        assert!((target.pos_w_m - Vector3::new(1.0, -0.5, 0.3)).norm() < 1e-6);
        assert_eq!(sample.capture, r.capture);
        // Three times: mid-exposure = arrival − Motive's latency; arrival ≤ read.
        let capture = r.capture.unwrap();
        assert!(capture < r.arrival && r.arrival <= r.rx);
        assert!((r.arrival.secs_since(capture) - scfg.system_latency_s).abs() < 1e-6);
        assert!((r.rx.secs_since(r.arrival) - r.queue_delay_s).abs() < 1e-6);
        assert_eq!(r.arrival_source, osprey::io::natnet::ArrivalSource::Kernel);
    }
    assert_eq!(client.counters().errors(), 0, "{:?}", client.counters());
    assert_eq!(client.counters().frames_dropped, 0);
    let stats = server.stop().unwrap();
    assert!(stats.connects >= 1 && stats.model_def_requests >= 1);
    // A name Motive does not stream is a clear error, not a silent default.
    let models = client.models().clone();
    let e = osprey::io::natnet::body_by_name(&[], &models, "nonexistent", UpAxis::Y).unwrap_err();
    assert!(e.to_string().contains("nonexistent"));
}

#[test]
fn multicast_stream_in_every_layout() {
    check_stream(multicast(101), 27010, NatNetVersion::V3_0);
    check_stream(multicast(102), 27020, NatNetVersion::V4_0);
    check_stream(multicast(103), 27030, NatNetVersion::V4_1);
    check_stream(multicast(104), 27040, NatNetVersion::new(4, 3));
}

#[test]
fn unicast_stream_with_keepalive() {
    check_stream(Transport::Unicast, 27110, NatNetVersion::V3_1);
    let scfg = server_cfg(27120, Transport::Unicast);
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let opts = ClientOptions {
        keepalive_period: Duration::from_millis(100),
        ..ClientOptions::default()
    };
    let mut client = connect(&client_cfg(&scfg), opts).unwrap();
    frames(&mut client, 60); // half a second: several keep-alives
    let stats = server.stop().unwrap();
    assert!(stats.keepalives >= 3, "{stats:?}");
}

#[test]
fn y_up_and_z_up_streams_give_the_same_world_poses() {
    let mut got = Vec::new();
    for (up, port, group) in [(UpAxis::Y, 27210, 111), (UpAxis::Z, 27220, 112)] {
        let scfg = MotiveConfig {
            up_axis: up,
            ..server_cfg(port, multicast(group))
        };
        let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
        let ccfg = client_cfg(&scfg);
        let mut client = connect(&ccfg, ClientOptions::default()).unwrap();
        let rs = frames(&mut client, 40);
        server.stop().unwrap();
        // The raw Motive numbers differ between the two streams…
        got.push((up, rs, ccfg.up_axis));
    }
    let (_, y, _) = &got[0];
    let (_, z, _) = &got[1];
    let mut compared = 0;
    for a in y {
        let Some(b) = z
            .iter()
            .find(|b| b.frame.frame_number == a.frame.frame_number)
        else {
            continue;
        };
        let (ra, rb) = (&a.frame.rigid_bodies[0], &b.frame.rigid_bodies[0]);
        assert!(
            (ra.pos_m[1] - rb.pos_m[2]).abs() < 1e-6,
            "Y-up height is Motive y"
        );
        let pa = world_pose(ra, UpAxis::Y).unwrap();
        let pb = world_pose(rb, UpAxis::Z).unwrap();
        // …the world poses do not, in position and in orientation.
        assert!((pa.pos_w_m - pb.pos_w_m).norm() < 1e-6);
        assert!(pa.q_w_flu.angle_to(&pb.q_w_flu) < 1e-6);
        // And decoding a Y-up stream as Z-up would be visibly wrong (the test can fail).
        let wrong = world_pose(ra, UpAxis::Z).unwrap();
        assert!((wrong.pos_w_m - pb.pos_w_m).norm() > 0.1);
        compared += 1;
    }
    assert!(compared >= 20, "only {compared} common frames");
}

#[test]
fn occlusion_dropout_and_loss_are_reported() {
    let scfg = MotiveConfig {
        occlusions: vec![("osprey".into(), 0.20, 0.30)],
        dropouts: vec![(0.40, 0.45)],
        packet_loss: 0.05,
        seed: 7,
        ..server_cfg(27310, multicast(121))
    };
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        if let Some(r) = client.recv_frame(Duration::from_millis(100)).unwrap() {
            let done = r.frame.suffix.timestamp_s > 0.7;
            seen.push(r);
            if done {
                break;
            }
        }
    }
    let stats = server.stop().unwrap();
    let mut occluded = 0;
    for r in &seen {
        let t = r.frame.suffix.timestamp_s;
        let vehicle = &r.frame.rigid_bodies[0];
        let in_occlusion = (0.20..0.30).contains(&t);
        assert_eq!(vehicle.tracking_valid(), !in_occlusion, "t = {t}");
        occluded += usize::from(in_occlusion);
        assert!(
            r.frame.rigid_bodies[1].tracking_valid(),
            "the object stays tracked"
        );
        assert!(
            !(0.40..0.45).contains(&t),
            "a frame came during the dropout"
        );
    }
    assert!(occluded >= 8, "{occluded}");
    // Every frame the server numbered but did not send shows up as dropped.
    let first = seen.first().unwrap().frame.frame_number as u64;
    let last = seen.last().unwrap().frame.frame_number as u64;
    let expected_gaps = (last - first + 1) - seen.len() as u64;
    assert_eq!(client.counters().frames_dropped, expected_gaps);
    assert!(
        stats.frames_lost > 0 && stats.frames_in_dropout == 6,
        "{stats:?}"
    );
    assert!(expected_gaps > 6, "loss adds to the dropout's 6 frames");
}

#[test]
fn frames_from_another_host_are_ignored_and_counted() {
    let scfg = server_cfg(27410, multicast(131));
    let group = Ipv4Addr::new(239, 255, 42, 131);
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    // A second "Motive" on 127.0.0.2 streaming to the same group and port.
    let rogue = UdpSocket::bind("127.0.0.2:0").unwrap();
    socket2::SockRef::from(&rogue)
        .set_multicast_if_v4(&Ipv4Addr::LOCALHOST)
        .unwrap();
    let mut frame = osprey::io::natnet::FrameOfData {
        frame_number: 999_999,
        ..Default::default()
    };
    frame.rigid_bodies.push(osprey::io::natnet::RigidBodyData {
        id: 1,
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        params: 1,
        ..Default::default()
    });
    let mut bytes = Vec::new();
    frame
        .encode(&Default::default(), NatNetVersion::V4_1, &mut bytes)
        .unwrap();
    for _ in 0..20 {
        rogue
            .send_to(&bytes, SocketAddrV4::new(group, scfg.data_port))
            .unwrap();
    }
    let got = frames(&mut client, 40);
    server.stop().unwrap();
    assert!(got.iter().all(|r| r.frame.frame_number != 999_999));
    assert_eq!(client.counters().foreign_source, 20);
}

#[test]
fn given_unicast_when_another_host_sends_frames_to_the_client_then_they_are_ignored_and_counted() {
    // Unicast: Motive sends frames to the client's command socket, whose port a rogue on
    // the network can learn too. Only `server_addr` (127.0.0.1) is believed.
    let scfg = server_cfg(27910, Transport::Unicast);
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    let to = client.command_local_addr().unwrap();
    let rogue = UdpSocket::bind("127.0.0.2:0").unwrap();
    let mut frame = osprey::io::natnet::FrameOfData {
        frame_number: 999_999,
        ..Default::default()
    };
    frame.rigid_bodies.push(osprey::io::natnet::RigidBodyData {
        id: 1,
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        params: 1,
        ..Default::default()
    });
    let mut bytes = Vec::new();
    frame
        .encode(&Default::default(), client.version(), &mut bytes)
        .unwrap();
    for _ in 0..20 {
        rogue.send_to(&bytes, to).unwrap();
    }
    let got = frames(&mut client, 40);
    server.stop().unwrap();
    assert!(got.iter().all(|r| r.frame.frame_number != 999_999));
    assert_eq!(client.counters().foreign_source, 20);
}

#[test]
fn garbage_on_the_data_port_is_counted_and_the_stream_goes_on() {
    let scfg = server_cfg(27510, multicast(141));
    let group = Ipv4Addr::new(239, 255, 42, 141);
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    let junk = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket2::SockRef::from(&junk)
        .set_multicast_if_v4(&Ipv4Addr::LOCALHOST)
        .unwrap();
    let to = SocketAddrV4::new(group, scfg.data_port);
    let bad: Vec<Vec<u8>> = vec![
        vec![],
        vec![7, 0],
        vec![7, 0, 200, 0, 1, 2, 3], // declares more than it carries
        vec![250, 0, 0, 0],          // unknown message id
        // 4.1: a marker-set count of 2^31 − 1 in a section of 4 bytes.
        vec![
            7, 0, 16, 0, 1, 0, 0, 0, 255, 255, 255, 127, 4, 0, 0, 0, 0, 0, 0, 0,
        ],
    ];
    for b in &bad {
        junk.send_to(b, to).unwrap();
    }
    let got = frames(&mut client, 30);
    server.stop().unwrap();
    assert_eq!(got.len(), 30);
    let c = client.counters();
    assert_eq!(c.errors(), bad.len() as u64, "{c:?}");
    assert_eq!(
        (c.truncated, c.length_mismatch, c.unknown_message),
        (2, 1, 1)
    );
    assert_eq!(c.bad_section_size, 1, "{c:?}");
}

#[test]
fn blocked_command_channel_needs_a_stated_version() {
    // Nothing answers on the command port: without a version, a clear error…
    let ccfg = MocapConfig {
        local_addr: Ipv4Addr::LOCALHOST,
        command_port: 27610,
        data_port: 27611,
        multicast_group: Ipv4Addr::new(239, 255, 42, 151),
        ..MocapConfig::default()
    };
    let quick = ClientOptions {
        reply_timeout: Duration::from_millis(200),
        ..ClientOptions::default()
    };
    let e = connect(&ccfg, quick.clone()).unwrap_err();
    assert!(matches!(e, ClientError::NoServerInfo { .. }), "{e}");
    assert!(e.to_string().contains("--natnet-version"), "{e}");
    // …with one, frames decode (without latencies: the clock rate came with the server info).
    let forced = ClientOptions {
        forced_version: Some(NatNetVersion::V4_1),
        ..quick
    };
    let mut client = connect(&ccfg, forced).unwrap();
    let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket2::SockRef::from(&sender)
        .set_multicast_if_v4(&Ipv4Addr::LOCALHOST)
        .unwrap();
    let mut frame = osprey::io::natnet::FrameOfData::default();
    frame.rigid_bodies.push(osprey::io::natnet::RigidBodyData {
        id: 3,
        pos_m: [1.0, 2.0, 3.0],
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        params: 1,
        ..Default::default()
    });
    let mut bytes = Vec::new();
    frame
        .encode(&Default::default(), NatNetVersion::V4_1, &mut bytes)
        .unwrap();
    sender
        .send_to(
            &bytes,
            SocketAddrV4::new(ccfg.multicast_group, ccfg.data_port),
        )
        .unwrap();
    let r = client.recv_frame(Duration::from_secs(2)).unwrap().unwrap();
    assert_eq!(r.frame.rigid_bodies[0].pos_m, [1.0, 2.0, 3.0]);
    assert!(r.timing.is_none() && r.capture.is_none());
    // An unsupported stated version is refused up front, naming it.
    let bad = ClientOptions {
        forced_version: Some(NatNetVersion::new(2, 9)),
        ..ClientOptions::default()
    };
    let e = connect(&ccfg, bad).unwrap_err();
    assert!(e.to_string().contains("2.9"), "{e}");
}

#[test]
fn channel_source_feeds_the_latest_pose() {
    let (tx, rx) = mpsc::channel();
    let scfg = MotiveConfig {
        bodies: vec![Body {
            name: "osprey".into(),
            id: 1,
        }],
        ..server_cfg(27710, multicast(161))
    };
    let server = MotiveServer::bind(scfg.clone(), ChannelSource::new(rx))
        .unwrap()
        .spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    // Before any update the body is streamed but not tracked.
    let r = frames(&mut client, 1).remove(0);
    assert!(!r.frame.rigid_bodies[0].tracking_valid());
    tx.send(PoseUpdate {
        t_s: 0.0,
        pose: SourcePose {
            name: "osprey".into(),
            pos_w_m: Vector3::new(0.5, 0.25, 1.5),
            q_w_flu: UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
        },
    })
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let pose = loop {
        assert!(Instant::now() < deadline, "pose never arrived");
        let Some(r) = client.recv_frame(Duration::from_millis(100)).unwrap() else {
            continue;
        };
        let p = world_pose(&r.frame.rigid_bodies[0], UpAxis::Y).unwrap();
        if p.tracking_valid {
            break p;
        }
    };
    server.stop().unwrap();
    assert!((pose.pos_w_m - Vector3::new(0.5, 0.25, 1.5)).norm() < 1e-6);
    let yaw = pose.q_w_flu.euler_angles().2;
    assert!((yaw - 1.0).abs() < 1e-6);
}

/// Every frame delivered twice — multicast, and unicast to the client that connected, as
/// Motive does — at 360 Hz: every frame is read once, every copy is counted as a duplicate,
/// none as out of order, and the reader keeps up (the queue delay stays under two periods).
#[test]
fn given_a_360_hz_stream_delivered_twice_then_every_frame_is_read_once_and_each_copy_counted() {
    // Timing against the wall clock: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused("given_a_360_hz_stream_delivered_twice_then_every_frame_is_read_once_and_each_copy_counted", 3, given_a_360_hz_stream_delivered_twice_then_every_frame_is_read_once_and_each_copy_counted_once);
}

fn given_a_360_hz_stream_delivered_twice_then_every_frame_is_read_once_and_each_copy_counted_once()
{
    let scfg = MotiveConfig {
        rate_hz: 360.0,
        also_unicast: true,
        ..server_cfg(28210, multicast(21))
    };
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let mut client = connect(&client_cfg(&scfg), ClientOptions::default()).unwrap();
    let start = Instant::now();
    let mut got = Vec::new();
    let mut delays = Vec::new();
    while start.elapsed() < Duration::from_secs(3) {
        if let Some(r) = client.recv_frame(Duration::from_millis(100)).unwrap() {
            delays.push(r.queue_delay_s);
            got.push(r.frame.frame_number);
        }
    }
    let stats = server.stop().unwrap();
    // Read the tail the server sent before it stopped.
    while let Some(r) = client.recv_frame(Duration::from_millis(50)).unwrap() {
        got.push(r.frame.frame_number);
    }
    let c = client.counters().clone();
    let first = got[0];
    let n = got.len() as u64;
    assert!(
        got.windows(2).all(|w| w[1] == w[0] + 1),
        "frames in order, none missing"
    );
    // Every frame the server sent after the client joined was read once.
    let sent_after_join = stats.frames - first as u64;
    assert_eq!(n, sent_after_join, "{c:?} {stats:?}");
    assert!(n > 900, "{n} frames in 3 s at 360 Hz");
    // Each frame came twice: the second copy is a duplicate.
    assert!(
        c.frames_duplicate + 2 >= n && c.frames_duplicate <= n,
        "{} duplicates of {n}",
        c.frames_duplicate
    );
    assert_eq!(c.frames_out_of_order, 0, "{c:?}");
    delays.sort_by(f64::total_cmp);
    let p99 = delays[delays.len() * 99 / 100];
    assert!(
        p99 < 2.0 / 360.0,
        "queue delay p99 {:.2} ms over two periods",
        p99 * 1e3
    );
}

/// A reader that stalls for a second while 240 frames/s queue up: one drain reads them
/// all, hands over only the newest (the last frame sent), and counts the rest superseded.
#[test]
fn given_a_second_of_queued_frames_when_drained_then_only_the_newest_is_handed_over() {
    let scfg = MotiveConfig {
        rate_hz: 240.0,
        ..server_cfg(28220, Transport::Unicast)
    };
    let (mut client, mut server) = connect_by_hand(&scfg);
    // 240 frames queue on the client's socket, unread, until the kernel has all of them.
    let per = datagram_charge(&client, &mut server);
    for _ in 1..240 {
        assert!(server.send_next_frame().unwrap());
    }
    wait_queued_bytes(&client, 240 * per, "240 frames");
    // The reader's stall (the thing measured, not a wait: every frame is already queued).
    let stall = Instant::now();
    std::thread::sleep(Duration::from_millis(50));
    let before = client.counters().clone();
    let stalled_s = stall.elapsed().as_secs_f64();
    let r = client.drain().unwrap().expect("a frame");
    let st = client.last_drain();
    assert_eq!(r.frame.frame_number, 239, "the newest frame");
    assert_eq!(st.new_frames, 240);
    assert_eq!(st.superseded, 239);
    assert!(st.queued_bytes.unwrap() > 240 * 100, "{st:?}");
    assert_eq!(
        client.counters().frames_superseded - before.frames_superseded,
        239
    );
    assert_eq!(client.counters().frames, before.frames + 1, "one decode");
    // It waited at least the stall: its age says so (the stall is timed on the monotonic
    // clock, the age on the kernel's realtime one; 1 ms covers their rates' difference).
    assert!(
        r.queue_delay_s >= stalled_s - 1e-3,
        "queue delay {} s, stall {stalled_s} s",
        r.queue_delay_s
    );
    // The same frames again (a duplicating network): nothing new, all duplicates or older.
    for _ in 0..3 {
        server.send_next_frame().unwrap();
    }
    let r = client
        .poll_newest(Duration::from_millis(200))
        .unwrap()
        .unwrap();
    assert_eq!(r.frame.frame_number, 242);
    assert!(client.drain().unwrap().is_none());
    assert_eq!(client.queued_bytes(), Some(0));
}

/// A reader stalled for 2.5 s of a 240 Hz stream delivered twice (multicast, and unicast to
/// the connected client): 600 frames queue on each socket. Read in order afterwards — one
/// socket's queue, then the other's — each of the 600 second copies is a duplicate, 600 frames
/// back from the newest; none is taken for a frame that arrived out of order.
#[test]
fn given_a_stall_with_every_frame_queued_twice_then_each_second_copy_is_a_duplicate() {
    let scfg = MotiveConfig {
        rate_hz: 240.0,
        also_unicast: true,
        ..server_cfg(28230, multicast(23))
    };
    let (mut client, mut server) = connect_by_hand(&scfg);
    // What the kernel charges one datagram of a frame: one frame sent multicast only (the
    // unicast copy off for it), then read out again.
    server.config_mut().also_unicast = false;
    let per = datagram_charge(&client, &mut server);
    let r = client.drain().unwrap().expect("the first frame");
    assert_eq!(r.frame.frame_number, 0);
    assert_eq!(client.queued_bytes(), Some(0));
    server.config_mut().also_unicast = true;
    // Frames 1 to 600, each on both sockets, until the kernel has queued all 1200 datagrams.
    for _ in 0..600 {
        assert!(server.send_next_frame().unwrap());
    }
    wait_queued_bytes(&client, 1200 * per, "600 frames, twice");
    let before = client.counters().clone();
    let mut got = Vec::new();
    while let Some(r) = client.recv_frame(Duration::from_millis(100)).unwrap() {
        got.push(r.frame.frame_number);
    }
    let c = client.counters();
    assert_eq!(
        got,
        (1..=600).collect::<Vec<_>>(),
        "every frame once, in order"
    );
    assert_eq!(c.frames_duplicate - before.frames_duplicate, 600, "{c:?}");
    assert_eq!(c.frames_out_of_order, before.frames_out_of_order, "{c:?}");
    assert_eq!(c.frames_dropped, 0);
}
