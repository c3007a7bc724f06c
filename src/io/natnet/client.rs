//! The NatNet UDP client: command channel, data channel, source filtering and counters.
//!
//! Connection (NatNet SDK `NatNetClient::Connect`): from a command socket bound to
//! `mocap.local_addr:0`, send NAT_CONNECT to `server_addr:command_port`; the server answers
//! NAT_SERVERINFO (version, clock frequency); then NAT_REQUEST_MODELDEF, answered by
//! NAT_MODELDEF (rigid-body names → ids). Frames then arrive
//!
//! * **multicast**: to `multicast_group:data_port`, received on a socket bound to
//!   `0.0.0.0:data_port` (SO_REUSEADDR, so several clients on one host can listen) that has
//!   joined the group on the `local_addr` interface;
//! * **unicast**: to the address the client connected from — its command socket — which the
//!   client keeps registered by sending NAT_KEEPALIVE every `keepalive_period`.
//!
//! Motive in multicast also unicasts each frame to the clients that connected on its
//! command port, so a multicast client commonly receives every frame **twice**, once on each
//! socket. Both sockets are always read, and a frame whose number the client has already
//! seen is a *duplicate*: counted and dropped by its number alone, without decoding.
//!
//! # Never behind the stream
//! The flight loop asks for [`NatNetClient::poll_newest`]: every datagram queued on both
//! sockets is read without blocking (one `poll(2)` for the wait, no timeout per datagram;
//! up to [`MAX_BATCH`] datagrams per `recvmmsg(2)`, each with its own arrival stamp, and
//! the clocks read once per batch), and only the newest frame is decoded and handed over. Older frames in the queue are
//! *superseded* (counted; the work for each is its read, a header check and a buffer swap),
//! duplicates and frames older than one already seen are dropped the same way. A burst after
//! a stall therefore costs one decode, and the loop acts on the newest pose whatever its
//! rate against the stream's. [`NatNetClient::recv_frame`] hands over every frame in order
//! (for `mocap listen` and the preflight's rate count), with the same duplicate filtering.
//!
//! # Three times per frame
//! [`Received`] carries when the datagram **arrived** (the kernel's stamp, see
//! [`super::socket`]), when it was **read**, and the camera **mid-exposure** derived from
//! the arrival and Motive's latency ticks (`arrival − (transmit − mid-exposure)`). The age of
//! a pose is `now − mid-exposure`: a frame that waited in the queue is as old as it is.
//!
//! Datagrams from any host but `server_addr` are ignored and counted (a second Motive on
//! the LAN must not steer the vehicle). Undecodable datagrams are counted by reason and
//! skipped; the client never panics on input. With the command channel blocked, a version
//! given in the config (or `--natnet-version`) lets frames be decoded anyway, without
//! latencies (the clock frequency comes only with the server info).

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, Type};

use crate::config::{MocapConfig, MocapTransport};
use crate::time::{Clock, Stamp};

use super::error::{DecodeError, PacketCounters};
use super::frame::FrameOfData;
use super::message::{self, MessageId};
use super::model_def::ModelDefinitions;
use super::pose::{FrameTiming, LatencyCheck, MocapSample, body_by_name, check_latency};
use super::seen::SeenFrames;
use super::server_info::ServerInfo;
use super::socket::{ArrivalSource, Datagram, MAX_BATCH, StampedSocket, wait_readable};
use super::version::{Layout, NatNetVersion};

/// Largest UDP payload over IPv4.
const MAX_DATAGRAM: usize = 65_507;
/// A frame number this far below the last one means Motive restarted its count.
const RESTART_GAP: i64 = 1000;
/// Receive buffer asked for on both sockets: ≈ 2 s of a 360 Hz stream of one-body frames,
/// so a stall of the reader loses nothing before the drain catches up.
const RECV_BUFFER_BYTES: usize = 1 << 20;

