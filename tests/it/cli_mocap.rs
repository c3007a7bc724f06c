//! `osprey mocap listen` against the emulated Motive on loopback, and `osprey mocap decode`
//! on the real capture: the binary end to end.

use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::process::{Command, Output};

use nalgebra::{UnitQuaternion, Vector3};
use osprey_sitl::motive::{Body, MotiveConfig, MotiveServer, SourcePose, Transport};
use serde_json::Value;

fn osprey(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .output()
        .expect("run osprey")
}

/// `osprey ARGS` at real-time priority (SCHED_FIFO 10) where the system permits it (root in
/// CI), as `osprey fly --realtime-priority` runs its NatNet client: a bound on how long the
/// client leaves a frame in the socket then measures the client, not the other tests that
/// share the two cores (a CI run's listener, at normal priority beside a suite's flights,
/// left 1 % of frames over 6 ms). Says whether the priority was taken.
fn osprey_realtime(args: &[&str]) -> (Output, bool) {
    use std::os::unix::process::CommandExt;
    // SAFETY: sched_setscheduler is async-signal-safe; its failure leaves the child as it was.
    let permitted = unsafe {
        let mut rl = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        libc::geteuid() == 0
            || (libc::getrlimit(libc::RLIMIT_RTPRIO, &mut rl) == 0 && rl.rlim_cur >= 10)
    };
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_osprey"));
    cmd.args(args);
    if permitted {
        unsafe {
            cmd.pre_exec(|| {
                let p = libc::sched_param { sched_priority: 10 };
                libc::sched_setscheduler(0, libc::SCHED_FIFO, &p);
                Ok(())
            });
        }
    }
    (cmd.output().expect("run osprey"), permitted)
}

fn lines(o: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn source(t: f64, out: &mut Vec<SourcePose>) {
    out.push(SourcePose {
        name: "osprey".into(),
        pos_w_m: Vector3::new(0.1 * t, 0.0, 1.2),
        q_w_flu: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5 * t),
    });
    out.push(SourcePose {
        name: "target".into(),
        pos_w_m: Vector3::new(1.0, 1.0, 0.2),
        q_w_flu: UnitQuaternion::identity(),
    });
}

fn listen_against_emulator(transport: Transport, port: u16) {
    let latency_s = 0.0042;
    let cfg = MotiveConfig {
        command_port: port,
        data_port: port + 1,
        transport,
        system_latency_s: latency_s,
        software_latency_s: 0.0011,
        bodies: vec![
            Body {
                name: "osprey".into(),
                id: 3,
            },
            Body {
                name: "target".into(),
                id: 4,
            },
        ],
        ..MotiveConfig::default()
    };
    let host = osprey_sitl::host::monitor();
    let server = MotiveServer::bind(cfg.clone(), source).unwrap().spawn();
    let listen_start = std::time::Instant::now();
    let (t, group) = match transport {
        Transport::Multicast { group, .. } => ("multicast", group),
        Transport::Unicast => ("unicast", Ipv4Addr::new(239, 255, 42, 99)),
    };
    let o = osprey(&[
        "mocap",
        "listen",
        "--json",
        "--server",
        "127.0.0.1",
        "--local",
        "127.0.0.1",
        "--transport",
        t,
        "--group",
        &group.to_string(),
        "--command-port",
        &cfg.command_port.to_string(),
        "--data-port",
        &cfg.data_port.to_string(),
        "--frames",
        "240",
    ]);
    let paused_s = host.paused_s(listen_start, std::time::Instant::now());
    let stats = server.stop().unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let out = lines(&o);
    let server_line = &out[0];
    assert_eq!(server_line["type"], "server");
    assert_eq!(server_line["app"], "Motive");
    assert_eq!(server_line["transport"], t);
    let bodies = server_line["rigid_bodies"].as_array().unwrap();
    assert_eq!(bodies.len(), 2);
    assert_eq!(bodies[0]["name"], "osprey");
    assert_eq!(bodies[0]["id"], 3);
    assert_eq!(server_line["vehicle_id"], 3);

    let frames: Vec<&Value> = out.iter().filter(|v| v["type"] == "frame").collect();
    assert_eq!(frames.len(), 240);
    for f in &frames {
        let lat = f["system_latency_ms"].as_f64().unwrap();
        assert!((lat - latency_s * 1e3).abs() < 0.001, "{lat}");
        assert_eq!(f["rigid_bodies"][0]["name"], "osprey");
        // World frame: the vehicle flies at 1.2 m.
        let z = f["rigid_bodies"][0]["pos_w_m"][2].as_f64().unwrap();
        assert!((z - 1.2).abs() < 1e-6, "{z}");
    }
    let summary = out.last().unwrap();
    assert_eq!(summary["type"], "summary");
    for b in summary["bodies"].as_array().unwrap() {
        let rate = b["rate_hz"].as_f64().unwrap();
        assert!((rate - 120.0).abs() < 1.2, "camera-clock rate {rate} Hz");
        let rx = b["rx_rate_hz"].as_f64().unwrap();
        println!(
            "{t}: body {} rate {rate:.3} Hz, receive rate {rx:.3} Hz",
            b["name"]
        );
        // 240 frames in 2 s, or in 2 s and what a host pause added (the emulated Motive
        // stopped with it and sent the pause's frames at once after).
        let slowest = 240.0 / (2.0 + paused_s);
        assert!(
            rx < 126.0 && rx > slowest - 6.0,
            "receive rate {rx} Hz (host paused {paused_s:.2} s)"
        );
        assert_eq!(b["valid_frames"], 240);
    }
    let mean = summary["system_latency_ms"]["mean_ms"].as_f64().unwrap();
    assert!((mean - 4.2).abs() < 0.001);
    assert_eq!(summary["counters"]["frames_dropped"], 0);
    assert!(stats.frames >= 240);
}

