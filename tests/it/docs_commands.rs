//! The documentation's commands, run by the real binary: every `osprey …` line (and the
//! `cargo run --release -- …` form) in a fenced code block of README.md and docs/src/*.md.
//!
//! (a) Every one must parse: run with `OSPREY_PARSE_ONLY=1` the binary exits 0 right after
//! clap accepted the subcommand and its flags (a clap error exits 2). Placeholders (`FILE`,
//! `PATH`, `FLIGHT.mcap`, …) are only strings to clap, so every command is parse-checked.
//! (b) The cheap ones — help, config, `sitl --list`, `mocap decode`, `review` — run for real
//! and must exit 0, with `FLIGHT.mcap`-style log names replaced by a small log written here
//! and `CAPTURE.pcapng` by a capture written here; a command whose file is a placeholder with
//! nothing to stand in for it, or that flies, trains or needs devices, is only parsed, and the
//! reason is printed. Repository paths are made absolute and each command runs in a fresh
//! directory, so output directories the docs name land there.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use osprey::config::Config;
use osprey::io::natnet::frame::MarkerExtras;
use osprey::io::natnet::{FrameOfData, NatNetVersion, RigidBodyData, ServerInfo};
use osprey::log::{ClockEpoch, FlightLog, LogMetadata, LogOptions, Tick};
use osprey::time::Stamp;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("docs_commands")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One command found in the docs.
#[derive(Debug, Clone)]
struct DocCommand {
    at: String,
    text: String,
    args: Vec<String>,
}

/// The documentation files: README.md and every chapter of the book.
fn doc_files() -> Vec<PathBuf> {
    let mut files = vec![repo().join("README.md")];
    let mut book: Vec<PathBuf> = std::fs::read_dir(repo().join("docs/src"))
        .expect("docs/src")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    book.sort();
    files.extend(book);
    files
}

/// Shell-like words: whitespace-separated, single and double quotes grouping.
fn words(s: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quote: Option<char> = None;
    let mut any = false;
    for c in s.chars() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => cur.push(c),
            None if c == '\'' || c == '"' => {
                quote = Some(c);
                any = true;
            }
            None if c.is_whitespace() => {
                if any || !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
                any = false;
            }
            None => cur.push(c),
        }
    }
    if any || !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The line up to a shell comment (` #` outside quotes), split at `&&`, `||`, `;` and `|`
/// outside quotes.
fn segments(line: &str) -> Vec<String> {
    let mut segs = vec![String::new()];
    let mut quote: Option<char> = None;
    let mut prev_space = true;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match quote {
            Some(q) => {
                if c == q {
                    quote = None;
                }
                segs.last_mut().unwrap().push(c);
            }
            None => match c {
                '\'' | '"' => {
                    quote = Some(c);
                    segs.last_mut().unwrap().push(c);
                }
                '#' if prev_space => break,
                ';' | '|' | '&' => {
                    if matches!(chars.peek(), Some('&') | Some('|')) {
                        chars.next();
                    }
                    segs.push(String::new());
                }
                _ => segs.last_mut().unwrap().push(c),
            },
        }
        prev_space = c.is_whitespace();
    }
    segs
}

/// The osprey arguments of one shell segment, if it runs osprey.
fn osprey_args(seg: &str) -> Option<Vec<String>> {
    let mut w = words(seg);
    // Environment assignments and wrappers in front of the command.
    loop {
        let first = w.first()?.clone();
        let is_env = first.contains('=')
            && first
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_uppercase() || c == '_');
        if is_env || first == "sudo" || first == "time" || first == "/usr/bin/time" {
            w.remove(0);
            while w.first().is_some_and(|a| a.starts_with('-')) {
                w.remove(0);
            }
        } else if first == "nice" || first == "chrt" {
            w.remove(0);
            while w
                .first()
                .is_some_and(|a| a.starts_with('-') || a.chars().all(|c| c.is_ascii_digit()))
            {
                w.remove(0);
            }
        } else {
            break;
        }
    }
    let first = w.first()?;
    if first == "osprey" || first.ends_with("/osprey") {
        return Some(w[1..].to_vec());
    }
    if first == "cargo" && w.get(1).is_some_and(|a| a == "run") {
        let dd = w.iter().position(|a| a == "--")?;
        let cargo = &w[2..dd];
        // `-p osprey-sitl --example …` and the like run something else.
        let other_package = cargo
            .windows(2)
            .any(|p| (p[0] == "-p" || p[0] == "--package") && p[1] != "osprey");
        if other_package || cargo.iter().any(|a| a == "--example" || a == "--bin") {
            return None;
        }
        return Some(w[dd + 1..].to_vec());
    }
    None
}

