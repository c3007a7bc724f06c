//! Stepping the world ([`SimWorld::step_mocap_period`]): the plant and the autopilot advance
//! on the simulated clock from one NatNet frame's publication to the next, stopping at every
//! camera mid-exposure (the pose that frame will carry) and every scenario payload event;
//! then, paced on the wall clock if asked, the frame goes out with its latency. The fault
//! schedule is applied to the emulators at frame boundaries (a latency fault publishes the
//! poses of an earlier exposure).

use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::{FALL_BEHIND_S, Frame, Pacing, SimWorld, WorldError, io};
use crate::coupling::lock;
use crate::fast::scenario::PayloadAction;
use crate::fc::plant_vehicle::PlantVehicle;
use crate::motive::SourcePose;
use crate::plant::PayloadParams;

impl SimWorld {
    /// Publication time of frame k, s.
    fn publish_t(&self, k: u64) -> f64 {
        k as f64 / self.rate_hz + self.latency_s
    }

    /// Advance to the next frame's publication time and publish it.
    pub fn step_mocap_period(&mut self) -> Result<Frame, WorldError> {
        let k = self.next_frame;
        let t_pub = self.publish_t(k);
        if self.next_frame > 0 && self.fc.setpoints_received() > self.setpoints_at_publish + 1 {
            self.stats.extra_setpoints += 1;
        }
        if !self.faults.is_empty() {
            self.apply_faults(t_pub)?;
        }
        let mut now = self.fc.time_s();
        loop {
            // Boundaries: the next exposure to record, the next payload event, publication.
            let exposure = self.next_exposure as f64 / self.rate_hz;
            let event = self
                .scenario
                .payload
                .get(self.next_event)
                .map_or(f64::INFINITY, |e| e.t_s);
            if exposure <= now + 1e-12 {
                self.record_exposure();
                continue;
            }
            if event <= now + 1e-12 {
                self.apply_payload_event()?;
                continue;
            }
            let target = t_pub.min(event).min(exposure);
            if target <= now + 1e-12 {
                break;
            }
            self.fc.advance_to(target, self.substep_s)?;
            now = target;
        }

        let late_s = if self.pacing == Pacing::Realtime {
            self.pace_realtime(t_pub)
        } else {
            0.0
        };

        let poses = match self.history.front() {
            Some((n, _)) if *n == k => self.history.pop_front().map(|(_, p)| p),
            _ => None,
        }
        .unwrap_or_default();
        let poses = if self.faults.is_empty() {
            poses
        } else {
            self.delayed(k, poses)
        };
        *lock(&self.slot) = poses;
        if let Some(c) = &self.publish_clock {
            c.set(osprey::time::Stamp::from_secs_f64(t_pub));
        }
        // Count before sending: an answer may arrive before send_next_frame returns.
        self.setpoints_at_publish = self.fc.setpoints_received();
        let sent = lock(&self.motive)
            .send_next_frame()
            .map_err(io("send a NatNet frame"))?;
        self.next_frame += 1;
        self.stats.frames += 1;
        Ok(Frame {
            number: k,
            t_s: t_pub,
            exposure_t_s: k as f64 / self.rate_hz,
            sent,
            late_s,
        })
    }

    /// Realtime: sleep until the wall clock reaches `t_pub` (simulated time = wall time since
    /// the first step); how late the publication is against that due time, s.
    fn pace_realtime(&mut self, t_pub: f64) -> f64 {
        let mut late_s = 0.0;
        let start = *self.wall_start.get_or_insert_with(Instant::now);
        let due = start + Duration::from_secs_f64(t_pub);
        let now_wall = Instant::now();
        if now_wall < due {
            std::thread::sleep(due - now_wall);
        } else {
            let late = now_wall.duration_since(due).as_secs_f64();
            late_s = late;
            self.stats.late_max_s = self.stats.late_max_s.max(late);
            if late > 1.0 / self.rate_hz {
                self.stats.late_frames += 1;
            }
            if late > FALL_BEHIND_S {
                // Racing to catch up would fly the vehicle through that time with the
                // companion given no chance to answer (its autopilot would see a
                // setpoint gap the companion never left). Drop the time instead.
                if let Some(s) = self.wall_start.as_mut() {
                    *s += Duration::from_secs_f64(late);
                }
                self.stats.fell_behind += 1;
                self.stats.dropped_s += late;
            }
        }
        late_s
    }

