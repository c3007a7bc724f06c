//! The emulator's state and its receive thread: one [`Emulator`] behind a mutex, stepped by
//! the receive thread on the wall clock or by `FlightController::advance_to` on a simulated
//! one. Its methods are spread by concern: what it receives ([`super::inbound`]), what it
//! does each step ([`super::control`]), what it sends ([`super::telemetry`]).

use super::*;

pub(super) struct Vision {
    pub(super) at_s: f64,
    pub(super) usec: u64,
    pub(super) pos_ned: Vector3<f64>,
}

/// The receive thread: every datagram is handled at once, at the emulator's current time.
/// On the wall clock the thread also runs the autopilot as time passes.
pub(super) fn receive_loop(
    sock: &UdpSocket,
    core: &Mutex<Emulator>,
    shared: &Shared,
    clock: ClockKind,
) {
    let mut buf = vec![0u8; 65_536];
    while !shared.stop.load(Ordering::Relaxed) {
        let got = match sock.recv_from(&mut buf) {
            Ok((n, from)) => Some((n, from)),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                None
            }
        };
        // A dead link: what arrives is lost on the way.
        let got = got.filter(|_| !shared.silent.load(Ordering::Acquire));
        let mut c = lock(core);
        if clock == ClockKind::Wall {
            c.now_s = c.wall_s();
        }
        if let Some((n, from)) = got {
            let new_peer = c.on_datagram(buf.get(..n).unwrap_or(&[]), from);
            // Greet a new peer at once: on a simulated clock that stands still (a lockstep
            // world before its first step) the 1 Hz heartbeat would never come.
            if new_peer {
                c.send_heartbeat();
            }
        }
        if clock == ClockKind::Wall {
            let now = c.now_s;
            c.tick(now);
        }
    }
}

pub(super) struct Emulator {
    pub(super) cfg: FcConfig,
    pub(super) sock: Arc<UdpSocket>,
    pub(super) vehicle: Box<dyn Vehicle>,
    pub(super) shared: Arc<Shared>,
    pub(super) signing: Option<SigningData>,
    /// The emulator's clock, s.
    pub(super) now_s: f64,
    pub(super) wall_start: Instant,
    /// Shortest vehicle step: 2 ms on the wall clock (the thread wakes more often than the
    /// plant needs), every sub-step on the simulated clock.
    pub(super) min_step_s: f64,
    pub(super) seq: u8,
    pub(super) setpoint_times: VecDeque<f64>,
    /// Setpoints received but not yet seen by the inner loop (`setpoint_latency_s`).
    pub(super) pending_targets: VecDeque<(f64, SET_ATTITUDE_TARGET_DATA)>,
    pub(super) last_target: Option<SET_ATTITUDE_TARGET_DATA>,
    /// A setpoint arrived since the external mode was entered (the loss timer runs only then).
    pub(super) target_since_mode: bool,
    pub(super) vision: Option<Vision>,
    pub(super) vel_ned: Vector3<f64>,
    /// Where the landing mode holds horizontally (NED x, y of the vision pose when it was
    /// entered); `None` without a fresh vision pose then: it descends level.
    pub(super) land_hold_ned: Option<[f64; 2]>,
    pub(super) intervals: HashMap<u32, (f64, f64)>,
    pub(super) next_hb_s: f64,
    pub(super) last_step_s: f64,
    /// ArduPilot: the last HEARTBEAT from its GCS (system MAV_GCS_SYSID); `None` until one
    /// came (ArduPilot's GCS failsafe is off until its GCS has been seen).
    pub(super) gcs_seen_s: Option<f64>,
    /// ArduPilot's GCS failsafe is on.
    pub(super) gcs_failsafe: bool,
    /// PX4: since when the land detector has said "landed" in the landing mode (the
    /// auto-disarm waits `COM_DISARM_LAND` after it).
    pub(super) landed_since_s: Option<f64>,
    /// PX4's `_have_taken_off_since_arming`: its land detector said flying since the arm.
    pub(super) flown_since_arm: bool,
    /// PX4: the mode its offboard-loss fallback chose (`px4_failsafe`); OFFBOARD again when
    /// the setpoints return, unless a commanded mode change or a disarm came first.
    pub(super) offboard_fallback: Option<u32>,
    /// ArduPilot: GUID_TIMEOUT passed in GUIDED_NOGPS without a new target: level at the
    /// current heading, hold the altitude (climb rate 0), until the next target.
    pub(super) guided_timed_out: bool,
    /// The firmware's own flight log (`FcConfig::log_path`).
    pub(super) own_log: Option<own_log::OwnLog>,
}

