//! `osprey live watch [ADDR:PORT]`: a Foxglove WebSocket client on the command line — connect
//! to a `--live` server (Osprey's or any Foxglove one), subscribe to every channel and print
//! each channel's message rate once a second, then the totals when the server closes (or
//! after `--seconds`). What a lab engineer runs over SSH on the vehicle to see that the
//! stream is up and at rate, before opening Foxglove on a laptop.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Args;
use serde_json::Value;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;

use super::EXIT_RUNTIME;

#[derive(Debug, Args)]
pub struct WatchArgs {
    /// The server (default: `--live`'s default, 127.0.0.1:8765).
    #[arg(default_value = "127.0.0.1:8765")]
    pub addr: SocketAddr,
    /// Stop after this many seconds (default: when the server closes).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// Print only the totals at the end.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Default)]
struct Channel {
    topic: String,
    total: u64,
    this_second: u64,
}

pub fn watch(args: WatchArgs) -> anyhow::Result<ExitCode> {
    let mut req = format!("ws://{}", args.addr).into_client_request()?;
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static("foxglove.sdk.v1"),
    );
    let (mut ws, _) = match tungstenite::connect(req) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: cannot connect to ws://{}: {e}", args.addr);
            return Ok(ExitCode::from(EXIT_RUNTIME));
        }
    };
    // A read timeout, so the rate line comes every second even when nothing arrives.
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_ref() {
        let _ = s.set_read_timeout(Some(Duration::from_millis(200)));
    }
    eprintln!("watching ws://{} (Ctrl-C to stop)", args.addr);
    let started = Instant::now();
    let mut channels: BTreeMap<u64, Channel> = BTreeMap::new();
    let mut last_print = Instant::now();
    let mut bad = 0u64;
    let closed = loop {
        if args
            .seconds
            .is_some_and(|s| started.elapsed().as_secs_f64() >= s)
        {
            break false;
        }
        match ws.read() {
            Ok(Message::Text(t)) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                if v["op"] == "advertise" {
                    let mut subs = Vec::new();
                    for c in v["channels"].as_array().into_iter().flatten() {
                        let (Some(id), Some(topic)) = (c["id"].as_u64(), c["topic"].as_str())
                        else {
                            continue;
                        };
                        if let std::collections::btree_map::Entry::Vacant(e) = channels.entry(id) {
                            e.insert(Channel {
                                topic: topic.to_string(),
                                ..Channel::default()
                            });
                            subs.push(serde_json::json!({"id": id, "channelId": id}));
                        }
                    }
                    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    ws.send(Message::text(msg.to_string()))?;
                }
            }
            Ok(Message::Binary(b)) => {
                // op 0x01: subscription id u32 (ours are the channel ids), log time u64, data.
                let sub = b
                    .get(1..5)
                    .and_then(|s| <[u8; 4]>::try_from(s).ok())
                    .map(u32::from_le_bytes);
                match (b.first(), sub.and_then(|s| channels.get_mut(&u64::from(s)))) {
                    (Some(0x01), Some(c)) => {
                        c.total += 1;
                        c.this_second += 1;
                    }
                    _ => bad += 1,
                }
            }
            Ok(Message::Close(_)) => break true,
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break true,
        }
        if last_print.elapsed() >= Duration::from_secs(1) {
            let dt = last_print.elapsed().as_secs_f64();
            last_print = Instant::now();
            if !args.quiet {
                let line: Vec<String> = channels
                    .values()
                    .filter(|c| c.this_second > 0)
                    .map(|c| format!("{} {:.0}/s", c.topic, c.this_second as f64 / dt))
                    .collect();
                println!(
                    "{:>6.1} s  {}",
                    started.elapsed().as_secs_f64(),
                    if line.is_empty() {
                        "(nothing)".into()
                    } else {
                        line.join("  ")
                    }
                );
            }
            for c in channels.values_mut() {
                c.this_second = 0;
            }
        }
    };
    let secs = started.elapsed().as_secs_f64();
    println!(
        "{} after {secs:.1} s: {} channels",
        if closed { "server closed" } else { "stopped" },
        channels.len()
    );
    for c in channels.values() {
        println!(
            "  {:<20} {:>8} messages  {:>7.1}/s",
            c.topic,
            c.total,
            c.total as f64 / secs.max(1e-9)
        );
    }
    if bad > 0 {
        println!("  {bad} binary messages not understood");
    }
    Ok(ExitCode::SUCCESS)
}
