//! The serial link to the servos: Protocol 2.0 transactions on `dynamixel2`, each bounded by
//! one configured deadline and every failure counted.
//!
//! `dynamixel2` 0.9.1 frames and stuffs instructions (`write_instruction`); status packets
//! are read from the port here and parsed by [`super::status`], because the crate's reader
//! panics on a short LENGTH field and mis-removes stuffing (see there). One deadline covers
//! a whole exchange, including every reply of a sync read — the caller is never held longer
//! than `timeout`, whatever the servos do — and the crate's `bulk_read`, which sends a
//! corrupted packet for two or more entries in 0.9.1, is never used. Sync read serves the
//! feedback path instead.

use std::path::Path;
use std::time::{Duration, Instant};

use dynamixel2::instructions::{instruction_id, packet_id};

use super::error::{DxlError, StatusError};
use super::status::{self, Scan, StatusPacketError};

/// Counters of everything the link did and everything that went wrong.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    pub instructions: u64,
    pub replies: u64,
    pub timeouts: u64,
    pub crc_errors: u64,
    pub status_errors: u64,
    pub bad_replies: u64,
    /// Replies with the alert bit (a servo has a hardware error latched).
    pub alerts: u64,
}

/// One status packet's content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    pub id: u8,
    /// Alert bit: read Hardware Error Status for the cause.
    pub alert: bool,
    pub data: Vec<u8>,
}

/// Model and firmware from a ping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingInfo {
    pub model: u16,
    pub firmware: u8,
    pub alert: bool,
}

/// An open servo bus.
pub struct Link {
    bus: dynamixel2::Bus<Vec<u8>, Vec<u8>>,
    /// A second handle on the bus's port, for reading status packets (its read timeout is
    /// its own).
    reader: serial2::SerialPort,
    /// Received bytes not yet used (a read can return more than one packet of a sync read).
    rx: Vec<u8>,
    timeout: Duration,
    stats: LinkStats,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("timeout", &self.timeout)
            .field("stats", &self.stats)
            .finish()
    }
}

/// Buffers hold any exchange the driver makes (the longest is a few dozen bytes) with room
/// for a burst of line noise.
const BUFFER_BYTES: usize = 1024;

impl Link {
    pub fn open(port: &Path, baud: u32, timeout: Duration) -> Result<Self, DxlError> {
        let bus = dynamixel2::Bus::open_with_buffers(
            port,
            baud,
            vec![0; BUFFER_BYTES],
            vec![0; BUFFER_BYTES],
        )
        .map_err(|source| DxlError::Open {
            port: port.display().to_string(),
            source,
        })?;
        let reader = bus
            .serial_port()
            .try_clone()
            .map_err(|source| DxlError::Open {
                port: port.display().to_string(),
                source,
            })?;
        Ok(Self {
            bus,
            reader,
            rx: Vec::with_capacity(BUFFER_BYTES),
            timeout,
            stats: LinkStats::default(),
        })
    }

    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    fn timeout_ms(&self) -> u64 {
        self.timeout.as_millis() as u64
    }

    fn send(
        &mut self,
        id: u8,
        instruction: u8,
        params: &[u8],
        op: &'static str,
    ) -> Result<(), DxlError> {
        self.stats.instructions += 1;
        // write_instruction discards the kernel's input buffer; ours goes with it.
        self.rx.clear();
        self.bus
            .write_instruction(id, instruction, params.len(), |buf| {
                buf.copy_from_slice(params)
            })
            .map_err(|e| match e {
                dynamixel2::WriteError::Write(source)
                | dynamixel2::WriteError::DiscardBuffer(source) => DxlError::Io { op, source },
                dynamixel2::WriteError::BufferTooSmall(b) => DxlError::BadReply {
                    id,
                    op,
                    detail: format!(
                        "instruction of {} bytes exceeds the buffer",
                        b.required_size
                    ),
                },
            })
    }

