//! Property tests (stable Rust, in the normal suite) of the parsers that take outside bytes
//! and have no property test elsewhere: Dynamixel status packets, the config file, the
//! flight-log reader, MAVLink signing and the GCS route's filter. The same parsers are fuzzed
//! with libFuzzer in `fuzz/` (docs/src/development.md, "Fuzzing"); NatNet's properties are in
//! `natnet_robustness.rs`, MAVLink framing's exact counts in `mavlink_bad_input.rs`.

use std::path::Path;
use std::sync::OnceLock;

use mavlink::dialects::ardupilotmega::{COMMAND_LONG_DATA, MavCmd, MavMessage};
use osprey::config::reference::{Allowed, FIELDS, default_keys};
use osprey::config::{AutopilotProfile, Config, ConfigError};
use osprey::io::dynamixel::status::{self, Scan};
use osprey::io::mavlink::Endpoint;
use osprey::io::mavlink::router::{GcsOptions, Verdict, verdict};
use osprey::io::mavlink::signing::{SIGNATURE_LEN, SignatureCheck, Signer, SigningKey, Verifier};
use osprey::log::reader::{Completeness, read_bytes};
use osprey::log::{ClockEpoch, FlightLog, LogMetadata, LogOptions, Tick};
use osprey::time::Stamp;
use proptest::prelude::*;

// ---------------------------------------------------------------- Dynamixel status packets

