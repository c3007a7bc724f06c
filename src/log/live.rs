//! Live telemetry: the flight log's channels served over the Foxglove WebSocket protocol
//! (the `foxglove` crate's server), so Foxglove connects to `ws://ADDR:PORT` and plots the
//! flight while it flies.
//!
//! # Where it sits
//!
//! ```text
//! control loop ──try_send──▶ log queue ──▶ writer thread ──▶ MCAP file
//!                                              │ try_send (moves the encoded bytes)
//!                                              ▼
//!                                         live queue ──▶ live thread ──▶ server ──▶ clients
//! ```
//!
//! The control loop never sees the server: it hands its tick to the log queue as before. The
//! writer thread, after writing a message to the file, moves the same bytes into the live
//! queue with `try_send`; a full queue drops the message and counts it (`live_dropped`), so
//! neither the log nor the loop waits on a client. The live thread publishes on its own
//! `foxglove::Context`, with the log's topics, encodings and schemas, and the same log
//! times: a client sees exactly the messages the file gets, at the same rates.
//!
//! Behind the server each client has an outbox of [`LiveOptions::client_backlog`] messages
//! (the crate's design): a client that falls further behind loses the oldest ones there.
//! The crate does not count those, so the summary can only count Osprey's own queue; the
//! outbox is sized to ten seconds of the stream so that only a client stalled for that long
//! loses anything.
//!
//! The server's tokio runtime has one worker thread, and it and the live thread leave
//! real-time scheduling as they start (`runtime::sched`), as the log writer does: a
//! `SCHED_FIFO` process's threads inherit its policy, and a WebSocket burst must not hold a
//! core the control loop needs.
//!
//! Loopback (`127.0.0.1:8765`) is the default address; any other is the user's explicit
//! choice and is reported as such by the caller ([`LiveOptions::is_loopback`]).

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::Duration;

use foxglove::Schema;

#[cfg(feature = "live")]
mod server;
#[cfg(feature = "live")]
pub use server::{Live, LiveWatch};

/// The default address: loopback, Foxglove's usual port.
pub const DEFAULT_ADDR: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 8765);

/// How the live server runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveOptions {
    pub addr: SocketAddr,
    /// Osprey's queue between the writer and the server, messages. 16384 is about ten
    /// seconds of a 120 Hz flight's fourteen channels.
    pub queue_len: usize,
    /// Each client's outbox in the server, messages (see the module docs).
    pub client_backlog: usize,
    /// Before the flight starts, wait up to this long for a client to subscribe (then half a
    /// second more, for the rest of its subscriptions): a SITL flight in lockstep is over in
    /// seconds, before anyone could open Foxglove. The caller waits
    /// (`FlightLog::wait_for_live_client`), after it has told the user the address.
    pub wait_for_client: Option<Duration>,
}

impl LiveOptions {
    pub fn new(addr: SocketAddr) -> Self {
        Self {
            addr,
            queue_len: 16_384,
            client_backlog: 16_384,
            wait_for_client: None,
        }
    }

    /// Only this machine can connect.
    pub fn is_loopback(&self) -> bool {
        self.addr.ip().is_loopback()
    }

    /// Bind the address and let it go: a port already taken (or an address that is not
    /// this machine's) refuses the flight before any device is touched, instead of after
    /// the arm's torque is on. (The server binds again when the log opens.)
    pub fn probe(&self) -> Result<(), LiveError> {
        std::net::TcpListener::bind(self.addr)
            .map(drop)
            .map_err(|source| LiveError::Probe {
                addr: self.addr,
                source,
            })
    }
}

impl Default for LiveOptions {
    fn default() -> Self {
        Self::new(DEFAULT_ADDR)
    }
}

/// Why the live server did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("live telemetry: cannot start the server's runtime")]
    Runtime(#[source] io::Error),
    #[error("live telemetry: cannot serve on {addr} (address in use, or not this machine's?)")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("live telemetry: cannot create channel {topic}")]
    Channel {
        topic: String,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("live telemetry: cannot serve on {addr} (address in use, or not this machine's?)")]
    Probe {
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    #[error("live telemetry: cannot start the live thread")]
    Spawn(#[source] io::Error),
    #[error("live telemetry: this build has no live server (osprey-lib without feature `live`)")]
    NotBuilt,
}

/// What the live server did, for the end of the flight.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveSummary {
    /// The address it served on (with the port the system chose, for port 0).
    pub addr: SocketAddr,
    /// Messages handed to the server.
    pub published: u64,
    /// Messages Osprey's queue dropped because the server fell behind.
    pub dropped: u64,
    /// Most clients connected at once.
    pub clients_peak: u64,
    /// Channel subscriptions made over the flight.
    pub subscriptions: u64,
    /// Whether a client had subscribed when the flight started (with `wait_for_client`).
    pub waited_for_client: Option<bool>,
}

/// One channel as the log writes it.
pub struct LiveChannel {
    pub topic: String,
    pub message_encoding: String,
    pub schema: Option<Schema>,
}

/// Without the `live` feature: a server that cannot be started (`LiveError::NotBuilt`).
#[cfg(not(feature = "live"))]
pub struct Live(std::convert::Infallible);

#[cfg(not(feature = "live"))]
impl Live {
    pub fn start(_opts: &LiveOptions, _channels: &[LiveChannel]) -> Result<Self, LiveError> {
        Err(LiveError::NotBuilt)
    }
    pub fn addr(&self) -> SocketAddr {
        match self.0 {}
    }
    pub fn forward(&self, _channel: usize, _bytes: Vec<u8>, _log_time: u64) {
        match self.0 {}
    }
    pub fn finish(self) -> LiveSummary {
        match self.0 {}
    }
    pub fn watch(&self) -> LiveWatch {
        match self.0 {}
    }
}

#[cfg(not(feature = "live"))]
pub struct LiveWatch(std::convert::Infallible);

#[cfg(not(feature = "live"))]
impl LiveWatch {
    pub fn wait_for_client(&self, _limit: Duration) -> bool {
        match self.0 {}
    }
}
