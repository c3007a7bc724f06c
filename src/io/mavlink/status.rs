//! What the companion knows about the autopilot, and the events it reports: the autopilot
//! found or lost, every mode and arming change, every STATUSTEXT.

use std::collections::VecDeque;
use std::time::Instant;

use ::mavlink::dialects::ardupilotmega::{
    HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
};
use nalgebra::{UnitQuaternion, Vector3};

use super::modes::Mode;
use crate::config::AutopilotProfile;

/// The autopilot's state as its heartbeats last told it.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotStatus {
    pub sysid: u8,
    pub compid: u8,
    pub autopilot: Option<MavAutopilot>,
    pub vehicle_type: Option<MavType>,
    pub mode: Option<Mode>,
    pub armed: bool,
    pub system_status: Option<MavState>,
    pub last_heartbeat: Option<Instant>,
    pub heartbeats: u64,
    /// ATTITUDE_QUATERNION's `time_boot_ms` of the newest one received.
    pub attitude_boot_ms: Option<u32>,
    /// Holes in the autopilot's attitude stream longer than [`STREAM_HOLE_S`], in the
    /// autopilot's own clock (consecutive `time_boot_ms`): nothing it sent in that time got
    /// through. Counted, and the newest one's length, s.
    pub stream_holes: u64,
    pub stream_hole_last_s: f64,
    /// No heartbeat for longer than the link's heartbeat timeout.
    pub lost: bool,
}

/// A gap this long between two consecutive ATTITUDE_QUATERNION `time_boot_ms` (streamed at
/// 50 Hz: ten lost) counts as a hole in the stream.
pub const STREAM_HOLE_S: f64 = 0.2;

impl AutopilotStatus {
    /// An ATTITUDE_QUATERNION's `time_boot_ms`: counts a hole in the stream. A clock that
    /// went back (the autopilot rebooted) starts afresh.
    pub fn on_attitude_time(&mut self, time_boot_ms: u32) {
        if let Some(prev) = self.attitude_boot_ms
            && time_boot_ms > prev
        {
            let gap_s = f64::from(time_boot_ms - prev) * 1e-3;
            if gap_s > STREAM_HOLE_S {
                self.stream_holes += 1;
                self.stream_hole_last_s = gap_s;
            }
        }
        self.attitude_boot_ms = Some(time_boot_ms);
    }

    pub fn new(sysid: u8, compid: u8) -> Self {
        Self {
            sysid,
            compid,
            autopilot: None,
            vehicle_type: None,
            mode: None,
            armed: false,
            system_status: None,
            last_heartbeat: None,
            heartbeats: 0,
            attitude_boot_ms: None,
            stream_holes: 0,
            stream_hole_last_s: 0.0,
            lost: false,
        }
    }

    /// Apply one heartbeat; returns the events it causes.
    pub fn on_heartbeat(
        &mut self,
        hb: &HEARTBEAT_DATA,
        profile: AutopilotProfile,
        now: Instant,
    ) -> Vec<LinkEvent> {
        let mut ev = Vec::new();
        if self.heartbeats == 0 {
            ev.push(LinkEvent::AutopilotFound {
                sysid: self.sysid,
                compid: self.compid,
                autopilot: format!("{:?}", hb.autopilot),
                vehicle: format!("{:?}", hb.mavtype),
            });
        } else if self.lost {
            ev.push(LinkEvent::HeartbeatRegained);
        }
        self.lost = false;
        self.heartbeats += 1;
        self.last_heartbeat = Some(now);
        self.autopilot = Some(hb.autopilot);
        self.vehicle_type = Some(hb.mavtype);
        self.system_status = Some(hb.system_status);
        let mode = Mode {
            profile,
            custom_mode: hb.custom_mode,
        };
        if self.mode != Some(mode) {
            ev.push(LinkEvent::ModeChanged {
                from: self.mode,
                to: mode,
            });
            self.mode = Some(mode);
        }
        let armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if armed != self.armed {
            ev.push(LinkEvent::ArmedChanged { armed });
            self.armed = armed;
        }
        ev
    }
}

