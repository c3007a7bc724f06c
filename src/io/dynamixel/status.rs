//! Protocol 2.0 status packets, parsed here rather than by `dynamixel2` 0.9.1.
//!
//! Why not the crate's reader: on a status packet whose LENGTH field is below 4 (there must
//! be room for the instruction, the error byte and the CRC) it computes `length - 2` and a
//! slice that ends before it starts, and panics (seen while writing the `dynamixel_status`
//! fuzz target; `a_length_below_four_is_refused_not_a_panic` is the packet). Noise or a faulty device on
//! the bus must not take the arm's thread down, so the link reads raw bytes and this module
//! turns them into packets or typed errors. It also removes byte stuffing correctly (the
//! crate misses stuffing bytes after runs of three or more `0xFF`: the old `stuffing` repair).
//!
//! Packet (ROBOTIS e-manual, Protocol 2.0):
//!
//! ```text
//! FF FF FD 00 | id | len_l len_h | 0x55 | error | params (stuffed) | crc_l crc_h
//! ```
//!
//! `len` counts instruction, error, params and CRC. The CRC is CRC-16/BUYPASS (polynomial
//! 0x8005, initial value 0) over everything from the header to the last parameter byte.
//! Stuffing: the sender puts an extra `FD` after every `FF FF FD` from the instruction byte on.

/// The header every packet starts with.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Instruction byte of a status packet.
pub const STATUS_INSTRUCTION: u8 = 0x55;
/// Bytes before the instruction: header, id, length.
const PREFIX_LEN: usize = 7;
/// The least LENGTH a status packet can have: instruction, error, CRC.
pub const MIN_LENGTH: u16 = 4;
/// The longest packet the link accepts (the driver's longest reply is a few dozen bytes;
/// the servo's whole control table is 228 bytes).
pub const MAX_PACKET_LEN: usize = 1024;

/// One status packet, unstuffed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusPacket {
    pub id: u8,
    /// The error byte: bit 7 = alert, bits 0..6 = the instruction's error code.
    pub error: u8,
    pub params: Vec<u8>,
}

impl StatusPacket {
    pub fn alert(&self) -> bool {
        self.error & 0x80 != 0
    }

    /// The processing error code (0 = none).
    pub fn error_code(&self) -> u8 {
        self.error & 0x7F
    }
}

/// A packet that started with a header but is not a status packet the link can use.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StatusPacketError {
    #[error(
        "status packet LENGTH {length} is below {MIN_LENGTH} (instruction, error and CRC need 4 bytes)"
    )]
    LengthTooShort { length: u16 },
    #[error("status packet of {bytes} bytes exceeds the {MAX_PACKET_LEN}-byte limit")]
    TooLong { bytes: usize },
    #[error("status packet CRC {sent:#06x}, computed {computed:#06x}")]
    Crc { sent: u16, computed: u16 },
    #[error("instruction byte {found:#04x} where a status packet has 0x55")]
    NotStatus { found: u8 },
    #[error("byte stuffing broken: FF FF FD not followed by the stuffing byte FD")]
    BadStuffing,
}

/// What [`scan`] found at the front of a receive buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scan {
    /// A packet; drop `consumed` bytes (any garbage before it and the packet itself).
    Packet {
        packet: StatusPacket,
        consumed: usize,
    },
    /// A header whose packet is refused; drop `consumed` bytes (past the header's first byte,
    /// so a real packet that starts inside the refused bytes is still found).
    Refused {
        error: StatusPacketError,
        consumed: usize,
    },
    /// No complete packet yet; the first `discard` bytes can never start one.
    NeedMore { discard: usize },
}

