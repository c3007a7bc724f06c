//! The emulated Motive server: command channel, frame composition, real-time streaming.

use std::collections::BTreeMap;
use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use osprey::frames::{
    UpAxis, motive_pos_from_world, motive_quat_from_world, motive_xyzw_from_quat,
};
use osprey::io::natnet::frame::{LabeledMarker, MarkerExtras};
use osprey::io::natnet::message::{self, MessageId};
use osprey::io::natnet::{
    FrameOfData, ModelDefinitions, NatNetVersion, RigidBodyData, RigidBodyDescription, ServerInfo,
};

use super::rng::Rng;
use super::source::{PoseSource, SourcePose};

/// How frames leave the server (Motive → Streaming → Transmission Type).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// To `group:data_port`, sent out of `interface` (127.0.0.1 for loopback tests, with
    /// IP_MULTICAST_LOOP on so local receivers see it).
    Multicast {
        group: Ipv4Addr,
        interface: Ipv4Addr,
    },
    /// To every client that sent NAT_CONNECT, at the address it connected from, for as long
    /// as it keeps sending NAT_KEEPALIVE (or any command) within [`UNICAST_CLIENT_TIMEOUT`].
    Unicast,
}

/// A unicast client not heard from for this long is dropped.
pub const UNICAST_CLIENT_TIMEOUT: Duration = Duration::from_secs(10);

/// A rigid body the server streams.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Body {
    pub name: String,
    pub id: i32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MotiveConfig {
    /// Address the server sends from and listens on (the "Motive PC").
    pub addr: Ipv4Addr,
    pub command_port: u16,
    pub data_port: u16,
    pub transport: Transport,
    pub version: NatNetVersion,
    pub up_axis: UpAxis,
    pub rate_hz: f64,
    /// High-resolution clock frequency announced in the server info (Motive: the Windows
    /// performance counter, 10 MHz on current systems).
    pub clock_hz: u64,
    /// Transmit − mid-exposure, seconds: stamped in the ticks and waited for before sending.
    pub system_latency_s: f64,
    /// Transmit − data received, seconds (Motive's own processing share of the above).
    pub software_latency_s: f64,
    /// Standard deviation of the position noise, metres, per axis.
    pub pos_noise_m: f64,
    /// Standard deviation of the rotation noise, radians, per axis.
    pub rot_noise_rad: f64,
    /// Probability that a frame is not sent (lost on the network).
    pub packet_loss: f64,
    /// Intervals `[start, end)` of server time, seconds, in which no frames are sent.
    pub dropouts: Vec<(f64, f64)>,
    /// `(body name, start, end)`: the body is not tracked (tracking-valid false) then.
    pub occlusions: Vec<(String, f64, f64)>,
    /// Steps of the server's clock, `(server time s, step s)`: from that instant every tick
    /// and the frame timestamp read that much later (negative: earlier). Fault injection: an
    /// NTP step on the Motive PC.
    pub clock_steps: Vec<(f64, f64)>,
    /// Extra copies of every datagram (0: each sent once). Fault injection: a network or a
    /// switch that delivers twice.
    pub duplicate_sends: u32,
    /// In multicast, also unicast every frame to each client that connected on the command
    /// port, for as long as the server runs (a multicast client sends no keep-alives): the
    /// stream of the duplicated-delivery flight, whose clients received every frame twice (on
    /// their data socket and on their command socket).
    pub also_unicast: bool,
    /// Labeled markers streamed per body (frame size as in a real setup; not used by the client).
    pub markers_per_body: usize,
    pub seed: u64,
    pub bodies: Vec<Body>,
}

impl Default for MotiveConfig {
    fn default() -> Self {
        Self {
            addr: Ipv4Addr::LOCALHOST,
            command_port: 1510,
            data_port: 1511,
            transport: Transport::Multicast {
                group: Ipv4Addr::new(239, 255, 42, 99),
                interface: Ipv4Addr::LOCALHOST,
            },
            version: NatNetVersion::V4_1,
            up_axis: UpAxis::Y,
            rate_hz: 120.0,
            clock_hz: 10_000_000,
            system_latency_s: 0.005,
            software_latency_s: 0.001,
            pos_noise_m: 0.0,
            rot_noise_rad: 0.0,
            packet_loss: 0.0,
            dropouts: Vec::new(),
            occlusions: Vec::new(),
            clock_steps: Vec::new(),
            duplicate_sends: 0,
            also_unicast: false,
            markers_per_body: 4,
            seed: 1,
            bodies: vec![Body {
                name: "osprey".into(),
                id: 1,
            }],
        }
    }
}