/// Something worth a line in the flight log.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    AutopilotFound {
        sysid: u8,
        compid: u8,
        autopilot: String,
        vehicle: String,
    },
    HeartbeatLost {
        silent_s: f64,
    },
    HeartbeatRegained,
    ModeChanged {
        from: Option<Mode>,
        to: Mode,
    },
    ArmedChanged {
        armed: bool,
    },
    /// STATUSTEXT from the autopilot; severity 0 (emergency) … 7 (debug).
    StatusText {
        severity: u8,
        text: String,
    },
    /// Something the link noticed and carried on with.
    Warning(String),
}

/// MAV_SEVERITY's names, 0 (EMERGENCY) … 7 (DEBUG), as a GCS shows them.
pub fn severity_name(severity: u8) -> &'static str {
    match severity {
        0 => "EMERGENCY",
        1 => "ALERT",
        2 => "CRITICAL",
        3 => "ERROR",
        4 => "WARNING",
        5 => "NOTICE",
        6 => "INFO",
        7 => "DEBUG",
        _ => "SEVERITY?",
    }
}

impl LinkEvent {
    /// How loud the flight log should be about it: a STATUSTEXT at its own severity
    /// (EMERGENCY … ERROR as errors, WARNING as a warning, the rest as info), a lost
    /// heartbeat as a warning, everything else as info.
    pub fn log_level(&self) -> crate::log::Level {
        use crate::log::Level;
        match self {
            LinkEvent::StatusText { severity, .. } => match severity {
                0..=3 => Level::Error,
                4 => Level::Warning,
                _ => Level::Info,
            },
            LinkEvent::HeartbeatLost { .. } | LinkEvent::Warning(_) => Level::Warning,
            _ => Level::Info,
        }
    }
}

/// The flight log's line for it: words a pilot reads, the firmware's own mode names
/// ("POSCTL → OFFBOARD", "GUIDED_NOGPS → LAND"), STATUSTEXT as severity and text.
impl std::fmt::Display for LinkEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkEvent::AutopilotFound {
                sysid,
                compid,
                autopilot,
                vehicle,
            } => write!(
                f,
                "autopilot found: {autopilot} {vehicle} (system {sysid}, component {compid})"
            ),
            LinkEvent::HeartbeatLost { silent_s } => {
                write!(f, "heartbeat lost: silent {silent_s:.1} s")
            }
            LinkEvent::HeartbeatRegained => f.write_str("heartbeat regained"),
            LinkEvent::ModeChanged {
                from: Some(from),
                to,
            } => write!(f, "mode {from} → {to}"),
            LinkEvent::ModeChanged { from: None, to } => write!(f, "mode {to}"),
            LinkEvent::ArmedChanged { armed: true } => f.write_str("armed"),
            LinkEvent::ArmedChanged { armed: false } => f.write_str("disarmed"),
            LinkEvent::StatusText { severity, text } => {
                // The autopilot's own bytes: control characters (a terminal escape, a line
                // break) are written escaped, so a log line stays one printable line.
                write!(f, "{}: ", severity_name(*severity))?;
                for c in text.chars() {
                    if c.is_control() {
                        write!(f, "{}", c.escape_default())?;
                    } else {
                        write!(f, "{c}")?;
                    }
                }
                Ok(())
            }
            LinkEvent::Warning(w) => write!(f, "link: {w}"),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TimedEvent {
    /// Position in the link's event sequence, from 0.
    pub seq: u64,
    pub at: Instant,
    pub event: LinkEvent,
}

/// A bounded log of events: the oldest go when it is full, and are counted.
#[derive(Debug)]
pub struct EventLog {
    items: VecDeque<TimedEvent>,
    next_seq: u64,
    capacity: usize,
    pub dropped: u64,
}

impl EventLog {
    pub fn new(capacity: usize) -> Self {
        Self {
            items: VecDeque::with_capacity(capacity.min(1024)),
            next_seq: 0,
            capacity: capacity.max(1),
            dropped: 0,
        }
    }

    pub fn push(&mut self, at: Instant, event: LinkEvent) {
        if self.items.len() >= self.capacity {
            self.items.pop_front();
            self.dropped += 1;
        }
        self.items.push_back(TimedEvent {
            seq: self.next_seq,
            at,
            event,
        });
        self.next_seq += 1;
    }