#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// How long to wait for the server info and model definitions when connecting.
    pub reply_timeout: Duration,
    /// Unicast keep-alive period (Motive drops unicast clients it stops hearing from).
    pub keepalive_period: Duration,
    /// Name sent in NAT_CONNECT.
    pub client_name: String,
    /// NatNet version to decode with, overriding the server's (`--natnet-version`); the
    /// config's `mocap.natnet_version` is used when this is `None`.
    pub forced_version: Option<NatNetVersion>,
    /// Count the time a datagram waited in the socket queue (kernel arrival → read, on the
    /// wall clock) into its age on the client's clock: `arrival = read − queue delay`. Off
    /// only for a clock that stands still while datagrams wait — lockstep SITL, whose world
    /// is frozen until the companion answers, so that a wait is no simulated time (and the
    /// stamps stay deterministic). The queue delay is measured and reported either way.
    pub queue_delay_ages: bool,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(1000),
            keepalive_period: Duration::from_millis(1000),
            client_name: "osprey".into(),
            forced_version: None,
            queue_delay_ages: true,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("NatNet {what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: io::Error,
    },
    #[error(
        "no server info from {server} within {timeout_ms} ms: is Motive running with \
         streaming on, and is its command port reachable? If the command channel is blocked, \
         give the NatNet version (--natnet-version X.Y or mocap.natnet_version)"
    )]
    NoServerInfo {
        server: SocketAddrV4,
        timeout_ms: u128,
    },
    #[error(transparent)]
    Decode(#[from] DecodeError),
}

fn io_err(what: &'static str) -> impl FnOnce(io::Error) -> ClientError {
    move |source| ClientError::Io { what, source }
}

/// One decoded frame and its three times.
#[derive(Debug, Clone)]
pub struct Received {
    pub frame: FrameOfData,
    /// Local clock when the datagram was read.
    pub rx: Stamp,
    /// The same instant on the wall (monotonic) clock: the start of the read → setpoint
    /// latency whatever clock the run uses (a simulated clock does not move within a tick).
    pub rx_wall: Instant,
    /// When the datagram reached this host's socket, on the local clock: `rx − queue_delay`.
    pub arrival: Stamp,
    /// Whether `arrival` is the kernel's stamp or (where there is none) the read time.
    pub arrival_source: ArrivalSource,
    /// Arrival → read, s: how long the datagram waited in the socket queue.
    pub queue_delay_s: f64,
    /// Camera mid-exposure on the local clock: `arrival − system latency`; `None` without
    /// the server's clock frequency.
    pub capture: Option<Stamp>,
    pub timing: Option<FrameTiming>,
    pub source: SocketAddr,
}

/// What one drain of the sockets found ([`NatNetClient::poll_newest`], [`NatNetClient::flush`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DrainStats {
    /// Datagrams read, of every kind.
    pub datagrams: u32,
    /// Frames newer than every frame seen before (the newest of them is handed over).
    pub new_frames: u32,
    /// New frames overtaken by a newer one in the same drain.
    pub superseded: u32,
    pub duplicates: u32,
    pub out_of_order: u32,
    /// Bytes queued on both sockets before the drain (kernel accounting, `ss -m`'s `r`).
    pub queued_bytes: Option<u64>,
    /// The longest any datagram of the drain had waited in the queue (kernel arrival →
    /// read), s: how far behind its stream the reader was.
    pub max_queue_delay_s: f64,
}

impl DrainStats {
    /// Add another drain's counts; the queue depth is the deepest seen.
    fn add(&mut self, o: &DrainStats) {
        self.datagrams += o.datagrams;
        self.new_frames += o.new_frames;
        self.superseded += o.superseded;
        self.duplicates += o.duplicates;
        self.out_of_order += o.out_of_order;
        self.max_queue_delay_s = self.max_queue_delay_s.max(o.max_queue_delay_s);
        self.queued_bytes = match (self.queued_bytes, o.queued_bytes) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }
}

/// The newest candidate of a drain: its datagram is held in `NatNetClient::best` until
/// the drain ends and it is decoded.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    len: usize,
    dg: Datagram,
    rx: Stamp,
    rx_wall: Instant,
}

