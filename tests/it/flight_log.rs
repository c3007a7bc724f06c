//! The MCAP flight log end to end: every channel for every tick, metadata, drops under a full
//! queue, a writer killed with SIGKILL, truncated and foreign files, and the Python `mcap`
//! package reading what we write.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey::log::channels::CHANNELS;
use osprey::log::reader::{self, Completeness, FlightLogData, ReadError};
use osprey::log::writer::{self, unix_now_ns};
use osprey::log::{
    ClockEpoch, Dropped, Event, FlightLog, Level, LogMetadata, LogOptions, LogSummary, Tick,
};
use osprey::time::{Clock, MonotonicClock, Stamp};

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("flight_log")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn meta(scenario: &str) -> LogMetadata {
    let mut m =
        LogMetadata::new(scenario, "fast", &Config::default(), Some("ab".repeat(32))).unwrap();
    m.extra.insert("seed".into(), "7".into());
    m
}

const EPOCH: ClockEpoch = ClockEpoch {
    stamp: Stamp { ns: 0 },
    unix_ns: 1_700_000_000_000_000_000,
};

/// A tick that varies with `seq`, so misplaced or duplicated messages would show.
fn tick(seq: u64) -> Tick {
    let s = seq as f64 / 120.0;
    let mut t = Tick::example(seq, Stamp::from_secs_f64(s));
    t.estimate.pos_w_m.x = s.sin();
    t.errors.e1_m.z = 0.001 * seq as f64;
    t.adaptive.mass_kg = 1.65 - 1e-4 * seq as f64;
    t.timing.compute_us = 40.0 + (seq % 7) as f64;
    t
}

/// Write `n` ticks (120 Hz flight clock) plus an event every 100 ticks; close.
/// The queue holds the whole flight: this writes far faster than real time, and these
/// tests are about content, not drops.
fn write_log(path: &Path, n: u64, opts: &LogOptions) -> LogSummary {
    let opts = LogOptions {
        queue_len: n as usize + 100,
        ..opts.clone()
    };
    let log = FlightLog::create(path, &meta("unit-test"), EPOCH, &opts).unwrap();
    let tx = log.sender();
    for seq in 0..n {
        tx.tick(&tick(seq)).unwrap();
        if seq % 100 == 0 {
            tx.event(Event {
                stamp: Stamp::from_secs_f64(seq as f64 / 120.0),
                level: Level::Info,
                source: "test",
                message: format!("tick {seq}").into(),
            })
            .unwrap();
        }
    }
    log.finish().unwrap()
}

fn per_tick_topics() -> impl Iterator<Item = &'static str> {
    CHANNELS.iter().filter(|c| c.per_tick).map(|c| c.topic)
}

fn assert_every_channel_every_tick(d: &FlightLogData, n: u64) {
    for topic in per_tick_topics() {
        assert_eq!(d.count(topic), n, "{topic}");
    }
    let seqs: Vec<u64> = d.timing.iter().map(|m| m.msg.seq).collect();
    assert_eq!(
        seqs,
        (0..n).collect::<Vec<_>>(),
        "ticks in order, none missing"
    );
    assert!(d.undecodable.is_empty(), "{:?}", d.undecodable);
}

