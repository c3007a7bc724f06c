//! Writes the seed corpora into `fuzz/corpus/<target>/` (gitignored): the real NatNet
//! captures in `../shared/testdata` (every datagram of `traffic.pcapng` and the SDK's packet
//! files, each under every protocol version), MAVLink frames from the project's own encoder
//! (plain, signed with the fuzz key, MAVLink 1 from the `mavlink` crate), the e-manual's
//! Dynamixel status packets, the shipped config files, and a flight log from the writer.
//!
//! Usage: `OSPREY_FUZZ_ROOT=<repo root> OSPREY_FUZZ_CORPUS=<dir> seeds -runs=0`. It is built
//! with the targets' coverage flags, so it links libFuzzer like them and does its work in
//! libFuzzer's init hook (a plain `main` would not link against the instrumented library).
#![no_main]

use std::path::{Path, PathBuf};

use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavMessage;
use osprey::io::dynamixel::status;
use osprey::io::mavlink::frame::{FrameEncoder, MAX_FRAME_LEN};
use osprey::io::mavlink::signing::{Signer, SigningKey};

fn put(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).expect("corpus dir");
    std::fs::write(dir.join(name), bytes).expect("seed file");
}

fn natnet(root: &Path, out: &Path) -> usize {
    let data = root.join("../shared/testdata/natnet");
    let mut datagrams: Vec<(String, Vec<u8>)> = Vec::new();
    if let Ok(cap) = std::fs::read(data.join("traffic.pcapng")) {
        match osprey::io::pcapng::udp_datagrams(&cap) {
            Ok((udp, _)) => {
                for (i, d) in udp.into_iter().enumerate() {
                    datagrams.push((format!("pcap-{i:04}"), d.payload));
                }
            }
            Err(e) => eprintln!("seeds: traffic.pcapng: {e}"),
        }
    }
    if let Ok(dir) = std::fs::read_dir(&data) {
        for e in dir.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "bin")
                && let Ok(b) = std::fs::read(&p)
            {
                let stem = p
                    .file_stem()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned();
                datagrams.push((stem, b));
            }
        }
    }
    if datagrams.is_empty() {
        eprintln!(
            "seeds: natnet: {} absent, skipped (empty corpus)",
            data.display()
        );
    }
    // Every datagram under the capture's own version (4.1: selector 3) and, for the frames,
    // under the others too (different layouts over the same bytes).
    let mut n = 0;
    for (name, d) in &datagrams {
        for v in 0u8..4 {
            let mut seed = vec![v];
            seed.extend_from_slice(d);
            put(out, &format!("{name}-v{v}"), &seed);
            n += 1;
        }
    }
    n
}

fn mavlink(out: &Path) -> usize {
    // Messages the companion meets: heartbeat, acks, params, text, attitude, position, sys
    // status, timesync, and the setpoints the router filters.
    let ids = [
        0u32, 1, 22, 30, 31, 32, 33, 76, 77, 82, 84, 86, 102, 111, 253, 331, 11, 69, 70,
    ];
    let msgs: Vec<MavMessage> = ids
        .iter()
        .filter_map(|&id| MavMessage::default_message_from_id(id))
        .collect();
    let mut plain = FrameEncoder::new(1, 1, None);
    let mut signed = FrameEncoder::new(
        1,
        1,
        Some(Signer::new(SigningKey::from_bytes([0x42; 32]), 0)),
    );
    let mut buf = [0u8; MAX_FRAME_LEN];
    let mut n = 0;
    let mut all_plain = Vec::new();
    let mut all_signed = Vec::new();
    for m in &msgs {
        let id = m.message_id();
        let len = plain.encode(m, &mut buf);
        put(
            out,
            &format!("v2-{id}"),
            &[&[0u8][..], &buf[..len]].concat(),
        );
        all_plain.extend_from_slice(&buf[..len]);
        let len = signed.encode(m, &mut buf);
        // Signing verifier on (4), required (2), as a datagram and as a stream (1).
        put(
            out,
            &format!("v2s-{id}"),
            &[&[6u8][..], &buf[..len]].concat(),
        );
        put(
            out,
            &format!("v2s-stream-{id}"),
            &[&[7u8 | (5 << 3)][..], &buf[..len]].concat(),
        );
        all_signed.extend_from_slice(&buf[..len]);
        all_signed.extend_from_slice(b"DGRM");
        let mut v1 = Vec::new();
        let header = mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        };
        if mavlink::write_v1_msg(&mut v1, header, m).is_ok() {
            put(
                out,
                &format!("v1-{id}"),
                &[&[1u8 | (16 << 3)][..], &v1[..]].concat(),
            );
            n += 1;
        }
        n += 3;
    }
    put(
        out,
        "v2-all-stream",
        &[&[1u8 | (30 << 3)][..], &all_plain[..]].concat(),
    );
    put(
        out,
        "v2s-all-datagrams",
        &[&[6u8][..], &all_signed[..]].concat(),
    );
    n + 2
}