pub struct NatNetClient {
    cfg: MocapConfig,
    opts: ClientOptions,
    clock: Arc<dyn Clock>,
    cmd: StampedSocket,
    data: Option<StampedSocket>,
    server_cmd: SocketAddrV4,
    version: NatNetVersion,
    layout: Layout,
    server_info: Option<ServerInfo>,
    models: ModelDefinitions,
    counters: PacketCounters,
    /// The highest frame number seen (delivered or superseded): anything at or below it is
    /// a duplicate or out of order.
    last_seen: Option<i32>,
    /// The recent frame numbers seen, so that a late second copy is told from a frame that
    /// was never seen.
    seen: SeenFrames,
    /// The highest frame number delivered (decoded and handed over).
    last_delivered: Option<i32>,
    /// The last plausible system latency, s: what a frame straddling a step of the
    /// server's clock is stamped with.
    last_latency_s: Option<f64>,
    last_keepalive: Instant,
    last_modeldef_request: Option<Instant>,
    last_drain: DrainStats,
    buf: Vec<u8>,
    /// The drain's newest frame so far (swapped with `buf` or a batch slot, never copied).
    best: Vec<u8>,
    /// A drain's batched reads: datagram `i` of a batch lands in `batch[i]`, its facts in
    /// `batch_got[i]`. (Zeroed allocations: pages are touched only as datagrams fill them.)
    batch: Vec<Vec<u8>>,
    batch_got: Vec<Datagram>,
    out: Vec<u8>,
}

impl std::fmt::Debug for NatNetClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NatNetClient")
            .field("server", &self.server_cmd)
            .field("version", &self.version)
            .field("transport", &self.cfg.transport)
            .finish_non_exhaustive()
    }
}

/// What one datagram was, once its header was looked at.
enum Sorted {
    /// Not from the server, a command reply, or undecodable: handled and counted.
    Other,
    Duplicate,
    OutOfOrder,
    /// A frame newer than any seen.
    NewFrame,
}

