//! A fault schedule for the wire-mode world: time-windowed faults that the emulators apply
//! on the simulated clock, so a fault campaign exercises the companion's guards through the
//! same bytes, sockets and pty as a fault-free flight.
//!
//! A [`FaultSchedule`] is a list of [`Fault`]s, each a [`FaultKind`] active on
//! `[from_s, to_s)` of the world's simulated time. Before it steps each mocap period the
//! world asks [`FaultSchedule::state_at`] (pure: the schedule and a time in, the combined
//! [`FaultState`] out) for that period's publication time and applies what changed:
//!
//! | fault | applied by |
//! |---|---|
//! | mocap dropout / random loss / latency / occlusion | emulated Motive (no frame; the server's loss probability; an older pose with a matching latency stamp; tracking-valid false) |
//! | link silent, mode changes refused | emulated autopilot (nothing in, nothing out; DO_SET_MODE denied) |
//! | servo silent, servo overload | emulated XH430 (no status packets; Hardware Error Status bit 5 latched) |
//! | wind gust, thrust loss, payload | the plant (extra wind; k_F, k_M scaled; a mass at the end effector) |
//! | heartbeat silent, LAND refused / ignored | emulated autopilot (no HEARTBEAT, the rest flows; DO_SET_MODE to LAND denied / dropped unanswered) |
//! | Motive clock step | emulated Motive's clock (`MotiveConfig::clock_steps`, at the step's instant) |
//!
//! An empty schedule changes nothing: no emulator setting is touched, so a fault-free run is
//! bit-for-bit the run without this module. Resolution is one mocap period (the state is
//! applied at frame boundaries). A servo overload stays latched after its window, as on the
//! servo (only a reboot clears it).

use std::collections::BTreeSet;

use crate::motive::rng::Rng;

/// One kind of fault.
#[derive(Debug, Clone, PartialEq)]
pub enum FaultKind {
    /// No NatNet frames at all (the network or Motive stalls).
    MocapDropout,
    /// Each frame lost with this probability.
    MocapLoss { prob: f64 },
    /// Frames arrive this much later than normal (their content is that much older, and
    /// their latency stamp says so).
    MocapLatency { extra_s: f64 },
    /// The vehicle body is streamed with tracking-valid false (markers occluded).
    Occlusion,
    /// The MAVLink link is dead both ways.
    LinkSilent,
    /// The autopilot denies every mode change the companion asks for.
    RefuseModeChanges,
    /// This servo stops answering.
    ServoSilent { servo_id: u8 },
    /// This servo latches the overload error (Hardware Error Status bit 5).
    ServoOverload { servo_id: u8 },
    /// A wind gust, world frame, m/s, added to the scenario's wind.
    Wind { w_m_s: [f64; 3] },
    /// A fraction of the rotors' thrust lost (0.15 = 15 %: a sagging battery).
    ThrustLoss { fraction: f64 },
    /// A payload of this mass picked up at `from_s` (at the end effector) and let go at `to_s`.
    Payload { mass_kg: f64 },
    /// The Motive PC's clock steps by `step_s` at `from_s` and back at `to_s` (NTP or an
    /// operator's `date` on the Motive host): every tick and the frame timestamp jump; the
    /// frame whose exposure and transmit straddle a step carries the step in its latency.
    MocapClockStep { step_s: f64 },
    /// The autopilot sends no HEARTBEAT; everything else on the link flows (streams, ACKs,
    /// STATUSTEXT both ways).
    HeartbeatSilent,
    /// The autopilot denies LAND (DO_SET_MODE to its land mode): a firmware that refuses the
    /// mode in this state. Its own failsafes still land.
    RefuseLand,
    /// The autopilot drops a LAND request without an answer (no COMMAND_ACK, no mode change).
    /// Its own failsafes still land.
    IgnoreLand,
}

impl FaultKind {
    /// A short name for tables and logs.
    pub fn label(&self) -> String {
        match self {
            FaultKind::MocapDropout => "mocap dropout".into(),
            FaultKind::MocapLoss { prob } => format!("mocap loss {:.0} %", prob * 100.0),
            FaultKind::MocapLatency { extra_s } => {
                format!("mocap latency +{:.0} ms", extra_s * 1e3)
            }
            FaultKind::Occlusion => "vehicle occluded".into(),
            FaultKind::LinkSilent => "MAVLink silent".into(),
            FaultKind::RefuseModeChanges => "mode change refused".into(),
            FaultKind::ServoSilent { servo_id } => format!("servo {servo_id} silent"),
            FaultKind::ServoOverload { servo_id } => format!("servo {servo_id} overload"),
            FaultKind::Wind { w_m_s } => format!(
                "wind gust {:.1} m/s",
                (w_m_s[0].powi(2) + w_m_s[1].powi(2) + w_m_s[2].powi(2)).sqrt()
            ),
            FaultKind::ThrustLoss { fraction } => {
                format!("thrust loss {:.0} %", fraction * 100.0)
            }
            FaultKind::Payload { mass_kg } => format!("payload {mass_kg} kg"),
            FaultKind::MocapClockStep { step_s } => format!("Motive clock step {step_s:+} s"),
            FaultKind::HeartbeatSilent => "autopilot heartbeat silent".into(),
            FaultKind::RefuseLand => "LAND refused".into(),
            FaultKind::IgnoreLand => "LAND ignored".into(),
        }
    }
}

