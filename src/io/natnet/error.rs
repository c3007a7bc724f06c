//! Typed decode errors, and the counters that tally them by kind.

use super::version::NatNetVersion;

/// Why a NatNet datagram could not be decoded. Every variant names what was being read
/// and where, so a user's capture of a misbehaving setup can be diagnosed from the message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("packet truncated: {what} needs {need} byte(s) at offset {at}, only {have} left")]
    Truncated {
        what: &'static str,
        at: usize,
        need: usize,
        have: usize,
    },
    #[error("{what} count {count} at offset {at} cannot fit in the {remaining} byte(s) left")]
    BadCount {
        what: &'static str,
        count: i64,
        at: usize,
        remaining: usize,
    },
    #[error("{what} section size {size} at offset {at} is inconsistent ({detail})")]
    BadSectionSize {
        what: &'static str,
        size: i64,
        at: usize,
        detail: &'static str,
    },
    #[error("{what} name at offset {at} has no NUL terminator within {max} bytes")]
    BadName {
        what: &'static str,
        at: usize,
        max: usize,
    },
    #[error("NatNet header declares {declared} payload byte(s) but the datagram carries {actual}")]
    LengthMismatch { declared: usize, actual: usize },
    #[error("datagram of {len} byte(s) is shorter than the 4-byte NatNet header")]
    NoHeader { len: usize },
    #[error("unknown NatNet message id {id}")]
    UnknownMessage { id: u16 },
    #[error("expected a {expected} message, got message id {got}")]
    UnexpectedMessage { expected: &'static str, got: u16 },
    #[error(
        "NatNet version {version} is not supported: this client decodes 3.0, 3.1 and 4.0 \
         through 4.x (Motive 2.x and 3.x)"
    )]
    UnsupportedVersion { version: NatNetVersion },
    #[error("unknown data description type {kind} at offset {at} in model definitions")]
    UnknownDescription { kind: i32, at: usize },
    #[error("invalid NatNet version {text:?}: write it MAJOR.MINOR, e.g. 3.0 or 4.1")]
    BadVersionText { text: String },
}

/// The kind of a [`DecodeError`], for counting without keeping the details.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    Truncated,
    BadCount,
    BadSectionSize,
    BadName,
    LengthMismatch,
    NoHeader,
    UnknownMessage,
    UnexpectedMessage,
    UnsupportedVersion,
    UnknownDescription,
    BadVersionText,
}

impl DecodeError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            DecodeError::Truncated { .. } => ErrorKind::Truncated,
            DecodeError::BadCount { .. } => ErrorKind::BadCount,
            DecodeError::BadSectionSize { .. } => ErrorKind::BadSectionSize,
            DecodeError::BadName { .. } => ErrorKind::BadName,
            DecodeError::LengthMismatch { .. } => ErrorKind::LengthMismatch,
            DecodeError::NoHeader { .. } => ErrorKind::NoHeader,
            DecodeError::UnknownMessage { .. } => ErrorKind::UnknownMessage,
            DecodeError::UnexpectedMessage { .. } => ErrorKind::UnexpectedMessage,
            DecodeError::UnsupportedVersion { .. } => ErrorKind::UnsupportedVersion,
            DecodeError::UnknownDescription { .. } => ErrorKind::UnknownDescription,
            DecodeError::BadVersionText { .. } => ErrorKind::BadVersionText,
        }
    }
}

/// Running tally of what arrived and what was rejected, by reason. The client keeps one;
/// `osprey mocap listen` prints it; tests assert on it.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct PacketCounters {
    /// Frames of data decoded successfully.
    pub frames: u64,
    /// Other messages decoded (server info, model definitions, echo replies, …).
    pub other_messages: u64,
    /// Datagrams from an address other than the configured server: ignored.
    pub foreign_source: u64,
    /// Gaps in the frame number sequence (frames Motive numbered but we never saw).
    pub frames_dropped: u64,
    /// Frames whose number was below one already seen (reordered datagrams), dropped.
    pub frames_out_of_order: u64,
    /// Frames whose number was the one last seen: the same frame delivered again (Motive in
    /// multicast also unicasts to registered clients, so each frame arrives twice), dropped.
    pub frames_duplicate: u64,
    /// Frames read in the same drain as a newer one and never decoded: the client hands
    /// over only the newest (`NatNetClient::poll_newest`).
    pub frames_superseded: u64,
    /// Datagrams whose kernel arrival stamp was after the read or implausibly old (the wall
    /// clock stepped in between): stamped at their read instead.
    pub arrival_implausible: u64,
    /// Frames whose ticks gave no plausible latency (running backwards, or beyond
    /// `MAX_SYSTEM_LATENCY_S`: the Motive PC's clock stepped between exposure and transmit).
    /// They are stamped with the last plausible latency instead.
    pub latency_implausible: u64,
    pub truncated: u64,
    pub bad_count: u64,
    pub bad_section_size: u64,
    pub bad_name: u64,
    pub length_mismatch: u64,
    pub unknown_message: u64,
    pub unsupported_version: u64,
    pub other_errors: u64,
}

impl PacketCounters {
    /// Count one rejected datagram under its reason.
    pub fn count_error(&mut self, e: &DecodeError) {
        let slot = match e.kind() {
            ErrorKind::Truncated | ErrorKind::NoHeader => &mut self.truncated,
            ErrorKind::BadCount => &mut self.bad_count,
            ErrorKind::BadSectionSize => &mut self.bad_section_size,
            ErrorKind::BadName => &mut self.bad_name,
            ErrorKind::LengthMismatch => &mut self.length_mismatch,
            ErrorKind::UnknownMessage => &mut self.unknown_message,
            ErrorKind::UnsupportedVersion => &mut self.unsupported_version,
            ErrorKind::UnexpectedMessage
            | ErrorKind::UnknownDescription
            | ErrorKind::BadVersionText => &mut self.other_errors,
        };
        *slot = slot.saturating_add(1);
    }

    /// All rejected datagrams, whatever the reason (foreign sources are ignored, not errors).
    pub fn errors(&self) -> u64 {
        [
            self.truncated,
            self.bad_count,
            self.bad_section_size,
            self.bad_name,
            self.length_mismatch,
            self.unknown_message,
            self.unsupported_version,
            self.other_errors,
        ]
        .iter()
        .fold(0u64, |a, b| a.saturating_add(*b))
    }
}