impl NatNetClient {
    /// Open the sockets, connect on the command channel, learn the version, clock and
    /// rigid bodies. Fails if no server info arrives and no version was given.
    pub fn connect(
        cfg: &MocapConfig,
        opts: ClientOptions,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, ClientError> {
        let forced = match (opts.forced_version, &cfg.natnet_version) {
            (Some(v), _) => Some(v),
            (None, Some(text)) => Some(NatNetVersion::parse(text)?),
            (None, None) => None,
        };
        if let Some(v) = forced {
            v.layout()?;
        }
        let cmd = command_socket(cfg)?;
        let data = match cfg.transport {
            MocapTransport::Multicast => Some(multicast_socket(cfg)?),
            MocapTransport::Unicast => None,
        };
        let server_cmd = SocketAddrV4::new(cfg.server_addr, cfg.command_port);
        let version = forced.unwrap_or(NatNetVersion::V3_0);
        let mut client = NatNetClient {
            cfg: cfg.clone(),
            clock,
            cmd,
            data,
            server_cmd,
            version,
            layout: version.layout()?,
            server_info: None,
            models: ModelDefinitions::default(),
            counters: PacketCounters::default(),
            last_seen: None,
            seen: SeenFrames::default(),
            last_delivered: None,
            last_latency_s: None,
            last_keepalive: Instant::now(),
            last_modeldef_request: None,
            last_drain: DrainStats::default(),
            buf: vec![0u8; MAX_DATAGRAM],
            best: vec![0u8; MAX_DATAGRAM],
            batch: (0..MAX_BATCH).map(|_| vec![0u8; MAX_DATAGRAM]).collect(),
            batch_got: Vec::with_capacity(MAX_BATCH),
            out: Vec::with_capacity(512),
            opts,
        };
        client.handshake(forced)?;
        Ok(client)
    }

    fn handshake(&mut self, forced: Option<NatNetVersion>) -> Result<(), ClientError> {
        message::encode_connect(&self.opts.client_name, NatNetVersion::V4_1, &mut self.out);
        self.send_command()?;
        let deadline = Instant::now() + self.opts.reply_timeout;
        while self.server_info.is_none() && Instant::now() < deadline {
            self.poll_command(deadline.saturating_duration_since(Instant::now()))?;
        }
        match (&self.server_info, forced) {
            (_, Some(v)) => self.set_version(v)?,
            (Some(info), None) => {
                let v = info.version();
                self.set_version(v)?;
            }
            (None, None) => {
                return Err(ClientError::NoServerInfo {
                    server: self.server_cmd,
                    timeout_ms: self.opts.reply_timeout.as_millis(),
                });
            }
        }
        self.request_model_definitions()?;
        let deadline = Instant::now() + self.opts.reply_timeout;
        let have = self.counters.other_messages;
        while self.models.rigid_bodies.is_empty()
            && self.counters.other_messages == have
            && Instant::now() < deadline
        {
            self.poll_command(deadline.saturating_duration_since(Instant::now()))?;
        }
        Ok(())
    }

    fn set_version(&mut self, v: NatNetVersion) -> Result<(), ClientError> {
        self.layout = v.layout()?;
        self.version = v;
        Ok(())
    }

    fn send_command(&mut self) -> Result<(), ClientError> {
        self.cmd
            .send_to(&self.out, SocketAddr::V4(self.server_cmd))
            .map_err(io_err("send on command socket"))?;
        Ok(())
    }

    /// Ask for the model definitions again (the client does this by itself when a frame
    /// says the tracked models changed, at most once a second).
    pub fn request_model_definitions(&mut self) -> Result<(), ClientError> {
        message::encode_empty(MessageId::RequestModelDef, &mut self.out);
        self.last_modeldef_request = Some(Instant::now());
        self.send_command()
    }

    /// Connecting: wait up to `timeout` on the command socket and handle what came (frames
    /// that arrive meanwhile are seen and dropped: nobody is flying yet).
    fn poll_command(&mut self, timeout: Duration) -> Result<(), ClientError> {
        if !wait_readable(&[&self.cmd], timeout).map_err(io_err("wait on command socket"))? {
            return Ok(());
        }
        while let Some(dg) = self
            .cmd
            .try_recv(&mut self.buf)
            .map_err(io_err("receive on command socket"))?
        {
            if let Sorted::NewFrame = self.sort(&dg) {
                self.counters.frames_superseded += 1;
            }
        }
        Ok(())
    }

    fn sockets(&self) -> Vec<&StampedSocket> {
        let mut v = vec![&self.cmd];
        v.extend(self.data.as_ref());
        v
    }

    /// Wait up to `timeout` for a datagram on either socket.
    fn wait(&self, timeout: Duration) -> Result<bool, ClientError> {
        wait_readable(&self.sockets(), timeout).map_err(io_err("wait on NatNet sockets"))
    }

    /// Read one queued datagram from either socket (the data socket first), without waiting.
    fn read_one(&mut self) -> Result<Option<Datagram>, ClientError> {
        if let Some(d) = self.data.as_mut() {
            if let Some(dg) = d
                .try_recv(&mut self.buf)
                .map_err(io_err("receive on data socket"))?
            {
                return Ok(Some(dg));
            }
        }
        self.cmd
            .try_recv(&mut self.buf)
            .map_err(io_err("receive on command socket"))
    }

    /// Account for the datagram in `self.buf[..dg.len]` (see [`Self::sort_in`]).
    fn sort(&mut self, dg: &Datagram) -> Sorted {
        let buf = std::mem::take(&mut self.buf);
        let sorted = self.sort_in(dg, &buf);
        self.buf = buf;
        sorted
    }

    /// Account for the datagram in `buf[..dg.len]`: command replies are decoded and
    /// stored, frames are sorted by their number (read from the first payload bytes, without
    /// decoding the frame).
    fn sort_in(&mut self, dg: &Datagram, buf: &[u8]) -> Sorted {
        if !self.is_server(dg.src) {
            self.counters.foreign_source += 1;
            return Sorted::Other;
        }
        if dg.stamp_implausible {
            self.counters.arrival_implausible += 1;
        }
        match message::split(buf.get(..dg.len).unwrap_or(&[])) {
            Ok((MessageId::FrameOfData, payload)) => match payload.first_chunk::<4>() {
                Some(b) => self.sort_frame(i32::from_le_bytes(*b)),
                None => {
                    self.counters.truncated += 1;
                    Sorted::Other
                }
            },
            Ok((id, payload)) => {
                match self.decode_command(id, payload) {
                    Ok(()) => self.counters.other_messages += 1,
                    Err(e) => self.counters.count_error(&e),
                }
                Sorted::Other
            }
            Err(e) => {
                self.counters.count_error(&e);
                Sorted::Other
            }
        }
    }

    fn sort_frame(&mut self, n: i32) -> Sorted {
        let (n64, seen) = (i64::from(n), self.last_seen.map(i64::from));
        if let Some(prev) = seen {
            if n64 <= prev && prev - n64 < RESTART_GAP {
                // Seen already (a second copy, whichever socket it came on and however late)
                // or never seen but older than one that was (reordered on the way).
                if self.seen.contains(n64) {
                    self.counters.frames_duplicate += 1;
                    return Sorted::Duplicate;
                }
                self.seen.insert(n64);
                self.counters.frames_out_of_order += 1;
                return Sorted::OutOfOrder;
            }
            if n64 > prev + 1 && n64 - prev < RESTART_GAP * 100 {
                self.counters.frames_dropped += (n64 - prev - 1) as u64;
            }
            if n64 <= prev {
                // Motive restarted its count.
                self.seen.clear();
            }
        }
        self.seen.insert(n64);
        self.last_seen = Some(n);
        Sorted::NewFrame
    }

    fn decode_command(&mut self, id: MessageId, payload: &[u8]) -> Result<(), DecodeError> {
        match id {
            MessageId::ServerInfo => {
                let info = ServerInfo::decode(payload)?;
                info.version().layout()?;
                self.server_info = Some(info);
            }
            MessageId::ModelDef => {
                self.models = ModelDefinitions::decode(payload, self.version)?;
            }
            _ => {}
        }
        Ok(())
    }

    /// Read every datagram queued on both sockets, without waiting, and hand over the
    /// newest frame among them (`None` if no new frame came). See the module docs.
    pub fn drain(&mut self) -> Result<Option<Received>, ClientError> {
        self.maybe_keepalive()?;
        let mut st = DrainStats {
            queued_bytes: self.queued_bytes(),
            ..DrainStats::default()
        };
        let mut best: Option<Candidate> = None;
        // Each socket until it runs dry, a batch per system call (a batch that comes back
        // short means the queue is empty: no further call to learn it). Frames are sorted
        // by their number, so which socket is read first does not matter.
        for data in [true, false] {
            loop {
                let sock = match (data, self.data.as_mut()) {
                    (true, Some(d)) => d,
                    (true, None) => break,
                    (false, _) => &mut self.cmd,
                };
                let n = sock
                    .try_recv_batch(&mut self.batch, &mut self.batch_got)
                    .map_err(io_err(if data {
                        "receive on data socket"
                    } else {
                        "receive on command socket"
                    }))?;
                if n == 0 {
                    break;
                }
                // The batch's read time, on both clocks, taken once after the read (as the
                // socket took its wall-clock reading for the queue delays).
                let (rx, rx_wall) = (self.clock.now(), Instant::now());
                for i in 0..n {
                    let Some(&dg) = self.batch_got.get(i) else {
                        break;
                    };
                    st.datagrams += 1;
                    st.max_queue_delay_s = st.max_queue_delay_s.max(dg.queue_delay_s);
                    let slot = std::mem::take(&mut self.batch[i]);
                    let sorted = self.sort_in(&dg, &slot);
                    self.batch[i] = slot;
                    match sorted {
                        Sorted::NewFrame => {
                            st.new_frames += 1;
                            if best.is_some() {
                                st.superseded += 1;
                                self.counters.frames_superseded += 1;
                            }
                            std::mem::swap(&mut self.batch[i], &mut self.best);
                            best = Some(Candidate {
                                len: dg.len,
                                dg,
                                rx,
                                rx_wall,
                            });
                        }
                        Sorted::Duplicate => st.duplicates += 1,
                        Sorted::OutOfOrder => st.out_of_order += 1,
                        Sorted::Other => {}
                    }
                }
                if n < self.batch.len().min(MAX_BATCH) {
                    break;
                }
            }
        }
        self.last_drain = st;
        Ok(best.and_then(|c| self.deliver(c)))
    }

    /// Wait up to `timeout` for datagrams, then [`drain`](Self::drain): the newest frame
    /// that came, or `None` if none did. Returns as soon as something was read.
    pub fn poll_newest(&mut self, timeout: Duration) -> Result<Option<Received>, ClientError> {
        let deadline = Instant::now() + timeout;
        let mut total = DrainStats::default();
        loop {
            let got = self.drain()?;
            // What every drain of this wait found (datagrams that brought no new frame —
            // duplicates, replies — are read in drains that return nothing).
            total.add(&self.last_drain);
            self.last_drain = total;
            if let Some(r) = got {
                return Ok(Some(r));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Keep-alives are due every `keepalive_period`, whatever the stream does.
            let left = left.min(self.opts.keepalive_period);
            if !self.wait(left)? && Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Read and discard everything queued (the start of a flight: frames that arrived
    /// while the preflight and the devices came up are old news). Returns what it found.
    pub fn flush(&mut self) -> Result<DrainStats, ClientError> {
        let mut total = DrainStats::default();
        // Until a drain finds nothing: a fast stream may refill the queue while it is read.
        for _ in 0..64 {
            let found = self.drain()?;
            let st = self.last_drain;
            total.add(&st);
            // The newest frame of each drain is thrown away too.
            total.superseded += u32::from(found.is_some());
            if st.datagrams == 0 {
                break;
            }
        }
        self.last_drain = total;
        Ok(total)
    }

    /// The next frame in order, waiting up to `timeout`; `Ok(None)` if none came. For
    /// consumers that want every frame (`mocap listen`, the preflight's rate count):
    /// duplicates and frames older than one already handed over are counted and skipped.
    pub fn recv_frame(&mut self, timeout: Duration) -> Result<Option<Received>, ClientError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.maybe_keepalive()?;
            while let Some(dg) = self.read_one()? {
                if let Sorted::NewFrame = self.sort(&dg) {
                    let c = Candidate {
                        len: dg.len,
                        dg,
                        rx: self.clock.now(),
                        rx_wall: Instant::now(),
                    };
                    std::mem::swap(&mut self.buf, &mut self.best);
                    if let Some(r) = self.deliver(c) {
                        return Ok(Some(r));
                    }
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.wait(left.min(self.opts.keepalive_period))?;
        }
    }

    /// Decode the candidate held in `self.best` and stamp it; a frame that fails to
    /// decode is counted, and the order check falls back to the last frame handed over.
    fn deliver(&mut self, c: Candidate) -> Option<Received> {
        let mut frame = FrameOfData::default();
        let decoded = message::split(self.best.get(..c.len).unwrap_or(&[])).and_then(|(_, p)| {
            frame.decode_into(p, self.layout)?;
            Ok(())
        });
        if let Err(e) = decoded {
            self.counters.count_error(&e);
            // Let the frames after it in (its number may be garbage).
            self.last_seen = self.last_delivered;
            self.seen.clear();
            return None;
        }
        self.counters.frames += 1;
        self.last_delivered = Some(frame.frame_number);
        if frame.suffix.tracked_models_changed()
            && self
                .last_modeldef_request
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            // Best effort: the reply is picked up by later reads.
            let _ = self.request_model_definitions();
        }
        // Mid-exposure on the local clock. A frame that straddled a step of Motive's clock
        // carries the step as its "latency" (+1 h: a capture stamp an hour old; −1 h: ticks
        // running backwards); it is stamped with the last plausible latency instead, and
        // counted (the pose itself is good).
        let (timing, latency_s) = match check_latency(&frame.suffix, self.clock_hz()) {
            LatencyCheck::Unknown => (None, None),
            LatencyCheck::Plausible(t) => {
                self.last_latency_s = Some(t.system_latency_s);
                (Some(t), Some(t.system_latency_s))
            }
            LatencyCheck::Implausible { .. } => {
                self.counters.latency_implausible += 1;
                (None, self.last_latency_s)
            }
        };
        let waited_s = if self.opts.queue_delay_ages {
            c.dg.queue_delay_s
        } else {
            0.0
        };
        let arrival = Stamp {
            ns: c.rx.ns.saturating_sub((waited_s * 1e9) as u64),
        };
        let capture = latency_s.map(|l| Stamp {
            ns: arrival.ns.saturating_sub((l.max(0.0) * 1e9) as u64),
        });
        Some(Received {
            frame,
            rx: c.rx,
            rx_wall: c.rx_wall,
            arrival,
            arrival_source: c.dg.arrival,
            queue_delay_s: c.dg.queue_delay_s,
            capture,
            timing,
            source: c.dg.src,
        })
    }

    fn maybe_keepalive(&mut self) -> Result<(), ClientError> {
        if self.cfg.transport == MocapTransport::Unicast
            && self.last_keepalive.elapsed() >= self.opts.keepalive_period
        {
            message::encode_empty(MessageId::KeepAlive, &mut self.out);
            self.send_command()?;
            self.last_keepalive = Instant::now();
        }
        Ok(())
    }

    fn is_server(&self, src: SocketAddr) -> bool {
        let want = self.cfg.server_addr;
        want.is_unspecified() || src.ip() == IpAddr::V4(want)
    }

    /// The configured vehicle (and target) of a received frame, in the world frame, by the
    /// names in `mocap.vehicle_body` / `mocap.target_body`.
    pub fn sample(&self, r: &Received) -> MocapSample {
        let up = self.cfg.up_axis;
        let bodies = &r.frame.rigid_bodies;
        MocapSample {
            frame_number: r.frame.frame_number,
            capture: r.capture,
            rx: r.rx,
            arrival: r.arrival,
            system_latency_s: r.timing.map(|t| t.system_latency_s),
            vehicle: body_by_name(bodies, &self.models, &self.cfg.vehicle_body, up),
            target: self
                .cfg
                .target_body
                .as_deref()
                .map(|name| body_by_name(bodies, &self.models, name, up)),
        }
    }

    pub fn version(&self) -> NatNetVersion {
        self.version
    }
    pub fn server_info(&self) -> Option<&ServerInfo> {
        self.server_info.as_ref()
    }
    pub fn models(&self) -> &ModelDefinitions {
        &self.models
    }
    pub fn counters(&self) -> &PacketCounters {
        &self.counters
    }
    /// What the last [`drain`](Self::drain) (or [`flush`](Self::flush)) found.
    pub fn last_drain(&self) -> DrainStats {
        self.last_drain
    }
    pub fn clock_hz(&self) -> Option<u64> {
        self.server_info.as_ref().and_then(|i| i.clock_hz)
    }
    /// Local address of the command socket (where unicast frames arrive).
    pub fn command_local_addr(&self) -> Option<SocketAddr> {
        self.cmd.local_addr().ok()
    }
    /// Where arrival times come from (kernel stamps, or the read time where there are none).
    pub fn arrival_source(&self) -> ArrivalSource {
        self.cmd.arrival_source()
    }
    /// Bytes queued on the client's sockets now (`None` where the platform does not say).
    pub fn queued_bytes(&self) -> Option<u64> {
        self.sockets()
            .iter()
            .map(|s| s.queued_bytes())
            .try_fold(0u64, |a, b| b.map(|b| a + b))
    }
    /// The receive buffer of the socket frames arrive on, bytes (what the queue can hold).
    pub fn receive_buffer_bytes(&self) -> Option<u64> {
        self.data
            .as_ref()
            .unwrap_or(&self.cmd)
            .receive_buffer_bytes()
    }
    /// Datagrams the kernel dropped on the client's full sockets (`None` where not counted).
    pub fn kernel_drops(&self) -> Option<u64> {
        self.sockets()
            .iter()
            .map(|s| s.kernel_drops())
            .try_fold(0u64, |a, b| b.map(|b| a + u64::from(b)))
    }
}

fn command_socket(cfg: &MocapConfig) -> Result<StampedSocket, ClientError> {
    let s = UdpSocket::bind(SocketAddrV4::new(cfg.local_addr, 0))
        .map_err(io_err("bind command socket"))?;
    // Unicast frames arrive here (and in multicast, Motive's unicast copies): a burst while
    // the reader is busy must not overflow the default ~200 kB.
    let _ = socket2::SockRef::from(&s).set_recv_buffer_size(RECV_BUFFER_BYTES);
    StampedSocket::new(s).map_err(io_err("configure command socket"))
}

fn multicast_socket(cfg: &MocapConfig) -> Result<StampedSocket, ClientError> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(io_err("create data socket"))?;
    s.set_reuse_address(true)
        .map_err(io_err("set SO_REUSEADDR on data socket"))?;
    // Best effort: a larger buffer absorbs bursts when the flight loop is briefly busy.
    let _ = s.set_recv_buffer_size(RECV_BUFFER_BYTES);
    s.bind(&SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, cfg.data_port).into())
        .map_err(io_err("bind data socket"))?;
    s.join_multicast_v4(&cfg.multicast_group, &cfg.local_addr)
        .map_err(io_err("join the multicast group (check mocap.local_addr)"))?;
    StampedSocket::new(s.into()).map_err(io_err("configure data socket"))
}
