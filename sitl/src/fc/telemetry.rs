//! What the emulated autopilot sends: heartbeats, the streams asked for with
//! MAV_CMD_SET_MESSAGE_INTERVAL, parameters, STATUSTEXT, signed when signing is on.

use super::*;

impl Emulator {
    pub(super) fn send(&mut self, msg: MavMessage) {
        if self.shared.silent.load(Ordering::Acquire) {
            return;
        }
        let header = MavHeader {
            system_id: u32::from(self.cfg.sysid),
            component_id: self.cfg.compid,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = Vec::with_capacity(300);
        if ::mavlink::write_v2_msg_signed(&mut out, header, &msg, self.signing.as_ref()).is_err() {
            return;
        }
        let peer = lock(&self.shared.obs).peer;
        if let Some(p) = peer {
            let _ = self.sock.send_to(&out, p);
        }
    }

    pub(super) fn send_heartbeat(&mut self) {
        self.next_hb_s = self.now_s + self.cfg.heartbeat_period.as_secs_f64();
        if self.shared.heartbeat_silent.load(Ordering::Acquire) {
            return;
        }
        let (mode, armed) = {
            let o = lock(&self.shared.obs);
            (o.mode, o.armed)
        };
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let autopilot = match self.cfg.personality {
            Personality::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Personality::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        };
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }));
    }

    pub(super) fn send_stream(&mut self, id: u32) {
        let ms = self.time_boot_ms();
        let msg = match id {
            31 => {
                let q = self.vehicle.attitude_ned_frd();
                let r = self.vehicle.rates_frd_rad_s();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: r.x as f32,
                    pitchspeed: r.y as f32,
                    yawspeed: r.z as f32,
                    ..ATTITUDE_QUATERNION_DATA::DEFAULT
                })
            }
            32 => {
                // No vision yet: no position estimate to report.
                let Some(v) = &self.vision else { return };
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms,
                    x: v.pos_ned.x as f32,
                    y: v.pos_ned.y as f32,
                    z: v.pos_ned.z as f32,
                    vx: self.vel_ned.x as f32,
                    vy: self.vel_ned.y as f32,
                    vz: self.vel_ned.z as f32,
                })
            }
            1 => MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: 16_200,
                current_battery: -1,
                battery_remaining: 90,
                ..SYS_STATUS_DATA::DEFAULT
            }),
            147 => {
                let mut voltages = [u16::MAX; 10];
                voltages[..4].copy_from_slice(&[4050; 4]);
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    voltages,
                    battery_remaining: 90,
                    current_battery: -1,
                    ..BATTERY_STATUS_DATA::DEFAULT
                })
            }
            _ => return,
        };
        self.send(msg);
    }

    pub(super) fn send_param(&mut self, i: usize) {
        let msg = {
            let o = lock(&self.shared.obs);
            let Some(p) = o.params.by_index(i) else {
                return;
            };
            let mut id = [0u8; 16];
            for (d, s) in id.iter_mut().zip(p.name.bytes()) {
                *d = s;
            }
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: o.params.wire_value(p),
                param_count: o.params.len() as u16,
                param_index: i as u16,
                param_id: CharArray::from(id),
                param_type: p.ty,
            })
        };
        self.send(msg);
    }

    pub(super) fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let mut t = [0u8; 50];
        for (d, s) in t.iter_mut().zip(text.bytes()) {
            *d = s;
        }
        // STATUSTEXT carries at most 50 bytes; record what actually went out.
        let n = text.len().min(t.len());
        lock(&self.shared.obs)
            .statustexts_sent
            .push(String::from_utf8_lossy(&t[..n]).into_owned());
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: CharArray::from(t),
            id: 0,
            chunk_seq: 0,
        }));
    }
}
