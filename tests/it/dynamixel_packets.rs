//! Byte-exact: the instruction packets the real driver puts on the wire equal the Protocol 2.0
//! examples of ROBOTIS's e-manual (ping, read, write, sync write, sync read), and the
//! e-manual's status packets decode to the e-manual's values. Captured on a bare pty.

use std::io::Write;
use std::time::Duration;

use osprey::io::dynamixel::{DxlError, Link};
use osprey_sitl::servo::RawPty;

// e-manual "Protocol 2.0", Instruction Details → Example packets.
const PING_ID1: &[u8] = &[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E];
const PING_STATUS_ID1: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
];
const READ_POS_ID1: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15,
];
const WRITE_GOAL_512_ID1: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x02, 0x00, 0x00, 0xCA, 0x89,
];
const SYNC_READ_POS_ID1_2: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82, 0x84, 0x00, 0x04, 0x00, 0x01, 0x02, 0xCE, 0xFA,
];
const SYNC_READ_STATUS_ID1: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C, 0xC0,
];
const SYNC_READ_STATUS_ID2: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0x02, 0x08, 0x00, 0x55, 0x00, 0x1F, 0x08, 0x00, 0x00, 0xBA, 0xBE,
];
const SYNC_WRITE_GOAL_150_170: &[u8] = &[
    0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x11, 0x00, 0x83, 0x74, 0x00, 0x04, 0x00, 0x01, 0x96, 0x00, 0x00,
    0x00, 0x02, 0xAA, 0x00, 0x00, 0x00, 0x82, 0x87,
];

/// Run `f` on a link to a bare pty; a responder thread reads `expect.len()` bytes, then writes
/// `answer`. Returns what was captured and `f`'s result.
fn exchange<T: Send + 'static>(
    expect_len: usize,
    answer: &'static [&'static [u8]],
    f: impl FnOnce(&mut Link) -> T + Send + 'static,
) -> (Vec<u8>, T) {
    let mut pty = RawPty::open().unwrap();
    let mut link = Link::open(&pty.path, 1_000_000, Duration::from_millis(200)).unwrap();
    let worker = std::thread::spawn(move || f(&mut link));
    let got = pty.read_bytes(expect_len, Duration::from_secs(2));
    for a in answer {
        pty.master.write_all(a).unwrap();
    }
    let out = worker.join().unwrap();
    // Nothing else was sent.
    assert!(pty.read_bytes(1, Duration::from_millis(20)).is_empty());
    (got, out)
}

#[test]
fn ping_is_byte_exact_and_its_status_decodes() {
    let (got, info) = exchange(PING_ID1.len(), &[PING_STATUS_ID1], |l| l.ping(1));
    assert_eq!(got, PING_ID1);
    let info = info.unwrap();
    assert_eq!((info.model, info.firmware, info.alert), (1030, 0x26, false));
}

#[test]
fn read_and_write_are_byte_exact() {
    let (got, _) = exchange(READ_POS_ID1.len(), &[], |l| l.read_u32(1, 132));
    assert_eq!(got, READ_POS_ID1);
    let (got, _) = exchange(WRITE_GOAL_512_ID1.len(), &[], |l| {
        l.write(1, 116, &512u32.to_le_bytes())
    });
    assert_eq!(got, WRITE_GOAL_512_ID1);
}

#[test]
fn sync_write_is_byte_exact() {
    let (got, r) = exchange(SYNC_WRITE_GOAL_150_170.len(), &[], |l| {
        l.sync_write(
            116,
            4,
            &[(1, &150u32.to_le_bytes()), (2, &170u32.to_le_bytes())],
        )
    });
    r.unwrap();
    assert_eq!(got, SYNC_WRITE_GOAL_150_170);
}

#[test]
fn sync_read_is_byte_exact_and_both_statuses_decode() {
    let (got, r) = exchange(
        SYNC_READ_POS_ID1_2.len(),
        &[SYNC_READ_STATUS_ID1, SYNC_READ_STATUS_ID2],
        |l| l.sync_read(&[1, 2], 132, 4),
    );
    assert_eq!(got, SYNC_READ_POS_ID1_2);
    let values: Vec<u32> = r
        .unwrap()
        .into_iter()
        .map(|r| {
            let d = r.unwrap().data;
            u32::from_le_bytes([d[0], d[1], d[2], d[3]])
        })
        .collect();
    assert_eq!(values, [166, 2079]);
}

#[test]
fn a_reply_from_the_wrong_id_is_not_taken_for_the_right_one() {
    // Ask id 2, get the e-manual's status of id 1.
    let (_, r) = exchange(10, &[PING_STATUS_ID1], |l| l.ping(2));
    assert!(matches!(r, Err(DxlError::BadReply { id: 2, .. })), "{r:?}");
}

#[test]
fn the_header_pattern_in_parameters_is_stuffed() {
    // Write FF FF FD 00 at address 100: the driver must send FF FF FD FD 00 and count the
    // extra byte in LEN (2 address + 4 data + 1 stuffing + 3 = 10).
    let (got, _) = exchange(17, &[], |l| l.write(1, 100, &[0xFF, 0xFF, 0xFD, 0x00]));
    assert_eq!(
        &got[..15],
        &[
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x0A, 0x00, 0x03, 0x64, 0x00, 0xFF, 0xFF, 0xFD, 0xFD,
            0x00
        ]
    );
    let crc = osprey_sitl::servo::protocol::crc16(&got[..15]);
    assert_eq!(&got[15..], &crc.to_le_bytes());
}

#[test]
fn given_a_status_packet_with_a_length_below_four_then_the_link_reports_it_and_does_not_panic() {
    // Regression: dynamixel2 0.9.1's status reader panicked on this 9-byte packet (LENGTH 2:
    // no room for instruction, error and CRC), taking the arm's thread down. The link now
    // parses status packets itself (io::dynamixel::status).
    let mut short = vec![0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x02, 0x00];
    let crc = osprey::io::dynamixel::status::crc16(&short);
    short.extend_from_slice(&crc.to_le_bytes());
    let answer: &'static [&'static [u8]] = Box::leak(vec![&*short.leak()].into_boxed_slice());
    let (got, (r, stats)) = exchange(PING_ID1.len(), answer, |l| {
        let r = l.ping(1);
        (r, l.stats())
    });
    assert_eq!(got, PING_ID1);
    match r {
        Err(DxlError::BadReply { id: 1, detail, .. }) => {
            assert!(detail.contains("LENGTH 2"), "{detail}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!((stats.bad_replies, stats.replies), (1, 0));
}
