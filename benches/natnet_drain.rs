//! Draining the NatNet sockets to the newest frame (`NatNetClient::drain`, the flight loop's
//! read): 100 one-body frames queued on the client's socket over loopback, then one drain
//! reads every datagram (batches of up to 16 per `recvmmsg`), keeps the newest and decodes
//! it. Target ≤ 2 µs per datagram.
//!
//! * `100_new_frames`: 100 successive frames (99 superseded, one decoded);
//! * `100_duplicates`: the same 50 frames twice, as a multicast client of Motive sees them
//!   (50 new, 50 duplicates dropped by their number).
//!
//! The timed part is the drain alone; sending the batch is not timed (`iter_custom`). The
//! figure is per batch: divide by 100 for the cost per datagram.

use std::hint::black_box;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use osprey::config::{MocapConfig, MocapTransport};
use osprey::io::natnet::{ClientOptions, NatNetClient};
use osprey::time::MonotonicClock;

#[path = "common/natnet_frame.rs"]
mod natnet_frame;
use natnet_frame::one_body_41 as frame;

/// A unicast client whose server never answers (the version is given), and the socket
/// that plays Motive's data sender.
fn client() -> (NatNetClient, UdpSocket, SocketAddr) {
    let cfg = MocapConfig {
        server_addr: Ipv4Addr::LOCALHOST,
        local_addr: Ipv4Addr::LOCALHOST,
        transport: MocapTransport::Unicast,
        // Nobody listens there: the handshake times out and the given version is used.
        command_port: 9,
        natnet_version: Some("4.1".into()),
        ..MocapConfig::default()
    };
    let opts = ClientOptions {
        reply_timeout: Duration::from_millis(20),
        keepalive_period: Duration::from_secs(3600),
        ..ClientOptions::default()
    };
    let c = NatNetClient::connect(&cfg, opts, Arc::new(MonotonicClock::new())).expect("client");
    let to = c.command_local_addr().expect("bound");
    let tx = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).expect("sender");
    (c, tx, to)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("natnet_drain_100");
    for (name, dup) in [("100_new_frames", false), ("100_duplicates", true)] {
        let (mut client, tx, to) = client();
        let mut next = 0i32;
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let batch: Vec<Vec<u8>> = if dup {
                        (0..50)
                            .flat_map(|i| {
                                let f = frame(next + i);
                                [f.clone(), f]
                            })
                            .collect()
                    } else {
                        (0..100).map(|i| frame(next + i)).collect()
                    };
                    next += if dup { 50 } else { 100 };
                    for d in &batch {
                        tx.send_to(d, to).expect("send");
                    }
                    let t = Instant::now();
                    let newest = client.drain().expect("drain");
                    total += t.elapsed();
                    assert_eq!(client.last_drain().datagrams, 100, "all 100 queued");
                    black_box(newest.expect("a frame"));
                }
                total
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
