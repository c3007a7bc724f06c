//! The bus on a pseudo-terminal: the driver opens the slave side as if it were the U2D2's
//! `/dev/ttyUSB0`; a thread on the master side parses instruction packets, runs the [`Bus`]
//! and writes the status packets back.
//!
//! Wire timing: a pty moves bytes instantly, so with `baud` set the emulator holds each
//! reply until the instruction and the reply would have crossed a real line at that rate
//! (10 bits per byte) plus the servo's Return Delay Time. Benchmarks over this pty therefore
//! measure what a real 1 Mbps bus would allow, not the speed of the kernel.
//!
//! Physics time ([`PhysicsClock`], for [`Physics::Standalone`]): on the wall clock the
//! serving thread advances the joints by the time that passed, about every millisecond, so
//! the servos move in real time as they do on the bench. On the simulated clock the thread
//! only answers, and the joints move when the owner calls [`EmulatedBus::advance`]: a test
//! then reads exactly the state after the time it advanced, however loaded the machine is,
//! instead of sleeping and allowing for whatever the scheduler did meanwhile. Line pacing
//! (`baud`) stays on the wall clock in both modes: it models the time bytes spend on the
//! wire, which is what a driver waits for, not the time the joints move in. With
//! [`Physics::External`] the coupled plant moves the joints ([`Bus::step_joints`]) and the
//! clock has nothing to drive.
//!
//! On the simulated clock a sync write (which has no reply) is executed whenever the thread
//! gets to it: bytes written to a pty reach its master asynchronously. Make a round trip
//! (any read) before [`EmulatedBus::advance`] when the time advanced must see that write.

use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::bus::{Bus, JointMount, Physics, Reply};
use super::protocol::Parser;

/// Why the emulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum PtyError {
    #[error("openpty failed")]
    Open(#[source] std::io::Error),
    #[error("cannot configure the pty")]
    Termios(#[source] std::io::Error),
    #[error("cannot start the emulator thread")]
    Thread(#[source] std::io::Error),
}

/// Why [`EmulatedBus::advance`] refused to move the joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ClockError {
    #[error(
        "the emulated servo bus runs on the wall clock: its own thread moves the joints (spawn it with PhysicsClock::Simulated to advance it by hand)"
    )]
    WallClock,
    #[error(
        "the emulated servo bus has external physics: the coupled plant moves the joints (Bus::step_joints), not EmulatedBus::advance"
    )]
    ExternalPhysics,
}

/// What moves [`Physics::Standalone`] joints: the wall clock or the bus's owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PhysicsClock {
    /// The serving thread advances the joints by the wall time that passed (the bench).
    #[default]
    Wall,
    /// Only [`EmulatedBus::advance`] moves the joints (deterministic tests).
    Simulated,
}

/// How to build the emulated bus.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub mounts: Vec<JointMount>,
    /// Initial joint angles (mount convention), one per mount.
    pub initial_joint_rad: Vec<f64>,
    pub physics: Physics,
    /// Pace replies as on a line at this rate; `None` answers as fast as the pty allows.
    /// Always wall time, whatever `clock` says (it is the line's time, not the joints').
    pub baud: Option<u32>,
    /// What advances standalone physics; irrelevant with [`Physics::External`].
    pub clock: PhysicsClock,
}

/// Largest physics step [`EmulatedBus::advance`] takes, as the wall loop does (it wakes
/// about every millisecond); [`Bus::advance`] sub-steps each again at 0.5 ms.
const SIM_STEP: Duration = Duration::from_millis(1);

/// A running emulated servo bus. Dropping it stops the thread and closes the pty.
pub struct EmulatedBus {
    path: PathBuf,
    bus: Arc<Mutex<Bus>>,
    clock: PhysicsClock,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    // Held open so the master never reads EIO while the driver reopens the slave.
    _slave: OwnedFd,
}

impl std::fmt::Debug for EmulatedBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedBus")
            .field("path", &self.path)
            .finish()
    }
}

impl EmulatedBus {
    pub fn spawn(config: EmulatorConfig) -> Result<Self, PtyError> {
        let (master, slave, path) = open_pty()?;
        let bus = Arc::new(Mutex::new(Bus::new(
            &config.mounts,
            &config.initial_joint_rad,
            config.physics,
        )));
        let stop = Arc::new(AtomicBool::new(false));
        let clock = config.clock;
        let thread = {
            let (bus, stop) = (Arc::clone(&bus), Arc::clone(&stop));
            std::thread::Builder::new()
                .name("servo-bus".into())
                .spawn(move || serve(File::from(master), &bus, &stop, config.baud, clock))
                .map_err(PtyError::Thread)?
        };
        Ok(Self {
            path,
            bus,
            clock,
            stop,
            thread: Some(thread),
            _slave: slave,
        })
    }

