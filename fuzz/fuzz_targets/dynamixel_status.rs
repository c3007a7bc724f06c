//! Dynamixel Protocol 2.0 status packets as the servo link receives them: the bytes arrive
//! in reads of arbitrary size (first byte = read size), and the link scans its buffer after
//! each, exactly as `Link::read_status` does. A packet it accepts must re-encode to the very
//! bytes it came from (CRC and stuffing are canonical).
#![no_main]

use libfuzzer_sys::fuzz_target;
use osprey::io::dynamixel::status::{self, Scan};

fuzz_target!(|data: &[u8]| {
    let Some((&sel, bytes)) = data.split_first() else {
        return;
    };
    let read_len = usize::from(sel % 64) + 1;
    let mut rx: Vec<u8> = Vec::new();
    for chunk in bytes.chunks(read_len) {
        rx.extend_from_slice(chunk);
        loop {
            match status::scan(&rx) {
                Scan::Packet { packet, consumed } => {
                    assert!(consumed > 0 && consumed <= rx.len());
                    let again = status::encode(packet.id, packet.error, &packet.params);
                    assert!(rx[..consumed].ends_with(&again), "re-encoding differs");
                    rx.drain(..consumed);
                }
                Scan::Refused { consumed, error } => {
                    assert!(consumed > 0 && consumed <= rx.len(), "{error}");
                    rx.drain(..consumed);
                }
                Scan::NeedMore { discard } => {
                    assert!(discard <= rx.len());
                    rx.drain(..discard);
                    break;
                }
            }
        }
        if rx.len() > status::MAX_PACKET_LEN {
            let cut = rx.len() - status::MAX_PACKET_LEN;
            rx.drain(..cut);
        }
    }
});