/// Every osprey command in the fenced code blocks of `text`.
fn commands_in(file: &str, text: &str) -> Vec<DocCommand> {
    let mut out = Vec::new();
    let lines: Vec<&str> = text.lines().collect();
    let mut i = 0;
    while i < lines.len() {
        if !lines[i].trim_start().starts_with("```") {
            i += 1;
            continue;
        }
        let start = i + 1;
        let mut end = start;
        while end < lines.len() && !lines[end].trim_start().starts_with("```") {
            end += 1;
        }
        let block = &lines[start..end];
        // A block with `$ ` prompts holds output too: only the prompted lines are commands.
        let prompted = block.iter().any(|l| l.trim_start().starts_with("$ "));
        for (k, line) in block.iter().enumerate() {
            let t = line.trim_start();
            let cmd = match t.strip_prefix("$ ") {
                Some(c) => c,
                None if prompted => continue,
                None => t,
            };
            for seg in segments(cmd) {
                if let Some(args) = osprey_args(&seg) {
                    out.push(DocCommand {
                        at: format!("{file}:{}", start + k + 1),
                        text: seg.trim().to_string(),
                        args,
                    });
                }
            }
        }
        i = end + 1;
    }
    out
}

/// Files that stand in for the docs' placeholders.
struct Fixtures {
    log: PathBuf,
    capture: PathBuf,
}

/// A small companion log: two seconds of ticks at 120 Hz (as `osprey fly` writes one).
fn small_log(path: &Path) {
    let epoch = ClockEpoch {
        stamp: Stamp { ns: 0 },
        unix_ns: 1_700_000_000_000_000_000,
    };
    let meta = LogMetadata::new("docs-test", "real", &Config::default(), None).unwrap();
    let n = 240u64;
    let opts = LogOptions {
        queue_len: n as usize + 100,
        ..LogOptions::default()
    };
    let log = FlightLog::create(path, &meta, epoch, &opts).unwrap();
    let tx = log.sender();
    for seq in 0..n {
        let s = seq as f64 / 120.0;
        let mut t = Tick::example(seq, Stamp::from_secs_f64(s));
        t.reference.pos_w_m.x = (0.5 * s).sin();
        t.mocap_vehicle.pos_w_m.x = (0.5 * s).sin() + 0.01;
        t.estimate.pos_w_m.x = t.mocap_vehicle.pos_w_m.x;
        tx.tick(&t).unwrap();
    }
    log.finish().unwrap();
}