    /// Wait for the status packet of `id`, until `deadline`; check its length if `expect`.
    fn receive(
        &mut self,
        id: u8,
        deadline: Instant,
        expect: Option<usize>,
        op: &'static str,
    ) -> Result<Reply, DxlError> {
        let timeout_ms = self.timeout_ms();
        let result = match self.read_status(deadline) {
            Ok(p) => {
                let code = p.error_code();
                let reply = Reply {
                    id: p.id,
                    alert: p.alert(),
                    data: p.params,
                };
                if code != 0 {
                    Err(DxlError::Status {
                        id,
                        op,
                        error: StatusError::from_code(code),
                    })
                } else if reply.id != id {
                    Err(DxlError::BadReply {
                        id,
                        op,
                        detail: format!("status packet from id {}", reply.id),
                    })
                } else if expect.is_some_and(|n| n != reply.data.len()) {
                    Err(DxlError::BadReply {
                        id,
                        op,
                        detail: format!(
                            "{} parameter bytes, expected {}",
                            reply.data.len(),
                            expect.unwrap_or(0)
                        ),
                    })
                } else {
                    Ok(reply)
                }
            }
            Err(ReadFailure::TimedOut) => Err(DxlError::Timeout { id, op, timeout_ms }),
            Err(ReadFailure::Io(source)) => Err(DxlError::Io { op, source }),
            Err(ReadFailure::Packet(StatusPacketError::Crc { sent, computed })) => {
                Err(DxlError::Crc {
                    id,
                    op,
                    sent,
                    computed,
                })
            }
            Err(ReadFailure::Packet(e)) => Err(DxlError::BadReply {
                id,
                op,
                detail: e.to_string(),
            }),
        };
        match &result {
            Ok(r) => {
                self.stats.replies += 1;
                if r.alert {
                    self.stats.alerts += 1;
                }
            }
            Err(DxlError::Timeout { .. }) => self.stats.timeouts += 1,
            Err(DxlError::Crc { .. }) => self.stats.crc_errors += 1,
            Err(DxlError::Status { .. }) => self.stats.status_errors += 1,
            Err(_) => self.stats.bad_replies += 1,
        }
        result
    }

