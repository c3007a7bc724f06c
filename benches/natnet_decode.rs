//! NatNet frame decode: one rigid body per frame. Target ≤ 1 µs median.
//!
//! * `real_3.0`: the real Motive 2.1 packet (one body, 5 unlabeled and 6 labeled markers),
//!   read from `../shared/testdata/natnet/` when present;
//! * `emulated_4.1`: a one-body frame with four labeled markers as the emulated Motive sends it.
//!
//! Each iteration splits the header and decodes into a reused `FrameOfData`, as the client
//! does (no allocation once warm).

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use osprey::io::natnet::{FrameOfData, NatNetVersion, message};

#[path = "common/natnet_frame.rs"]
mod natnet_frame;
use natnet_frame::one_body_41;

fn bench(c: &mut Criterion) {
    let dir = std::env::var_os("OSPREY_TESTDATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/testdata"));
    let mut cases = vec![("emulated_4.1", one_body_41(162734), NatNetVersion::V4_1)];
    match std::fs::read(dir.join("natnet/mocapframe_packet_v3.bin")) {
        Ok(p) => cases.insert(0, ("real_3.0", p, NatNetVersion::V3_0)),
        Err(_) => eprintln!("SKIPPED: ../shared/testdata not found (real_3.0 case)"),
    }
    let mut g = c.benchmark_group("natnet_decode_one_body");
    for (name, datagram, version) in cases {
        let layout = version.layout().expect("supported");
        let mut frame = FrameOfData::default();
        g.bench_function(name, |b| {
            b.iter(|| {
                let (_, payload) = message::split(black_box(&datagram)).expect("valid");
                frame.decode_into(payload, layout).expect("valid");
                black_box(&frame);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
