//! The emulated bus: every servo on one wire, the instructions that address several devices
//! (broadcast ping, sync read, sync write) and the order in which devices answer, plus the
//! physics that moves the joints when no plant is attached.
//!
//! Reply order follows the hardware: on a broadcast ping every device answers in id order;
//! on a sync read each device answers in the order the ids were listed, and a device waits for
//! the one listed before it — so a device that stays silent (or is absent) also silences every
//! device listed after it, which is what a host sees on a real daisy chain.

use super::device::Servo;
use super::motor::{Inertia, RAD_PER_TICK};
use super::protocol::{BROADCAST_ID, FrameError, Instruction, encode_status, inst, status_error};
use super::table::addr;

/// How the joints move.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Physics {
    /// The bus owns a simple joint per servo ([`Inertia`]) and advances it, in real time or
    /// on a simulated clock ([`super::PhysicsClock`]).
    Standalone,
    /// The coupled plant integrates the joints and calls [`Bus::step_joints`].
    External,
}

/// How one servo is mounted on its joint: the physical truth that the driver's calibration
/// (`arm.jointN` in the companion's config) is supposed to match.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMount {
    pub servo_id: u8,
    /// Shaft ticks at which the joint angle is `zero_angle_rad`.
    pub zero_ticks: i32,
    pub zero_angle_rad: f64,
    /// +1 if shaft ticks increase with the joint angle, −1 if mounted reversed.
    pub direction: f64,
}

impl JointMount {
    pub fn shaft_rad(&self, joint_rad: f64) -> f64 {
        f64::from(self.zero_ticks) * RAD_PER_TICK
            + self.direction * (joint_rad - self.zero_angle_rad)
    }

    pub fn joint_rad(&self, shaft_rad: f64) -> f64 {
        self.zero_angle_rad
            + self.direction * (shaft_rad - f64::from(self.zero_ticks) * RAD_PER_TICK)
    }

    /// Shaft ticks for a joint angle (rounded).
    pub fn ticks(&self, joint_rad: f64) -> i32 {
        (self.shaft_rad(joint_rad) / RAD_PER_TICK).round() as i32
    }
}

/// What the bus saw, for tests and the SITL report.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusStats {
    pub instructions: u64,
    pub crc_errors: u64,
    pub bad_frames: u64,
    pub status_packets: u64,
    pub corrupted_replies: u64,
}

/// A status packet to send, and which servo sends it (for its return delay).
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    pub from_id: u8,
    pub return_delay_s: f64,
    pub bytes: Vec<u8>,
}

/// All servos on the wire.
#[derive(Debug, Clone)]
pub struct Bus {
    servos: Vec<Servo>,
    joints: Vec<Inertia>,
    mounts: Vec<JointMount>,
    physics: Physics,
    pub stats: BusStats,
}

impl Bus {
    /// Servos mounted as `mounts`, each joint starting at `initial_joint_rad`.
    pub fn new(mounts: &[JointMount], initial_joint_rad: &[f64], physics: Physics) -> Self {
        let mut servos = Vec::new();
        let mut joints = Vec::new();
        for (i, m) in mounts.iter().enumerate() {
            let q = initial_joint_rad
                .get(i)
                .copied()
                .unwrap_or(m.zero_angle_rad);
            let shaft = m.shaft_rad(q);
            servos.push(Servo::new(
                m.servo_id,
                (shaft / RAD_PER_TICK).round() as i32,
            ));
            joints.push(Inertia::new(shaft));
        }
        Self {
            servos,
            joints,
            mounts: mounts.to_vec(),
            physics,
            stats: BusStats::default(),
        }
    }

    pub fn physics(&self) -> Physics {
        self.physics
    }

    pub fn mounts(&self) -> &[JointMount] {
        &self.mounts
    }

    pub fn servo(&self, id: u8) -> Option<&Servo> {
        self.servos.iter().find(|s| s.id() == id)
    }

    pub fn servo_mut(&mut self, id: u8) -> Option<&mut Servo> {
        self.servos.iter_mut().find(|s| s.id() == id)
    }

    /// The standalone joint driven by servo `id` (shaft radians), to load or inspect it.
    pub fn joint_mut(&mut self, id: u8) -> Option<&mut Inertia> {
        let i = self.servos.iter().position(|s| s.id() == id)?;
        self.joints.get_mut(i)
    }

