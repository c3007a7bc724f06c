//! The plant's side of a real firmware's lockstep, shared by PX4 (`px4.rs`) and ArduPilot
//! (`ardupilot.rs`): the firmware's clock is the time stamp of the last state it was sent,
//! so the world owns time. Before the world's first step an idle stepper feeds the firmware
//! the vehicle at rest at the wall clock's pace (it boots, and answers the companion's
//! handshake, whose threads wait on that clock); the firmware's clock at the first step
//! becomes the world's t = 0 (`offset_s`). From then on every frame instant on the way to the
//! world's time is one exchange: what the link wants before the plant moves (ArduPilot: its
//! outputs for the last state), the plant on the last motor command, the state sent back
//! (PX4: and its answer awaited). Between frames the plant moves on the last command too
//! (the world's own instants: mocap frames, payload events).
//!
//! What differs between the two firmwares is the link ([`FrameLink`]); the stepping, the
//! clock offset and the idle hand-over are here once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::FirmwareError;
use crate::fc::plant_vehicle::PlantVehicle;
use crate::fc::vehicle::{ThrustCommand, Vehicle, VehicleCommand};
use crate::plant::PlantState;

/// A firmware's simulator link, one frame at a time.
pub(super) trait FrameLink: Send + 'static {
    type Stats: Clone;
    /// Before the plant moves to the next frame instant (ArduPilot reads the outputs it
    /// computed for the last state here; PX4 answered already).
    fn before_frame(&mut self) -> Result<(), FirmwareError>;
    /// The plant at firmware time `t_fw`, s: send it (PX4 also awaits its answer).
    fn after_frame(&mut self, t_fw: f64, state: &PlantState) -> Result<(), FirmwareError>;
    /// One frame of the idle stepper, the vehicle at rest.
    fn idle_frame(&mut self, t_fw: f64, at_rest: &PlantState) -> Result<(), FirmwareError>;
    /// The motor speeds the firmware last asked for, rad/s (plant order).
    fn motors_rad_s(&self) -> [f64; 4];
    /// The link's counters, with the world's keep-alive steps filled in.
    fn stats(&self, keepalive_steps: u64) -> Self::Stats;
}

/// The idle stepper's thread: the link and the firmware's clock when it was stopped.
struct Idle<L> {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Result<(L, f64), FirmwareError>>,
}

/// One plant stepped in lockstep with a firmware over `L`.
pub(super) struct Lockstep<L: FrameLink> {
    /// "PX4", "ArduPilot": for errors.
    firmware: &'static str,
    link: Option<L>,
    idle: Option<Idle<L>>,
    /// The firmware's clock at the world's t = 0 (the idle time before the first step), s.
    offset_s: f64,
    vehicle: PlantVehicle,
    now_s: f64,
    frame_s: f64,
    next_frame_s: f64,
    keepalive_steps: u64,
    stats: L::Stats,
}