#[test]
fn every_channel_holds_every_tick_and_the_metadata_is_complete() {
    let path = dir("complete").join("log.mcap");
    let n = 1200; // 10 s at 120 Hz
    let s = write_log(&path, n, &LogOptions::default());
    assert_eq!(
        (s.ticks_written, s.ticks_dropped, s.events_written),
        (n, 0, 12)
    );
    assert_eq!(s.flush_errors, 0);
    assert_eq!(s.bytes, std::fs::metadata(&path).unwrap().len());

    let d = reader::read_file(&path).unwrap();
    assert_eq!(
        d.completeness(),
        &Completeness::Complete,
        "{}",
        d.describe()
    );
    assert_every_channel_every_tick(&d, n);
    assert_eq!(d.count("/events"), 12);
    assert_eq!(d.events[3].msg.message, "tick 300");
    assert_eq!(d.events[3].msg.level, 2);
    assert_eq!(d.events[3].msg.name, "test");

    // Contents survive the trip, and log times are the flight clock mapped onto UTC.
    let m = &d.estimate[600];
    assert_eq!(m.msg.seq, 600);
    assert!((m.msg.pos_w_m.x - 5.0f64.sin()).abs() < 1e-12);
    assert_eq!(m.log_time_ns, EPOCH.unix_ns + Stamp::from_secs_f64(5.0).ns);
    assert!((d.adaptive[1000].msg.mass_kg - (1.65 - 0.1)).abs() < 1e-12);
    assert_eq!(d.mocap_vehicle[10].msg.frame_id, "world");
    assert_eq!(
        d.mocap_vehicle[10].msg.timestamp.unix_ns(),
        d.mocap_vehicle[10].log_time_ns
    );

    // Metadata: what the flight was, exactly.
    assert_eq!(d.meta["git_rev"], osprey::GIT_REV);
    assert_eq!(d.meta["scenario"], "unit-test");
    assert_eq!(d.meta["model_sha256"], "ab".repeat(32));
    assert_eq!(d.meta["seed"], "7");
    assert_eq!(d.meta["format_version"], writer::FORMAT_VERSION);
    assert_eq!(d.meta["created_utc"], "2023-11-14T22:13:20.000Z");
    let cfg: Config = toml::from_str(&d.meta["config_toml"]).unwrap();
    assert_eq!(cfg, Config::default());
    let end = d.end.as_ref().unwrap();
    assert_eq!(end["ticks_written"], n.to_string());
    assert_eq!(end["ticks_dropped"], "0");
}