    /// Joint angles (the mounts' convention) as the servos last measured them.
    pub fn joint_angles_rad(&self) -> Vec<f64> {
        self.servos
            .iter()
            .zip(&self.mounts)
            .map(|(s, m)| m.joint_rad(s.shaft_pos_rad()))
            .collect()
    }

    /// Standalone physics: advance servos and their joints by `dt_s` in sub-steps of at most
    /// 0.5 ms (the joint is stiff: k/J ≈ 3400 s⁻²).
    pub fn advance(&mut self, dt_s: f64) {
        if self.physics != Physics::Standalone || dt_s.is_nan() || dt_s <= 0.0 {
            return;
        }
        let n = (dt_s / 0.0005).ceil().max(1.0);
        let h = dt_s / n;
        for _ in 0..n as u64 {
            for (s, j) in self.servos.iter_mut().zip(self.joints.iter_mut()) {
                let tau = s.step(h, j.pos_rad, j.vel_rad_s);
                j.step(tau, h);
            }
        }
    }

    /// Plant coupling: give each servo its joint's angle and rate (joint convention, in mount
    /// order), advance the firmware by `dt_s`, get each joint's motor torque, N·m, back.
    pub fn step_joints(&mut self, dt_s: f64, joints: &[(f64, f64)]) -> Vec<f64> {
        self.servos
            .iter_mut()
            .zip(&self.mounts)
            .zip(joints)
            .map(|((s, m), &(q, qd))| {
                let tau_shaft = s.step(dt_s, m.shaft_rad(q), m.direction * qd);
                m.direction * tau_shaft
            })
            .collect()
    }

    /// A packet that arrived broken. A device answers a CRC error addressed to it.
    pub fn handle_frame_error(&mut self, e: &FrameError) -> Vec<Reply> {
        match *e {
            FrameError::Crc { id, .. } => {
                self.stats.crc_errors += 1;
                if id == BROADCAST_ID {
                    return Vec::new();
                }
                self.single(id, |s| (s.error_byte(status_error::CRC), Vec::new()))
            }
            FrameError::BadLength { .. } => {
                self.stats.bad_frames += 1;
                Vec::new()
            }
        }
    }