/// Run the link's receive loop over `bytes` delivered in reads of `read_len`; every packet
/// and refusal it yields.
fn scan_all(bytes: &[u8], read_len: usize) -> (Vec<status::StatusPacket>, usize) {
    let mut rx = Vec::new();
    let (mut packets, mut refused) = (Vec::new(), 0);
    for chunk in bytes.chunks(read_len.max(1)) {
        rx.extend_from_slice(chunk);
        loop {
            match status::scan(&rx) {
                Scan::Packet { packet, consumed } => {
                    assert!(consumed > 0 && consumed <= rx.len());
                    rx.drain(..consumed);
                    packets.push(packet);
                }
                Scan::Refused { consumed, .. } => {
                    assert!(consumed > 0 && consumed <= rx.len());
                    rx.drain(..consumed);
                    refused += 1;
                }
                Scan::NeedMore { discard } => {
                    assert!(discard <= rx.len());
                    rx.drain(..discard);
                    break;
                }
            }
        }
    }
    (packets, refused)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Any status packet a servo can send (any id, error byte and parameters, stuffing
    /// included), behind noise that holds no 0xFF, read in any pieces, parses back exactly.
    #[test]
    fn given_any_status_packet_behind_noise_when_read_in_pieces_then_it_parses_back(
        id in any::<u8>(),
        error in any::<u8>(),
        params in prop::collection::vec(prop::sample::select(vec![0x00u8, 0xFD, 0xFF, 0x55, 0x12]), 0..40),
        noise in prop::collection::vec(0u8..0xFF, 0..20),
        read_len in 1usize..32,
    ) {
        let p = status::encode(id, error, &params);
        let bytes = [&noise[..], &p[..], &p[..]].concat();
        let (packets, refused) = scan_all(&bytes, read_len);
        prop_assert_eq!(refused, 0);
        prop_assert_eq!(packets.len(), 2);
        for got in packets {
            prop_assert_eq!((got.id, got.error), (id, error));
            prop_assert_eq!(&got.params, &params);
        }
    }

    /// A corrupted byte anywhere after the header is a typed refusal or a different valid
    /// packet, never a panic; and the packet after it is still found.
    #[test]
    fn given_a_corrupted_packet_then_the_next_one_is_still_found(
        params in prop::collection::vec(any::<u8>(), 0..20),
        at in any::<prop::sample::Index>(),
        xor in 1u8..=255,
    ) {
        let mut bad = status::encode(1, 0, &params);
        let i = 4 + at.index(bad.len() - 4);
        bad[i] ^= xor;
        // A LENGTH made longer swallows what follows until the link's deadline: the link
        // then times out and starts afresh with its next instruction (not this property).
        let longer = u16::from_le_bytes([bad[5], bad[6]]) > u16::from_le_bytes([status::encode(1, 0, &params)[5], status::encode(1, 0, &params)[6]]);
        prop_assume!(!longer);
        let good = status::encode(2, 0, &[0xAA, 0xBB]);
        let (packets, _) = scan_all(&[&bad[..], &good[..]].concat(), 7);
        prop_assert!(packets.iter().any(|p| p.id == 2 && p.params == [0xAA, 0xBB]), "{packets:?}");
    }

    /// Arbitrary bytes with plenty of headers in them: the scanner always makes progress.
    #[test]
    fn given_arbitrary_bytes_then_the_scanner_is_total(
        bytes in prop::collection::vec(prop::sample::select(vec![0x00u8, 0x01, 0x02, 0x04, 0x55, 0xFD, 0xFF]), 0..300),
        read_len in 1usize..64,
    ) {
        let _ = scan_all(&bytes, read_len);
    }
}

// ---------------------------------------------------------------- the config file

/// `[a.b]\nc = v` for the dotted key `a.b.c`.
fn toml_with(key: &str, value: &str) -> String {
    let (table, leaf) = key.rsplit_once('.').unwrap_or(("", key));
    if table.is_empty() {
        format!("{leaf} = {value}\n")
    } else {
        format!("[{table}]\n{leaf} = {value}\n")
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Every documented numeric range is enforced: a value outside it, written where the
    /// default config has a number, is refused with the key named.
    #[test]
    fn given_any_ranged_key_when_the_value_is_outside_then_the_error_names_the_key(
        which in any::<prop::sample::Index>(),
        above in any::<bool>(),
        by in 0.001f64..1e6,
    ) {
        let defaults = default_keys();
        let ranged: Vec<_> = FIELDS
            .iter()
            .filter_map(|f| {
                let (lo, hi) = match f.allowed {
                    Allowed::Range(lo, hi) | Allowed::AboveTo(lo, hi) => (lo, hi),
                    _ => return None,
                };
                let (_, v) = defaults.iter().find(|(k, _)| k == f.key)?;
                let int = v.parse::<i64>().is_ok();
                let float = !int && v.parse::<f64>().is_ok();
                (int || float).then_some((f.key, lo, hi, int))
            })
            .collect();
        prop_assume!(!ranged.is_empty());
        let (key, lo, hi, int) = ranged[which.index(ranged.len())];
        let x = if above { hi + by } else { lo - by };
        let text = if int {
            toml_with(key, &format!("{}", if above { x.ceil() } else { x.floor() } as i64))
        } else {
            toml_with(key, &format!("{x:?}"))
        };
        let leaf = key.rsplit('.').next().unwrap_or(key);
        match Config::from_toml_str(&text, Path::new("prop.toml")) {
            Ok(_) => prop_assert!(false, "{text} was accepted"),
            Err(ConfigError::Invalid { violations, .. }) => {
                // Named, with the line it is on.
                prop_assert!(violations.iter().any(|v| v.key == key && v.line.is_some()), "{text}: {violations:?}");
            }
            // Integers beyond the Rust type (u8 300): serde's own error, which names the key.
            Err(e) => prop_assert!(e.to_string().contains(leaf), "{text}: {e}"),
        }
    }

    /// Arbitrary text built from TOML's own tokens and real key names: a typed error or a
    /// config that writes out and reads back equal, never a panic.
    #[test]
    fn given_tomlish_text_then_load_is_total_and_round_trips(
        parts in prop::collection::vec(
            prop_oneof![
                prop::sample::select(default_keys().into_iter().map(|(k, _)| k).collect::<Vec<_>>()).prop_map(|k| toml_with(&k, "1")),
                prop::sample::select(vec!["[vehicle]\n", "[autopilot]\n", "x = ", "= ", "\"", "[", "]", "nan", "inf", "-1e999", "true", "1.5", "\n", "#", "'''"]).prop_map(str::to_string),
            ],
            0..12,
        ),
    ) {
        let text = parts.concat();
        if let Ok(cfg) = Config::from_toml_str(&text, Path::new("prop.toml")) {
            let out = cfg.to_toml_string().unwrap();
            let back = Config::from_toml_str(&out, Path::new("out.toml")).unwrap();
            prop_assert_eq!(back, cfg);
        }
    }
}

// ---------------------------------------------------------------- the flight-log reader

/// A real flight log from the writer: 60 ticks in small chunks.
fn real_log() -> &'static [u8] {
    static LOG: OnceLock<Vec<u8>> = OnceLock::new();
    LOG.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("parser_props");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("log-{}.mcap", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let meta = LogMetadata::new("props", "fast", &Config::default(), None).unwrap();
        let epoch = ClockEpoch {
            stamp: Stamp { ns: 0 },
            unix_ns: 1_700_000_000_000_000_000,
        };
        let opts = LogOptions {
            chunk_size_bytes: 8192,
            sync_on_flush: false,
            queue_len: 200,
            ..LogOptions::default()
        };
        let log = FlightLog::create(&path, &meta, epoch, &opts).unwrap();
        let tx = log.sender();
        for seq in 0..60u64 {
            tx.tick(&Tick::example(
                seq,
                Stamp::from_secs_f64(seq as f64 / 120.0),
            ))
            .unwrap();
        }
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        bytes
    })
}