#[test]
fn listen_json_multicast() {
    listen_against_emulator(
        Transport::Multicast {
            group: Ipv4Addr::new(239, 255, 43, 1),
            interface: Ipv4Addr::LOCALHOST,
        },
        27810,
    );
}

#[test]
fn listen_json_unicast() {
    listen_against_emulator(Transport::Unicast, 27820);
}

#[test]
fn listen_without_a_server_fails_with_advice() {
    let o = osprey(&[
        "mocap",
        "listen",
        "--local",
        "127.0.0.1",
        "--command-port",
        "27830",
        "--data-port",
        "27831",
        "--frames",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("no server info") && e.contains("--natnet-version"),
        "{e}"
    );
    let o = osprey(&["mocap", "listen", "--natnet-version", "2.9"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("2.9"));
}

fn capture() -> Option<PathBuf> {
    let dir = std::env::var_os("OSPREY_TESTDATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/testdata"));
    let p = dir.join("natnet/traffic.pcapng");
    if p.is_file() {
        Some(p)
    } else {
        eprintln!("SKIPPED: ../shared/testdata not found");
        None
    }
}

#[test]
fn decode_json_prints_all_518_frames() {
    let Some(p) = capture() else { return };
    let o = osprey(&["mocap", "decode", p.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(0));
    let out = lines(&o);
    assert_eq!(out.len(), 518);
    let first = &out[0];
    assert_eq!(first["frame"], 162734);
    assert_eq!(first["mid_exposure_ticks"], 1416497730518u64);
    assert_eq!(first["data_received_ticks"], 1416497745808u64);
    assert_eq!(first["transmit_ticks"], 1416497748722u64);
    assert!((first["system_latency_ms"].as_f64().unwrap() - 5.495).abs() < 0.001);
    let rb = &first["rigid_bodies"][0];
    assert_eq!(rb["id"], 2);
    assert_eq!(rb["name"], "RaceQuad");
    assert_eq!(rb["valid"], true);
    let frames: Vec<i64> = out.iter().map(|v| v["frame"].as_i64().unwrap()).collect();
    assert!(frames.windows(2).all(|w| w[1] > w[0]));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("NatNet 3.0") && stderr.contains("518 frame(s)"),
        "{stderr}"
    );
    // Forcing the wrong layout makes every frame undecodable, and says so.
    let o = osprey(&[
        "mocap",
        "decode",
        p.to_str().unwrap(),
        "--natnet-version",
        "4.1",
    ]);
    assert_eq!(o.status.code(), Some(0));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains(" 0 frame(s)") && stderr.contains("519 undecodable"),
        "{stderr}"
    );
}