    /// Execute one instruction; the status packets come back in wire order.
    pub fn handle(&mut self, ins: &Instruction) -> Vec<Reply> {
        self.stats.instructions += 1;
        let p = &ins.params;
        let u16_at =
            |i: usize| -> Option<u16> { Some(u16::from_le_bytes([*p.get(i)?, *p.get(i + 1)?])) };
        let bcast = ins.id == BROADCAST_ID;
        match ins.instruction {
            inst::PING => {
                let ids: Vec<u8> = if bcast {
                    let mut ids: Vec<u8> = self.servos.iter().map(Servo::id).collect();
                    ids.sort_unstable();
                    ids
                } else {
                    vec![ins.id]
                };
                let mut out = Vec::new();
                for id in ids {
                    // Ping is answered whatever the Status Return Level.
                    out.extend(self.reply_from(id, 0, |s| {
                        let m = (s.table.get(addr::MODEL_NUMBER) as u16).to_le_bytes();
                        let fw = s.table.get(addr::FIRMWARE) as u8;
                        (s.error_byte(0), vec![m[0], m[1], fw])
                    }));
                }
                out
            }
            inst::READ => {
                if bcast {
                    return Vec::new();
                }
                let (Some(a), Some(n)) = (u16_at(0), u16_at(2)) else {
                    return self.single(ins.id, |s| {
                        (s.error_byte(status_error::DATA_LENGTH), vec![])
                    });
                };
                self.reply_from(ins.id, 1, |s| match s.read(a, n) {
                    Ok(d) => (s.error_byte(0), d),
                    Err(e) => (s.error_byte(e), vec![]),
                })
            }
            inst::WRITE | inst::REG_WRITE => {
                let reg = ins.instruction == inst::REG_WRITE;
                let Some(a) = u16_at(0) else {
                    return self.single(ins.id, |s| {
                        (s.error_byte(status_error::DATA_LENGTH), vec![])
                    });
                };
                let data = p.get(2..).unwrap_or(&[]).to_vec();
                if bcast {
                    for s in &mut self.servos {
                        let _ = if reg {
                            s.reg_write(a, &data)
                        } else {
                            s.write(a, &data)
                        };
                    }
                    return Vec::new();
                }
                let Some(s) = self.servo_mut(ins.id) else {
                    return Vec::new();
                };
                let r = if reg {
                    s.reg_write(a, &data)
                } else {
                    s.write(a, &data)
                };
                let code = r.err().unwrap_or(0);
                self.reply_from(ins.id, 2, |s| (s.error_byte(code), vec![]))
            }
            inst::ACTION => {
                if bcast {
                    for s in &mut self.servos {
                        let _ = s.action();
                    }
                    return Vec::new();
                }
                let Some(s) = self.servo_mut(ins.id) else {
                    return Vec::new();
                };
                let code = s.action().err().unwrap_or(0);
                self.reply_from(ins.id, 2, |s| (s.error_byte(code), vec![]))
            }
            inst::REBOOT => {
                if bcast {
                    self.servos.iter_mut().for_each(Servo::reboot);
                    return Vec::new();
                }
                // The status goes out before the device restarts.
                let out = self.reply_from(ins.id, 2, |s| (s.error_byte(0), vec![]));
                if let Some(s) = self.servo_mut(ins.id) {
                    s.reboot();
                }
                out
            }
            inst::SYNC_READ => {
                if !bcast {
                    return self.single(ins.id, |s| {
                        (s.error_byte(status_error::INSTRUCTION), vec![])
                    });
                }
                let (Some(a), Some(n)) = (u16_at(0), u16_at(2)) else {
                    return Vec::new();
                };
                let mut out = Vec::new();
                for &id in p.get(4..).unwrap_or(&[]) {
                    let r = self.reply_from(id, 0, |s| match s.read(a, n) {
                        Ok(d) => (s.error_byte(0), d),
                        Err(e) => (s.error_byte(e), vec![]),
                    });
                    if r.is_empty() {
                        // The next device waits for this one's packet, which never comes.
                        break;
                    }
                    out.extend(r);
                }
                out
            }
            inst::SYNC_WRITE => {
                if !bcast {
                    return self.single(ins.id, |s| {
                        (s.error_byte(status_error::INSTRUCTION), vec![])
                    });
                }
                let (Some(a), Some(n)) = (u16_at(0), u16_at(2)) else {
                    return Vec::new();
                };
                let stride = 1 + usize::from(n);
                let body = p.get(4..).unwrap_or(&[]);
                if n == 0 || body.len() % stride != 0 {
                    return Vec::new(); // malformed: no device can trust it
                }
                for chunk in body.chunks(stride) {
                    if let Some(s) = self.servo_mut(chunk[0]) {
                        let _ = s.write(a, &chunk[1..]);
                    }
                }
                Vec::new()
            }
            _ => {
                if bcast {
                    return Vec::new();
                }
                self.single(ins.id, |s| {
                    (s.error_byte(status_error::INSTRUCTION), vec![])
                })
            }
        }
    }

    /// A reply from `id` if it exists, is not silent, and its Status Return Level is at least
    /// `level` (0 ping, 1 read, 2 everything).
    fn reply_from(
        &mut self,
        id: u8,
        level: i64,
        f: impl FnOnce(&Servo) -> (u8, Vec<u8>),
    ) -> Vec<Reply> {
        let Some(s) = self.servos.iter_mut().find(|s| s.id() == id) else {
            return Vec::new();
        };
        if s.faults.silent || (level > 0 && s.status_return_level() < level) {
            return Vec::new();
        }
        let (error, params) = f(s);
        let mut bytes = encode_status(id, error, &params);
        if s.faults.corrupt_crc > 0 {
            if s.faults.corrupt_crc != u32::MAX {
                s.faults.corrupt_crc -= 1;
            }
            if let Some(last) = bytes.last_mut() {
                *last ^= 0x5A;
            }
            self.stats.corrupted_replies += 1;
        }
        self.stats.status_packets += 1;
        vec![Reply {
            from_id: id,
            return_delay_s: s.return_delay_s(),
            bytes,
        }]
    }

    /// An error reply that any present, non-silent device gives regardless of return level.
    fn single(&mut self, id: u8, f: impl FnOnce(&Servo) -> (u8, Vec<u8>)) -> Vec<Reply> {
        self.reply_from(id, 0, f)
    }
}

#[cfg(test)]
mod tests {
    use super::super::protocol::{Parser, encode_packet};
    use super::*;

    fn bus() -> Bus {
        let m = |id| JointMount {
            servo_id: id,
            zero_ticks: 2048,
            zero_angle_rad: 0.0,
            direction: 1.0,
        };
        Bus::new(&[m(1), m(2)], &[0.0, 0.0], Physics::Standalone)
    }

