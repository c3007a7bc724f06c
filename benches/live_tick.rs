//! The control tick with `--live` and a client connected, against the same flight without.
//!
//! Flies the wire SITL's `paper-lemniscate` (70 s, lockstep: the companion's real runtime,
//! sockets and threads) in pairs — without `--live`, then with it and a Foxglove-protocol
//! client subscribed to every channel (and reading them all) — and prints, per flight, the
//! tick's compute time (p50 / p99 / max, µs, as `runtime::run` measures it) and the deadline
//! misses (a setpoint written more than one period after its frame was read), then the
//! median over the pairs of each. The target (issue [live]): no deadline miss with `--live`,
//! and its p99 within 5 µs of the flight without.
//!
//! Not criterion: one sample is a 70 s flight, and what matters is the tail of thousands of
//! ticks inside it. `LIVE_BENCH_PAIRS` (default 3) sets the number of pairs.
//!
//! `cargo bench --bench live_tick`

use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpListener};
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey::log::live::LiveOptions;
use osprey_sitl::fast::scenario::Scenario;
use osprey_sitl::wire::{self, WireOptions};
use serde_json::Value;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;

struct Row {
    p50: f64,
    p99: f64,
    max: f64,
    misses: usize,
    ticks: usize,
    received: u64,
}

fn pct(xs: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (v.len() - 1) as f64).round() as usize;
    v[i.min(v.len() - 1)]
}

/// Connect (retrying while the flight sets up), subscribe to everything, read until the
/// server closes; returns the messages received.
fn client(addr: SocketAddr) -> u64 {
    let t0 = Instant::now();
    let mut ws = loop {
        let mut req = format!("ws://{addr}").into_client_request().unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static("foxglove.sdk.v1"),
        );
        match tungstenite::connect(req) {
            Ok((ws, _)) => break ws,
            Err(_) if t0.elapsed() < Duration::from_secs(60) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("cannot connect to {addr}: {e}"),
        }
    };
    let mut ids: BTreeMap<u64, ()> = BTreeMap::new();
    let mut n = 0u64;
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                if v["op"] == "advertise" {
                    let mut subs = Vec::new();
                    for c in v["channels"].as_array().into_iter().flatten() {
                        if let Some(id) = c["id"].as_u64()
                            && ids.insert(id, ()).is_none()
                        {
                            subs.push(serde_json::json!({"id": id, "channelId": id}));
                        }
                    }
                    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    let _ = ws.send(Message::text(msg.to_string()));
                }
            }
            Ok(Message::Binary(_)) => n += 1,
            Ok(Message::Close(_)) | Err(_) => return n,
            Ok(_) => {}
        }
    }
}

fn fly(live: bool) -> Row {
    let scenario = Scenario::load("paper-lemniscate").unwrap();
    let dir = std::env::temp_dir().join(format!("osprey-live-bench-{}", std::process::id()));
    let mut opts = WireOptions {
        log_dir: dir.clone(),
        ..WireOptions::default()
    };
    let mut watcher = None;
    if live {
        // A free port, so the client knows where to go before the flight prints it.
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap()
            .port();
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let mut o = LiveOptions::new(addr);
        o.wait_for_client = Some(Duration::from_secs(60));
        opts.live = Some(o);
        watcher = Some(std::thread::spawn(move || client(addr)));
    }
    let f = wire::run(&scenario, &Config::default(), &opts).unwrap();
    let received = watcher.map_or(0, |w| w.join().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
    let r = &f.report;
    let period_us = 1e6 / 120.0;
    let l = r.log.as_ref().and_then(|l| l.live.as_ref());
    if let Some(l) = l {
        assert_eq!(l.dropped, 0, "the live queue dropped messages");
        assert_eq!(l.waited_for_client, Some(true), "no client subscribed");
    }
    Row {
        p50: pct(&r.compute_us, 50.0),
        p99: pct(&r.compute_us, 99.0),
        max: pct(&r.compute_us, 100.0),
        misses: r.latency_us.iter().filter(|l| **l > period_us).count(),
        ticks: r.compute_us.len(),
        received,
    }
}

fn main() {
    let pairs: usize = std::env::var("LIVE_BENCH_PAIRS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let mut rows: Vec<(Row, Row)> = Vec::new();
    println!("tick compute time, µs (paper-lemniscate, wire lockstep, 70 s)");
    println!(
        "{:<6} {:<7} {:>7} {:>7} {:>8} {:>7} {:>7} {:>9}",
        "pair", "live", "p50", "p99", "max", "misses", "ticks", "received"
    );
    for k in 0..pairs {
        let off = fly(false);
        let on = fly(true);
        for (name, r) in [("off", &off), ("client", &on)] {
            println!(
                "{:<6} {:<7} {:>7.1} {:>7.1} {:>8.1} {:>7} {:>7} {:>9}",
                k + 1,
                name,
                r.p50,
                r.p99,
                r.max,
                r.misses,
                r.ticks,
                r.received
            );
        }
        rows.push((off, on));
    }
    let med = |f: &dyn Fn(&(Row, Row)) -> f64| {
        let v: Vec<f64> = rows.iter().map(f).collect();
        pct(&v, 50.0)
    };
    let p99_off = med(&|r| r.0.p99);
    let p99_on = med(&|r| r.1.p99);
    let misses_on: usize = rows.iter().map(|r| r.1.misses).sum();
    println!(
        "median p99: {p99_off:.1} µs without --live, {p99_on:.1} µs with a client \
         (difference {:+.1} µs; target within 5 µs); deadline misses with --live: {misses_on} \
         (target 0)",
        p99_on - p99_off
    );
}
