//! Each step of the emulated autopilot: its failsafes (GCS heartbeat, PX4's offboard loss,
//! ArduPilot's GUID_TIMEOUT, the landing mode's descent and disarm) and the command its
//! inner loop flies.

use super::*;

impl Emulator {
    /// ArduPilot's `failsafe_gcs_check`: once its GCS has been seen, FS_GCS_TIMEOUT without
    /// that GCS's heartbeat turns the failsafe on ("GCS Failsafe"; airborne, every action
    /// without GPS ends in LAND; on the ground nothing moves but arming is refused), and its
    /// next heartbeat clears it.
    pub(super) fn check_gcs_failsafe(&mut self, now: f64) {
        if self.cfg.personality != Personality::Ardupilot {
            return;
        }
        let (enable, timeout) = {
            let o = lock(&self.shared.obs);
            (
                o.params.get("FS_GCS_ENABLE").unwrap_or(0.0),
                o.params.get("FS_GCS_TIMEOUT").unwrap_or(5.0),
            )
        };
        let Some(seen) = self.gcs_seen_s else {
            return;
        };
        if enable == 0.0 {
            return;
        }
        let lost = now - seen > timeout;
        if lost && !self.gcs_failsafe {
            self.gcs_failsafe = true;
            let land = self.land_mode();
            let airborne = self.armed() && !self.vehicle.landed();
            let what = if airborne {
                "GCS Failsafe - Landing"
            } else {
                "GCS Failsafe"
            };
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, what);
            if airborne && self.mode() != land {
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: what.to_string(),
                    new_mode: land,
                });
                self.set_mode(land);
            }
        } else if !lost && self.gcs_failsafe {
            self.gcs_failsafe = false;
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, "GCS Failsafe Cleared");
        }
    }

    /// PX4's offboard-loss fallback (`px4_failsafe`): "Failsafe activated", then the mode of
    /// `COM_OBL_RC_ACT` (default Position), or a disarm for 7.
    pub(super) fn px4_offboard_lost(&mut self, now: f64) {
        let act = lock(&self.shared.obs)
            .params
            .get("COM_OBL_RC_ACT")
            .unwrap_or(0.0);
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Failsafe activated");
        match px4_failsafe::offboard_loss_action(act) {
            px4_failsafe::OffboardLossAction::Mode { custom, name } => {
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: format!("offboard control lost: {name} (COM_OBL_RC_ACT {act})"),
                    new_mode: custom,
                });
                self.set_mode(custom);
                self.offboard_fallback = Some(custom);
            }
            px4_failsafe::OffboardLossAction::Disarm => {
                let mode = self.mode();
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: format!("offboard control lost: Disarm (COM_OBL_RC_ACT {act})"),
                    new_mode: mode,
                });
                self.set_armed(false);
            }
        }
    }

    /// PX4's mode fallback clears with its condition: setpoints fresh again (within
    /// `COM_OF_LOSS_T`) while still in the fallback's mode → OFFBOARD, the mode the user
    /// intended all along (no announcement).
    pub(super) fn px4_offboard_regained(&mut self, now: f64) {
        let Some(fallback) = self.offboard_fallback else {
            return;
        };
        if !self.armed() || self.mode() != fallback {
            self.offboard_fallback = None;
            return;
        }
        let timeout = lock(&self.shared.obs)
            .params
            .get("COM_OF_LOSS_T")
            .unwrap_or(1.0);
        let fresh = self
            .setpoint_times
            .back()
            .is_some_and(|t| now - *t <= timeout);
        if fresh {
            self.offboard_fallback = None;
            self.set_mode(PX4_OFFBOARD);
            // The setpoint that brought it back counts: the loss timer runs from it.
            self.target_since_mode = true;
        }
    }

    pub(super) fn tick(&mut self, now: f64) {
        while self
            .pending_targets
            .front()
            .is_some_and(|(due, _)| *due <= now + 1e-12)
        {
            if let Some((_, d)) = self.pending_targets.pop_front() {
                self.own_log(|l| l.setpoint(now, &d));
                self.last_target = Some(d);
            }
        }
        // Failsafe: the external mode with a stale setpoint stream.
        if self.mode() == self.external_mode() && self.target_since_mode {
            let param = match self.cfg.personality {
                Personality::Px4 => "COM_OF_LOSS_T",
                Personality::Ardupilot => "GUID_TIMEOUT",
            };
            let timeout = lock(&self.shared.obs).params.get(param).unwrap_or(1.0);
            let stale = self
                .setpoint_times
                .back()
                .is_none_or(|t| now - *t > timeout);
            if stale {
                match self.cfg.personality {
                    Personality::Px4 => self.px4_offboard_lost(now),
                    // ArduPilot (`ModeGuided::angle_control_run`): no announcement, no mode
                    // change; level at the target's heading and climb rate 0 until the next
                    // target. Recorded here once per timeout.
                    Personality::Ardupilot if !self.guided_timed_out => {
                        self.guided_timed_out = true;
                        let mode = self.mode();
                        lock(&self.shared.obs).failsafes.push(Failsafe {
                            t_s: now,
                            reason: "GUID_TIMEOUT: no attitude target; level, hold altitude"
                                .to_string(),
                            new_mode: mode,
                        });
                    }
                    Personality::Ardupilot => {}
                }
            }
        }
        self.px4_offboard_regained(now);

        self.check_gcs_failsafe(now);

        let dt = now - self.last_step_s;
        if dt > 0.0 && dt >= self.min_step_s {
            self.last_step_s = now;
            let cmd = self.vehicle_command();
            self.vehicle.step(&cmd, dt);
        }
        self.own_log_tick(now);

        // PX4's land detector / ArduPilot's land complete. ArduPilot disarms at once on the
        // ground in LAND (mode_land.cpp). PX4 disarms `COM_DISARM_LAND` (2 s; ≤ 0: never)
        // after its detector said landed, in any mode, once it has taken off since arming
        // (`Commander`, `_auto_disarm_landed`; measured in PX4 SITL: landed 1.4 s after the
        // touchdown, disarmed 2.0 s later).
        if self.armed() && self.vehicle.flying() {
            self.flown_since_arm = true;
        }
        if !self.armed() {
            self.flown_since_arm = false;
        }
        match self.cfg.personality {
            Personality::Ardupilot => {
                if self.armed() && self.mode() == self.land_mode() && self.vehicle.landed() {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Landing detected, disarming",
                    );
                    self.set_armed(false);
                }
            }
            Personality::Px4 => {
                if !(self.armed() && self.flown_since_arm && self.vehicle.landed()) {
                    self.landed_since_s = None;
                } else {
                    let since = match self.landed_since_s {
                        Some(t) => t,
                        None => {
                            self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                            self.landed_since_s = Some(now);
                            now
                        }
                    };
                    let delay = lock(&self.shared.obs)
                        .params
                        .get("COM_DISARM_LAND")
                        .unwrap_or(2.0);
                    if delay > 0.0 && now - since >= delay {
                        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Disarmed by landing");
                        self.landed_since_s = None;
                        self.set_armed(false);
                    }
                }
            }
        }

        if now >= self.next_hb_s {
            self.send_heartbeat();
        }
        let due: Vec<u32> = self
            .intervals
            .iter()
            .filter(|(_, (_, next))| now >= *next)
            .map(|(id, _)| *id)
            .collect();
        for id in due {
            if let Some((period, next)) = self.intervals.get_mut(&id) {
                *next = (*next + *period).max(now);
            }
            self.send_stream(id);
        }
    }

    pub(super) fn vehicle_command(&self) -> VehicleCommand {
        // Level, keeping the heading (NED yaw of the body).
        let (_, _, yaw) = self.vehicle.attitude_ned_frd().euler_angles();
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        if !self.armed() {
            return VehicleCommand {
                q_ned_frd: self.vehicle.attitude_ned_frd(),
                thrust: ThrustCommand::Idle,
            };
        }
        if self.mode() == self.external_mode() && self.guided_timed_out {
            return VehicleCommand {
                q_ned_frd: level,
                thrust: ThrustCommand::ClimbRate(0.5),
            };
        }
        if self.mode() == self.external_mode()
            && let Some(t) = &self.last_target
        {
            let [w, x, y, z] = t.q.map(f64::from);
            let q = Quaternion::new(w, x, y, z);
            if q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-3 {
                let thrust = match self.interpret_thrust(t.thrust) {
                    ThrustCommand::Normalised(u) if self.angle_boost() => {
                        // Body z against the vertical: cos of the tilt (roll and pitch).
                        let cos_tilt = (self.vehicle.attitude_ned_frd() * Vector3::z()).z;
                        ThrustCommand::Normalised(ardupilot_angle_boost(u, cos_tilt))
                    }
                    other => other,
                };
                return VehicleCommand {
                    q_ned_frd: UnitQuaternion::from_quaternion(q),
                    thrust,
                };
            }
        }
        if self.mode() == self.land_mode() {
            return VehicleCommand {
                q_ned_frd: self.land_attitude(yaw).unwrap_or(level),
                thrust: ThrustCommand::Descend,
            };
        }
        // PX4 in the offboard-loss fallback's Position / Altitude without a remote: the
        // flight task cannot run; the position controller's failsafe setpoint holds zero
        // horizontal velocity (level without a velocity estimate) and descends at the land
        // speed.
        if self.offboard_fallback == Some(self.mode())
            && px4_failsafe::needs_manual_control(self.mode())
        {
            return VehicleCommand {
                q_ned_frd: self.hold_attitude(yaw, None).unwrap_or(level),
                thrust: ThrustCommand::Descend,
            };
        }
        // Any other mode with the sticks centred: level, hold the altitude.
        VehicleCommand {
            q_ned_frd: level,
            thrust: ThrustCommand::ClimbRate(0.5),
        }
    }

    /// The landing mode's horizontal position hold, as the firmwares' position controllers
    /// run it: velocity setpoint `P_pos (hold − p)`, acceleration `P_vel (v_sp − v)`, turned
    /// into a tilt at the current heading and limited to the landing tilt (PX4
    /// `MPC_XY_P`, `MPC_XY_VEL_P_ACC`, `MPC_TILTMAX_LND`; ArduPilot `PSC_POSXY_P`,
    /// `PSC_VELXY_P` and its landing angle limit). `None` (descend level) without a hold
    /// point or once the vision pose is stale: the estimator has no position then.
    pub(super) fn land_attitude(&self, yaw: f64) -> Option<UnitQuaternion<f64>> {
        let hold = self.land_hold_ned?;
        self.hold_attitude(yaw, Some(hold))
    }

    /// The horizontal hold of [`Self::land_attitude`]: towards `hold` (NED x, y), or, with
    /// `None`, zero velocity alone (PX4's failsafe setpoint; tilt limit `MPC_TILTMAX_AIR`).
    pub(super) fn hold_attitude(
        &self,
        yaw: f64,
        hold: Option<[f64; 2]>,
    ) -> Option<UnitQuaternion<f64>> {
        if !self.vision_ok(self.now_s) {
            return None;
        }
        let v = self.vision.as_ref()?;
        let (kp, kv, tilt_max_deg) = {
            let o = lock(&self.shared.obs);
            match self.cfg.personality {
                Personality::Px4 => (
                    o.params.get("MPC_XY_P").unwrap_or(0.95),
                    o.params.get("MPC_XY_VEL_P_ACC").unwrap_or(1.8),
                    if hold.is_some() {
                        o.params.get("MPC_TILTMAX_LND").unwrap_or(12.0)
                    } else {
                        o.params.get("MPC_TILTMAX_AIR").unwrap_or(45.0)
                    },
                ),
                Personality::Ardupilot => (
                    o.params.get("PSC_POSXY_P").unwrap_or(1.0),
                    o.params.get("PSC_VELXY_P").unwrap_or(2.0),
                    LAND_TILT_MAX_DEG_ARDUPILOT,
                ),
            }
        };
        // Without a hold point the velocity setpoint is zero.
        let e = hold.map_or([0.0, 0.0], |h| [h[0] - v.pos_ned.x, h[1] - v.pos_ned.y]);
        let a = [
            kv * (kp * e[0] - self.vel_ned.x),
            kv * (kp * e[1] - self.vel_ned.y),
        ];
        if !(a[0].is_finite() && a[1].is_finite()) {
            return None;
        }
        // Heading frame: forward, right. Forward acceleration is nose down (negative FRD
        // pitch), rightward acceleration is right wing down (positive roll).
        let (s, c) = yaw.sin_cos();
        let fwd = c * a[0] + s * a[1];
        let right = -s * a[0] + c * a[1];
        let g = 9.80665;
        let lim = tilt_max_deg.to_radians();
        let pitch = (-fwd / g).atan().clamp(-lim, lim);
        let roll = (right / g).atan().clamp(-lim, lim);
        Some(UnitQuaternion::from_euler_angles(roll, pitch, yaw))
    }
}