/// A fault active on `[from_s, to_s)` of simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    pub from_s: f64,
    pub to_s: f64,
    pub kind: FaultKind,
}

impl Fault {
    pub fn new(from_s: f64, to_s: f64, kind: FaultKind) -> Self {
        Self { from_s, to_s, kind }
    }

    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.to_s
    }
}

/// Every fault of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSchedule {
    pub faults: Vec<Fault>,
}

/// What the emulators should be doing at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultState {
    pub mocap_dropout: bool,
    /// The largest loss probability of the active loss faults (0: none).
    pub mocap_loss: f64,
    pub mocap_extra_latency_s: f64,
    pub occluded: bool,
    pub link_silent: bool,
    pub refuse_mode_changes: bool,
    pub heartbeat_silent: bool,
    pub refuse_land: bool,
    pub ignore_land: bool,
    pub servos_silent: BTreeSet<u8>,
    pub servos_overloaded: BTreeSet<u8>,
    pub wind_w_m_s: [f64; 3],
    /// Multiplier of the rotors' thrust (1: nominal).
    pub thrust_scale: f64,
    /// Mass held at the end effector by the schedule, kg (0: none).
    pub payload_kg: f64,
}

impl Default for FaultState {
    fn default() -> Self {
        Self {
            mocap_dropout: false,
            mocap_loss: 0.0,
            mocap_extra_latency_s: 0.0,
            occluded: false,
            link_silent: false,
            refuse_mode_changes: false,
            heartbeat_silent: false,
            refuse_land: false,
            ignore_land: false,
            servos_silent: BTreeSet::new(),
            servos_overloaded: BTreeSet::new(),
            wind_w_m_s: [0.0; 3],
            thrust_scale: 1.0,
            payload_kg: 0.0,
        }
    }
}

impl FaultSchedule {
    pub fn new(faults: Vec<Fault>) -> Self {
        Self { faults }
    }

    /// One fault.
    pub fn single(from_s: f64, to_s: f64, kind: FaultKind) -> Self {
        Self::new(vec![Fault::new(from_s, to_s, kind)])
    }

    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// The combined state at `t_s`. Overlapping faults combine: the worst loss, the sum of
    /// latencies, winds and payloads, the product of thrust scales. An overload, once its
    /// window has opened, stays (the servo latches it).
    pub fn state_at(&self, t_s: f64) -> FaultState {
        let mut s = FaultState::default();
        for f in &self.faults {
            if let FaultKind::ServoOverload { servo_id } = f.kind {
                if t_s >= f.from_s {
                    s.servos_overloaded.insert(servo_id);
                }
                continue;
            }
            if !f.active(t_s) {
                continue;
            }
            match &f.kind {
                FaultKind::MocapDropout => s.mocap_dropout = true,
                FaultKind::MocapLoss { prob } => {
                    s.mocap_loss = s.mocap_loss.max(prob.clamp(0.0, 1.0))
                }
                FaultKind::MocapLatency { extra_s } => {
                    s.mocap_extra_latency_s += extra_s.max(0.0);
                }
                FaultKind::Occlusion => s.occluded = true,
                FaultKind::LinkSilent => s.link_silent = true,
                FaultKind::RefuseModeChanges => s.refuse_mode_changes = true,
                FaultKind::ServoSilent { servo_id } => {
                    s.servos_silent.insert(*servo_id);
                }
                FaultKind::ServoOverload { .. } => {}
                FaultKind::Wind { w_m_s } => {
                    for (a, b) in s.wind_w_m_s.iter_mut().zip(w_m_s) {
                        *a += b;
                    }
                }
                FaultKind::ThrustLoss { fraction } => {
                    s.thrust_scale *= 1.0 - fraction.clamp(0.0, 0.9);
                }
                FaultKind::Payload { mass_kg } => s.payload_kg += mass_kg.max(0.0),
                FaultKind::HeartbeatSilent => s.heartbeat_silent = true,
                FaultKind::RefuseLand => s.refuse_land = true,
                FaultKind::IgnoreLand => s.ignore_land = true,
                // Applied by the emulated Motive on its own clock (`clock_steps`), at the
                // step's instant rather than at frame boundaries.
                FaultKind::MocapClockStep { .. } => {}
            }
        }
        s
    }