    fn decode(r: &Reply) -> Instruction {
        let mut p = Parser::default();
        p.push(&r.bytes);
        p.next_packet().unwrap().unwrap()
    }

    fn ins(id: u8, instruction: u8, params: &[u8]) -> Instruction {
        Instruction {
            id,
            instruction,
            params: params.to_vec(),
        }
    }

    #[test]
    fn broadcast_ping_answers_in_id_order_with_the_model() {
        let mut b = bus();
        let r = b.handle(&ins(BROADCAST_ID, inst::PING, &[]));
        assert_eq!(r.iter().map(|r| r.from_id).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(
            decode(&r[0]).params,
            [0, 0xE8, 0x03, super::super::table::FIRMWARE]
        );
    }

    #[test]
    fn silent_servo_silences_the_ones_listed_after_it_in_a_sync_read() {
        let mut b = bus();
        b.servo_mut(1).unwrap().faults.silent = true;
        let r = b.handle(&ins(BROADCAST_ID, inst::SYNC_READ, &[132, 0, 4, 0, 1, 2]));
        assert!(r.is_empty());
        let r = b.handle(&ins(BROADCAST_ID, inst::SYNC_READ, &[132, 0, 4, 0, 2, 1]));
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].from_id, 2);
    }

    #[test]
    fn sync_write_sets_each_listed_servo() {
        let mut b = bus();
        let mut p = vec![116, 0, 4, 0];
        p.push(1);
        p.extend_from_slice(&1500i32.to_le_bytes());
        p.push(2);
        p.extend_from_slice(&2500i32.to_le_bytes());
        assert!(
            b.handle(&ins(BROADCAST_ID, inst::SYNC_WRITE, &p))
                .is_empty()
        );
        assert_eq!(b.servo(1).unwrap().table.get(116), 1500);
        assert_eq!(b.servo(2).unwrap().table.get(116), 2500);
    }

    #[test]
    fn crc_error_addressed_to_a_servo_is_answered_with_error_3() {
        let mut b = bus();
        let mut pkt = encode_packet(2, inst::PING, &[]);
        let n = pkt.len();
        pkt[n - 1] ^= 1;
        let mut p = Parser::default();
        p.push(&pkt);
        let e = p.next_packet().unwrap().unwrap_err();
        let r = b.handle_frame_error(&e);
        assert_eq!(decode(&r[0]).params, [status_error::CRC]);
        assert_eq!(b.stats.crc_errors, 1);
    }

    #[test]
    fn corrupt_crc_fault_breaks_exactly_the_requested_replies() {
        let mut b = bus();
        b.servo_mut(1).unwrap().faults.corrupt_crc = 1;
        let r = b.handle(&ins(1, inst::PING, &[]));
        let mut p = Parser::default();
        p.push(&r[0].bytes);
        assert!(matches!(p.next_packet(), Some(Err(FrameError::Crc { .. }))));
        let r = b.handle(&ins(1, inst::PING, &[]));
        assert_eq!(decode(&r[0]).id, 1);
    }

    #[test]
    fn status_return_level_one_silences_write_replies_only() {
        let mut b = bus();
        b.handle(&ins(1, inst::WRITE, &[68, 0, 1]));
        assert!(b.handle(&ins(1, inst::WRITE, &[65, 0, 1])).is_empty());
        assert_eq!(b.handle(&ins(1, inst::READ, &[65, 0, 1, 0])).len(), 1);
    }

    #[test]
    fn plant_coupling_maps_joint_angles_through_the_mount() {
        let m = JointMount {
            servo_id: 1,
            zero_ticks: 1000,
            zero_angle_rad: 4.71,
            direction: -1.0,
        };
        let mut b = Bus::new(&[m], &[4.71], Physics::External);
        assert_eq!(b.servo(1).unwrap().table.get(132), 1000);
        b.handle(&ins(1, inst::WRITE, &[64, 0, 1]));
        // Goal: joint angle 4.81 rad, i.e. 0.1 rad more; reversed mount → fewer ticks.
        let goal = m.ticks(4.81);
        assert!(goal < 1000);
        b.handle(&ins(
            1,
            inst::WRITE,
            &[116, 0, goal as u8, (goal >> 8) as u8, 0, 0],
        ));
        let tau = b.step_joints(0.001, &[(4.71, 0.0)]);
        assert!(
            tau[0] > 0.0,
            "torque pushes the joint toward larger angle: {tau:?}"
        );
        assert!((b.joint_angles_rad()[0] - 4.71).abs() < 1e-9);
    }
}
