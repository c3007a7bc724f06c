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
use super::server_info::ServerInfo;
use super::version::{Layout, NatNetVersion};

/// Largest UDP payload over IPv4.
const MAX_DATAGRAM: usize = 65_507;
/// Poll period of the command socket while waiting on the multicast data socket.
const COMMAND_POLL: Duration = Duration::from_millis(10);
/// A frame number this far below the last one means Motive restarted its count.
const RESTART_GAP: i64 = 1000;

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
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(1000),
            keepalive_period: Duration::from_millis(1000),
            client_name: "osprey".into(),
            forced_version: None,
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

/// One decoded frame and when it arrived.
#[derive(Debug, Clone)]
pub struct Received {
    pub frame: FrameOfData,
    /// Local clock when the datagram was read.
    pub rx: Stamp,
    /// The same instant on the wall (monotonic) clock: the start of the mocap → setpoint
    /// latency whatever clock the run uses (a simulated clock does not move within a tick).
    pub rx_wall: Instant,
    /// Camera mid-exposure on the local clock: `rx − system latency`; `None` without the
    /// server's clock frequency.
    pub capture: Option<Stamp>,
    pub timing: Option<FrameTiming>,
    pub source: SocketAddr,
}

pub struct NatNetClient {
    cfg: MocapConfig,
    opts: ClientOptions,
    clock: Arc<dyn Clock>,
    cmd: UdpSocket,
    data: Option<UdpSocket>,
    server_cmd: SocketAddrV4,
    version: NatNetVersion,
    layout: Layout,
    server_info: Option<ServerInfo>,
    models: ModelDefinitions,
    counters: PacketCounters,
    last_frame_number: Option<i32>,
    /// The last plausible system latency, s: what a frame straddling a step of the
    /// server's clock is stamped with.
    last_latency_s: Option<f64>,
    last_keepalive: Instant,
    last_modeldef_request: Option<Instant>,
    buf: Vec<u8>,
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
        let cmd = UdpSocket::bind(SocketAddrV4::new(cfg.local_addr, 0))
            .map_err(io_err("bind command socket"))?;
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
            last_frame_number: None,
            last_latency_s: None,
            last_keepalive: Instant::now(),
            last_modeldef_request: None,
            buf: vec![0u8; MAX_DATAGRAM],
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
            .send_to(&self.out, self.server_cmd)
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

    /// Wait up to `timeout` on the command socket and handle one datagram; frames arriving
    /// there (unicast) are returned.
    fn poll_command(&mut self, timeout: Duration) -> Result<Option<Received>, ClientError> {
        let t = timeout.max(Duration::from_micros(100));
        self.cmd
            .set_read_timeout(Some(t))
            .map_err(io_err("set command socket timeout"))?;
        match self.cmd.recv_from(&mut self.buf) {
            Ok((n, src)) => Ok(self.handle(n, src)),
            Err(e) if is_timeout(&e) => Ok(None),
            // A port-unreachable ICMP from a server that is not up yet shows as a refused
            // receive on Linux: not fatal, the next connect or keep-alive retries.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(io_err("receive on command socket")(e)),
        }
    }

