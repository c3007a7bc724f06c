//! What the emulated autopilot receives: MAVLink messages (setpoints, vision, heartbeats,
//! parameters), commands, and the arming and mode requests they carry, with each
//! firmware's refusals.

use super::emulator::Vision;
use super::*;

impl Emulator {
    // SET_MODE is superseded by DO_SET_MODE, but QGroundControl and MAVProxy still send it,
    // so the emulator accepts both as the firmwares do.
    #[allow(deprecated)]
    pub(super) fn on_message(&mut self, from_sys: u8, from_comp: u8, msg: MavMessage) {
        let now = self.now_s;
        match msg {
            // ArduPilot's GCS failsafe watches the heartbeat of one system, its GCS (any
            // component of it: the companion's 191 included).
            MavMessage::HEARTBEAT(_)
                if self.cfg.personality == Personality::Ardupilot
                    && self.gcs_sysid() == Some(from_sys) =>
            {
                self.gcs_seen_s = Some(now);
            }
            MavMessage::SET_ATTITUDE_TARGET(d)
                if self.for_us(d.target_system, d.target_component)
                    && self.companion_input_ok(from_sys, from_comp) =>
            {
                if self.setpoint_times.len() >= 16 {
                    self.setpoint_times.pop_front();
                }
                self.setpoint_times.push_back(now);
                let thrust = self.interpret_thrust(d.thrust);
                let q_wxyz = d.q;
                if self.cfg.setpoint_latency_s > 0.0 {
                    self.pending_targets
                        .push_back((now + self.cfg.setpoint_latency_s, d));
                } else {
                    self.last_target = Some(d);
                }
                if self.mode() == self.external_mode() {
                    self.target_since_mode = true;
                }
                self.guided_timed_out = false;
                {
                    let mut o = lock(&self.shared.obs);
                    if self.cfg.record {
                        o.interpreted.push(Interpreted { q_wxyz, thrust });
                    }
                    o.setpoints_rx += 1;
                }
                self.shared.setpoint_cv.notify_all();
            }
            MavMessage::COMMAND_LONG(c)
                if self.for_us(c.target_system, c.target_component)
                    && c.command == MavCmd::MAV_CMD_DO_SET_MODE
                    && self.shared.ignore_land.load(Ordering::Acquire)
                    && self.custom_mode_param(c.param2, c.param3) == self.land_mode() => {}
            MavMessage::SET_MODE(m)
                if m.target_system == self.cfg.sysid
                    && self.shared.ignore_land.load(Ordering::Acquire)
                    && m.custom_mode == self.land_mode() => {}
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let result =
                    self.on_command(c.command, [c.param1, c.param2, c.param3], c.param2, now);
                self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_sys,
                    target_component: from_comp,
                }));
            }
            MavMessage::SET_MODE(m) if m.target_system == self.cfg.sysid => {
                let r = self.request_mode(m.custom_mode, now);
                self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: MavCmd::MAV_CMD_DO_SET_MODE,
                    result: r,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_sys,
                    target_component: from_comp,
                }));
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                let name = cstr(&r.param_id);
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    lock(&self.shared.obs).params.index_of(&name)
                };
                // PX4 and ArduPilot answer an unknown name with silence (newer PX4 with
                // PARAM_ERROR); the requester times out.
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                let n = lock(&self.shared.obs).params.len();
                for i in 0..n {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_SET(s) if self.for_us(s.target_system, s.target_component) => {
                let name = cstr(&s.param_id);
                let idx = {
                    let mut o = lock(&self.shared.obs);
                    let v = o.params.from_wire(s.param_type, s.param_value);
                    if o.params.set(&name, v) {
                        o.params.index_of(&name)
                    } else {
                        None
                    }
                };
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::ODOMETRY(o) if self.companion_input_ok(from_sys, from_comp) => {
                // PX4 fuses ODOMETRY as external vision only for these estimator types; a
                // MOCAP one goes to a topic EKF2 never reads.
                use ::mavlink::dialects::ardupilotmega::MavEstimatorType as E;
                let fused = self.cfg.personality != Personality::Px4
                    || matches!(
                        o.estimator_type,
                        E::MAV_ESTIMATOR_TYPE_UNKNOWN
                            | E::MAV_ESTIMATOR_TYPE_NAIVE
                            | E::MAV_ESTIMATOR_TYPE_VISION
                            | E::MAV_ESTIMATOR_TYPE_VIO
                    );
                if fused {
                    self.on_vision(now, o.time_usec, Vector3::new(o.x, o.y, o.z).cast());
                } else {
                    lock(&self.shared.obs).vision_not_fused += 1;
                }
            }
            MavMessage::VISION_POSITION_ESTIMATE(v)
                if self.companion_input_ok(from_sys, from_comp) =>
            {
                self.on_vision(now, v.usec, Vector3::new(v.x, v.y, v.z).cast());
            }
            // Real ArduPilot without GPS has no EKF origin until one is set, and its LAND
            // without a position then works on location (0, 0, 0) (SITL: a PANIC).
            #[allow(deprecated)] // superseded by a command; ArduPilot 4.5–4.7 take the message
            MavMessage::SET_GPS_GLOBAL_ORIGIN(g)
                if self.companion_input_ok(from_sys, from_comp)
                    && !(g.latitude == 0 && g.longitude == 0) =>
            {
                lock(&self.shared.obs).ekf_origin = Some((g.latitude, g.longitude, g.altitude));
            }
            _ => {}
        }
    }

    /// ArduPilot's angle boost on the companion's thrust (`ATC_ANGLE_BOOST`, default on;
    /// `hw/ardupilot.parm` turns it off).
    pub(super) fn angle_boost(&self) -> bool {
        self.cfg.personality == Personality::Ardupilot
            && lock(&self.shared.obs)
                .params
                .get("ATC_ANGLE_BOOST")
                .unwrap_or(1.0)
                != 0.0
    }

    pub(super) fn interpret_thrust(&self, thrust: f32) -> ThrustCommand {
        let t = f64::from(thrust);
        match self.cfg.personality {
            Personality::Px4 => ThrustCommand::Normalised(t),
            Personality::Ardupilot => {
                let opts = lock(&self.shared.obs)
                    .params
                    .get("GUID_OPTIONS")
                    .unwrap_or(0.0) as i64;
                if opts & 8 != 0 {
                    ThrustCommand::Normalised(t)
                } else {
                    ThrustCommand::ClimbRate(t)
                }
            }
        }
    }

    pub(super) fn on_vision(&mut self, now: f64, usec: u64, pos_ned: Vector3<f64>) {
        if !pos_ned.iter().all(|c| c.is_finite()) {
            return;
        }
        if let Some(prev) = &self.vision
            && usec > prev.usec
        {
            let dt = (usec - prev.usec) as f64 * 1e-6;
            self.vel_ned = (pos_ned - prev.pos_ned) / dt;
        }
        self.vision = Some(Vision {
            at_s: now,
            usec,
            pos_ned,
        });
        self.own_log(|l| l.vision(now, usec, &pos_ned));
    }

    /// The custom mode DO_SET_MODE's param2/param3 ask for.
    pub(super) fn custom_mode_param(&self, p2: f32, p3: f32) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => ((p2 as u32) << 16) | ((p3 as u32) << 24),
            Personality::Ardupilot => p2 as u32,
        }
    }

    pub(super) fn on_command(&mut self, cmd: MavCmd, p: [f32; 3], p2: f32, now: f64) -> MavResult {
        match cmd {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom = self.custom_mode_param(p[1], p[2]);
                self.request_mode(custom, now)
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] >= 0.5 {
                    self.request_arm(now)
                } else {
                    self.request_disarm(p[1])
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                if !STREAMABLE.contains(&id) {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                if p2 < 0.0 {
                    self.intervals.remove(&id);
                } else {
                    let us = if p2 == 0.0 { 250_000.0 } else { f64::from(p2) };
                    self.intervals.insert(id, (us * 1e-6, now));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// A disarm command. Both firmwares refuse one while their land detector says the
    /// vehicle is flying, unless forced (param 2 = 21196): PX4 `Commander::disarm` ("Disarming
    /// denied: not landed", TEMPORARILY_REJECTED, measured), ArduPilot
    /// `AP_Arming_Copter::disarm` (no text, FAILED, measured).
    pub(super) fn request_disarm(&mut self, param2: f32) -> MavResult {
        const FORCE: f32 = 21196.0;
        let forced = (param2 - FORCE).abs() < 0.5;
        if self.armed() && !forced && self.vehicle.flying() {
            return match self.cfg.personality {
                Personality::Px4 => {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                }
                Personality::Ardupilot => MavResult::MAV_RESULT_FAILED,
            };
        }
        self.set_armed(false);
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn request_mode(&mut self, custom: u32, now: f64) -> MavResult {
        if self.shared.refuse_land.load(Ordering::Acquire)
            && custom == self.land_mode()
            && custom != self.mode()
        {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Land mode denied");
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.shared.refuse_modes.load(Ordering::Acquire) && custom != self.mode() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Mode change to {custom} denied"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        let known = match self.cfg.personality {
            Personality::Px4 => PX4_KNOWN.contains(&custom),
            Personality::Ardupilot => AC_KNOWN.contains(&custom),
        };
        if !known {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("Unknown mode {custom}"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.cfg.personality == Personality::Px4
            && custom == PX4_OFFBOARD
            && !self.stream_ok(now)
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Offboard refused: no setpoint stream (< 2 Hz)",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        // A commanded mode is the user's intention now: no return to OFFBOARD by itself.
        self.offboard_fallback = None;
        self.set_mode(custom);
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn request_arm(&mut self, now: f64) -> MavResult {
        let prefix = match self.cfg.personality {
            Personality::Px4 => "Arming denied",
            Personality::Ardupilot => "PreArm",
        };
        if self.cfg.require_vision_to_arm && !self.vision_ok(now) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("{prefix}: no vision position estimate"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.gcs_failsafe {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Arm: GCS failsafe on");
            return MavResult::MAV_RESULT_DENIED;
        }
        // PX4 under mocap alone, without a remote (as PX4 SITL): the manual modes need manual
        // control, Hold / Return / Mission a global position, Land prevents arming
        // (`ModeUtil/mode_requirements.cpp`, `ModeChecks`): of the modes it knows only OFFBOARD
        // can arm. Commander says only this.
        if self.cfg.personality == Personality::Px4 && self.mode() != PX4_OFFBOARD {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: Resolve system health failures first",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.mode() == self.external_mode()
            && self.cfg.personality == Personality::Px4
            && !self.stream_ok(now)
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("{prefix}: offboard setpoint stream lost"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.set_armed(true);
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn set_mode(&mut self, custom: u32) {
        let changed = {
            let mut o = lock(&self.shared.obs);
            let c = o.mode != custom;
            o.mode = custom;
            c
        };
        if changed {
            self.target_since_mode = false;
            self.guided_timed_out = false;
            // PX4's AUTO.LAND and ArduPilot's LAND hold the position where they began when
            // the estimator has one (here: a fresh vision pose); without one they descend
            // level and drift.
            self.land_hold_ned = if custom == self.land_mode() && self.vision_ok(self.now_s) {
                self.vision.as_ref().map(|v| [v.pos_ned.x, v.pos_ned.y])
            } else {
                None
            };
            self.send_heartbeat();
        }
    }

    pub(super) fn set_armed(&mut self, armed: bool) {
        let changed = {
            let mut o = lock(&self.shared.obs);
            let c = o.armed != armed;
            o.armed = armed;
            c
        };
        if changed {
            if armed {
                self.vehicle.on_arm();
            }
            self.send_heartbeat();
        }
    }

    /// ArduPilot's MAV_GCS_SYSID (SYSID_MYGCS before 4.7).
    pub(super) fn gcs_sysid(&self) -> Option<u8> {
        let o = lock(&self.shared.obs);
        o.params
            .get("MAV_GCS_SYSID")
            .or_else(|| o.params.get("SYSID_MYGCS"))
            .map(|v| v.clamp(0.0, 255.0) as u8)
    }
}

fn cstr<const N: usize>(c: &CharArray<N>) -> String {
    let b: &[u8] = &c[..];
    let end = b.iter().position(|&x| x == 0).unwrap_or(b.len());
    String::from_utf8_lossy(b.get(..end).unwrap_or(b)).into_owned()
}