/// A classic pcap (raw IPv4 link type) of a NatNet session: Motive's server-info reply and
/// three frames of one rigid body, NatNet 4.1.
fn small_capture(path: &Path) {
    let mut payloads = Vec::new();
    let mut info = Vec::new();
    ServerInfo {
        app_name: "Motive".into(),
        app_version: [3, 1, 0, 0],
        natnet_version: [4, 1, 0, 0],
        clock_hz: Some(10_000_000),
        data_port: Some(1511),
        multicast: Some(false),
        multicast_group: None,
    }
    .encode(&mut info);
    payloads.push((1510u16, 50_000u16, info));
    for k in 0..3 {
        let mut frame = FrameOfData {
            frame_number: 100 + k,
            ..FrameOfData::default()
        };
        frame.rigid_bodies.push(RigidBodyData {
            id: 1,
            pos_m: [0.1, 1.0, 0.2],
            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
            mean_error_m: 0.0002,
            params: 1,
        });
        frame.suffix.mid_exposure_ticks = 1_000_000 + 83_333 * k as u64;
        frame.suffix.data_received_ticks = frame.suffix.mid_exposure_ticks + 20_000;
        frame.suffix.transmit_ticks = frame.suffix.mid_exposure_ticks + 30_000;
        let mut bytes = Vec::new();
        frame
            .encode(&MarkerExtras::default(), NatNetVersion::V4_1, &mut bytes)
            .unwrap();
        payloads.push((50_001, 1511, bytes));
    }
    // pcap global header: magic, version 2.4, zone, sigfigs, snaplen, link type 101 (raw IP).
    let mut cap = 0xa1b2_c3d4u32.to_le_bytes().to_vec();
    cap.extend_from_slice(&2u16.to_le_bytes());
    cap.extend_from_slice(&4u16.to_le_bytes());
    for w in [0u32, 0, 65_535, 101] {
        cap.extend_from_slice(&w.to_le_bytes());
    }
    for (k, (sport, dport, p)) in payloads.iter().enumerate() {
        let udp_len = 8 + p.len();
        let ip_len = 20 + udp_len;
        let mut pkt = vec![0x45, 0];
        pkt.extend_from_slice(&(ip_len as u16).to_be_bytes());
        pkt.extend_from_slice(&[0, 0, 0, 0, 64, 17, 0, 0]);
        pkt.extend_from_slice(&[127, 0, 0, 1, 127, 0, 0, 1]);
        pkt.extend_from_slice(&sport.to_be_bytes());
        pkt.extend_from_slice(&dport.to_be_bytes());
        pkt.extend_from_slice(&(udp_len as u16).to_be_bytes());
        pkt.extend_from_slice(&[0, 0]);
        pkt.extend_from_slice(p);
        for w in [
            1_700_000_000u32,
            8_333 * k as u32,
            pkt.len() as u32,
            pkt.len() as u32,
        ] {
            cap.extend_from_slice(&w.to_le_bytes());
        }
        cap.extend_from_slice(&pkt);
    }
    std::fs::write(path, cap).unwrap();
}

enum Plan {
    Run(Vec<String>),
    ParseOnly(Vec<String>, String),
}

/// Placeholders replaced, repository paths made absolute; run for real or only parsed.
fn plan(c: &DocCommand, fx: &Fixtures) -> Plan {
    let mut args = Vec::new();
    let mut missing: Vec<String> = Vec::new();
    let mut prev = "";
    for a in &c.args {
        let p = Path::new(a);
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        // Output locations stay relative: they land in the command's own directory.
        let output = matches!(prev, "--out" | "--log-dir" | "--out-dir" | "--junit");
        prev = a;
        if output {
            args.push(a.clone());
        } else if !a.starts_with('-')
            && (a.contains('/') || !ext.is_empty())
            && repo().join(p).exists()
        {
            args.push(repo().join(p).to_string_lossy().into_owned());
        } else if ext == "mcap" && !a.starts_with('-') {
            args.push(fx.log.to_string_lossy().into_owned());
        } else if (ext == "pcapng" || ext == "pcap") && !a.starts_with('-') {
            args.push(fx.capture.to_string_lossy().into_owned());
        } else {
            let placeholder = a.contains('$')
                || (a.contains('<') && a.contains('>'))
                || a.contains("PATH")
                || a.contains("FILE")
                || (a.starts_with('/') && !p.exists())
                || (!a.starts_with('-')
                    && ["toml", "ulg", "bin", "json", "onnx"].contains(&ext)
                    && !repo().join(p).exists());
            if placeholder {
                missing.push(a.clone());
            }
            args.push(a.clone());
        }
    }
    let sub = c.args.first().map(String::as_str).unwrap_or("");
    let sub2 = c.args.get(1).map(String::as_str).unwrap_or("");
    let help = c
        .args
        .iter()
        .any(|a| a == "--help" || a == "-h" || a == "--version" || a == "-V");
    let cheap = help
        || (sub == "config" && matches!(sub2, "check" | "show" | "reference"))
        || (sub == "sitl" && c.args.iter().any(|a| a == "--list"))
        // One fast-SITL flight is well under a second; --compare and suites fly many.
        || (sub == "sitl"
            && c.args.iter().any(|a| a == "--fast")
            && !c.args.iter().any(|a| a == "--compare" || a == "--suite"))
        || (sub == "mocap" && sub2 == "decode")
        || (sub == "review"
            && !c
                .args
                .iter()
                .any(|a| a == "--png" || a == "--autopilot-log"));
    if !missing.is_empty() {
        Plan::ParseOnly(
            args,
            format!("no file stands in for {}", missing.join(", ")),
        )
    } else if cheap {
        Plan::Run(args)
    } else {
        let why = match sub {
            "review" => "needs Chromium (--png) or an autopilot log",
            "sitl" => "flies more than one fast flight, or in wire mode",
            "fly" | "check" | "arm" | "mocap" | "live" => "needs the vehicle's devices or a server",
            "train" | "tune" => "trains or sweeps for longer than this test may take",
            _ => "not cheap enough to run here",
        };
        Plan::ParseOnly(args, format!("`osprey {sub}` {why}"))
    }
}