fn dynamixel(out: &Path) -> usize {
    let packets: Vec<Vec<u8>> = vec![
        status::encode(1, 0, &[0xE8, 0x03, 0x26]), // ping: XH430 (1000)
        status::encode(1, 0, &[0xA6, 0x00, 0x00, 0x00]), // Present Position
        status::encode(2, 0x80, &[0x1F, 0x08, 0x00, 0x00]), // alert bit
        status::encode(1, 0x07, &[]),              // access error
        status::encode(1, 0, &[5, 0, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD, 0x07, 0, 0]), // stuffed
        status::encode(1, 0, &[]),                 // write ack
    ];
    let mut n = 0;
    for (i, p) in packets.iter().enumerate() {
        put(out, &format!("status-{i}"), &[&[63u8][..], &p[..]].concat());
        n += 1;
    }
    // A sync read's two replies in one read, behind line noise, read in 3-byte pieces.
    let both = [&[0x00u8, 0xFF, 0x12][..], &packets[1], &packets[2]].concat();
    put(out, "sync-read-noisy", &[&[2u8][..], &both[..]].concat());
    n + 1
}

fn config(root: &Path, out: &Path) -> usize {
    let mut n = 0;
    for dir in ["hw", "sitl/scenarios"] {
        if let Ok(entries) = std::fs::read_dir(root.join(dir)) {
            for e in entries.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "toml")
                    && let Ok(b) = std::fs::read(&p)
                {
                    let name = p
                        .file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned();
                    put(out, &name, &b);
                    n += 1;
                }
            }
        }
    }
    if let Ok(s) = osprey::config::Config::default().to_toml_string() {
        put(out, "default.toml", s.as_bytes());
        n += 1;
    }
    n
}

fn mcap(out: &Path) -> usize {
    use osprey::log::{ClockEpoch, FlightLog, LogMetadata, LogOptions, Tick};
    use osprey::time::Stamp;
    let tmp = std::env::temp_dir().join(format!("osprey-fuzz-seed-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let meta = match LogMetadata::new(
        "fuzz-seed",
        "fast",
        &osprey::config::Config::default(),
        None,
    ) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("seeds: mcap: {e}");
            return 0;
        }
    };
    let epoch = ClockEpoch {
        stamp: Stamp { ns: 0 },
        unix_ns: 1_700_000_000_000_000_000,
    };
    // Small chunks, so the seed has several (and a cut one when truncated below).
    let opts = LogOptions {
        chunk_size_bytes: 4096,
        sync_on_flush: false,
        ..LogOptions::default()
    };
    let log = match FlightLog::create(&tmp, &meta, epoch, &opts) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("seeds: mcap: {e}");
            return 0;
        }
    };
    let tx = log.sender();
    for seq in 0..12u64 {
        let _ = tx.tick(&Tick::example(
            seq,
            Stamp::from_secs_f64(seq as f64 / 120.0),
        ));
    }
    if let Err(e) = log.finish() {
        eprintln!("seeds: mcap: {e}");
        return 0;
    }
    let Ok(bytes) = std::fs::read(&tmp) else {
        return 0;
    };
    let _ = std::fs::remove_file(&tmp);
    put(out, "flight.mcap", &bytes);
    put(out, "flight-cut.mcap", &bytes[..bytes.len() * 2 / 3]);
    2
}

fn write_all() {
    let var = |k: &str, d: &str| PathBuf::from(std::env::var_os(k).unwrap_or_else(|| d.into()));
    let root = var("OSPREY_FUZZ_ROOT", "..");
    let corpus = var("OSPREY_FUZZ_CORPUS", "corpus");
    let counts = [
        ("natnet", natnet(&root, &corpus.join("natnet"))),
        ("mavlink", mavlink(&corpus.join("mavlink"))),
        (
            "dynamixel_status",
            dynamixel(&corpus.join("dynamixel_status")),
        ),
        ("config_toml", config(&root, &corpus.join("config_toml"))),
        ("mcap_reader", mcap(&corpus.join("mcap_reader"))),
    ];
    for (target, n) in counts {
        println!("seeds: {target}: {n} files");
    }
}

libfuzzer_sys::fuzz_target!(init: write_all(), |_data: &[u8]| {});