fn ticks_read(bytes: &[u8]) -> Option<usize> {
    read_bytes(bytes, Path::new("prop.mcap"))
        .ok()
        .map(|d| d.count("/timing") as usize)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// A log cut anywhere reads as far as it goes: never more than a longer cut, never a
    /// panic, and reported as cut short unless the cut kept the whole file.
    #[test]
    fn given_a_log_cut_anywhere_then_what_is_read_grows_with_the_cut(a in 0.0f64..1.0, b in 0.0f64..1.0) {
        let log = real_log();
        let (short, long) = ((a.min(b) * log.len() as f64) as usize, (a.max(b) * log.len() as f64) as usize);
        let n_short = ticks_read(&log[..short]).unwrap_or(0);
        let n_long = ticks_read(&log[..long]).unwrap_or(0);
        prop_assert!(n_short <= n_long && n_long <= 60, "{short}: {n_short}, {long}: {n_long}");
        // A cut through the data (not just the summary at the end) is never called complete.
        if let Ok(d) = read_bytes(&log[..short], Path::new("prop.mcap"))
            && short < log.len() / 2
        {
            prop_assert!(matches!(d.completeness(), Completeness::Truncated { .. }), "{}", d.describe());
        }
    }

    /// Corrupted bytes anywhere in a real log: a typed error or a (partial) log, never a
    /// panic, and never more ticks than were written.
    #[test]
    fn given_a_corrupted_log_then_reading_is_total(
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
    ) {
        let mut log = real_log().to_vec();
        for (at, b) in flips {
            let i = at.index(log.len());
            log[i] = b;
        }
        match read_bytes(&log, Path::new("prop.mcap")) {
            Ok(d) => prop_assert!(d.count("/timing") <= 60),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}

#[test]
fn the_whole_log_reads_complete() {
    let d = read_bytes(real_log(), Path::new("prop.mcap")).unwrap();
    assert!(d.is_complete(), "{}", d.describe());
    assert_eq!(d.count("/timing"), 60);
}

// ---------------------------------------------------------------- MAVLink signing

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Frames signed in order verify; any changed byte of the signed part or the signature
    /// is refused; any earlier frame sent again is a replay.
    #[test]
    fn given_signed_frames_then_tampering_and_replay_are_refused(
        key in any::<[u8; 32]>(),
        frames in prop::collection::vec(prop::collection::vec(any::<u8>(), 12..60), 1..8),
        at in any::<prop::sample::Index>(),
        xor in 1u8..=255,
        again in any::<prop::sample::Index>(),
    ) {
        let mut signer = Signer::new(SigningKey::from_bytes(key), 3);
        let mut ver = Verifier::new(SigningKey::from_bytes(key));
        let mut sent = Vec::new();
        for f in &frames {
            let mut t = [0u8; SIGNATURE_LEN];
            signer.sign(f, &mut t);
            // Tampered copy first (a forger has not advanced the stream).
            let mut whole = [&f[..], &t[..]].concat();
            let i = at.index(whole.len());
            // Byte 0 of the trailer is the link id: another link is another stream, whose
            // signature then no longer matches either.
            whole[i] ^= xor;
            let (body, trailer) = whole.split_at(f.len());
            let trailer: [u8; SIGNATURE_LEN] = trailer.try_into().unwrap();
            prop_assert_ne!(ver.check(body, &trailer, 1, 1), SignatureCheck::Ok);
            prop_assert_eq!(ver.check(f, &t, 1, 1), SignatureCheck::Ok);
            sent.push((f.clone(), t));
        }
        let (f, t) = &sent[again.index(sent.len())];
        prop_assert_eq!(ver.check(f, t, 1, 1), SignatureCheck::Replayed);
    }
}

// ---------------------------------------------------------------- the GCS route's filter

fn long(cmd: MavCmd, p1: f32, p2: f32, p3: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: cmd,
        param1: p1,
        param2: p2,
        param3: p3,
        ..COMMAND_LONG_DATA::DEFAULT
    })
}

