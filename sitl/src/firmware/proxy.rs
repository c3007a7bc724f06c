//! The companion ↔ firmware MAVLink link, relayed through the world.
//!
//! Real firmware cannot tell the lockstep world when it has a setpoint, so the world sits on
//! the link: the companion talks to a socket the world owns, the world forwards every
//! datagram unchanged to the firmware's UDP port and every datagram the firmware sends back
//! to the companion. On the way it counts the companion's SET_ATTITUDE_TARGET frames (what
//! [`Relay::wait_for_setpoint`] waits on, as the emulated autopilot's own count does) and
//! reads the firmware's HEARTBEAT (armed, custom mode) and STATUSTEXT for the scorecard.
//! [`Relay::set_silent`] drops everything both ways: the link-loss fault is a pulled cable.
//!
//! Bytes are forwarded as they came (signing, sequence numbers and all): the relay parses a
//! copy and never re-encodes.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use ::mavlink::MavlinkReader;
use ::mavlink::dialects::ardupilotmega::{MavMessage, MavModeFlag};

use crate::coupling::{lock, wait_until};

/// What the relay has seen of the firmware and the companion.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RelayObs {
    pub setpoints_rx: u64,
    pub to_firmware: u64,
    pub to_companion: u64,
    /// Datagrams dropped while the link was silent.
    pub dropped_silent: u64,
    /// Companion datagrams dropped before the firmware had spoken (nowhere to send them).
    pub dropped_no_firmware: u64,
    /// From the firmware's last HEARTBEAT.
    pub armed: bool,
    pub custom_mode: u32,
    pub heartbeats: u64,
    /// Every STATUSTEXT the firmware sent, in order, with the world's time when it came.
    pub statustexts: Vec<(f64, String)>,
}

struct Shared {
    obs: Mutex<RelayObs>,
    cv: Condvar,
    silent: AtomicBool,
    stop: AtomicBool,
    /// The world's simulated time, s (f64 bits), set by the owner as it steps.
    time_bits: AtomicU64,
}

