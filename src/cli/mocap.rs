//! `osprey mocap listen` and `osprey mocap decode`: the NatNet client from the command line.
//!
//! `listen` is the first thing to run when "the mocap doesn't work": it connects as the
//! flight code does and prints the server, its rigid bodies, per-body rates, latencies,
//! tracking validity, dropped frames and rejected datagrams. `decode` reads the NatNet
//! traffic of a Wireshark capture offline.

use std::io::Write;
use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Args, Subcommand};
use serde_json::{Value, json};

use osprey::config::{Config, MocapConfig, MocapTransport, UpAxis};
use osprey::io::natnet::capture::{DEFAULT_PORTS, decode_capture};
use osprey::io::natnet::monitor::{QueueMonitor, StreamMonitor};
use osprey::io::natnet::{
    ArrivalSource, ClientOptions, FrameOfData, FrameTiming, ModelDefinitions, NatNetClient,
    NatNetVersion, frame_timing, world_pose,
};
use osprey::io::pcapng::udp_datagrams;
use osprey::time::MonotonicClock;

#[derive(Debug, Subcommand)]
pub enum MocapCmd {
    /// Connect to Motive and print what streams: server, bodies, rates, latency, drops.
    Listen(ListenArgs),
    /// Decode the NatNet traffic in a pcapng/pcap capture, one line (or JSON object) per frame.
    Decode(DecodeArgs),
}

#[derive(Debug, Args)]
pub struct ListenArgs {
    /// Config file whose [mocap] section to use (defaults otherwise).
    #[arg(long)]
    config: Option<PathBuf>,
    /// One JSON object per line: a "server" object, one "frame" object per frame, a "summary".
    #[arg(long)]
    json: bool,
    /// NatNet version X.Y, for servers whose command channel is blocked.
    #[arg(long, value_name = "X.Y", value_parser = parse_version)]
    natnet_version: Option<NatNetVersion>,
    /// Motive's address (mocap.server_addr).
    #[arg(long)]
    server: Option<Ipv4Addr>,
    /// Local interface (mocap.local_addr).
    #[arg(long)]
    local: Option<Ipv4Addr>,
    /// multicast or unicast (mocap.transport).
    #[arg(long, value_parser = ["multicast", "unicast"])]
    transport: Option<String>,
    /// Multicast group (mocap.multicast_group).
    #[arg(long)]
    group: Option<Ipv4Addr>,
    #[arg(long)]
    data_port: Option<u16>,
    #[arg(long)]
    command_port: Option<u16>,
    /// y or z (mocap.up_axis).
    #[arg(long, value_parser = ["y", "z"])]
    up_axis: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    frames: Option<u64>,
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long)]
    seconds: Option<f64>,
}

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// The capture file (pcapng or pcap).
    capture: PathBuf,
    /// NatNet version X.Y, if the capture lacks the server-info reply.
    #[arg(long, value_name = "X.Y", value_parser = parse_version)]
    natnet_version: Option<NatNetVersion>,
    /// One JSON object per frame.
    #[arg(long)]
    json: bool,
    /// y or z: the up axis the capture was streamed with (for the world-frame pose).
    #[arg(long, value_parser = ["y", "z"], default_value = "y")]
    up_axis: String,
}

pub fn run(cmd: MocapCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        MocapCmd::Listen(a) => listen(a),
        MocapCmd::Decode(a) => decode(a),
    }
}

fn up_axis(s: &str) -> UpAxis {
    if s == "z" { UpAxis::Z } else { UpAxis::Y }
}

/// `--natnet-version`: a version this client decodes, else a usage error (exit 2).
fn parse_version(s: &str) -> Result<NatNetVersion, String> {
    let v = NatNetVersion::parse(s).map_err(|e| e.to_string())?;
    v.layout().map_err(|e| e.to_string())?;
    Ok(v)
}