fn run(args: &[String], parse_only: bool, cwd: &Path) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_osprey"));
    cmd.args(args).current_dir(cwd);
    if parse_only {
        cmd.env("OSPREY_PARSE_ONLY", "1");
    } else {
        cmd.env_remove("OSPREY_PARSE_ONLY");
    }
    cmd.output().expect("run osprey")
}

fn text(o: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn the_extractor_finds_commands_in_fenced_blocks_only() {
    let md = "osprey sitl --not-in-a-block\n\n```sh\nosprey sitl --fast   # a comment\n\
              cargo run --release -- config check hw/f450-xh430.toml\n\
              cargo run --release -p osprey-sitl --example sched_floor -- 60 50\n\
              cargo build --release && target/release/osprey sitl --list\n\
              OSPREY_X=1 nice -n 15 osprey review A.mcap B.mcap --out 'my dir/'\n```\n\n\
              ```text\n$ osprey config check bad.toml\nerror: osprey said so\n```\n";
    let found: Vec<Vec<String>> = commands_in("t.md", md)
        .into_iter()
        .map(|c| c.args)
        .collect();
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    assert_eq!(
        found,
        vec![
            s(&["sitl", "--fast"]),
            s(&["config", "check", "hw/f450-xh430.toml"]),
            s(&["sitl", "--list"]),
            s(&["review", "A.mcap", "B.mcap", "--out", "my dir/"]),
            s(&["config", "check", "bad.toml"]),
        ]
    );
}

#[test]
fn the_parse_only_switch_accepts_good_command_lines_and_refuses_bad_ones() {
    let cwd = tmp("switch");
    let a = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    // Parsed, not flown: no flight log appears.
    let o = run(&a(&["sitl", "--log-dir", "f"]), true, &cwd);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert!(!cwd.join("f").exists());
    for bad in [
        a(&["sitl", "--no-such-flag"]),
        a(&["no-such-command"]),
        a(&["review"]),
        a(&["sitl", "--gains", "nope"]),
    ] {
        let o = run(&bad, true, &cwd);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
    }
}

#[test]
fn every_command_in_the_docs_parses_and_the_cheap_ones_run() {
    let mut commands = Vec::new();
    for f in doc_files() {
        let text = std::fs::read_to_string(&f).unwrap();
        let name = f
            .strip_prefix(repo())
            .unwrap()
            .to_string_lossy()
            .into_owned();
        commands.extend(commands_in(&name, &text));
    }
    assert!(
        !commands.is_empty(),
        "no osprey command found in the docs' code blocks"
    );
    let base = tmp("fixtures");
    let fx = Fixtures {
        log: base.join("FLIGHT.mcap"),
        capture: base.join("CAPTURE.pcapng"),
    };
    small_log(&fx.log);
    small_capture(&fx.capture);

    let (mut parsed, mut ran) = (0, 0);
    let mut failures = Vec::new();
    for (k, c) in commands.iter().enumerate() {
        let cwd = tmp(&format!("cmd-{k}"));
        let (args, run_it) = match plan(c, &fx) {
            Plan::Run(a) => (a, true),
            Plan::ParseOnly(a, why) => {
                println!("parse only: {} ({}): {why}", c.text, c.at);
                (a, false)
            }
        };
        let o = run(&args, true, &cwd);
        if o.status.code() != Some(0) {
            failures.push(format!(
                "{}: `{}` does not parse: {}",
                c.at,
                c.text,
                text(&o)
            ));
            continue;
        }
        parsed += 1;
        if run_it {
            let o = run(&args, false, &cwd);
            if o.status.code() != Some(0) {
                failures.push(format!("{}: `{}` failed: {}", c.at, c.text, text(&o)));
                continue;
            }
            println!("ran: {} ({})", c.text, c.at);
            ran += 1;
        }
    }
    println!(
        "docs commands: {} found, {parsed} parsed, {ran} also run",
        commands.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    assert!(ran > 0, "none of the docs' commands was run");
}
