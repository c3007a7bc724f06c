//! Dynamixel Protocol 2.0 framing, device side: CRC-16, byte stuffing, instruction parsing and
//! status packets (ROBOTIS e-manual, "Protocol 2.0": Instruction Packet, Status Packet, Packet
//! Process, and "CRC Calculation").
//!
//! Written independently of the driver's library on purpose: the emulator is a second
//! implementation of the wire format, so a framing bug on either side shows up as a failed
//! exchange instead of being mirrored.
//!
//! Packet: `FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS… | CRC_L CRC_H`, where
//! `LEN = stuffed params + 3` (instruction + CRC). Status packets carry `0x55` and an error
//! byte before their parameters. Stuffing inserts `FD` after every `FF FF FD` inside the
//! parameters; the CRC covers the stuffed packet.

/// Header and reserved byte that open every packet.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Packet id addressing every device on the bus.
pub const BROADCAST_ID: u8 = 0xFE;
/// Longest body (`LEN`) accepted; anything longer is taken as line noise.
pub const MAX_LEN: usize = 1024;

/// Instruction codes (e-manual, Protocol 2.0 "Instruction").
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const FACTORY_RESET: u8 = 0x06;
    pub const REBOOT: u8 = 0x08;
    pub const CLEAR: u8 = 0x10;
    pub const STATUS: u8 = 0x55;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const BULK_READ: u8 = 0x92;
    pub const BULK_WRITE: u8 = 0x93;
}

/// Error numbers of the status packet's error byte (bits 0–6); bit 7 is the alert flag.
pub mod status_error {
    pub const RESULT_FAIL: u8 = 0x01;
    pub const INSTRUCTION: u8 = 0x02;
    pub const CRC: u8 = 0x03;
    pub const DATA_RANGE: u8 = 0x04;
    pub const DATA_LENGTH: u8 = 0x05;
    pub const DATA_LIMIT: u8 = 0x06;
    pub const ACCESS: u8 = 0x07;
    /// Bit 7: the device has a hardware error (see Hardware Error Status, address 70).
    pub const ALERT: u8 = 0x80;
}

/// CRC-16 of Protocol 2.0 (CRC-16/BUYPASS: polynomial 0x8005, not reflected, initial 0):
/// the library's, one implementation for both ends of the bus. Both sides' tests check it
/// against the e-manual's example packets, and the flight code's instruction packets are
/// framed by dynamixel2's own CRC, so an error in this one still shows.
pub use osprey::io::dynamixel::status::crc16;

/// Insert `FD` after every `FF FF FD` so the body can never look like a header.
pub fn stuff(raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(raw.len() + 4);
    for &b in raw {
        out.push(b);
        let n = out.len();
        if n >= 3 && out[n - 3..] == [0xFF, 0xFF, 0xFD] {
            out.push(0xFD);
        }
    }
    out
}

/// Undo [`stuff`]: drop the `FD` that follows each `FF FF FD`.
pub fn unstuff(stuffed: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(stuffed.len());
    let mut i = 0;
    while i < stuffed.len() {
        let b = stuffed[i];
        out.push(b);
        let n = out.len();
        if n >= 3 && out[n - 3..] == [0xFF, 0xFF, 0xFD] && stuffed.get(i + 1) == Some(&0xFD) {
            i += 1; // skip the stuffing byte
        }
        i += 1;
    }
    out
}

/// A whole packet: header, id, length, `instruction`, stuffed `params`, CRC.
pub fn encode_packet(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
    let body = stuff(params);
    let len = body.len() + 3;
    let mut out = Vec::with_capacity(10 + body.len());
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.extend_from_slice(&(len as u16).to_le_bytes());
    out.push(instruction);
    out.extend_from_slice(&body);
    let crc = crc16(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// A status packet: instruction `0x55`, then the error byte, then `params`.
pub fn encode_status(id: u8, error: u8, params: &[u8]) -> Vec<u8> {
    let mut p = Vec::with_capacity(params.len() + 1);
    p.push(error);
    p.extend_from_slice(params);
    encode_packet(id, inst::STATUS, &p)
}

/// One received instruction packet, parameters unstuffed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instruction {
    pub id: u8,
    pub instruction: u8,
    pub params: Vec<u8>,
}

/// A packet that arrived whole but cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error(
        "CRC mismatch in packet for id {id}: packet says {sent:#06x}, computed {computed:#06x}"
    )]
    Crc { id: u8, sent: u16, computed: u16 },
    #[error("packet length field {len} is outside 3..={MAX_LEN}")]
    BadLength { len: usize },
}

/// Incremental packet finder over a byte stream: feed bytes as they arrive, take packets out.
/// Garbage before a header is skipped (and counted), as a device on a shared bus must.
#[derive(Debug, Default)]
pub struct Parser {
    buf: Vec<u8>,
    /// Bytes thrown away while hunting for a header.
    pub skipped_bytes: u64,
}