/// Lines to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
struct Out(std::io::StdoutLock<'static>);

impl Out {
    fn new() -> Self {
        Out(std::io::stdout().lock())
    }
    fn line(&mut self, s: impl std::fmt::Display) -> anyhow::Result<bool> {
        match writeln!(self.0, "{s}") {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
            Err(e) => Err(e).context("writing to stdout"),
        }
    }
}

fn ms(s: f64) -> f64 {
    (s * 1e6).round() / 1e3
}

/// The JSON object of one frame: as streamed (Motive frame) and in the world frame.
fn frame_json(
    f: &FrameOfData,
    timing: Option<&FrameTiming>,
    models: &ModelDefinitions,
    up: UpAxis,
    extra: &[(&str, Value)],
) -> Value {
    let bodies: Vec<Value> = f
        .rigid_bodies
        .iter()
        .map(|rb| {
            let mut b = json!({
                "id": rb.id,
                "name": models.rigid_body_name(rb.id),
                "pos_m": rb.pos_m,
                "quat_xyzw": rb.quat_xyzw,
                "mean_error_m": rb.mean_error_m,
                "valid": rb.tracking_valid(),
            });
            if let Ok(p) = world_pose(rb, up) {
                let q = p.q_w_flu;
                b["pos_w_m"] = json!([p.pos_w_m.x, p.pos_w_m.y, p.pos_w_m.z]);
                b["quat_w_xyzw"] = json!([q.i, q.j, q.k, q.w]);
            }
            b
        })
        .collect();
    let s = &f.suffix;
    let mut v = json!({
        "type": "frame",
        "frame": f.frame_number,
        "timestamp_s": s.timestamp_s,
        "mid_exposure_ticks": s.mid_exposure_ticks,
        "data_received_ticks": s.data_received_ticks,
        "transmit_ticks": s.transmit_ticks,
        "system_latency_ms": timing.map(|t| ms(t.system_latency_s)),
        "software_latency_ms": timing.map(|t| ms(t.software_latency_s)),
        "rigid_bodies": bodies,
    });
    for (k, x) in extra {
        v[*k] = x.clone();
    }
    v
}

fn listen_config(a: &ListenArgs) -> anyhow::Result<MocapConfig> {
    let mut c = match &a.config {
        Some(p) => Config::load(p)?.mocap,
        None => MocapConfig::default(),
    };
    if let Some(v) = a.server {
        c.server_addr = v;
    }
    if let Some(v) = a.local {
        c.local_addr = v;
    }
    if let Some(t) = &a.transport {
        c.transport = if t == "unicast" {
            MocapTransport::Unicast
        } else {
            MocapTransport::Multicast
        };
    }
    if let Some(v) = a.group {
        c.multicast_group = v;
    }
    if let Some(v) = a.data_port {
        c.data_port = v;
    }
    if let Some(v) = a.command_port {
        c.command_port = v;
    }
    if let Some(u) = &a.up_axis {
        c.up_axis = up_axis(u);
    }
    Ok(c)
}

fn listen(a: ListenArgs) -> anyhow::Result<ExitCode> {
    let cfg = listen_config(&a)?;
    let opts = ClientOptions {
        forced_version: a.natnet_version,
        ..ClientOptions::default()
    };
    let clock = Arc::new(MonotonicClock::new());
    let mut client = NatNetClient::connect(&cfg, opts, clock.clone()).with_context(|| {
        format!(
            "connecting to Motive at {}:{} ({:?})",
            cfg.server_addr, cfg.command_port, cfg.transport
        )
    })?;
    let info = client.server_info().cloned();
    let bodies: Vec<Value> = client
        .models()
        .rigid_bodies
        .iter()
        .map(|b| json!({"name": b.name, "id": b.id}))
        .collect();
    let server = json!({
        "type": "server",
        "app": info.as_ref().map(|i| i.app_name.clone()),
        "app_version": info.as_ref().map(|i| i.app_version_text()),
        "server_natnet_version": info.as_ref().map(|i| i.version().to_string()),
        "decoding_as": client.version().to_string(),
        "clock_hz": client.clock_hz(),
        "transport": format!("{:?}", cfg.transport).to_lowercase(),
        "rigid_bodies": bodies,
        "vehicle_body": cfg.vehicle_body,
        "vehicle_id": client.models().rigid_body_id(&cfg.vehicle_body),
        "arrival_stamps": client.arrival_source(),
    });
    let mut out = Out::new();
    let shown = if a.json {
        out.line(&server)?
    } else {
        out.line(server_text(&server))?
    };
    if !shown {
        return Ok(ExitCode::SUCCESS);
    }

    let start = Instant::now();
    let end = a
        .seconds
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let mut mon = StreamMonitor::default();
    let mut queue = QueueMonitor::default();
    let mut last_report = Instant::now();
    loop {
        if a.frames.is_some_and(|n| mon.frames >= n) || end.is_some_and(|e| Instant::now() >= e) {
            break;
        }
        let wait = end.map_or(Duration::from_millis(500), |e| {
            e.saturating_duration_since(Instant::now())
                .min(Duration::from_millis(500))
        });
        // What is waiting on the sockets before this read: the queue depth a reader that
        // keeps up holds at about one datagram.
        let queued = client.queued_bytes();
        let Some(r) = client.recv_frame(wait)? else {
            continue;
        };
        let models = client.models();
        mon.add(&r.frame, r.timing.as_ref(), r.rx.as_secs_f64(), |id| {
            models.rigid_body_name(id).map(str::to_string)
        });
        queue.add(
            r.rx.as_secs_f64(),
            r.queue_delay_s,
            r.capture.map(|c| r.rx.secs_since(c)),
            queued,
        );
        if a.json {
            let v = frame_json(
                &r.frame,
                r.timing.as_ref(),
                models,
                cfg.up_axis,
                &[
                    ("rx_s", json!(r.rx.as_secs_f64())),
                    ("arrival_s", json!(r.arrival.as_secs_f64())),
                    ("queue_delay_us", json!(r.queue_delay_s * 1e6)),
                    ("capture_s", json!(r.capture.map(|c| c.as_secs_f64()))),
                ],
            );
            if !out.line(v)? {
                return Ok(ExitCode::SUCCESS);
            }
        } else if last_report.elapsed() >= Duration::from_secs(1) {
            last_report = Instant::now();
            if !out.line(status_text(&mon, &queue, &client))? {
                return Ok(ExitCode::SUCCESS);
            }
        }
    }
    let summary = json!({
        "type": "summary",
        "seconds": start.elapsed().as_secs_f64(),
        "frames": mon.frames,
        "bodies": mon.bodies.values().collect::<Vec<_>>(),
        "system_latency_ms": mon.system_latency,
        "software_latency_ms": mon.software_latency,
        "queue": queue.summary(),
        "receive_buffer_bytes": client.receive_buffer_bytes(),
        "kernel_drops": client.kernel_drops(),
        "arrival_stamps": client.arrival_source(),
        "counters": client.counters(),
    });
    if a.json {
        out.line(summary)?;
    } else {
        out.line(status_text(&mon, &queue, &client))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn server_text(v: &Value) -> String {
    let s = |k: &str| {
        v[k].as_str()
            .map(str::to_string)
            .unwrap_or_else(|| "?".into())
    };
    let mut t = format!(
        "server: {} {} (NatNet {}), decoding as NatNet {}, clock {} Hz, {}",
        s("app"),
        s("app_version"),
        s("server_natnet_version"),
        s("decoding_as"),
        v["clock_hz"],
        s("transport")
    );
    if let Some(bodies) = v["rigid_bodies"].as_array() {
        t += &format!("\nrigid bodies: {}", bodies.len());
        for b in bodies {
            t += &format!("\n  {:>4}  {}", b["id"], b["name"].as_str().unwrap_or("?"));
        }
    }
    t += &format!(
        "\narrival stamps: {}",
        if v["arrival_stamps"] == "kernel" {
            "kernel (SO_TIMESTAMPNS): queue delay and age are measured from arrival"
        } else {
            "read time (no kernel stamps on this platform): a queued frame looks fresh"
        }
    );
    if v["vehicle_id"].is_null() {
        t += &format!(
            "\nwarning: vehicle body {} is not among the streamed rigid bodies",
            v["vehicle_body"]
        );
    }
    t
}

fn status_text(mon: &StreamMonitor, queue: &QueueMonitor, client: &NatNetClient) -> String {
    let c = client.counters();
    let q = queue.summary();
    let o = |x: Option<f64>, scale: f64, digits: usize| {
        x.map_or_else(|| "?".into(), |v| format!("{:.*}", digits, v * scale))
    };
    let mut t = format!(
        "frames {}  read {} fr/s  latency system {:.2} ms software {:.2} ms  dropped {}  \
         duplicates {}  out-of-order {}  rejected {}  foreign {}",
        mon.frames,
        o(q.rate_read_hz, 1.0, 1),
        mon.system_latency.mean_ms,
        mon.software_latency.mean_ms,
        c.frames_dropped,
        c.frames_duplicate,
        c.frames_out_of_order,
        c.errors(),
        c.foreign_source
    );
    t += &format!(
        "\n  queue {} B now, {} B max (buffer {})  queue delay p50 {} µs p99 {} µs max {} µs  \
         mocap age (at read) p99 {} ms  kernel drops {}  ({})",
        queue
            .queued_bytes_last
            .map_or_else(|| "?".into(), |b| b.to_string()),
        q.queued_bytes_max,
        client
            .receive_buffer_bytes()
            .map_or_else(|| "?".into(), |b| format!("{b} B")),
        o(q.queue_delay_p50_us, 1.0, 0),
        o(q.queue_delay_p99_us, 1.0, 0),
        o(q.queue_delay_max_us, 1.0, 0),
        o(q.mocap_age_p99_ms, 1.0, 2),
        client
            .kernel_drops()
            .map_or_else(|| "not counted".into(), |d| d.to_string()),
        match client.arrival_source() {
            ArrivalSource::Kernel => "arrival: kernel stamps",
            ArrivalSource::ReadTime =>
                "arrival: read time — no kernel stamps here, queue delay unknown",
        }
    );
    for b in mon.bodies.values() {
        t += &format!(
            "\n  body {:>4} {:<16} rate {:>7.2} Hz (rx {:>7.2})  valid {:>5.1} %  error {:.2} mm",
            b.id,
            b.name.as_deref().unwrap_or("?"),
            b.rate_hz.unwrap_or(0.0),
            b.rx_rate_hz.unwrap_or(0.0),
            100.0 * b.valid_frames as f64 / b.frames.max(1) as f64,
            b.mean_error_m.unwrap_or(0.0) * 1e3
        );
    }
    t
}

fn decode(a: DecodeArgs) -> anyhow::Result<ExitCode> {
    let bytes =
        std::fs::read(&a.capture).with_context(|| format!("reading {}", a.capture.display()))?;
    let (datagrams, stats) =
        udp_datagrams(&bytes).with_context(|| format!("reading {}", a.capture.display()))?;
    let d = decode_capture(&datagrams, a.natnet_version, DEFAULT_PORTS)?;
    let hz = d.server_info.as_ref().and_then(|i| i.clock_hz);
    let up = up_axis(&a.up_axis);
    let mut out = Out::new();
    for f in &d.frames {
        let timing = frame_timing(&f.frame.suffix, hz);
        if a.json {
            let v = frame_json(
                &f.frame,
                timing.as_ref(),
                &d.models,
                up,
                &[
                    ("capture_ts_s", json!(f.ts_ns as f64 * 1e-9)),
                    ("source", json!(f.source.to_string())),
                ],
            );
            if !out.line(v)? {
                break;
            }
        } else {
            let lat = timing.map_or("latency ?".into(), |t| {
                format!(
                    "latency {:.2}/{:.2} ms",
                    t.system_latency_s * 1e3,
                    t.software_latency_s * 1e3
                )
            });
            let bodies: Vec<String> = f
                .frame
                .rigid_bodies
                .iter()
                .map(|rb| {
                    format!(
                        "[{} {} pos {:.4} {:.4} {:.4} q {:.4} {:.4} {:.4} {:.4} err {:.5} {}]",
                        rb.id,
                        d.models.rigid_body_name(rb.id).unwrap_or("?"),
                        rb.pos_m[0],
                        rb.pos_m[1],
                        rb.pos_m[2],
                        rb.quat_xyzw[0],
                        rb.quat_xyzw[1],
                        rb.quat_xyzw[2],
                        rb.quat_xyzw[3],
                        rb.mean_error_m,
                        if rb.tracking_valid() { "valid" } else { "LOST" }
                    )
                })
                .collect();
            let line = format!(
                "frame {} t {:.3} s {} {}",
                f.frame.frame_number,
                f.frame.suffix.timestamp_s,
                lat,
                bodies.join(" ")
            );
            if !out.line(line)? {
                break;
            }
        }
    }
    eprintln!(
        "{}: NatNet {}{}, {} frame(s), {} other message(s), {} undecodable; {} packet(s), {} UDP",
        a.capture.display(),
        d.version,
        d.server_info
            .as_ref()
            .map(|i| format!(" from {} {}", i.app_name, i.app_version_text()))
            .unwrap_or_default(),
        d.frames.len(),
        d.counters.other_messages,
        d.counters.errors(),
        stats.packets,
        stats.udp_datagrams
    );
    Ok(ExitCode::SUCCESS)
}
