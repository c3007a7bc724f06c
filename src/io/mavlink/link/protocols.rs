//! The request / acknowledge protocols on top of the link (module docs of [`super`]): the
//! command protocol (COMMAND_LONG → COMMAND_ACK, resent with `confirmation` incremented,
//! IN_PROGRESS extending the wait), the parameter protocol (PARAM_REQUEST_READ →
//! PARAM_VALUE, decoded as each firmware encodes it), message intervals, and what is built
//! from them: mode changes and arming confirmed in the heartbeat, the profile's engage
//! (PX4 OFFBOARD behind a running setpoint stream, ArduPilot GUIDED_NOGPS behind
//! GUID_OPTIONS bit 3), and the EKF origin.

use super::*;

fn param_id(name: &str) -> CharArray<16> {
    let mut id = [0u8; 16];
    for (d, s) in id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    CharArray::from(id)
}

/// A parameter value as the firmware encodes it in PARAM_VALUE.param_value.
pub fn decode_param(profile: AutopilotProfile, value: f32, ty: MavParamType) -> f64 {
    use MavParamType as T;
    let int = matches!(
        ty,
        T::MAV_PARAM_TYPE_UINT8
            | T::MAV_PARAM_TYPE_INT8
            | T::MAV_PARAM_TYPE_UINT16
            | T::MAV_PARAM_TYPE_INT16
            | T::MAV_PARAM_TYPE_UINT32
            | T::MAV_PARAM_TYPE_INT32
    );
    match (profile, int) {
        // PX4 (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the float's bytes are the integer.
        (AutopilotProfile::Px4, true) => {
            let bits = value.to_bits();
            match ty {
                T::MAV_PARAM_TYPE_UINT8 => f64::from(bits as u8),
                T::MAV_PARAM_TYPE_INT8 => f64::from(bits as u8 as i8),
                T::MAV_PARAM_TYPE_UINT16 => f64::from(bits as u16),
                T::MAV_PARAM_TYPE_INT16 => f64::from(bits as u16 as i16),
                T::MAV_PARAM_TYPE_UINT32 => f64::from(bits),
                _ => f64::from(bits as i32),
            }
        }
        _ => f64::from(value),
    }
}

