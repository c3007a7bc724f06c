//! The MAVLink receive path: the companion's frame scanner (CRC, resynchronisation, MAVLink 1
//! and 2, signing with replay protection) fed as UDP datagrams or as a serial/TCP stream cut
//! at arbitrary places, and the router's setpoint filter on every decoded message.
//!
//! First byte: bit 0 = stream (else datagrams), bit 1 = signing required, bit 2 = a verifier
//! at all; bits 3..7 = chunk length for the stream. Signed seeds use key [0x42; 32].
#![no_main]

use libfuzzer_sys::fuzz_target;
use osprey::io::mavlink::frame::{FrameParser, MAX_FRAME_LEN, RxSigning};
use osprey::io::mavlink::router::is_control_message;
use osprey::io::mavlink::signing::{SigningKey, Verifier};

fuzz_target!(|data: &[u8]| {
    let Some((&sel, bytes)) = data.split_first() else {
        return;
    };
    let signing = (sel & 4 != 0).then(|| RxSigning {
        verifier: Verifier::new(SigningKey::from_bytes([0x42; 32])),
        require: sel & 2 != 0,
    });
    let mut parser = FrameParser::new(signing);
    let mut accepted = 0u64;
    let mut on_frame = |f: osprey::io::mavlink::frame::FrameInfo<'_>, m| {
        assert!(f.bytes.len() <= MAX_FRAME_LEN);
        let _ = is_control_message(&m);
        accepted += 1;
    };
    if sel & 1 != 0 {
        let chunk = usize::from(sel >> 3) + 1;
        for c in bytes.chunks(chunk) {
            parser.push_stream(c, &mut on_frame);
        }
    } else {
        // Datagrams separated by the 4-byte marker "DGRM" (so one input can hold several).
        let mut rest = bytes;
        while !rest.is_empty() {
            let end = rest
                .windows(4)
                .position(|w| w == b"DGRM")
                .unwrap_or(rest.len());
            parser.push_datagram(&rest[..end], &mut on_frame);
            rest = rest.get(end + 4..).unwrap_or(&[]);
        }
    }
    let c = parser.counts();
    assert_eq!(
        c.frames_ok, accepted,
        "every accepted frame is counted once"
    );
});