impl<L: FrameLink> Lockstep<L> {
    /// Start the idle stepper on `link` from firmware time `t0_fw` (s), one frame of
    /// `frame_s` per `frame_s` of wall time, with `vehicle` at rest.
    pub(super) fn start(
        firmware: &'static str,
        link: L,
        t0_fw: f64,
        frame_s: f64,
        vehicle: PlantVehicle,
    ) -> Result<Self, FirmwareError> {
        let at_rest = *vehicle.plant().state();
        let stats = link.stats(0);
        let stop = Arc::new(AtomicBool::new(false));
        let handle = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name(format!("{}-idle", firmware.to_lowercase()))
                .spawn(move || idle(link, t0_fw, frame_s, at_rest, &stop))
                .map_err(|source| FirmwareError::Io {
                    what: "start the firmware's idle stepper",
                    source,
                })?
        };
        Ok(Self {
            firmware,
            link: None,
            idle: Some(Idle { stop, handle }),
            offset_s: 0.0,
            vehicle,
            now_s: 0.0,
            frame_s,
            next_frame_s: frame_s,
            keepalive_steps: 0,
            stats,
        })
    }

    pub(super) fn time_s(&self) -> f64 {
        self.now_s
    }

    pub(super) fn vehicle(&self) -> &PlantVehicle {
        &self.vehicle
    }

    pub(super) fn vehicle_mut(&mut self) -> &mut PlantVehicle {
        &mut self.vehicle
    }

    /// The link's counters as of the last frame.
    pub(super) fn stats(&self) -> &L::Stats {
        &self.stats
    }

    /// The motor speeds last applied, rad/s (plant order); zero before the first answer.
    pub(super) fn motors_rad_s(&self) -> [f64; 4] {
        self.link.as_ref().map_or([0.0; 4], FrameLink::motors_rad_s)
    }

    /// End the idle phase: the firmware's clock at that instant becomes the world's t = 0.
    fn take_link(&mut self) -> Result<&mut L, FirmwareError> {
        if let Some(idle) = self.idle.take() {
            idle.stop.store(true, Ordering::Release);
            let (link, t_fw) = idle.handle.join().map_err(|_| {
                FirmwareError::Exited(format!("{}'s idle stepper panicked", self.firmware))
            })??;
            self.offset_s = t_fw;
            self.link = Some(link);
        }
        self.link.as_mut().ok_or_else(|| {
            FirmwareError::Exited(format!("{}'s simulator link is gone", self.firmware))
        })
    }

    /// Move the world to `to_s`: one exchange at every frame instant on the way, the plant
    /// on the last motor command between them.
    pub(super) fn advance_to(&mut self, to_s: f64) -> Result<(), FirmwareError> {
        if !(to_s.is_finite() && to_s + 1e-12 >= self.now_s) {
            return Err(FirmwareError::Clock {
                now_s: self.now_s,
                to_s,
            });
        }
        self.take_link()?;
        while self.next_frame_s <= to_s + 1e-12 {
            let t = self.next_frame_s;
            if let Some(link) = self.link.as_mut() {
                link.before_frame()?;
            }
            self.step_plant_to(t);
            let state = *self.vehicle.plant().state();
            let t_fw = t + self.offset_s;
            if let Some(link) = self.link.as_mut() {
                link.after_frame(t_fw, &state)?;
                self.stats = link.stats(self.keepalive_steps);
            }
            self.next_frame_s = t + self.frame_s;
        }
        self.step_plant_to(to_s);
        Ok(())
    }

    /// One frame on, with nobody's answer awaited (see the world's lockstep wait).
    pub(super) fn keepalive_step(&mut self) -> Result<(), FirmwareError> {
        self.advance_to(self.next_frame_s)?;
        self.keepalive_steps += 1;
        if let Some(link) = self.link.as_ref() {
            self.stats = link.stats(self.keepalive_steps);
        }
        Ok(())
    }

    fn step_plant_to(&mut self, t: f64) {
        let dt = t - self.now_s;
        if dt > 1e-12 {
            let cmd = VehicleCommand {
                q_ned_frd: self.vehicle.attitude_ned_frd(),
                thrust: ThrustCommand::Motors(self.motors_rad_s()),
            };
            self.vehicle.step(&cmd, dt);
        }
        self.now_s = self.now_s.max(t);
    }
}

impl<L: FrameLink> Drop for Lockstep<L> {
    /// The idle stepper stopped if it still runs. The firmware's owner kills the process
    /// first (its `Drop` runs before its fields'), so a stepper awaiting an answer is not
    /// kept waiting.
    fn drop(&mut self) {
        if let Some(idle) = self.idle.take() {
            idle.stop.store(true, Ordering::Release);
            let _ = idle.handle.join();
        }
    }
}