fn gcs(profile: AutopilotProfile, allow_commands: bool) -> GcsOptions {
    GcsOptions {
        allow_commands,
        ..GcsOptions::new(
            Endpoint::UdpOut {
                peer: "127.0.0.1:14550".parse().unwrap(),
            },
            profile,
        )
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Whatever the parameters: disarm and every non-external mode always pass; arming and
    /// the external mode pass only when allowed; allowing commands never blocks one.
    #[test]
    fn given_any_command_then_take_over_passes_and_starting_a_flight_needs_permission(
        px4 in any::<bool>(),
        p1 in prop_oneof![Just(0.0f32), Just(1.0f32), any::<f32>()],
        main in 0u8..12,
        sub in 0u8..10,
        ap_mode in 0u32..30,
    ) {
        let profile = if px4 { AutopilotProfile::Px4 } else { AutopilotProfile::Ardupilot };
        let (deny, allow) = (gcs(profile, false), gcs(profile, true));
        let (p2, p3, external) = if px4 {
            (f32::from(main), f32::from(sub), main == 6)
        } else {
            (ap_mode as f32, 0.0, ap_mode == 20)
        };
        let mode = long(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, p2, p3);
        prop_assert_eq!(verdict(&deny, &mode) == Verdict::BlockCommand, external);
        let disarm = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, p2, p3);
        prop_assert_eq!(verdict(&deny, &disarm), Verdict::Forward);
        let arm = long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, p1, p2, p3);
        prop_assert_eq!(verdict(&deny, &arm) == Verdict::BlockCommand, p1 > 0.5);
        for m in [mode, disarm, arm, long(MavCmd::MAV_CMD_NAV_TAKEOFF, p1, p2, p3)] {
            prop_assert_eq!(verdict(&allow, &m), Verdict::Forward);
        }
    }
}

#[test]
fn given_a_chunk_declaring_an_absurd_size_then_the_log_reads_up_to_it_instead_of_aborting() {
    // Regression: a corrupt chunk header made the mcap crate reserve its declared size
    // (8·10¹⁸ bytes here) and the failed allocation aborted the process.
    let mut log = real_log().to_vec();
    // The first top-level chunk (records: opcode u8, length u64, body).
    let mut at = mcap::MAGIC.len();
    while log[at] != mcap::records::op::CHUNK {
        at += 9 + u64::from_le_bytes(log[at + 1..at + 9].try_into().unwrap()) as usize;
    }
    let size_at = at + 9 + 16; // after message start and end times
    log[size_at..size_at + 8].copy_from_slice(&8_028_906_002_657_443_849u64.to_le_bytes());
    match read_bytes(&log, Path::new("prop.mcap")) {
        Ok(d) => match d.completeness() {
            Completeness::Truncated { reason, .. } => {
                assert!(reason.contains("declares"), "{reason}")
            }
            other => panic!("{other:?}"),
        },
        // The first chunk may hold the metadata: then nothing is recoverable, said so.
        Err(e) => assert!(e.to_string().contains("declares"), "{e}"),
    }
}

#[test]
fn given_the_fuzzers_short_attachment_record_then_reading_is_a_typed_outcome_not_a_panic() {
    // Regression: `mcap_reader` fuzz crash (78 bytes). mcap 0.26's parse_record slices an
    // attachment's body without checking its length and panicked; the reader now skips
    // attachments unparsed (Osprey writes none).
    const CRASH: [u8; 78] = [
        0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a, 0x09, 0x31, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x29, 0x00, 0x00, 0xd6, 0x00, 0x66, 0x63, 0x6f, 0x8b,
        0x9a, 0x73, 0x64, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x10, 0x00, 0x00, 0x00, 0x00, 0x6b, 0x64, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x0d, 0x0a, 0x09, 0x31, 0x00, 0x00,
        0x00, 0x72, 0xfe,
    ];
    assert_eq!(CRASH[8], mcap::records::op::ATTACHMENT);
    let e = read_bytes(&CRASH, Path::new("crash.mcap")).err().unwrap();
    assert!(e.to_string().contains("crash.mcap"), "{e}");
}

#[test]
fn given_an_uncompressed_chunk_whose_records_overrun_it_then_reading_is_a_typed_outcome() {
    // Regression: `mcap_reader` fuzz crash (a mutated Osprey log): mcap 0.26 subtracted a
    // record's length from what was left of its uncompressed chunk without a check and
    // panicked on the overflow. The reader now checks such chunks first and stops there.
    let crash = include_bytes!("data/mcap-chunk-records-overrun.bin");
    match read_bytes(crash, Path::new("crash.mcap")) {
        Ok(d) => assert!(!d.is_complete(), "{}", d.describe()),
        Err(e) => assert!(e.to_string().contains("crash.mcap"), "{e}"),
    }
}