    /// The device path to open as the serial port (e.g. `/dev/pts/7`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The bus itself, to inject faults, load joints, or step it from a plant.
    pub fn bus(&self) -> MutexGuard<'_, Bus> {
        match self.bus.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    /// A handle to share the bus with a plant thread.
    pub fn shared(&self) -> Arc<Mutex<Bus>> {
        Arc::clone(&self.bus)
    }

    /// What advances the standalone physics.
    pub fn clock(&self) -> PhysicsClock {
        self.clock
    }

    /// On the simulated clock: move the standalone joints forward by `dt`, in steps of at
    /// most 1 ms (whole milliseconds first, so advancing 10 × 1 ms and 10 ms are the same
    /// physics). The lock is released between steps, so the driver is answered meanwhile.
    pub fn advance(&self, dt: Duration) -> Result<(), ClockError> {
        if self.clock == PhysicsClock::Wall {
            return Err(ClockError::WallClock);
        }
        if self.bus().physics() == Physics::External {
            return Err(ClockError::ExternalPhysics);
        }
        let mut left = dt;
        while !left.is_zero() {
            let h = left.min(SIM_STEP);
            lock(&self.bus).advance(h.as_secs_f64());
            left -= h;
        }
        Ok(())
    }
}

impl Drop for EmulatedBus {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A bare pseudo-terminal with no device behind it: tests read exactly the bytes a driver
/// sends (and can answer by hand) on [`RawPty::master`].
#[derive(Debug)]
pub struct RawPty {
    pub master: File,
    pub path: PathBuf,
    _slave: OwnedFd,
}

impl RawPty {
    pub fn open() -> Result<Self, PtyError> {
        let (master, slave, path) = open_pty()?;
        Ok(Self {
            master: File::from(master),
            path,
            _slave: slave,
        })
    }

    /// Read until `n` bytes arrived or `timeout` passed; returns what arrived.
    pub fn read_bytes(&mut self, n: usize, timeout: Duration) -> Vec<u8> {
        let deadline = Instant::now() + timeout;
        let mut out = Vec::with_capacity(n);
        let mut buf = [0u8; 256];
        while out.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            let mut pfd = libc::pollfd {
                fd: self.master.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            let ms = left.as_millis().clamp(1, 1000) as libc::c_int;
            // SAFETY: one valid pollfd.
            if unsafe { libc::poll(&mut pfd, 1, ms) } <= 0 {
                continue;
            }
            match self.master.read(&mut buf[..(n - out.len()).min(256)]) {
                Ok(k) if k > 0 => out.extend_from_slice(&buf[..k]),
                _ => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        out
    }
}

fn open_pty() -> Result<(OwnedFd, OwnedFd, PathBuf), PtyError> {
    let mut master: libc::c_int = -1;
    let mut slave: libc::c_int = -1;
    // SAFETY: openpty writes two descriptors into the provided ints; name/termios/winsize are
    // optional and passed as null.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    if rc != 0 {
        return Err(PtyError::Open(std::io::Error::last_os_error()));
    }
    // SAFETY: both descriptors were just returned by openpty and are owned by nobody else.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    // Raw mode on the slave: no echo, no line editing, no CR/LF mapping — binary packets.
    // SAFETY: termios is plain data; tcgetattr fills it before it is used.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(slave.as_raw_fd(), &mut t) != 0 {
            return Err(PtyError::Termios(std::io::Error::last_os_error()));
        }
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t) != 0 {
            return Err(PtyError::Termios(std::io::Error::last_os_error()));
        }
    }
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: ttyname_r writes a NUL-terminated name of at most buf.len() bytes.
    let rc = unsafe { libc::ttyname_r(slave.as_raw_fd(), buf.as_mut_ptr(), buf.len()) };
    if rc != 0 {
        return Err(PtyError::Open(std::io::Error::from_raw_os_error(rc)));
    }
    // SAFETY: on success buf holds a NUL-terminated C string.
    let name = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
    Ok((
        master,
        slave,
        PathBuf::from(name.to_string_lossy().into_owned()),
    ))
}