impl Parser {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete packet, if the buffer holds one.
    pub fn next_packet(&mut self) -> Option<Result<Instruction, FrameError>> {
        let start = find_header(&self.buf);
        if start > 0 {
            self.skipped_bytes += start as u64;
            self.buf.drain(..start);
        }
        if self.buf.len() < 7 {
            return None;
        }
        let len = usize::from(u16::from_le_bytes([self.buf[5], self.buf[6]]));
        if !(3..=MAX_LEN).contains(&len) {
            // Not a real header after all: drop its first byte and hunt again.
            self.buf.drain(..1);
            self.skipped_bytes += 1;
            return Some(Err(FrameError::BadLength { len }));
        }
        let total = 7 + len;
        if self.buf.len() < total {
            return None;
        }
        let packet: Vec<u8> = self.buf.drain(..total).collect();
        let id = packet[4];
        let sent = u16::from_le_bytes([packet[total - 2], packet[total - 1]]);
        let computed = crc16(&packet[..total - 2]);
        if sent != computed {
            return Some(Err(FrameError::Crc { id, sent, computed }));
        }
        Some(Ok(Instruction {
            id,
            instruction: packet[7],
            params: unstuff(&packet[8..total - 2]),
        }))
    }
}

/// Index of the first possible header start; a partial header at the end counts.
fn find_header(buf: &[u8]) -> usize {
    (0..buf.len())
        .find(|&i| {
            let n = HEADER.len().min(buf.len() - i);
            buf[i..i + n] == HEADER[..n]
        })
        .unwrap_or(buf.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    // Examples from the e-manual's Protocol 2.0 page.
    const PING_ID1: [u8; 10] = [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E];
    const PING_STATUS_ID1: [u8; 14] = [
        0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
    ];
    const READ_STATUS_ID1: [u8; 15] = [
        0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C, 0xC0,
    ];
    const SYNC_READ_STATUS_ID2: [u8; 15] = [
        0xFF, 0xFF, 0xFD, 0x00, 0x02, 0x08, 0x00, 0x55, 0x00, 0x1F, 0x08, 0x00, 0x00, 0xBA, 0xBE,
    ];
    const WRITE_STATUS_ID1: [u8; 11] = [
        0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C,
    ];

    #[test]
    fn status_packets_match_the_emanual_bytes() {
        assert_eq!(encode_status(1, 0, &[0x06, 0x04, 0x26]), PING_STATUS_ID1);
        assert_eq!(encode_status(1, 0, &166u32.to_le_bytes()), READ_STATUS_ID1);
        assert_eq!(
            encode_status(2, 0, &2079u32.to_le_bytes()),
            SYNC_READ_STATUS_ID2
        );
        assert_eq!(encode_status(1, 0, &[]), WRITE_STATUS_ID1);
    }

    #[test]
    fn parses_the_emanual_ping() {
        let mut p = Parser::default();
        p.push(&PING_ID1);
        let i = p.next_packet().unwrap().unwrap();
        assert_eq!((i.id, i.instruction, i.params.len()), (1, inst::PING, 0));
        assert!(p.next_packet().is_none());
    }

    #[test]
    fn stuffing_round_trips_and_inserts_fd() {
        let raw = [0x01, 0xFF, 0xFF, 0xFD, 0x02, 0xFF, 0xFF, 0xFD];
        let s = stuff(&raw);
        assert_eq!(
            s,
            [0x01, 0xFF, 0xFF, 0xFD, 0xFD, 0x02, 0xFF, 0xFF, 0xFD, 0xFD]
        );
        assert_eq!(unstuff(&s), raw);
    }

    #[test]
    fn stuffed_parameters_survive_a_packet_round_trip() {
        let params = [0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00];
        let packet = encode_packet(3, inst::WRITE, &params);
        // LEN counts the stuffing byte.
        assert_eq!(packet[5], (params.len() + 1 + 3) as u8);
        let mut p = Parser::default();
        p.push(&packet);
        let i = p.next_packet().unwrap().unwrap();
        assert_eq!(i.params, params);
    }

    #[test]
    fn corrupted_crc_is_reported_and_the_stream_recovers() {
        let mut bad = PING_ID1;
        bad[9] ^= 0x01;
        let mut p = Parser::default();
        p.push(&[0x00, 0x12]); // leading garbage
        p.push(&bad);
        p.push(&PING_ID1[..5]);
        assert!(matches!(
            p.next_packet(),
            Some(Err(FrameError::Crc { id: 1, .. }))
        ));
        assert!(p.next_packet().is_none(), "half a packet is not a packet");
        p.push(&PING_ID1[5..]);
        assert!(p.next_packet().unwrap().is_ok());
        assert_eq!(p.skipped_bytes, 2);
    }

    #[test]
    fn absurd_length_is_rejected_without_waiting_for_it() {
        let mut p = Parser::default();
        p.push(&[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xFF, 0xFF, 0x01]);
        assert!(matches!(
            p.next_packet(),
            Some(Err(FrameError::BadLength { .. }))
        ));
    }
}