impl Emulator {
    pub(super) fn new(
        cfg: FcConfig,
        sock: Arc<UdpSocket>,
        vehicle: Box<dyn Vehicle>,
        shared: Arc<Shared>,
        clock: ClockKind,
    ) -> Self {
        let signing = cfg.signing.as_ref().map(|s| {
            SigningData::from_config(SigningConfig::new(s.key, 0, s.sign_outgoing, !s.require))
        });
        let own_log = cfg
            .log_path
            .as_deref()
            .and_then(|p| own_log::OwnLog::create(cfg.personality, p));
        Self {
            cfg,
            sock,
            vehicle,
            shared,
            signing,
            now_s: 0.0,
            wall_start: Instant::now(),
            min_step_s: match clock {
                ClockKind::Wall => 0.002,
                ClockKind::Simulated => 0.0,
            },
            seq: 0,
            setpoint_times: VecDeque::new(),
            pending_targets: VecDeque::new(),
            last_target: None,
            target_since_mode: false,
            vision: None,
            vel_ned: Vector3::zeros(),
            land_hold_ned: None,
            intervals: HashMap::new(),
            next_hb_s: 0.0,
            last_step_s: 0.0,
            gcs_seen_s: None,
            gcs_failsafe: false,
            landed_since_s: None,
            flown_since_arm: false,
            offboard_fallback: None,
            guided_timed_out: false,
            own_log,
        }
    }

    /// Write to the firmware's own log; a write that fails stops the log (said once).
    pub(super) fn own_log(&mut self, f: impl FnOnce(&mut own_log::OwnLog) -> std::io::Result<()>) {
        if let Some(l) = self.own_log.as_mut()
            && let Err(e) = f(l)
        {
            eprintln!(
                "warning: emulated {:?}: its flight log stopped: {e}",
                self.cfg.personality
            );
            self.own_log = None;
        }
    }

    /// The firmware's log at `now`: attitude and outputs at 100 Hz, the status on change.
    pub(super) fn own_log_tick(&mut self, now: f64) {
        if self.own_log.is_none() {
            return;
        }
        let (mode, armed) = {
            let o = lock(&self.shared.obs);
            (o.mode, o.armed)
        };
        // nav_state as PX4 numbers it (vehicle_status.msg): OFFBOARD 14, AUTO_LAND 18,
        // AUTO_LOITER 4, POSCTL 2, ALTCTL 1, MANUAL 0.
        let px4_nav_state = match mode {
            m if m == PX4_OFFBOARD => 14,
            m if m == self.land_mode() => 18,
            m if (m >> 16) & 0xff == 4 && (m >> 24) == 3 => 4,
            m if (m >> 16) & 0xff == 3 => 2,
            m if (m >> 16) & 0xff == 2 => 1,
            _ => 0,
        };
        let status = own_log::Status {
            custom_mode: mode,
            px4_nav_state,
            armed,
        };
        let vehicle = &self.vehicle;
        let sample = || own_log::VehicleSample {
            q_ned_frd: vehicle.attitude_ned_frd(),
            rotor_rad_s: vehicle.rotor_speeds_rad_s(),
            rotor_max_rad_s: vehicle.rotor_speed_max_rad_s(),
        };
        let r = match self.own_log.as_mut() {
            Some(l) => l.tick(now, status, sample),
            None => Ok(()),
        };
        self.own_log(|_| r);
    }

    pub(super) fn wall_s(&self) -> f64 {
        self.wall_start.elapsed().as_secs_f64()
    }

    pub(super) fn time_boot_ms(&self) -> u32 {
        (self.now_s * 1e3).clamp(0.0, f64::from(u32::MAX)) as u32
    }