    /// The schedule's state at `t_s` applied to the emulators (only what changed).
    fn apply_faults(&mut self, t_s: f64) -> Result<(), WorldError> {
        let st = self.faults.state_at(t_s);
        if st == self.fault_state {
            return Ok(());
        }
        let old = std::mem::replace(&mut self.fault_state, st.clone());
        {
            let mut m = lock(&self.motive);
            let c = m.config_mut();
            c.packet_loss = self.base_packet_loss.max(st.mocap_loss);
            c.dropouts = if st.mocap_dropout {
                vec![(f64::NEG_INFINITY, f64::INFINITY)]
            } else {
                Vec::new()
            };
            c.occlusions = if st.occluded {
                vec![(self.vehicle_body.clone(), f64::NEG_INFINITY, f64::INFINITY)]
            } else {
                Vec::new()
            };
            c.system_latency_s = self.latency_s + self.delay_frames() as f64 / self.rate_hz;
        }
        self.fc.apply_faults(&st)?;
        {
            let mut bus = self.servo.bus();
            for id in st.servos_silent.union(&old.servos_silent) {
                if let Some(s) = bus.servo_mut(*id) {
                    s.faults.silent = st.servos_silent.contains(id);
                }
            }
            for id in st.servos_overloaded.difference(&old.servos_overloaded) {
                if let Some(s) = bus.servo_mut(*id) {
                    s.inject_overload();
                }
            }
        }
        let wind = Vector3::from(st.wind_w_m_s);
        let scale = st.thrust_scale;
        self.fc.with_vehicle_mut(|v: &mut PlantVehicle| {
            v.plant_mut().set_wind_extra_w_m_s(wind);
            v.plant_mut().set_rotor_thrust_scale(scale);
        });
        if st.payload_kg != old.payload_kg {
            if old.payload_kg > 0.0 {
                self.release_payload();
            }
            if st.payload_kg > 0.0 {
                let side = 0.05f64;
                self.attach_payload(&PayloadParams {
                    mass_kg: st.payload_kg,
                    inertia_kg_m2: [st.payload_kg * side * side / 6.0; 3],
                })?;
            }
        }
        Ok(())
    }

    /// The active latency fault in whole mocap periods.
    fn delay_frames(&self) -> u64 {
        (self.fault_state.mocap_extra_latency_s * self.rate_hz).round() as u64
    }

    /// Frame k's poses, or (under a latency fault) those of the frame exposed that much
    /// earlier; the server stamps the longer latency.
    fn delayed(&mut self, k: u64, poses: Vec<SourcePose>) -> Vec<SourcePose> {
        self.recent.push_back((k, poses.clone()));
        while self.recent.len() > 128 {
            self.recent.pop_front();
        }
        let d = self.delay_frames();
        if d == 0 {
            return poses;
        }
        let want = k.saturating_sub(d);
        self.recent
            .iter()
            .find(|(n, _)| *n == want)
            .map(|(_, p)| p.clone())
            .unwrap_or(poses)
    }

    fn record_exposure(&mut self) {
        let mut out = Vec::new();
        let bodies = &self.bodies;
        self.fc
            .with_vehicle(|v: &PlantVehicle| bodies.poses(v.plant(), &mut out));
        self.history.push_back((self.next_exposure, out));
        self.next_exposure += 1;
    }

    fn apply_payload_event(&mut self) -> Result<(), WorldError> {
        let Some(ev) = self.scenario.payload.get(self.next_event).cloned() else {
            return Ok(());
        };
        self.next_event += 1;
        let r = self
            .fc
            .with_vehicle_mut(|v: &mut PlantVehicle| match ev.action {
                PayloadAction::Pick => {
                    let side = 0.05f64;
                    let p = PayloadParams {
                        mass_kg: ev.mass_kg,
                        inertia_kg_m2: ev
                            .inertia_kg_m2
                            .unwrap_or([ev.mass_kg * side * side / 6.0; 3]),
                    };
                    v.plant_mut()
                        .attach_payload(&p, &Vector3::zeros(), &Vector3::zeros())
                        .map_err(|e| e.to_string())
                }
                PayloadAction::Drop => {
                    v.plant_mut().release_payload();
                    Ok(())
                }
            });
        match r {
            Some(Err(message)) => Err(WorldError::Payload {
                t_s: ev.t_s,
                message,
            }),
            _ => Ok(()),
        }
    }
}