/// A running relay; stops with it.
pub struct Relay {
    shared: Arc<Shared>,
    companion_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Relay {
    /// Relay between a new companion-facing socket (ephemeral port on loopback) and the
    /// firmware: `firmware_side` is bound where the firmware sends (PX4: 14540 + instance),
    /// `firmware_addr` is where it listens (PX4: 14580 + instance), or `None`: wherever its
    /// first datagram came from (ArduPilot's `udpclient` serial port).
    pub fn start(
        firmware_side: UdpSocket,
        firmware_addr: Option<SocketAddr>,
    ) -> std::io::Result<Self> {
        let companion = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))?;
        let companion_addr = companion.local_addr()?;
        for s in [&companion, &firmware_side] {
            s.set_read_timeout(Some(Duration::from_millis(50)))?;
        }
        let shared = Arc::new(Shared {
            obs: Mutex::new(RelayObs::default()),
            cv: Condvar::new(),
            silent: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            time_bits: AtomicU64::new(0f64.to_bits()),
        });
        let companion = Arc::new(companion);
        let firmware_side = Arc::new(firmware_side);
        let peer: Arc<Mutex<Option<SocketAddr>>> = Arc::new(Mutex::new(None));
        let fw_peer: Arc<Mutex<Option<SocketAddr>>> = Arc::new(Mutex::new(firmware_addr));
        let up = {
            let (c, f, sh, peer, fw_peer) = (
                companion.clone(),
                firmware_side.clone(),
                shared.clone(),
                peer.clone(),
                fw_peer.clone(),
            );
            std::thread::Builder::new()
                .name("relay-to-firmware".into())
                .spawn(move || {
                    let mut buf = vec![0u8; 65_536];
                    while !sh.stop.load(Ordering::Acquire) {
                        let Ok((n, from)) = c.recv_from(&mut buf) else {
                            continue;
                        };
                        *lock(&peer) = Some(from);
                        let data = &buf[..n];
                        if sh.silent.load(Ordering::Acquire) {
                            lock(&sh.obs).dropped_silent += 1;
                            continue;
                        }
                        let Some(to) = *lock(&fw_peer) else {
                            // The firmware has not spoken yet: nowhere to send.
                            lock(&sh.obs).dropped_no_firmware += 1;
                            continue;
                        };
                        let setpoints = count_setpoints(data);
                        let _ = f.send_to(data, to);
                        let mut o = lock(&sh.obs);
                        o.to_firmware += 1;
                        if setpoints > 0 {
                            o.setpoints_rx += setpoints;
                            sh.cv.notify_all();
                        }
                    }
                })?
        };
        let down = {
            let (c, f, sh, fw_peer) = (
                companion.clone(),
                firmware_side.clone(),
                shared.clone(),
                fw_peer.clone(),
            );
            std::thread::Builder::new()
                .name("relay-to-companion".into())
                .spawn(move || {
                    let mut buf = vec![0u8; 65_536];
                    while !sh.stop.load(Ordering::Acquire) {
                        let Ok((n, from)) = f.recv_from(&mut buf) else {
                            continue;
                        };
                        lock(&fw_peer).get_or_insert(from);
                        let data = &buf[..n];
                        // What the firmware says is observed whether or not the cable is
                        // pulled: its failsafe announcements come exactly then.
                        let t = f64::from_bits(sh.time_bits.load(Ordering::Acquire));
                        observe_firmware(data, &sh.obs, t);
                        if sh.silent.load(Ordering::Acquire) {
                            lock(&sh.obs).dropped_silent += 1;
                            continue;
                        }
                        if let Some(p) = *lock(&peer) {
                            let _ = c.send_to(data, p);
                            lock(&sh.obs).to_companion += 1;
                        }
                    }
                })?
        };
        Ok(Self {
            shared,
            companion_addr,
            threads: vec![up, down],
        })
    }

    /// Where the companion connects (`udpout:` this).
    pub fn companion_addr(&self) -> SocketAddr {
        self.companion_addr
    }

    /// The world's time now, s (what STATUSTEXT arrivals are stamped with).
    pub fn set_time(&self, t_s: f64) {
        self.shared
            .time_bits
            .store(t_s.to_bits(), Ordering::Release);
    }

    pub fn set_silent(&self, silent: bool) {
        self.shared.silent.store(silent, Ordering::Release);
    }

    pub fn obs(&self) -> RelayObs {
        lock(&self.shared.obs).clone()
    }

    pub fn setpoints_received(&self) -> u64 {
        lock(&self.shared.obs).setpoints_rx
    }

    /// Block until more than `count` setpoints have gone to the firmware, or `timeout`.
    pub fn wait_for_setpoint(&self, count: u64, timeout: Duration) -> bool {
        wait_until(&self.shared.obs, &self.shared.cv, timeout, |o| {
            o.setpoints_rx > count
        })
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// SET_ATTITUDE_TARGET frames in a datagram (unsigned or signed; CRC-checked).
fn count_setpoints(data: &[u8]) -> u64 {
    let mut r = MavlinkReader::new(data);
    let mut n = 0;
    loop {
        match r.read_any_message::<MavMessage>() {
            Ok((_, MavMessage::SET_ATTITUDE_TARGET(_))) => n += 1,
            Ok(_) => {}
            Err(::mavlink::error::MessageReadError::Io(_)) => return n,
            Err(_) => {}
        }
    }
}

fn observe_firmware(data: &[u8], obs: &Mutex<RelayObs>, t_s: f64) {
    let mut r = MavlinkReader::new(data);
    loop {
        match r.read_any_message::<MavMessage>() {
            Ok((h, MavMessage::HEARTBEAT(hb))) if h.component_id == 1 => {
                let mut o = lock(obs);
                o.armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                o.custom_mode = hb.custom_mode;
                o.heartbeats += 1;
            }
            Ok((_, MavMessage::STATUSTEXT(t))) => {
                let text = t.text.to_str().unwrap_or_default().to_string();
                lock(obs).statustexts.push((t_s, text));
            }
            Ok(_) => {}
            Err(::mavlink::error::MessageReadError::Io(_)) => return,
            Err(_) => {}
        }
    }
}