    /// Handle one datagram from `from`. The sender becomes the peer (where replies and
    /// streams go, like PX4's UDP link) once one of its frames is accepted — so a datagram
    /// refused by signing cannot redirect the link. Returns whether the peer changed.
    pub(super) fn on_datagram(&mut self, data: &[u8], from: SocketAddr) -> bool {
        lock(&self.shared.obs).datagrams += 1;
        let mut new_peer = false;
        // The crate's signed reader skips refused frames silently: count the frames in the
        // datagram without signing, then subtract the ones the signed reader delivers.
        let framed = if self.signing.is_some() {
            let mut plain = MavlinkReader::new(data);
            let mut n = 0u64;
            loop {
                match plain.read_any_raw_message::<MavMessage>() {
                    Ok(_) => n += 1,
                    Err(::mavlink::error::MessageReadError::Io(_)) => break,
                    Err(_) => {}
                }
            }
            Some(n)
        } else {
            None
        };
        let mut delivered = 0u64;
        let mut reader = MavlinkReader::new(data);
        loop {
            let raw = reader.read_any_raw_message_signed::<MavMessage>(self.signing.as_ref());
            let raw = match raw {
                Ok(r) => r,
                Err(::mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => {
                    lock(&self.shared.obs).frames_undecodable += 1;
                    continue;
                }
            };
            delivered += 1;
            if delivered == 1 {
                let mut o = lock(&self.shared.obs);
                new_peer = o.peer != Some(from);
                o.peer = Some(from);
            }
            let (version, signed) = match &raw {
                MAVLinkMessageRaw::V1(_) => (MavlinkVersion::V1, false),
                MAVLinkMessageRaw::V2(r) => {
                    (MavlinkVersion::V2, r.incompatibility_flags() & 1 != 0)
                }
            };
            let Ok(msg) = MavMessage::parse(version, raw.message_id(), raw.payload()) else {
                lock(&self.shared.obs).frames_undecodable += 1;
                continue;
            };
            let rec = Received {
                t_s: self.now_s,
                sysid: raw.system_id() as u8,
                compid: raw.component_id(),
                seq: raw.sequence(),
                signed,
                msg: msg.clone(),
            };
            if self.cfg.record {
                lock(&self.shared.obs).received.push(rec);
            }
            self.on_message(raw.system_id() as u8, raw.component_id(), msg);
        }
        if let Some(n) = framed {
            lock(&self.shared.obs).security.signing_rejected += n.saturating_sub(delivered);
        }
        new_peer
    }

    /// Whether a setpoint or vision pose from (sys, comp) may be used; counts it if not.
    pub(super) fn companion_input_ok(&self, sys: u8, comp: u8) -> bool {
        let ok = self.cfg.companion.is_none_or(|c| c == (sys, comp));
        if !ok {
            lock(&self.shared.obs).security.foreign_inputs += 1;
        }
        ok
    }

    pub(super) fn mode(&self) -> u32 {
        lock(&self.shared.obs).mode
    }

    pub(super) fn armed(&self) -> bool {
        lock(&self.shared.obs).armed
    }

    pub(super) fn external_mode(&self) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => PX4_OFFBOARD,
            Personality::Ardupilot => AC_GUIDED_NOGPS,
        }
    }

    pub(super) fn land_mode(&self) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => PX4_AUTO_LAND,
            Personality::Ardupilot => AC_LAND,
        }
    }

    pub(super) fn stream_ok(&self, now: f64) -> bool {
        let recent = self
            .setpoint_times
            .iter()
            .filter(|t| now - **t <= 1.0)
            .count();
        let fresh = self
            .setpoint_times
            .back()
            .is_some_and(|t| now - *t <= STREAM_MAX_AGE_S);
        recent >= STREAM_MIN_COUNT && fresh
    }

    pub(super) fn vision_ok(&self, now: f64) -> bool {
        self.vision
            .as_ref()
            .is_some_and(|v| now - v.at_s <= VISION_MAX_AGE_S)
    }

    pub(super) fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.cfg.sysid)
            && (target_component == 0 || target_component == self.cfg.compid)
    }
}