/// CRC-16/BUYPASS, as Protocol 2.0 uses it.
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in data {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// Where a header (or, at the very end, the start of one) begins.
fn find_header(buf: &[u8]) -> usize {
    (0..buf.len())
        .find(|&i| {
            let rest = buf.get(i..).unwrap_or(&[]);
            let n = rest.len().min(HEADER.len());
            rest.get(..n) == HEADER.get(..n)
        })
        .unwrap_or(buf.len())
}

/// Remove the sender's stuffing bytes from `stuffed` (instruction onwards). The pattern is
/// looked for in the unstuffed bytes; two patterns cannot overlap (`FD` is not `FF`).
pub fn unstuff(stuffed: &[u8]) -> Result<Vec<u8>, StatusPacketError> {
    let mut out = Vec::with_capacity(stuffed.len());
    let mut bytes = stuffed.iter().copied();
    while let Some(b) = bytes.next() {
        out.push(b);
        if out.ends_with(&[0xFF, 0xFF, 0xFD]) && bytes.next() != Some(0xFD) {
            return Err(StatusPacketError::BadStuffing);
        }
    }
    Ok(out)
}

/// Find and parse the first status packet in `buf`.
pub fn scan(buf: &[u8]) -> Scan {
    let start = find_header(buf);
    let Some(p) = buf.get(start..) else {
        return Scan::NeedMore { discard: buf.len() };
    };
    if p.len() < PREFIX_LEN {
        return Scan::NeedMore { discard: start };
    }
    let refuse = |error| Scan::Refused {
        error,
        consumed: start + 1,
    };
    let id = p[4];
    let length = u16::from_le_bytes([p[5], p[6]]);
    if length < MIN_LENGTH {
        return refuse(StatusPacketError::LengthTooShort { length });
    }
    let total = PREFIX_LEN + usize::from(length);
    if total > MAX_PACKET_LEN {
        return refuse(StatusPacketError::TooLong { bytes: total });
    }
    let Some(packet) = p.get(..total) else {
        return Scan::NeedMore { discard: start };
    };
    let crc_at = total - 2;
    let sent = u16::from_le_bytes([packet[crc_at], packet[crc_at + 1]]);
    let computed = crc16(&packet[..crc_at]);
    if sent != computed {
        return refuse(StatusPacketError::Crc { sent, computed });
    }
    let body = match unstuff(&packet[PREFIX_LEN..crc_at]) {
        Ok(b) => b,
        Err(e) => return refuse(e),
    };
    let (instruction, error, params) = match body.as_slice() {
        [i, e, rest @ ..] => (*i, *e, rest.to_vec()),
        // length ≥ 4 leaves at least instruction and error, and unstuffing never shortens
        // a body below the 3 bytes of a pattern.
        _ => return refuse(StatusPacketError::LengthTooShort { length }),
    };
    if instruction != STATUS_INSTRUCTION {
        return refuse(StatusPacketError::NotStatus { found: instruction });
    }
    Scan::Packet {
        packet: StatusPacket { id, error, params },
        consumed: start + total,
    }
}

/// Stuff `body` (instruction onwards) as a sender does: the inverse of [`unstuff`].
pub fn stuff(body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(body.len() + body.len() / 3);
    for (i, &b) in body.iter().enumerate() {
        out.push(b);
        if body
            .get(..=i)
            .is_some_and(|w| w.ends_with(&[0xFF, 0xFF, 0xFD]))
        {
            out.push(0xFD);
        }
    }
    out
}

/// A complete status packet as a servo sends it (for tests, fuzz seeds and emulators).
pub fn encode(id: u8, error: u8, params: &[u8]) -> Vec<u8> {
    let mut body = vec![STATUS_INSTRUCTION, error];
    body.extend_from_slice(params);
    let stuffed = stuff(&body);
    let length = u16::try_from(stuffed.len() + 2).unwrap_or(u16::MAX);
    let mut out = HEADER.to_vec();
    out.push(id);
    out.extend_from_slice(&length.to_le_bytes());
    out.extend_from_slice(&stuffed);
    let crc = crc16(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    // e-manual "Protocol 2.0" → Ping, status packet of id 1 (model 1030, firmware 38).
    const PING_STATUS_ID1: &[u8] = &[
        0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
    ];

    fn packet(buf: &[u8]) -> (StatusPacket, usize) {
        match scan(buf) {
            Scan::Packet { packet, consumed } => (packet, consumed),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn given_the_e_manual_ping_status_then_it_parses_and_encodes_back() {
        let (p, n) = packet(PING_STATUS_ID1);
        assert_eq!(n, PING_STATUS_ID1.len());
        assert_eq!(
            (p.id, p.error, p.params.as_slice()),
            (1, 0, &[6, 4, 0x26][..])
        );
        assert_eq!(encode(1, 0, &[6, 4, 0x26]), PING_STATUS_ID1);
    }

    #[test]
    fn given_garbage_and_a_split_header_then_the_scanner_keeps_only_what_can_start_a_packet() {
        let mut buf = vec![0x00, 0x12, 0xFF];
        assert_eq!(scan(&buf), Scan::NeedMore { discard: 2 });
        buf.extend_from_slice(&PING_STATUS_ID1[1..]);
        let (p, n) = packet(&buf);
        assert_eq!((p.id, n), (1, buf.len()));
        assert_eq!(scan(&[1, 2, 3]), Scan::NeedMore { discard: 3 });
        assert_eq!(scan(&PING_STATUS_ID1[..10]), Scan::NeedMore { discard: 0 });
    }

    #[test]
    fn a_length_below_four_is_refused_not_a_panic() {
        // dynamixel2 0.9.1 panics on these (length − 2, then params 9..7 / 9..8).
        for length in 0u16..4 {
            let mut p = vec![0xFF, 0xFF, 0xFD, 0x00, 0x01];
            p.extend_from_slice(&length.to_le_bytes());
            let crc = crc16(&p);
            p.extend_from_slice(&crc.to_le_bytes());
            p.extend_from_slice(&[0, 0, 0]);
            assert_eq!(
                scan(&p),
                Scan::Refused {
                    error: StatusPacketError::LengthTooShort { length },
                    consumed: 1
                }
            );
        }
    }

    #[test]
    fn bad_crc_oversize_wrong_instruction_and_missing_stuffing_are_typed() {
        let mut bad = PING_STATUS_ID1.to_vec();
        bad[9] ^= 1;
        assert!(matches!(
            scan(&bad),
            Scan::Refused {
                error: StatusPacketError::Crc { .. },
                consumed: 1
            }
        ));
        let huge = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xFF, 0xFF];
        assert!(matches!(
            scan(&huge),
            Scan::Refused {
                error: StatusPacketError::TooLong { .. },
                ..
            }
        ));
        // An instruction packet (read 4 bytes at 132) is not a status packet.
        let mut read = vec![
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00,
        ];
        let crc = crc16(&read);
        read.extend_from_slice(&crc.to_le_bytes());
        assert_eq!(
            scan(&read),
            Scan::Refused {
                error: StatusPacketError::NotStatus { found: 2 },
                consumed: 1
            }
        );
        assert_eq!(
            unstuff(&[0xFF, 0xFF, 0xFF, 0xFD, 0x00]),
            Err(StatusPacketError::BadStuffing)
        );
        assert_eq!(
            unstuff(&[0x55, 0xFF, 0xFF, 0xFD]),
            Err(StatusPacketError::BadStuffing)
        );
    }

    #[test]
    fn the_arm_feedback_that_dynamixel2_misread_parses() {
        // Present Current 5, Present Velocity −1, Present Position 2045 (0x07FD): dynamixel2
        // 0.9.1 left the stuffing byte in (the old `stuffing` repair's case).
        let raw = [5, 0, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD, 0x07, 0, 0];
        let (p, _) = packet(&encode(2, 0, &raw));
        assert_eq!(p.params, raw);
    }

    #[test]
    fn stuffing_round_trips_on_every_short_ff_fd_sequence() {
        // Every sequence of up to 9 bytes over {FF, FD, 00}: all the runs and overlaps.
        let alphabet = [0xFF, 0xFD, 0x00];
        let mut checked = 0;
        for len in 0..=9u32 {
            for code in 0..3usize.pow(len) {
                let mut c = code;
                let raw: Vec<u8> = (0..len)
                    .map(|_| {
                        let b = alphabet[c % 3];
                        c /= 3;
                        b
                    })
                    .collect();
                assert_eq!(unstuff(&stuff(&raw)).as_deref(), Ok(&raw[..]), "{raw:02X?}");
                let (p, _) = packet(&encode(7, 0x80, &raw));
                assert_eq!((p.params.as_slice(), p.alert()), (&raw[..], true));
                checked += 1;
            }
        }
        assert_eq!(checked, (0..=9).map(|n| 3usize.pow(n)).sum::<usize>());
    }
}