fn lock(bus: &Mutex<Bus>) -> MutexGuard<'_, Bus> {
    match bus.lock() {
        Ok(g) => g,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// Seconds a packet of `bytes` takes on the line.
fn wire_s(bytes: usize, baud: Option<u32>) -> f64 {
    baud.map_or(0.0, |b| bytes as f64 * 10.0 / f64::from(b))
}

fn sleep_until(t: Instant) {
    loop {
        let now = Instant::now();
        if now >= t {
            return;
        }
        let left = t - now;
        if left > Duration::from_micros(200) {
            std::thread::sleep(left - Duration::from_micros(100));
        } else {
            std::hint::spin_loop();
        }
    }
}

fn serve(
    mut master: File,
    bus: &Mutex<Bus>,
    stop: &AtomicBool,
    baud: Option<u32>,
    clock: PhysicsClock,
) {
    let fd = master.as_raw_fd();
    let mut parser = Parser::default();
    let mut buf = [0u8; 512];
    let mut last_advance = Instant::now();
    let mut line_free = Instant::now();
    // On the wall clock, wake every millisecond to keep the physics live; on the simulated
    // clock only the stop flag needs watching, and fewer wake-ups leave the cores to the
    // tests running beside it.
    let poll_ms = match clock {
        PhysicsClock::Wall => 1,
        PhysicsClock::Simulated => 10,
    };
    while !stop.load(Ordering::SeqCst) {
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd and a timeout in milliseconds.
        let ready = unsafe { libc::poll(&mut pfd, 1, poll_ms) };
        if clock == PhysicsClock::Wall {
            let now = Instant::now();
            let dt = (now - last_advance).as_secs_f64();
            last_advance = now;
            lock(bus).advance(dt.min(0.05));
        }
        if ready <= 0 || pfd.revents & libc::POLLIN == 0 {
            continue;
        }
        let n = match master.read(&mut buf) {
            Ok(0) | Err(_) => {
                // Nobody on the slave side right now; wait for the driver to come back.
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            Ok(n) => n,
        };
        let arrived = Instant::now();
        parser.push(&buf[..n]);
        while let Some(frame) = parser.next_packet() {
            let (replies, instr_len): (Vec<Reply>, usize) = {
                let mut b = lock(bus);
                match &frame {
                    // Header, id, length, instruction, CRC: 10 bytes around the parameters
                    // (stuffing bytes, rare, are not counted).
                    Ok(ins) => (b.handle(ins), 10 + ins.params.len()),
                    Err(e) => (b.handle_frame_error(e), 10),
                }
            };
            // Half duplex: a packet starts when it arrives or when the line is free,
            // whichever is later (a sync write followed at once by a sync read still costs
            // the sync write's time on the wire).
            let mut t = arrived.max(line_free) + Duration::from_secs_f64(wire_s(instr_len, baud));
            for r in replies {
                if baud.is_some() {
                    t += Duration::from_secs_f64(r.return_delay_s + wire_s(r.bytes.len(), baud));
                    sleep_until(t);
                }
                if master.write_all(&r.bytes).is_err() {
                    break;
                }
            }
            line_free = t;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::table::addr;
    use super::*;

    fn config(physics: Physics, clock: PhysicsClock) -> EmulatorConfig {
        EmulatorConfig {
            mounts: vec![JointMount {
                servo_id: 1,
                zero_ticks: 2048,
                zero_angle_rad: 0.0,
                direction: 1.0,
            }],
            initial_joint_rad: vec![0.0],
            physics,
            baud: None,
            clock,
        }
    }

    /// Torque on and a goal 0.3 rad away, so that any physics step shows.
    fn drive(bus: &mut Bus) {
        if let Some(s) = bus.servo_mut(1) {
            s.table.set(addr::TORQUE_ENABLE, 1);
            s.table.set(addr::GOAL_POSITION, 2048 + 200);
        }
    }

    #[test]
    fn on_the_simulated_clock_only_advance_moves_the_joints_in_1_ms_steps() {
        let emu = EmulatedBus::spawn(config(Physics::Standalone, PhysicsClock::Simulated)).unwrap();
        assert_eq!(emu.clock(), PhysicsClock::Simulated);
        drive(&mut emu.bus());
        let mut reference = emu.bus().clone();
        // Chopped differently on purpose: whole milliseconds are the same physics however the
        // owner splits them.
        emu.advance(Duration::from_millis(100)).unwrap();
        for _ in 0..50 {
            emu.advance(Duration::from_millis(1)).unwrap();
        }
        emu.advance(Duration::from_millis(100)).unwrap();
        for _ in 0..250 {
            reference.advance(1e-3);
        }
        // Bit for bit: had the serving thread advanced the joints by the wall time this test
        // took (it ran all along), they would be elsewhere.
        let got = emu.bus().joint_mut(1).map(|j| (j.pos_rad, j.vel_rad_s));
        let want = reference.joint_mut(1).map(|j| (j.pos_rad, j.vel_rad_s));
        assert_eq!(got, want);
        let moved = emu.bus().joint_angles_rad()[0];
        assert!(moved > 0.1, "the joint moved toward its goal: {moved} rad");
        // A remainder below a millisecond is a step of its own.
        emu.advance(Duration::from_micros(1500)).unwrap();
        reference.advance(1e-3);
        reference.advance(5e-4);
        assert_eq!(emu.bus().joint_angles_rad(), reference.joint_angles_rad());
    }

    #[test]
    fn advance_is_refused_where_it_would_do_nothing() {
        let wall = EmulatedBus::spawn(config(Physics::Standalone, PhysicsClock::Wall)).unwrap();
        assert_eq!(
            wall.advance(Duration::from_millis(1)),
            Err(ClockError::WallClock)
        );
        let external =
            EmulatedBus::spawn(config(Physics::External, PhysicsClock::Simulated)).unwrap();
        assert_eq!(
            external.advance(Duration::from_millis(1)),
            Err(ClockError::ExternalPhysics)
        );
        assert!(
            ClockError::WallClock
                .to_string()
                .contains("PhysicsClock::Simulated")
        );
    }
}