/// The idle stepper: the vehicle at rest from firmware time `t` on, one frame per frame of
/// wall time, until `stop`. Returns the link and the firmware's clock then.
fn idle<L: FrameLink>(
    mut link: L,
    mut t: f64,
    frame_s: f64,
    at_rest: PlantState,
    stop: &AtomicBool,
) -> Result<(L, f64), FirmwareError> {
    // Paced from where it starts (ArduPilot's clock is past its pre-roll by then).
    let (start, t0) = (Instant::now(), t);
    while !stop.load(Ordering::Acquire) {
        t += frame_s;
        link.idle_frame(t, &at_rest)?;
        let due = start + Duration::from_secs_f64(t - t0);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
    Ok((link, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fc::plant_vehicle::PlantVehicleConfig;
    use crate::plant::{EnvironmentParams, Plant, VehicleParams};
    use std::sync::Mutex;

    /// What a link was asked, in order: `B` before a frame, `A(t)` after it, `I(t)` idle.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Call {
        B,
        A(f64),
        I(f64),
    }

    struct Recorder {
        calls: Arc<Mutex<Vec<Call>>>,
        motors: [f64; 4],
        fail_after: Option<f64>,
    }

    impl FrameLink for Recorder {
        type Stats = usize;
        fn before_frame(&mut self) -> Result<(), FirmwareError> {
            self.calls.lock().unwrap().push(Call::B);
            Ok(())
        }
        fn after_frame(&mut self, t_fw: f64, _: &PlantState) -> Result<(), FirmwareError> {
            self.calls.lock().unwrap().push(Call::A(t_fw));
            match self.fail_after {
                Some(t) if t_fw > t => Err(FirmwareError::Exited("gone".into())),
                _ => Ok(()),
            }
        }
        fn idle_frame(&mut self, t_fw: f64, _: &PlantState) -> Result<(), FirmwareError> {
            self.calls.lock().unwrap().push(Call::I(t_fw));
            Ok(())
        }
        fn motors_rad_s(&self) -> [f64; 4] {
            self.motors
        }
        fn stats(&self, keepalive_steps: u64) -> usize {
            self.calls.lock().unwrap().len() * 1000 + keepalive_steps as usize
        }
    }

    fn vehicle() -> PlantVehicle {
        let plant = Plant::new(VehicleParams::default(), EnvironmentParams::default()).unwrap();
        let cfg = PlantVehicleConfig::for_plant(&plant);
        PlantVehicle::new(plant, cfg, None).unwrap()
    }

    fn started(fail_after: Option<f64>) -> (Lockstep<Recorder>, Arc<Mutex<Vec<Call>>>) {
        let calls = Arc::new(Mutex::new(Vec::new()));
        let link = Recorder {
            calls: calls.clone(),
            motors: [0.0; 4],
            fail_after,
        };
        let l = Lockstep::start("Test", link, 40.0, 0.01, vehicle()).unwrap();
        // Some idle frames on the wall clock's pace (0.01 s each).
        let t0 = Instant::now();
        while calls.lock().unwrap().len() < 3 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the idle stepper never ran"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        (l, calls)
    }

    #[test]
    fn the_firmware_clock_at_the_first_step_is_the_worlds_zero_and_each_frame_is_one_exchange() {
        let (mut l, calls) = started(None);
        l.advance_to(0.035).unwrap();
        let calls = calls.lock().unwrap().clone();
        let idle: Vec<f64> = calls
            .iter()
            .filter_map(|c| match c {
                Call::I(t) => Some(*t),
                _ => None,
            })
            .collect();
        // Idle from the firmware's t0 = 40 s, one frame apart.
        assert!((idle[0] - 40.01).abs() < 1e-9, "{idle:?}");
        let offset = *idle.last().unwrap();
        let stepped: Vec<Call> = calls[idle.len()..].to_vec();
        // Frames at world 0.01, 0.02, 0.03 (0.04 is past 0.035): before, then after at the
        // firmware's clock.
        let want: Vec<Call> = [0.01, 0.02, 0.03]
            .iter()
            .flat_map(|t| [Call::B, Call::A(t + offset)])
            .collect();
        assert_eq!(stepped.len(), want.len(), "{stepped:?}");
        for (got, want) in stepped.iter().zip(&want) {
            match (got, want) {
                (Call::A(a), Call::A(b)) => assert!((a - b).abs() < 1e-9, "{got:?} {want:?}"),
                _ => assert_eq!(got, want),
            }
        }
        // The plant is at the world's time, not the last frame's.
        assert!((l.time_s() - 0.035).abs() < 1e-12);
    }

    #[test]
    fn a_keepalive_step_is_one_frame_and_is_counted_in_the_stats() {
        let (mut l, _calls) = started(None);
        l.advance_to(0.005).unwrap();
        l.keepalive_step().unwrap();
        assert!((l.time_s() - 0.01).abs() < 1e-12, "{}", l.time_s());
        assert_eq!(l.stats() % 1000, 1);
        l.keepalive_step().unwrap();
        assert!((l.time_s() - 0.02).abs() < 1e-12);
        assert_eq!(l.stats() % 1000, 2);
    }

    #[test]
    fn time_backwards_or_not_a_number_is_refused_and_a_link_error_stops_the_advance() {
        let (mut l, _calls) = started(Some(40.0));
        assert!(matches!(
            l.advance_to(f64::NAN),
            Err(FirmwareError::Clock { .. })
        ));
        // The first frame's answer fails: the error surfaces, the clock stays at that frame.
        assert!(matches!(l.advance_to(1.0), Err(FirmwareError::Exited(_))));
        assert!((l.time_s() - 0.01).abs() < 1e-12, "{}", l.time_s());
        // And the world cannot go back before it.
        assert!(matches!(
            l.advance_to(0.0),
            Err(FirmwareError::Clock { .. })
        ));
    }
}