#[test]
fn a_full_queue_drops_and_counts_instead_of_waiting() {
    let path = dir("drops").join("log.mcap");
    let opts = LogOptions {
        queue_len: 4,
        ..LogOptions::default()
    };
    let log = FlightLog::create(&path, &meta("drops"), EPOCH, &opts).unwrap();
    let tx = log.sender();
    let n = 20_000u64;
    let mut refused = 0u64;
    for seq in 0..n {
        if tx.tick(&tick(seq)).is_err() {
            refused += 1;
        }
    }
    assert!(refused > 0, "a 4-slot queue must overflow at full speed");
    assert_eq!(tx.ticks_dropped(), refused);
    let s = log.finish().unwrap();
    assert_eq!(s.ticks_dropped, refused);
    assert_eq!(s.ticks_written + s.ticks_dropped, n);

    let d = reader::read_file(&path).unwrap();
    assert!(d.is_complete());
    for topic in per_tick_topics() {
        assert_eq!(d.count(topic), s.ticks_written, "{topic}");
    }
    // Each logged tick says how many were dropped before it: never decreasing.
    let drops: Vec<u64> = d.timing.iter().map(|m| m.msg.log_dropped).collect();
    assert!(drops.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(
        d.end.as_ref().unwrap()["ticks_dropped"],
        refused.to_string()
    );

    // After close, leftover senders are refused and counted, not blocked.
    assert_eq!(tx.tick(&tick(0)), Err(Dropped::WriterGone));
}

#[test]
fn default_names_are_utc_time_and_scenario_and_never_overwrite() {
    let d = dir("naming");
    let a =
        FlightLog::create_in(&d, &meta("paper lemniscate"), EPOCH, &LogOptions::default()).unwrap();
    let b =
        FlightLog::create_in(&d, &meta("paper lemniscate"), EPOCH, &LogOptions::default()).unwrap();
    let name = |l: &FlightLog| l.path().file_name().unwrap().to_string_lossy().to_string();
    assert_eq!(name(&a), "20231114T221320Z-paper_lemniscate.mcap");
    assert_eq!(name(&b), "20231114T221320Z-paper_lemniscate-1.mcap");
    a.finish().unwrap();
    b.finish().unwrap();
    // The directory is created when missing.
    let nested = d.join("flights");
    let c = FlightLog::create_in(&nested, &meta("x"), EPOCH, &LogOptions::default()).unwrap();
    assert!(c.path().starts_with(&nested));
}

#[test]
fn truncated_foreign_and_garbage_files_are_reported_clearly() {
    let d = dir("truncated");
    let path = d.join("full.mcap");
    // Short flushes so the file has many chunks to cut between.
    let opts = LogOptions {
        flush_interval: Duration::from_millis(1),
        chunk_size_bytes: 16 << 10,
        ..LogOptions::default()
    };
    let n = 1200;
    write_log(&path, n, &opts);
    let bytes = std::fs::read(&path).unwrap();
    let full = reader::read_bytes(&bytes, &path).unwrap();
    assert!(full.is_complete());

    let mut last_ticks = 0;
    for frac in [0.2, 0.5, 0.8, 0.99] {
        let cut = (bytes.len() as f64 * frac) as usize;
        let d = reader::read_bytes(&bytes[..cut], &path).unwrap();
        let Completeness::Truncated {
            valid_bytes,
            file_bytes,
            reason,
        } = d.completeness().clone()
        else {
            panic!("cut at {frac}: {:?}", d.completeness());
        };
        assert_eq!(file_bytes, cut as u64);
        assert!(valid_bytes <= file_bytes && valid_bytes > 0);
        assert!(!reason.is_empty());
        assert!(d.describe().contains("TRUNCATED"), "{}", d.describe());
        // What was read is a prefix of the flight, the same for every channel.
        let ticks = d.count("/timing");
        assert!(
            ticks >= last_ticks && ticks <= n,
            "cut at {frac}: {ticks} ticks"
        );
        // The last 1 % is mostly the summary: only that cut may keep every tick.
        assert!(frac > 0.9 || ticks < n, "cut at {frac}: {ticks} ticks");
        last_ticks = ticks;
        for topic in per_tick_topics() {
            assert_eq!(d.count(topic), ticks, "{topic} at {frac}");
        }
        assert_eq!(d.meta["scenario"], "unit-test", "metadata comes first");
    }
    assert!(
        last_ticks > n / 2,
        "most of the flight survives a cut at 99 %"
    );

    // Cut inside the first records: nothing to recover, said so.
    match reader::read_bytes(&bytes[..20], &path) {
        Err(e @ ReadError::TruncatedBeforeMetadata { .. }) => {
            assert!(e.to_string().contains("cut short"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    // Not MCAP at all.
    for junk in [&b""[..], b"hello world, not a flight log"] {
        match reader::read_bytes(junk, Path::new("junk.bin")) {
            Err(e @ ReadError::NotMcap { .. }) => {
                assert!(e.to_string().contains("not an MCAP file"), "{e}")
            }
            other => panic!("{other:?}"),
        }
    }
    // Somebody else's MCAP.
    let foreign = d.join("foreign.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&foreign).unwrap());
        let mut w = mcap::Writer::new(f).unwrap();
        let ch = w
            .add_channel(0, "/camera/info", "json", &Default::default())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 1,
                log_time: 1,
                publish_time: 1,
            },
            b"{}",
        )
        .unwrap();
        w.finish().unwrap();
    }
    match reader::read_file(&foreign) {
        Err(e @ ReadError::Foreign { .. }) => {
            let s = e.to_string();
            assert!(
                s.contains("not an Osprey flight log") && s.contains("/camera/info"),
                "{s}"
            );
        }
        other => panic!("{other:?}"),
    }
}

// ------------------------------------------------------------------- SIGKILL mid-flight

const CHILD_ENV: &str = "OSPREY_FLIGHT_LOG_CHILD";

/// Not a test: the child process of `a_killed_writer_loses_at_most_the_last_second`. Writes
/// real-time ticks at 120 Hz until it is killed.
#[test]
#[ignore = "child mode of a_killed_writer_loses_at_most_the_last_second"]
fn child_writes_ticks_until_killed() {
    let Some(path) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let clock = MonotonicClock::new();
    let log = FlightLog::create(
        Path::new(&path),
        &meta("sigkill"),
        ClockEpoch::now(&clock),
        &LogOptions::default(),
    )
    .unwrap();
    let tx = log.sender();
    println!("READY");
    use std::io::Write;
    std::io::stdout().flush().unwrap();
    let start = Instant::now();
    for seq in 0.. {
        let mut t = tick(seq);
        t.stamp = clock.now();
        tx.tick(&t).unwrap();
        // The parent kills on a tick count, not on the wall clock.
        println!("TICK {seq}");
        std::io::stdout().flush().unwrap();
        // Pace to 120 Hz without drift.
        let next = start + Duration::from_secs_f64((seq + 1) as f64 / 120.0);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        if start.elapsed() > Duration::from_secs(60) {
            break; // the parent is gone; don't linger
        }
    }
}

#[test]
fn a_killed_writer_loses_at_most_the_last_second() {
    // "The last second" of the time it ran: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "a_killed_writer_loses_at_most_the_last_second",
        3,
        a_killed_writer_loses_at_most_the_last_second_once,
    );
}

fn a_killed_writer_loses_at_most_the_last_second_once() {
    // Its own file per attempt: a child left by a failed one must not write into the next.
    static ATTEMPT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = ATTEMPT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = dir(&format!("sigkill-{n}")).join("killed.mcap");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            // The test's path inside the one integration-test binary (tests/it/main.rs).
            concat!(module_path!(), "::child_writes_ticks_until_killed")
                .split_once("::")
                .map_or("child_writes_ticks_until_killed", |(_, p)| p),
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    // libtest prints "test NAME ... " on the same line before the test's own output.
    let ready = lines.by_ref().map_while(Result::ok).any(|l| {
        seen.push(l.clone());
        l.trim_end().ends_with("READY")
    });
    assert!(ready, "child never got ready; it said {seen:?}");
    // Killed after the 324th tick (2.7 s of ticks): not a multiple of the 0.5 s flush
    // interval, so the kill lands mid-interval however long the machine took to get there.
    // (`by_ref`: the pipe stays open until the kill; a closed one would end the child in a
    // print panic that unwinds, flushes and closes the log cleanly.)
    let reached = lines.by_ref().map_while(Result::ok).any(|l| {
        l.strip_prefix("TICK ")
            .and_then(|n| n.trim().parse::<u32>().ok())
            >= Some(323)
    });
    assert!(reached, "the child stopped before its 324th tick");
    let kill_unix_ns = unix_now_ns();
    child.kill().unwrap(); // SIGKILL on Unix: no destructor, no flush, no footer
    child.wait().unwrap();

    let d = reader::read_file(&path).unwrap();
    assert!(
        matches!(d.completeness(), Completeness::Truncated { .. }),
        "{}",
        d.describe()
    );
    assert!(d.end.is_none(), "the killed writer never wrote osprey.end");
    let last = d.last_log_time_ns.expect("some ticks were read back");
    let lost_ms = (kill_unix_ns as i128 - last as i128) as f64 * 1e-6;
    let ticks = d.count("/timing");
    eprintln!(
        "SIGKILL: {ticks} ticks read back, last one {lost_ms:.0} ms before the kill; {}",
        d.describe()
    );
    assert!(
        (0.0..=1000.0).contains(&lost_ms),
        "log ends {lost_ms:.0} ms before the kill"
    );
    assert!(
        ticks >= 120,
        "at least a second of ticks survives, got {ticks}"
    );
    assert_every_channel_every_tick(&d, ticks);
}

// ------------------------------------------------------------------- Python mcap package

const PY: &str = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    counts = {}
    for schema, channel, message in r.iter_messages():
        if channel.topic in ("/tf", "/scene"):
            # The 3-D scene: Foxglove's protobuf schemas (tests/it/live.rs decodes them).
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
        else:
            json.loads(message.data)
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            json.loads(schema.data)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
    s = r.get_summary()
    meta = sorted(m.name for m in r.iter_metadata())
    schemas = {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}
print(json.dumps({"counts": counts, "total": s.statistics.message_count,
                  "meta": meta, "schemas": schemas}))
"#;

#[test]
fn the_python_mcap_package_reads_the_log_and_counts_every_message() {
    let have = Command::new("python3")
        .args(["-c", "import mcap.reader"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        // CI installs it (.ci/run); there a missing package is a failure, not a skip.
        assert!(
            std::env::var("CI").is_err(),
            "python3 with the mcap package is required in CI"
        );
        eprintln!("SKIPPED: python3 with the `mcap` package not found (pip install mcap)");
        return;
    }
    let path = dir("python").join("log.mcap");
    let n = 600;
    write_log(&path, n, &LogOptions::default());
    let out = Command::new("python3")
        .args(["-c", PY])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = reader::read_file(&path).unwrap();
    for topic in per_tick_topics() {
        assert_eq!(v["counts"][topic], n, "{topic}");
    }
    assert_eq!(v["counts"]["/events"], 6);
    let ours: u64 = d.counts.values().sum();
    assert_eq!(v["total"], ours);
    assert_eq!(v["meta"], serde_json::json!(["osprey", "osprey.end"]));
    assert_eq!(v["schemas"]["/mocap/vehicle"], "foxglove.PoseInFrame");
    assert_eq!(v["schemas"]["/events"], "foxglove.Log");
    assert_eq!(v["schemas"]["/control/errors"], "osprey.TrackingErrors");
    assert_eq!(v["counts"]["/tf"], n);
    assert_eq!(v["schemas"]["/tf"], "foxglove.FrameTransforms");
    assert_eq!(v["schemas"]["/scene"], "foxglove.SceneUpdate");
}

/// Under `osprey fly --realtime-priority` every thread inherits SCHED_FIFO; the log writer's
/// CPU bursts must not hold a core the control loop shares at equal priority (see
/// `osprey::runtime::sched`). Given a FIFO thread that opens the log, when the writer starts,
/// then the writer thread runs at SCHED_OTHER, and `osprey.end` says so.
#[test]
fn given_a_realtime_process_when_the_log_starts_then_its_writer_leaves_realtime() {
    use osprey::runtime::sched;
    let d = dir("sched");
    let r = std::thread::spawn(move || -> Result<_, std::io::Error> {
        sched::enter_fifo(5)?;
        let path = d.join("rt.mcap");
        let s = write_log(&path, 240, &LogOptions::default());
        // The opening thread itself stays real time.
        let mine = sched::current_policy().unwrap();
        Ok((s, mine, path))
    })
    .join()
    .unwrap();
    let (summary, mine, path) = match r {
        Ok(x) => x,
        Err(e) => {
            eprintln!("skipped: SCHED_FIFO not permitted here ({e})");
            return;
        }
    };
    assert_eq!(mine, libc::SCHED_FIFO);
    assert_eq!(summary.writer_scheduling, "left SCHED_FIFO");
    let data = reader::read_file(&path).unwrap();
    let end = data.end.as_ref().unwrap();
    assert_eq!(
        end.get("writer_scheduling").map(String::as_str),
        Some("left SCHED_FIFO")
    );

    // And a normal process's writer says it was normal.
    let normal = write_log(
        &dir("sched-normal").join("n.mcap"),
        10,
        &LogOptions::default(),
    );
    assert_eq!(normal.writer_scheduling, "normal");
}