    /// The next status packet on the bus, or why there is none before `deadline`.
    fn read_status(&mut self, deadline: Instant) -> Result<status::StatusPacket, ReadFailure> {
        let mut chunk = [0u8; 256];
        loop {
            match status::scan(&self.rx) {
                Scan::Packet { packet, consumed } => {
                    self.rx.drain(..consumed.min(self.rx.len()));
                    return Ok(packet);
                }
                Scan::Refused { error, consumed } => {
                    self.rx.drain(..consumed.min(self.rx.len()));
                    return Err(ReadFailure::Packet(error));
                }
                Scan::NeedMore { discard } => {
                    self.rx.drain(..discard.min(self.rx.len()));
                }
            }
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                return Err(ReadFailure::TimedOut);
            };
            if left.is_zero() {
                return Err(ReadFailure::TimedOut);
            }
            self.reader
                .set_read_timeout(left)
                .map_err(ReadFailure::Io)?;
            match self.reader.read(&mut chunk) {
                Ok(n) => self.rx.extend_from_slice(chunk.get(..n).unwrap_or(&[])),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(ReadFailure::TimedOut);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(ReadFailure::Io(e)),
            }
            // Noise without a header never grows the buffer past one packet.
            if self.rx.len() > status::MAX_PACKET_LEN {
                let cut = self.rx.len() - status::MAX_PACKET_LEN;
                self.rx.drain(..cut);
            }
        }
    }

    fn transact(
        &mut self,
        id: u8,
        instruction: u8,
        params: &[u8],
        expect: Option<usize>,
        op: &'static str,
    ) -> Result<Reply, DxlError> {
        let deadline = Instant::now() + self.timeout;
        self.send(id, instruction, params, op)?;
        self.receive(id, deadline, expect, op)
    }

    pub fn ping(&mut self, id: u8) -> Result<PingInfo, DxlError> {
        let r = self.transact(id, instruction_id::PING, &[], Some(3), "ping")?;
        match r.data.as_slice() {
            [m0, m1, fw] => Ok(PingInfo {
                model: u16::from_le_bytes([*m0, *m1]),
                firmware: *fw,
                alert: r.alert,
            }),
            _ => Err(short(id, "ping")),
        }
    }

    pub fn read(&mut self, id: u8, address: u16, len: u16) -> Result<Reply, DxlError> {
        let a = address.to_le_bytes();
        let n = len.to_le_bytes();
        self.transact(
            id,
            instruction_id::READ,
            &[a[0], a[1], n[0], n[1]],
            Some(usize::from(len)),
            "read",
        )
    }

    pub fn read_u8(&mut self, id: u8, address: u16) -> Result<u8, DxlError> {
        match self.read(id, address, 1)?.data.as_slice() {
            [b] => Ok(*b),
            _ => Err(short(id, "read")),
        }
    }

    pub fn read_u16(&mut self, id: u8, address: u16) -> Result<u16, DxlError> {
        le_u16(&self.read(id, address, 2)?.data, 0).ok_or_else(|| short(id, "read"))
    }

    pub fn read_u32(&mut self, id: u8, address: u16) -> Result<u32, DxlError> {
        le_u32(&self.read(id, address, 4)?.data, 0).ok_or_else(|| short(id, "read"))
    }

    /// Write `data` at `address` of servo `id`; returns the reply's alert bit.
    pub fn write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<bool, DxlError> {
        let mut p = Vec::with_capacity(2 + data.len());
        p.extend_from_slice(&address.to_le_bytes());
        p.extend_from_slice(data);
        Ok(self
            .transact(id, instruction_id::WRITE, &p, Some(0), "write")?
            .alert)
    }

    /// Reboot servo `id` (clears a latched hardware error; torque comes back off).
    pub fn reboot(&mut self, id: u8) -> Result<(), DxlError> {
        self.transact(id, instruction_id::REBOOT, &[], Some(0), "reboot")
            .map(|_| ())
    }

    /// Sync write: the same `len`-byte item at `address` of every listed servo, one packet,
    /// no replies. Every `data` must be `len` bytes.
    pub fn sync_write(
        &mut self,
        address: u16,
        len: u16,
        items: &[(u8, &[u8])],
    ) -> Result<(), DxlError> {
        let mut p = Vec::with_capacity(4 + items.len() * (1 + usize::from(len)));
        p.extend_from_slice(&address.to_le_bytes());
        p.extend_from_slice(&len.to_le_bytes());
        for (id, data) in items {
            if data.len() != usize::from(len) {
                return Err(DxlError::BadReply {
                    id: *id,
                    op: "sync write",
                    detail: format!("{} data bytes, item is {len}", data.len()),
                });
            }
            p.push(*id);
            p.extend_from_slice(data);
        }
        self.send(
            packet_id::BROADCAST,
            instruction_id::SYNC_WRITE,
            &p,
            "sync write",
        )
    }

    /// Sync read: the same item from every listed servo, one instruction, one reply each in
    /// list order, all within one deadline. Returns one result per id; once a servo times
    /// out the deadline has passed, so the rest are reported as timeouts without waiting.
    pub fn sync_read(
        &mut self,
        ids: &[u8],
        address: u16,
        len: u16,
    ) -> Result<Vec<Result<Reply, DxlError>>, DxlError> {
        let deadline = Instant::now() + self.timeout;
        let mut p = Vec::with_capacity(4 + ids.len());
        p.extend_from_slice(&address.to_le_bytes());
        p.extend_from_slice(&len.to_le_bytes());
        p.extend_from_slice(ids);
        self.send(
            packet_id::BROADCAST,
            instruction_id::SYNC_READ,
            &p,
            "sync read",
        )?;
        let mut out = Vec::with_capacity(ids.len());
        for &id in ids {
            out.push(self.receive(id, deadline, Some(usize::from(len)), "sync read"));
        }
        Ok(out)
    }
}

/// Little-endian u16 at `at`, if the slice is long enough.
pub fn le_u16(d: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*d.get(at)?, *d.get(at + 1)?]))
}

/// Little-endian u32 at `at`, if the slice is long enough.
pub fn le_u32(d: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes([
        *d.get(at)?,
        *d.get(at + 1)?,
        *d.get(at + 2)?,
        *d.get(at + 3)?,
    ]))
}

fn short(id: u8, op: &'static str) -> DxlError {
    DxlError::BadReply {
        id,
        op,
        detail: "reply shorter than the item".into(),
    }
}

/// Why no status packet was read.
enum ReadFailure {
    TimedOut,
    Io(std::io::Error),
    Packet(StatusPacketError),
}