impl Link {
    /// COMMAND_LONG with ACK handling and bounded retries. `what` names it in errors.
    pub fn command(&self, command: MavCmd, params: [f32; 7], what: &str) -> Result<(), LinkError> {
        let o = &self.shared.opts;
        let started = Instant::now();
        for attempt in 0..o.command_attempts.max(1) {
            let (sys, comp) = self.target();
            let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                param5: params[4],
                param6: params[5],
                param7: params[6],
                command,
                target_system: sys,
                target_component: comp,
                confirmation: attempt.min(255) as u8,
            });
            let sent_at = Instant::now();
            lock(&self.shared.state)
                .acks
                .retain(|(c, _, _)| *c != command);
            self.send(&msg)?;
            let mut deadline = sent_at + o.command_timeout;
            loop {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                let st = self.wait_state(deadline - now, |st| {
                    st.acks.iter().any(|(c, _, _)| *c == command) || !st.alive
                });
                let Some(mut st) = st else { break };
                if !st.alive {
                    return Err(LinkError::Closed);
                }
                let Some(i) = st.acks.iter().position(|(c, _, _)| *c == command) else {
                    continue;
                };
                let (_, result, _) = st.acks.swap_remove(i);
                match result {
                    MavResult::MAV_RESULT_ACCEPTED => return Ok(()),
                    // Still working on it (e.g. a calibration): keep waiting, bounded.
                    MavResult::MAV_RESULT_IN_PROGRESS => {
                        deadline = Instant::now() + o.command_timeout;
                        continue;
                    }
                    other => {
                        drop(st);
                        return Err(LinkError::Refused {
                            what: what.to_string(),
                            result: format!("{other:?}"),
                            detail: self.statustext_after(started),
                        });
                    }
                }
            }
        }
        Err(LinkError::NoAck {
            what: what.to_string(),
            attempts: o.command_attempts.max(1),
            per_attempt_s: o.command_timeout.as_secs_f64(),
        })
    }

    /// Read one parameter by name (bounded retries).
    pub fn read_param(&self, name: &str) -> Result<f64, LinkError> {
        let o = &self.shared.opts;
        for _ in 0..o.command_attempts.max(1) {
            let (sys, comp) = self.target();
            let sent = Instant::now();
            self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: sys,
                target_component: comp,
                param_id: param_id(name),
            }))?;
            let got = self.wait_state(o.command_timeout, |st| {
                st.params.get(name).is_some_and(|(_, _, at)| *at >= sent)
            });
            if let Some(st) = got
                && let Some((v, ty, _)) = st.params.get(name)
            {
                return Ok(decode_param(o.profile, *v, *ty));
            }
        }
        Err(LinkError::ParamTimeout {
            name: name.to_string(),
            attempts: o.command_attempts.max(1),
            per_attempt_s: o.command_timeout.as_secs_f64(),
        })
    }

    /// Ask for one message at `rate_hz` (MAV_CMD_SET_MESSAGE_INTERVAL).
    pub fn request_message_rate(&self, msg_id: u32, rate_hz: f64) -> Result<(), LinkError> {
        let interval_us = if rate_hz > 0.0 { 1e6 / rate_hz } else { -1.0 };
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [msg_id as f32, interval_us as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            &format!("message interval for id {msg_id} at {rate_hz} Hz"),
        )
    }

    /// The streams the companion uses: attitude 50 Hz, local position 30 Hz, system status
    /// 2 Hz, battery 1 Hz.
    pub fn request_streams(&self) -> Result<(), LinkError> {
        for (id, hz) in [(31, 50.0), (32, 30.0), (1, 2.0), (147, 1.0)] {
            self.request_message_rate(id, hz)?;
        }
        Ok(())
    }

    /// Switch the autopilot's mode and wait until its heartbeat shows it.
    pub fn set_mode(&self, mode: FlightMode) -> Result<(), LinkError> {
        let profile = self.shared.opts.profile;
        let (p1, p2, p3) = modes::set_mode_params(profile, mode);
        let name = modes::Mode {
            profile,
            custom_mode: modes::custom_mode_of(profile, mode),
        }
        .name();
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [p1, p2, p3, 0.0, 0.0, 0.0, 0.0],
            &name,
        )?;
        self.confirm(&format!("mode {name}"), |s| {
            s.mode.map(|m| m.kind()) == Some(mode)
        })
    }

    /// Hand control to the companion: PX4 → OFFBOARD (only while setpoints stream at ≥ 2 Hz;
    /// reads COM_OF_LOSS_T first), ArduPilot → GUIDED_NOGPS (only with GUID_OPTIONS bit 3).
    pub fn engage(&self) -> Result<(), LinkError> {
        match self.shared.opts.profile {
            AutopilotProfile::Px4 => {
                self.check_setpoint_stream()?;
                let loss = match self.read_param("COM_OF_LOSS_T") {
                    Ok(v) if v.is_finite() && v > 0.0 => v,
                    other => {
                        self.push_event(LinkEvent::Warning(format!(
                            "COM_OF_LOSS_T unreadable ({}); assuming PX4's default {PX4_DEFAULT_OFFBOARD_LOSS_S} s",
                            match other {
                                Ok(v) => format!("value {v}"),
                                Err(e) => e.to_string(),
                            }
                        )));
                        PX4_DEFAULT_OFFBOARD_LOSS_S
                    }
                };
                lock(&self.shared.state).offboard_loss_s = Some(loss);
                self.set_mode(FlightMode::External)
            }
            AutopilotProfile::Ardupilot => {
                self.check_guid_options()?;
                self.send_ekf_origin()?;
                self.set_mode(FlightMode::External)
            }
        }
    }

    /// SET_GPS_GLOBAL_ORIGIN at the options' `ekf_origin` (`autopilot.ekf_origin_*`, by
    /// default [`EKF_ORIGIN`]). ArduPilot's EKF3 on external navigation has
    /// no origin without GPS, and its LAND without a position estimate (the mocap lost)
    /// then works on location (0, 0, 0): real ArduPilot SITL stopped there with "PANIC:
    /// Should not be called on invalid location" (on a flight controller, an internal
    /// error). Any fixed point serves indoors; it is sent before every engage (the message
    /// has no ACK; ArduPilot ignores a second origin once it has one).
    // The message is superseded by MAV_CMD_DO_SET_GLOBAL_ORIGIN (2025) in the MAVLink
    // definitions; the ArduPilot releases Osprey supports (4.5–4.7) take the message.
    #[allow(deprecated)]
    pub fn send_ekf_origin(&self) -> Result<(), LinkError> {
        use ::mavlink::dialects::ardupilotmega::SET_GPS_GLOBAL_ORIGIN_DATA;
        let (sys, _) = self.target();
        let (lat, lon, alt_m) = self.shared.opts.ekf_origin;
        self.send(&MavMessage::SET_GPS_GLOBAL_ORIGIN(
            SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: (lat * 1e7).round() as i32,
                longitude: (lon * 1e7).round() as i32,
                altitude: (alt_m * 1e3).round() as i32,
                target_system: sys,
                time_usec: 0,
            },
        ))
    }

    /// Arm, and wait until the heartbeat says armed. ArduPilot: refuses unless GUID_OPTIONS
    /// has bit 3 set (see the module docs).
    pub fn arm(&self) -> Result<(), LinkError> {
        if self.shared.opts.profile == AutopilotProfile::Ardupilot {
            self.check_guid_options()?;
        }
        self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "arming",
        )?;
        self.confirm("arming", |s| s.armed)
    }

    pub fn disarm(&self) -> Result<(), LinkError> {
        self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], "disarming")?;
        self.confirm("disarming", |s| !s.armed)
    }

    /// GUID_OPTIONS as the autopilot reports it; an error unless bit 3 is set.
    pub fn check_guid_options(&self) -> Result<i64, LinkError> {
        let value = self.read_param("GUID_OPTIONS")? as i64;
        if value & GUID_OPTIONS_THRUST == 0 {
            return Err(LinkError::GuidOptionsThrust {
                value,
                suggest: value | GUID_OPTIONS_THRUST,
            });
        }
        Ok(value)
    }

    /// PX4's rule: setpoints at ≥ 2 Hz must already be streaming when OFFBOARD is requested.
    pub fn check_setpoint_stream(&self) -> Result<(), LinkError> {
        let tx = lock(&self.shared.tx);
        let now = Instant::now();
        let window = Duration::from_secs_f64(1.0);
        let recent = tx
            .setpoint_times
            .iter()
            .filter(|t| now.duration_since(**t) <= window)
            .count();
        let newest = tx.setpoint_times.back().map(|t| now.duration_since(*t));
        let fresh = newest.is_some_and(|d| d.as_secs_f64() <= 1.0 / MIN_SETPOINT_RATE_HZ);
        if recent >= 2 && fresh {
            return Ok(());
        }
        Err(LinkError::NoSetpointStream {
            recent,
            newest: match newest {
                Some(d) => format!("{:.2} s ago", d.as_secs_f64()),
                None => "never".into(),
            },
        })
    }

    fn confirm(&self, what: &str, ok: impl Fn(&AutopilotStatus) -> bool) -> Result<(), LinkError> {
        let t = self.shared.opts.confirm_timeout;
        if self.wait_state(t, |st| ok(&st.status)).is_some() {
            return Ok(());
        }
        let s = self.status();
        Err(LinkError::NotConfirmed {
            what: what.to_string(),
            current: format!(
                "{}, {}",
                s.mode.map(|m| m.name()).unwrap_or_else(|| "no mode".into()),
                if s.armed { "armed" } else { "disarmed" }
            ),
            timeout_s: t.as_secs_f64(),
        })
    }

    /// STATUSTEXTs since `t`, formatted for an error message (waits briefly for one, since
    /// autopilots often send the reason just after the ACK).
    fn statustext_after(&self, t: Instant) -> String {
        let st = self.wait_state(Duration::from_millis(100), |st| {
            st.statustexts.iter().any(|(at, _)| *at >= t)
        });
        let texts: Vec<String> = match st {
            Some(st) => st
                .statustexts
                .iter()
                .filter(|(at, _)| *at >= t)
                .map(|(_, s)| s.clone())
                .collect(),
            None => Vec::new(),
        };
        if texts.is_empty() {
            String::new()
        } else {
            format!(": {}", texts.join("; "))
        }
    }
}
