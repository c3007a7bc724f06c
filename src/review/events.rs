//! The flight's events as the report shows them: autopilot link events as words (older
//! logs hold their debug form), and runs of events of one kind folded into phases, so the
//! 20 Hz arm goals of a SITL mission are one row of the table and a few marks on the
//! timeline, not thousands.

use std::collections::HashMap;

use crate::log::reader::FlightLogData;

/// Events of one kind listed at each end of the table.
pub(super) const EVENTS_SHOWN: usize = 3;

/// An autopilot event as words. Logs written before the flight log said them in words hold
/// the link event's debug form (`ModeChanged { from: Some(Mode { profile: Px4, custom_mode:
/// 196608 }), to: … }`); those are read back into the same words the runtime now writes
/// ("mode POSCTL → OFFBOARD", "WARNING: text"). Anything else is returned as it is.
pub fn readable(message: &str) -> std::borrow::Cow<'_, str> {
    use crate::config::AutopilotProfile;
    use crate::io::mavlink::modes::Mode;
    use crate::io::mavlink::status::LinkEvent;
    use std::borrow::Cow;
    let modes = |text: &str| -> Vec<Mode> {
        let mut out = Vec::new();
        let mut rest = text;
        while let Some(i) = rest.find("profile: ") {
            rest = &rest[i + 9..];
            let profile = if rest.starts_with("Px4") {
                AutopilotProfile::Px4
            } else if rest.starts_with("Ardupilot") {
                AutopilotProfile::Ardupilot
            } else {
                return Vec::new();
            };
            let Some(j) = rest.find("custom_mode: ") else {
                return Vec::new();
            };
            rest = &rest[j + 13..];
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            let Ok(custom_mode) = digits.parse() else {
                return Vec::new();
            };
            out.push(Mode {
                profile,
                custom_mode,
            });
        }
        out
    };
    let event = if let Some(rest) = message.strip_prefix("ModeChanged {") {
        let m = modes(rest);
        match (rest.trim_start().starts_with("from: None"), m.as_slice()) {
            (true, [to]) => Some(LinkEvent::ModeChanged {
                from: None,
                to: *to,
            }),
            (false, [from, to]) => Some(LinkEvent::ModeChanged {
                from: Some(*from),
                to: *to,
            }),
            _ => None,
        }
    } else if let Some(rest) = message.strip_prefix("StatusText { severity: ") {
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        let text = rest
            .split_once("text: \"")
            .and_then(|(_, t)| t.strip_suffix("\" }"));
        match (digits.parse::<u8>(), text) {
            (Ok(severity), Some(t)) => Some(LinkEvent::StatusText {
                severity,
                text: t.replace("\\\"", "\"").replace("\\\\", "\\"),
            }),
            _ => None,
        }
    } else {
        match message {
            "ArmedChanged { armed: true }" => Some(LinkEvent::ArmedChanged { armed: true }),
            "ArmedChanged { armed: false }" => Some(LinkEvent::ArmedChanged { armed: false }),
            "HeartbeatRegained" => Some(LinkEvent::HeartbeatRegained),
            _ => None,
        }
    };
    match event {
        Some(e) => Cow::Owned(e.to_string()),
        None => Cow::Borrowed(message),
    }
}

/// Every event with its index among events of its kind (1-based), that kind's count and
/// the kind's text: events of one kind (same level, source and text but for its numbers),
/// e.g. the 20 Hz arm tasks of a SITL mission, are shown by their first and last few.
pub(super) fn event_kinds(
    d: &FlightLogData,
) -> Vec<(usize, &crate::log::channels::LogMsg, usize, String)> {
    let kind = |e: &crate::log::channels::LogMsg| {
        // Each number (digits and their point) becomes one `#`.
        let mut text = String::new();
        let mut in_num = false;
        for c in readable(&e.message).chars() {
            let digit = c.is_ascii_digit() || (in_num && c == '.');
            if digit && !in_num {
                text.push('#');
            } else if !digit {
                text.push(c);
            }
            in_num = digit;
        }
        format!("{} [{}] {text}", e.level, e.name)
    };
    let mut per_kind: HashMap<String, usize> = HashMap::new();
    for e in &d.events {
        *per_kind.entry(kind(&e.msg)).or_default() += 1;
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    d.events
        .iter()
        .map(|e| {
            let k = kind(&e.msg);
            let total = per_kind.get(&k).copied().unwrap_or(0);
            let n = seen.entry(k.clone()).or_default();
            *n += 1;
            (*n, &e.msg, total, k)
        })
        .collect()
}

/// A run of consecutive events of one kind (see [`event_kinds`]).
pub struct EventPhase<'a> {
    pub first: &'a crate::log::channels::LogMsg,
    /// The run's last event, when it has more than one.
    pub last: Option<&'a crate::log::channels::LogMsg>,
    pub count: usize,
}

/// The events with each run of one kind folded into one phase: the SITL mission's 20 Hz
/// arm goals become "arm Joints at 5.00 s … (901 like it; the last: … at 50.00 s)", and a
/// mode change between two runs splits them.
pub fn event_phases(d: &FlightLogData) -> Vec<EventPhase<'_>> {
    let mut out: Vec<(String, EventPhase)> = Vec::new();
    for (_, e, _, kind) in event_kinds(d) {
        match out.last_mut() {
            Some((k, p)) if *k == kind => {
                p.last = Some(e);
                p.count += 1;
            }
            _ => out.push((
                kind,
                EventPhase {
                    first: e,
                    last: None,
                    count: 1,
                },
            )),
        }
    }
    out.into_iter().map(|(_, p)| p).collect()
}