    /// The Motive clock's steps as `(server time s, step s)`, in time order: each
    /// [`FaultKind::MocapClockStep`] steps at `from_s` and back at `to_s` (if finite).
    pub fn clock_steps(&self) -> Vec<(f64, f64)> {
        let mut v = Vec::new();
        for f in &self.faults {
            if let FaultKind::MocapClockStep { step_s } = f.kind {
                v.push((f.from_s, step_s));
                if f.to_s.is_finite() {
                    v.push((f.to_s, -step_s));
                }
            }
        }
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v
    }

    /// Faults a flight survives without landing, at random times in `[from_s, to_s)`, about
    /// one every `every_s` seconds, from `seed` (same seed → same schedule). For the soak:
    /// short mocap dropouts (100–300 ms: stale, then back), 20 % loss and 50 ms latency
    /// bursts, 3 m/s gusts, 10 % thrust sags, 0.3 kg payloads, 100 ms servo silences (under
    /// the servo guard's 200 ms).
    pub fn random(seed: u64, from_s: f64, to_s: f64, every_s: f64) -> Self {
        let mut rng = Rng::new(seed ^ 0x736f_616b);
        let mut faults = Vec::new();
        let mut t = from_s + every_s * rng.uniform();
        while t < to_s {
            let pick = (rng.uniform() * 7.0) as u32;
            let (len, kind) = match pick {
                0 => (0.1 + 0.2 * rng.uniform(), FaultKind::MocapDropout),
                1 => (5.0, FaultKind::MocapLoss { prob: 0.2 }),
                2 => (1.0, FaultKind::MocapLatency { extra_s: 0.05 }),
                3 => {
                    let a = std::f64::consts::TAU * rng.uniform();
                    (
                        3.0,
                        FaultKind::Wind {
                            w_m_s: [3.0 * a.cos(), 3.0 * a.sin(), 0.0],
                        },
                    )
                }
                4 => (10.0, FaultKind::ThrustLoss { fraction: 0.10 }),
                5 => (10.0, FaultKind::Payload { mass_kg: 0.3 }),
                _ => (0.1, FaultKind::ServoSilent { servo_id: 1 }),
            };
            let end = (t + len).min(to_s);
            faults.push(Fault::new(t, end, kind));
            // The next one after this one ends: faults one at a time.
            t = end + every_s * (0.5 + rng.uniform());
        }
        Self { faults }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_no_faults_then_the_state_is_nominal_at_any_time() {
        let s = FaultSchedule::default();
        assert_eq!(s.state_at(0.0), FaultState::default());
        assert_eq!(s.state_at(1e6), FaultState::default());
    }

    #[test]
    fn given_a_window_then_the_fault_is_active_on_from_inclusive_to_exclusive() {
        let s = FaultSchedule::single(2.0, 3.0, FaultKind::MocapDropout);
        assert!(!s.state_at(1.999).mocap_dropout);
        assert!(s.state_at(2.0).mocap_dropout);
        assert!(s.state_at(2.999).mocap_dropout);
        assert!(!s.state_at(3.0).mocap_dropout);
    }

    #[test]
    fn given_overlapping_faults_then_they_combine_and_an_overload_stays_latched() {
        let s = FaultSchedule::new(vec![
            Fault::new(0.0, 10.0, FaultKind::ThrustLoss { fraction: 0.15 }),
            Fault::new(5.0, 6.0, FaultKind::ThrustLoss { fraction: 0.5 }),
            Fault::new(1.0, 2.0, FaultKind::ServoOverload { servo_id: 2 }),
            Fault::new(0.0, 10.0, FaultKind::MocapLoss { prob: 0.2 }),
            Fault::new(0.0, 10.0, FaultKind::MocapLoss { prob: 0.1 }),
        ]);
        let a = s.state_at(5.5);
        assert!((a.thrust_scale - 0.85 * 0.5).abs() < 1e-12);
        assert_eq!(a.mocap_loss, 0.2);
        assert!(a.servos_overloaded.contains(&2));
        assert!(!s.state_at(0.5).servos_overloaded.contains(&2));
    }

    #[test]
    fn given_a_seed_then_the_random_schedule_is_reproducible_sequential_and_inside_the_window() {
        let a = FaultSchedule::random(1, 10.0, 600.0, 20.0);
        assert_eq!(a, FaultSchedule::random(1, 10.0, 600.0, 20.0));
        assert_ne!(a, FaultSchedule::random(2, 10.0, 600.0, 20.0));
        assert!(a.faults.len() > 10, "{}", a.faults.len());
        for w in a.faults.windows(2) {
            assert!(w[1].from_s >= w[0].to_s);
        }
        assert!(
            a.faults
                .iter()
                .all(|f| f.from_s >= 10.0 && f.to_s <= 600.0 && f.to_s > f.from_s)
        );
    }
}