    /// The next frame of data, waiting up to `timeout`; `Ok(None)` if none came. Command
    /// replies, foreign and undecodable datagrams are handled and counted on the way.
    pub fn recv_frame(&mut self, timeout: Duration) -> Result<Option<Received>, ClientError> {
        let deadline = Instant::now() + timeout;
        loop {
            self.maybe_keepalive()?;
            let left = deadline.saturating_duration_since(Instant::now());
            let got = match self.data.take() {
                None => self.poll_command(left.min(self.opts.keepalive_period))?,
                Some(data) => {
                    let r = self.poll_data(&data, left.min(COMMAND_POLL));
                    self.data = Some(data);
                    match r? {
                        Some(f) => Some(f),
                        None => self.poll_command(Duration::from_micros(100))?,
                    }
                }
            };
            if got.is_some() {
                return Ok(got);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn poll_data(
        &mut self,
        data: &UdpSocket,
        t: Duration,
    ) -> Result<Option<Received>, ClientError> {
        data.set_read_timeout(Some(t.max(Duration::from_micros(100))))
            .map_err(io_err("set data socket timeout"))?;
        match data.recv_from(&mut self.buf) {
            Ok((n, src)) => Ok(self.handle(n, src)),
            Err(e) if is_timeout(&e) => Ok(None),
            Err(e) => Err(io_err("receive on data socket")(e)),
        }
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

    /// Decode and account for one datagram held in `self.buf[..n]`.
    fn handle(&mut self, n: usize, src: SocketAddr) -> Option<Received> {
        let rx = self.clock.now();
        let rx_wall = Instant::now();
        if !self.is_server(src) {
            self.counters.foreign_source += 1;
            return None;
        }
        let buf = std::mem::take(&mut self.buf);
        let decoded = self.decode(buf.get(..n).unwrap_or(&[]));
        self.buf = buf;
        match decoded {
            Ok(Some(frame)) => self.accept_frame(frame, rx, rx_wall, src),
            Ok(None) => {
                self.counters.other_messages += 1;
                None
            }
            Err(e) => {
                self.counters.count_error(&e);
                None
            }
        }
    }

    fn decode(&mut self, datagram: &[u8]) -> Result<Option<FrameOfData>, DecodeError> {
        let (id, payload) = message::split(datagram)?;
        match id {
            MessageId::FrameOfData => {
                let mut f = FrameOfData::default();
                f.decode_into(payload, self.layout)?;
                Ok(Some(f))
            }
            MessageId::ServerInfo => {
                let info = ServerInfo::decode(payload)?;
                info.version().layout()?;
                self.server_info = Some(info);
                Ok(None)
            }
            MessageId::ModelDef => {
                self.models = ModelDefinitions::decode(payload, self.version)?;
                Ok(None)
            }
            _ => Ok(None),
        }
    }

    fn accept_frame(
        &mut self,
        frame: FrameOfData,
        rx: Stamp,
        rx_wall: Instant,
        src: SocketAddr,
    ) -> Option<Received> {
        let n = i64::from(frame.frame_number);
        if let Some(prev) = self.last_frame_number.map(i64::from) {
            if n <= prev && prev - n < RESTART_GAP {
                self.counters.frames_out_of_order += 1;
                return None;
            }
            if n > prev + 1 && n - prev < RESTART_GAP * 100 {
                self.counters.frames_dropped += (n - prev - 1) as u64;
            }
        }
        self.last_frame_number = Some(frame.frame_number);
        self.counters.frames += 1;
        if frame.suffix.tracked_models_changed()
            && self
                .last_modeldef_request
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            // Best effort: the reply is picked up by later polls.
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
        let capture = latency_s.map(|l| Stamp {
            ns: rx.ns.saturating_sub((l.max(0.0) * 1e9) as u64),
        });
        Some(Received {
            frame,
            rx,
            rx_wall,
            capture,
            timing,
            source: src,
        })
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
    pub fn clock_hz(&self) -> Option<u64> {
        self.server_info.as_ref().and_then(|i| i.clock_hz)
    }
    /// Local address of the command socket (where unicast frames arrive).
    pub fn command_local_addr(&self) -> Option<SocketAddr> {
        self.cmd.local_addr().ok()
    }
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

fn multicast_socket(cfg: &MocapConfig) -> Result<UdpSocket, ClientError> {
    let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
        .map_err(io_err("create data socket"))?;
    s.set_reuse_address(true)
        .map_err(io_err("set SO_REUSEADDR on data socket"))?;
    // Best effort: a larger buffer absorbs bursts when the flight loop is briefly busy.
    let _ = s.set_recv_buffer_size(1 << 20);
    s.bind(&SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, cfg.data_port).into())
        .map_err(io_err("bind data socket"))?;
    s.join_multicast_v4(&cfg.multicast_group, &cfg.local_addr)
        .map_err(io_err("join the multicast group (check mocap.local_addr)"))?;
    Ok(s.into())
}