#[test]
fn decode_rejects_a_non_capture() {
    let o = osprey(&["mocap", "decode", env!("CARGO_MANIFEST_DIR")]);
    assert_ne!(o.status.code(), Some(0));
    let me = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let o = osprey(&["mocap", "decode", me.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a pcapng or pcap capture"));
}

#[test]
fn listen_human_output_names_bodies_and_rates() {
    let cfg = MotiveConfig {
        command_port: 27840,
        data_port: 27841,
        transport: Transport::Multicast {
            group: Ipv4Addr::new(239, 255, 43, 2),
            interface: Ipv4Addr::LOCALHOST,
        },
        bodies: vec![Body {
            name: "osprey".into(),
            id: 3,
        }],
        ..MotiveConfig::default()
    };
    let server = MotiveServer::bind(cfg.clone(), source).unwrap().spawn();
    let o = osprey(&[
        "mocap",
        "listen",
        "--local",
        "127.0.0.1",
        "--group",
        "239.255.43.2",
        "--command-port",
        "27840",
        "--data-port",
        "27841",
        "--frames",
        "60",
    ]);
    server.stop().unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = String::from_utf8_lossy(&o.stdout);
    println!("{text}");
    assert!(
        text.contains("server: Motive 3.1.0.0 (NatNet 4.1)"),
        "{text}"
    );
    assert!(text.contains("rigid bodies: 1"), "{text}");
    assert!(text.contains("frames 60 "), "{text}");
    assert!(
        text.contains("latency system 5.00 ms software 1.00 ms  dropped 0"),
        "{text}"
    );
    assert!(
        text.contains("osprey") && text.contains("valid 100.0 %"),
        "{text}"
    );
    assert!(!text.contains("warning: vehicle body"), "{text}");
}

/// The acceptance run (60 s with `OSPREY_LISTEN_S=60`; CI listens 10 s): Motive at
/// 360 Hz, multicast, every frame also unicast to the listener as Motive does — so every
/// frame arrives twice. The rate read equals the rate sent, the queue stays under two
/// periods of data, and each second copy is counted as a duplicate (none as out of order).
#[test]
fn listen_keeps_up_with_a_360_hz_stream_delivered_twice() {
    let secs: f64 = std::env::var("OSPREY_LISTEN_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let rate = 360.0;
    let cfg = MotiveConfig {
        command_port: 27850,
        data_port: 27851,
        rate_hz: rate,
        also_unicast: true,
        transport: Transport::Multicast {
            group: Ipv4Addr::new(239, 255, 43, 3),
            interface: Ipv4Addr::LOCALHOST,
        },
        bodies: vec![Body {
            name: "osprey".into(),
            id: 3,
        }],
        ..MotiveConfig::default()
    };
    let host = osprey_sitl::host::monitor();
    let server = MotiveServer::bind(cfg.clone(), source).unwrap().spawn();
    let listen_start = std::time::Instant::now();
    let (o, realtime) = osprey_realtime(&[
        "mocap",
        "listen",
        "--json",
        "--local",
        "127.0.0.1",
        "--group",
        "239.255.43.3",
        "--command-port",
        "27850",
        "--data-port",
        "27851",
        "--seconds",
        &secs.to_string(),
    ]);
    let stats = server.stop().unwrap();
    // A host pause stops the emulated Motive and the listener together: what it took from
    // the stream's nominal count is allowed, measured (steal time), and no more.
    let listen_end = std::time::Instant::now();
    let paused_s = host.paused_s(listen_start, listen_end);
    // The emulated Motive sends a pause's frames at once after it, even when the pause began
    // before the listener did: the burst is the whole pause's.
    let burst_s = host.pauses_s(listen_start, listen_end);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let out = lines(&o);
    assert_eq!(out[0]["arrival_stamps"], "kernel");
    let frames: Vec<i64> = out
        .iter()
        .filter(|v| v["type"] == "frame")
        .map(|v| v["frame"].as_i64().unwrap())
        .collect();
    let s = out.last().unwrap();
    assert_eq!(s["type"], "summary");
    let q = &s["queue"];
    let c = &s["counters"];
    println!(
        "{secs} s at {rate} Hz, every frame twice: {} frames read ({} sent), rate read {:.2} Hz, \
         {} duplicates, {} out of order, queue delay p50 {:.0} µs p99 {:.0} µs max {:.0} µs, \
         queue max {} B, age at read p99 {:.2} ms, kernel drops {}; host paused {paused_s:.2} s",
        frames.len(),
        stats.frames,
        q["rate_read_hz"].as_f64().unwrap(),
        c["frames_duplicate"],
        c["frames_out_of_order"],
        q["queue_delay_p50_us"].as_f64().unwrap(),
        q["queue_delay_p99_us"].as_f64().unwrap(),
        q["queue_delay_max_us"].as_f64().unwrap(),
        q["queued_bytes_max"],
        q["mocap_age_p99_ms"].as_f64().unwrap(),
        s["kernel_drops"],
    );
    // Every frame sent while it listened was read, in order, once.
    assert!(
        frames.windows(2).all(|w| w[1] == w[0] + 1),
        "gaps or repeats"
    );
    assert_eq!(c["frames_dropped"], 0);
    assert_eq!(s["kernel_drops"], 0);
    let read = q["rate_read_hz"].as_f64().unwrap();
    let running = 1.0 - paused_s / secs;
    assert!(
        read < 1.01 * rate && read > 0.99 * rate * running,
        "read {read:.2} Hz of {rate} Hz (host paused {paused_s:.2} s)"
    );
    assert!(
        frames.len() as f64 >= 0.95 * secs * rate * running,
        "{} frames (host paused {paused_s:.2} s)",
        frames.len()
    );
    // Each frame came twice: the second copy is a duplicate (the last may be unread; the
    // unicast copies begin when the listener's connect is answered, which a pause delays).
    // A copy is of a frame the client saw: the frames printed, and those that reached its
    // command socket while it connected (counted superseded: before the first line).
    let dup = c["frames_duplicate"].as_u64().unwrap();
    let n = frames.len() as u64;
    let taken = n + c["frames_superseded"].as_u64().unwrap();
    // (Slack for the connect: the copies of up to 50 ms of frames may never come, more on a
    // busy host; a listener that did not count duplicates would be thousands short.)
    let connect_slack = (0.05 * rate).ceil() as u64;
    assert!(
        dup + 2 + connect_slack + (paused_s * rate).ceil() as u64 >= n && dup <= taken + 1,
        "{dup} duplicates of {n} frames printed, {taken} seen (host paused {paused_s:.2} s)"
    );
    assert_eq!(c["frames_out_of_order"], 0);
    // The queue stays under two periods of data. A host pause of P s leaves P × rate frames
    // to be sent at once after it and read as a burst: the slowest ⌈rate × (P + 0.5 s)⌉
    // frames are left out of the percentile, and only then.
    let mut delays: Vec<f64> = out
        .iter()
        .filter(|v| v["type"] == "frame")
        .filter_map(|v| v["queue_delay_us"].as_f64())
        .collect();
    delays.sort_by(f64::total_cmp);
    if burst_s > 0.0 {
        let burst = (rate * (burst_s + 0.5)).ceil() as usize;
        delays.truncate(delays.len().saturating_sub(burst));
    }
    let p99_us = osprey::scorecard::percentile(&delays, 99.0).unwrap_or(f64::INFINITY);
    println!(
        "queue delay p99 {p99_us:.0} µs over {} frames (the slowest {} after host pauses of \
         {burst_s:.2} s left out; listener at SCHED_FIFO: {})",
        delays.len(),
        frames.len() - delays.len(),
        if realtime { "yes" } else { "no, not permitted" }
    );
    assert!(
        p99_us < 2e6 / rate,
        "queue delay p99 {p99_us:.0} µs (host pauses {burst_s:.2} s)"
    );
}