    /// The sequence number the next event will get.
    pub fn cursor(&self) -> u64 {
        self.next_seq
    }

    pub fn since(&self, seq: u64) -> impl Iterator<Item = &TimedEvent> {
        self.items.iter().filter(move |e| e.seq >= seq)
    }
}

/// Attitude as ATTITUDE_QUATERNION reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeReport {
    pub at: Instant,
    pub time_boot_ms: u32,
    pub q_ned_frd: UnitQuaternion<f64>,
    pub rates_frd_rad_s: Vector3<f64>,
}

/// LOCAL_POSITION_NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPositionReport {
    pub at: Instant,
    pub time_boot_ms: u32,
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
}

/// The latest telemetry the autopilot streamed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Telemetry {
    pub attitude: Option<AttitudeReport>,
    pub local_position: Option<LocalPositionReport>,
    pub battery_v: Option<f64>,
    pub battery_remaining_pct: Option<i8>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_events_read_as_words_with_the_firmwares_mode_names_and_severities() {
        use crate::log::Level;
        let px4 = |main: u32, sub: u32| Mode {
            profile: AutopilotProfile::Px4,
            custom_mode: main << 16 | sub << 24,
        };
        let apm = |n: u32| Mode {
            profile: AutopilotProfile::Ardupilot,
            custom_mode: n,
        };
        let cases = [
            (
                LinkEvent::ModeChanged {
                    from: Some(px4(3, 0)),
                    to: px4(6, 0),
                },
                "mode POSCTL → OFFBOARD",
                Level::Info,
            ),
            (
                LinkEvent::ModeChanged {
                    from: Some(apm(20)),
                    to: apm(9),
                },
                "mode GUIDED_NOGPS → LAND",
                Level::Info,
            ),
            (
                LinkEvent::ModeChanged {
                    from: None,
                    to: px4(4, 3),
                },
                "mode AUTO.LOITER",
                Level::Info,
            ),
            (
                LinkEvent::StatusText {
                    severity: 4,
                    text: "Failsafe enabled: no offboard".into(),
                },
                "WARNING: Failsafe enabled: no offboard",
                Level::Warning,
            ),
            (
                LinkEvent::StatusText {
                    severity: 2,
                    text: "Crash detected".into(),
                },
                "CRITICAL: Crash detected",
                Level::Error,
            ),
            (
                LinkEvent::StatusText {
                    severity: 6,
                    text: "Takeoff detected".into(),
                },
                "INFO: Takeoff detected",
                Level::Info,
            ),
            (
                LinkEvent::ArmedChanged { armed: true },
                "armed",
                Level::Info,
            ),
            (
                LinkEvent::HeartbeatLost { silent_s: 1.25 },
                "heartbeat lost: silent 1.2 s",
                Level::Warning,
            ),
        ];
        for (e, text, level) in cases {
            assert_eq!(e.to_string(), text);
            assert_eq!(e.log_level(), level, "{text}");
        }
        assert_eq!(severity_name(9), "SEVERITY?");
        let hostile = LinkEvent::StatusText {
            severity: 6,
            text: "ok\u{1b}[2J\nnext".into(),
        };
        assert_eq!(hostile.to_string(), "INFO: ok\\u{1b}[2J\\nnext");
    }

    #[test]
    fn a_hole_in_the_attitude_times_is_counted_and_a_reboot_is_not() {
        let mut s = AutopilotStatus::new(1, 1);
        for ms in (0..1000).step_by(20) {
            s.on_attitude_time(ms);
        }
        assert_eq!(s.stream_holes, 0);
        // 1.5 s of nothing: the first frame after says so, in the autopilot's time.
        s.on_attitude_time(980 + 1500);
        assert_eq!(s.stream_holes, 1);
        assert!((s.stream_hole_last_s - 1.5).abs() < 1e-9);
        // A gap of exactly the threshold is not a hole; an autopilot that rebooted starts
        // afresh.
        s.on_attitude_time(2480 + 200);
        s.on_attitude_time(5);
        s.on_attitude_time(25);
        assert_eq!(s.stream_holes, 1);
    }
}