/// What the server did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MotiveStats {
    /// Frames composed (Motive numbers every camera frame, sent or not).
    pub frames: u64,
    /// Datagrams sent (one per frame in multicast, one per client in unicast).
    pub datagrams_sent: u64,
    pub frames_lost: u64,
    pub frames_in_dropout: u64,
    pub commands: u64,
    pub connects: u64,
    pub model_def_requests: u64,
    pub keepalives: u64,
}

/// Ticks at server time 0: a realistic, large counter value.
const TICKS_AT_START: u64 = 1_000_000_000_000;

pub struct MotiveServer {
    cfg: MotiveConfig,
    cmd: UdpSocket,
    data: UdpSocket,
    clients: BTreeMap<SocketAddr, Instant>,
    source: Box<dyn PoseSource>,
    rng: Rng,
    frame_index: u64,
    poses: Vec<SourcePose>,
    last_sent: BTreeMap<i32, RigidBodyData>,
    frame: FrameOfData,
    extras: MarkerExtras,
    out: Vec<u8>,
    rx: Vec<u8>,
    stats: MotiveStats,
    started: Instant,
}

impl std::fmt::Debug for MotiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MotiveServer")
            .field("cfg", &self.cfg)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl MotiveServer {
    /// Bind the command port (`addr:command_port`) and a sending socket. Fails if the
    /// version is one the codec cannot write.
    pub fn bind(cfg: MotiveConfig, source: impl PoseSource + 'static) -> io::Result<Self> {
        cfg.version
            .layout()
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        let cmd = UdpSocket::bind(SocketAddrV4::new(cfg.addr, cfg.command_port))?;
        let data = UdpSocket::bind(SocketAddrV4::new(cfg.addr, 0))?;
        if let Transport::Multicast { interface, .. } = cfg.transport {
            let s = socket2::SockRef::from(&data);
            s.set_multicast_if_v4(&interface)?;
            s.set_multicast_loop_v4(true)?;
            s.set_multicast_ttl_v4(1)?;
        }
        Ok(Self {
            rng: Rng::new(cfg.seed),
            cfg,
            cmd,
            data,
            clients: BTreeMap::new(),
            source: Box::new(source),
            frame_index: 0,
            poses: Vec::new(),
            last_sent: BTreeMap::new(),
            frame: FrameOfData::default(),
            extras: MarkerExtras::default(),
            out: Vec::with_capacity(2048),
            rx: vec![0u8; 65_536],
            stats: MotiveStats::default(),
            started: Instant::now(),
        })
    }

    pub fn command_addr(&self) -> io::Result<SocketAddr> {
        self.cmd.local_addr()
    }

    /// Another handle on the command socket, for a thread that waits (poll(2)) for commands
    /// and then calls [`MotiveServer::serve_commands`] with no wait, so that the server can be
    /// shared with a lockstep stepper that sends the frames (`crate::world`).
    pub fn command_socket(&self) -> io::Result<UdpSocket> {
        self.cmd.try_clone()
    }

    pub fn stats(&self) -> &MotiveStats {
        &self.stats
    }

    pub fn config(&self) -> &MotiveConfig {
        &self.cfg
    }

    /// Change the stream's impairments from the next frame on (fault injection: loss,
    /// latency, dropouts, occlusions). The address, transport and bodies are fixed at bind.
    pub fn config_mut(&mut self) -> &mut MotiveConfig {
        &mut self.cfg
    }

    fn ticks(&self, t_s: f64) -> u64 {
        TICKS_AT_START + (t_s.max(0.0) * self.cfg.clock_hz as f64).round() as u64
    }

    /// The server clock's offset from true time at `t_s`, s (the sum of the steps so far).
    fn clock_offset_s(&self, t_s: f64) -> f64 {
        self.cfg
            .clock_steps
            .iter()
            .filter(|(at, _)| *at <= t_s)
            .map(|(_, d)| d)
            .sum()
    }

    /// The high-resolution clock at true time `t_s`, stepped clock included.
    fn stepped_ticks(&self, t_s: f64) -> u64 {
        let d = self.clock_offset_s(t_s);
        if d == 0.0 {
            return self.ticks(t_s);
        }
        let base = self.ticks(t_s) as f64 + d * self.cfg.clock_hz as f64;
        base.max(0.0).round() as u64
    }

    pub fn server_info(&self) -> ServerInfo {
        let v = self.cfg.version;
        let (multicast, group) = match self.cfg.transport {
            Transport::Multicast { group, .. } => (true, group),
            Transport::Unicast => (false, Ipv4Addr::UNSPECIFIED),
        };
        ServerInfo {
            app_name: "Motive".into(),
            app_version: if v.major >= 4 {
                [3, 1, 0, 0]
            } else {
                [2, 1, 0, 0]
            },
            natnet_version: [v.major, v.minor, 0, 0],
            clock_hz: Some(self.cfg.clock_hz),
            data_port: Some(self.cfg.data_port),
            multicast: Some(multicast),
            multicast_group: Some(group),
        }
    }

    pub fn model_definitions(&self) -> ModelDefinitions {
        ModelDefinitions {
            rigid_bodies: self
                .cfg
                .bodies
                .iter()
                .map(|b| RigidBodyDescription {
                    name: b.name.clone(),
                    id: b.id,
                    parent_id: -1,
                    offset_m: [0.0; 3],
                    marker_count: 0,
                })
                .collect(),
            marker_sets: self.cfg.bodies.iter().map(|b| b.name.clone()).collect(),
            skeletons: Vec::new(),
            other: 0,
        }
    }

    /// Answer every command waiting on the command socket, waiting up to `wait` for the
    /// first (zero: do not wait).
    pub fn serve_commands(&mut self, wait: Duration) -> io::Result<()> {
        let mut wait = wait;
        loop {
            if wait.is_zero() {
                self.cmd.set_nonblocking(true)?;
            } else {
                self.cmd.set_nonblocking(false)?;
                self.cmd.set_read_timeout(Some(wait))?;
            }
            let (n, src) = match self.cmd.recv_from(&mut self.rx) {
                Ok(x) => x,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock
                            | io::ErrorKind::TimedOut
                            | io::ErrorKind::ConnectionRefused
                    ) =>
                {
                    return Ok(());
                }
                Err(e) => return Err(e),
            };
            wait = Duration::ZERO;
            self.answer(n, src)?;
        }
    }

    fn answer(&mut self, n: usize, src: SocketAddr) -> io::Result<()> {
        let rx = std::mem::take(&mut self.rx);
        let parsed = message::split(rx.get(..n).unwrap_or(&[])).map(|(id, p)| (id, p.to_vec()));
        self.rx = rx;
        let Ok((id, payload)) = parsed else {
            // Motive ignores what it cannot parse; so do we.
            return Ok(());
        };
        self.stats.commands += 1;
        match id {
            MessageId::Connect => {
                self.stats.connects += 1;
                self.clients.insert(src, Instant::now());
                self.server_info().encode(&mut self.out);
            }
            MessageId::RequestModelDef => {
                self.stats.model_def_requests += 1;
                self.clients.entry(src).and_modify(|t| *t = Instant::now());
                let defs = self.model_definitions();
                defs.encode(self.cfg.version, &mut self.out)
                    .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
            }
            MessageId::KeepAlive => {
                self.stats.keepalives += 1;
                self.clients.insert(src, Instant::now());
                return Ok(());
            }
            MessageId::Disconnect => {
                self.clients.remove(&src);
                return Ok(());
            }
            MessageId::EchoRequest => {
                let stamp = payload
                    .get(..8)
                    .and_then(|b| b.try_into().ok())
                    .map_or(0, u64::from_le_bytes);
                let now = self.ticks(self.started.elapsed().as_secs_f64());
                message::encode_echo_response(stamp, now, &mut self.out);
            }
            _ => message::encode_empty(MessageId::UnrecognizedRequest, &mut self.out),
        }
        self.cmd.send_to(&self.out, src)?;
        Ok(())
    }

    fn in_dropout(&self, t: f64) -> bool {
        self.cfg.dropouts.iter().any(|&(a, b)| a <= t && t < b)
    }

    fn occluded(&self, name: &str, t: f64) -> bool {
        self.cfg
            .occlusions
            .iter()
            .any(|(n, a, b)| n == name && *a <= t && t < *b)
    }

    /// Server time (seconds) at which the next frame's cameras are mid-exposure.
    pub fn next_frame_time_s(&self) -> f64 {
        self.frame_index as f64 / self.cfg.rate_hz
    }

    /// Compose the next frame and send it (unless the scenario drops or loses it).
    /// Returns whether a datagram went out.
    pub fn send_next_frame(&mut self) -> io::Result<bool> {
        let t = self.next_frame_time_s();
        let number = i32::try_from(self.frame_index % (i32::MAX as u64)).unwrap_or(0);
        self.frame_index += 1;
        self.stats.frames += 1;
        self.compose(number, t);
        if self.in_dropout(t) {
            self.stats.frames_in_dropout += 1;
            return Ok(false);
        }
        if self.cfg.packet_loss > 0.0 && self.rng.uniform() < self.cfg.packet_loss {
            self.stats.frames_lost += 1;
            return Ok(false);
        }
        self.frame
            .encode(&self.extras, self.cfg.version, &mut self.out)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        let copies = 1 + u64::from(self.cfg.duplicate_sends);
        let unicast = match self.cfg.transport {
            Transport::Multicast { group, .. } => {
                let to = SocketAddrV4::new(group, self.cfg.data_port);
                for _ in 0..copies {
                    self.data.send_to(&self.out, to)?;
                    self.stats.datagrams_sent += 1;
                }
                self.cfg.also_unicast
            }
            Transport::Unicast => true,
        };
        if unicast {
            if self.cfg.transport == Transport::Unicast {
                let now = Instant::now();
                self.clients
                    .retain(|_, seen| now.duration_since(*seen) < UNICAST_CLIENT_TIMEOUT);
            }
            for addr in self.clients.keys() {
                for _ in 0..copies {
                    self.data.send_to(&self.out, addr)?;
                    self.stats.datagrams_sent += 1;
                }
            }
        }
        Ok(true)
    }

    fn compose(&mut self, number: i32, t: f64) {
        self.poses.clear();
        self.source.poses(t, &mut self.poses);
        self.frame.frame_number = number;
        self.frame.rigid_bodies.clear();
        self.extras.labeled.clear();
        let up = self.cfg.up_axis;
        for i in 0..self.cfg.bodies.len() {
            let Some(body) = self.cfg.bodies.get(i).cloned() else {
                continue;
            };
            let pose = self.poses.iter().find(|p| p.name == body.name).cloned();
            let rb = match pose {
                Some(p) if !self.occluded(&body.name, t) => {
                    let (pos, q) = self.noisy(&p);
                    RigidBodyData {
                        id: body.id,
                        pos_m: motive_pos_from_world(pos, up).map(|v| v as f32).into(),
                        quat_xyzw: motive_xyzw_from_quat(&motive_quat_from_world(&q, up)),
                        mean_error_m: 0.0004 + 0.0002 * self.rng.uniform() as f32,
                        params: 1,
                    }
                }
                // Lost: Motive keeps the body in the frame, flags it not tracked and
                // repeats the last pose it had.
                _ => {
                    let mut last = self
                        .last_sent
                        .get(&body.id)
                        .copied()
                        .unwrap_or(RigidBodyData {
                            id: body.id,
                            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
                            ..Default::default()
                        });
                    last.params = 0;
                    last.mean_error_m = 0.0;
                    last
                }
            };
            if rb.tracking_valid() {
                self.last_sent.insert(body.id, rb);
            }
            for m in 0..self.cfg.markers_per_body {
                let a = m as f32 * std::f32::consts::FRAC_PI_2;
                self.extras.labeled.push(LabeledMarker {
                    id: (body.id << 16) | (m as i32 + 1),
                    pos_m: [
                        rb.pos_m[0] + 0.08 * a.cos(),
                        rb.pos_m[1] + 0.02,
                        rb.pos_m[2] + 0.08 * a.sin(),
                    ],
                    size_m: 0.014,
                    params: if rb.tracking_valid() { 0x10 } else { 0x01 },
                    residual_m: 0.0003,
                });
            }
            self.frame.rigid_bodies.push(rb);
        }
        let mid = self.ticks(t);
        let hz = self.cfg.clock_hz as f64;
        let system = (self.cfg.system_latency_s.max(0.0) * hz).round() as u64;
        let software = ((self.cfg.software_latency_s.max(0.0) * hz).round() as u64).min(system);
        let (mut received, mut transmit) = (mid + system - software, mid + system);
        let mut stamp_t = t;
        if !self.cfg.clock_steps.is_empty() {
            // Each stamp read when it is taken: a step between exposure and transmit lands
            // in this frame's latency.
            let sys = self.cfg.system_latency_s.max(0.0);
            let sw = self.cfg.software_latency_s.max(0.0).min(sys);
            let mid_s = self.stepped_ticks(t);
            received = self.stepped_ticks(t + sys - sw);
            transmit = self.stepped_ticks(t + sys);
            stamp_t = t + self.clock_offset_s(t);
            self.frame.suffix.mid_exposure_ticks = mid_s;
        } else {
            self.frame.suffix.mid_exposure_ticks = mid;
        }
        let s = &mut self.frame.suffix;
        s.timestamp_s = stamp_t;
        s.data_received_ticks = received;
        s.transmit_ticks = transmit;
        s.precision_s = Some(stamp_t.max(0.0).floor() as u32);
        s.precision_frac = Some((stamp_t.max(0.0).fract() * f64::from(u32::MAX)) as u32);
        s.params = 0;
    }

    fn noisy(&mut self, p: &SourcePose) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let mut pos = p.pos_w_m;
        let mut q = p.q_w_flu;
        if self.cfg.pos_noise_m > 0.0 {
            let n = Vector3::new(
                self.rng.gaussian(),
                self.rng.gaussian(),
                self.rng.gaussian(),
            );
            pos += n * self.cfg.pos_noise_m;
        }
        if self.cfg.rot_noise_rad > 0.0 {
            let n = Vector3::new(
                self.rng.gaussian(),
                self.rng.gaussian(),
                self.rng.gaussian(),
            );
            q = UnitQuaternion::from_scaled_axis(n * self.cfg.rot_noise_rad) * q;
        }
        (pos, q)
    }

    /// Stream in real time on a thread: frame k is mid-exposure at `k / rate_hz` after the
    /// start and leaves `system_latency_s` later; commands are answered in between.
    pub fn spawn(mut self) -> MotiveHandle {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            self.started = Instant::now();
            let latency = Duration::from_secs_f64(self.cfg.system_latency_s.max(0.0));
            while !flag.load(Ordering::Relaxed) {
                let due =
                    self.started + Duration::from_secs_f64(self.next_frame_time_s()) + latency;
                let now = Instant::now();
                if now < due {
                    // Wait for commands until the frame is due (at most 50 ms at a time so
                    // a stop request is seen promptly).
                    let wait = (due - now).min(Duration::from_millis(50));
                    self.serve_commands(wait)?;
                    continue;
                }
                self.send_next_frame()?;
            }
            Ok(self.stats.clone())
        });
        MotiveHandle {
            stop,
            thread: Some(thread),
        }
    }
}

/// A server streaming on its own thread; stops when dropped.
#[derive(Debug)]
pub struct MotiveHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<io::Result<MotiveStats>>>,
}

impl MotiveHandle {
    /// Stop streaming and return what the server did (or the socket error that ended it).
    pub fn stop(mut self) -> io::Result<MotiveStats> {
        self.finish()
    }

    fn finish(&mut self) -> io::Result<MotiveStats> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(io::Error::other("Motive emulator thread panicked")),
            None => Ok(MotiveStats::default()),
        }
    }
}

impl Drop for MotiveHandle {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}
