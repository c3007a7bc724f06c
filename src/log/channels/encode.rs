//! Encoding the runtime's records ([`Tick`], [`record::Event`]) into the channels' JSON
//! messages, on the log's clock mapping (flight clock → UTC, [`ClockMap`]). The writer
//! thread calls these; the channels' types and schemas they fill are in [`super`].

use super::*;
use crate::log::record::{self, Tick};

/// The flight-clock → UTC mapping of one log: `unix_ns = stamp_ns + offset_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockMap {
    pub offset_ns: i128,
}

impl ClockMap {
    pub fn unix_ns(&self, stamp: crate::time::Stamp) -> u64 {
        u64::try_from((i128::from(stamp.ns) + self.offset_ns).max(0)).unwrap_or(u64::MAX)
    }
}

fn pose_msg(p: &record::BodyPose, clock: ClockMap) -> PoseInFrame {
    PoseInFrame {
        timestamp: Time::from_unix_ns(clock.unix_ns(p.stamp)),
        frame_id: "world".into(),
        pose: Pose {
            position: p.pos_w_m.into(),
            orientation: p.att_w_b.into(),
        },
        t_s: p.stamp.as_secs_f64(),
        tracked: p.tracked,
    }
}

fn f32s(v: &[f32]) -> Vec<Option<f32>> {
    v.iter().map(|x| x.is_finite().then_some(*x)).collect()
}

/// The JSON messages of one tick, as `(channel index, bytes)`; `log_dropped` is the
/// logger's drop count so far.
pub fn encode_tick(
    tick: &Tick,
    clock: ClockMap,
    log_dropped: u64,
    out: &mut Vec<(usize, Vec<u8>)>,
) -> Result<(), serde_json::Error> {
    let t_s = tick.stamp.as_secs_f64();
    let seq = tick.seq;
    let mut put = |ch: usize, v: &dyn erased::Ser| -> Result<(), serde_json::Error> {
        out.push((ch, v.to_json()?));
        Ok(())
    };
    put(MOCAP_VEHICLE, &pose_msg(&tick.mocap_vehicle, clock))?;
    if let Some(t) = &tick.mocap_target {
        put(MOCAP_TARGET, &pose_msg(t, clock))?;
    }
    let e = &tick.estimate;
    put(
        ESTIMATE,
        &StateEstimateMsg {
            t_s,
            seq,
            pos_w_m: e.pos_w_m.into(),
            vel_w_m_s: e.vel_w_m_s.into(),
            att_w_flu: e.att_w_flu.into(),
            euler_zxy_rad: e.att_w_flu.into(),
            rate_b_rad_s: e.rate_b_rad_s.into(),
            age_s: e.age_s,
        },
    )?;
    let r = &tick.reference;
    put(
        REFERENCE,
        &ReferenceMsg {
            t_s,
            seq,
            pos_w_m: r.pos_w_m.into(),
            vel_w_m_s: r.vel_w_m_s.into(),
            acc_w_m_s2: r.acc_w_m_s2.into(),
            yaw_rad: r.yaw_rad,
        },
    )?;
    let er = &tick.errors;
    put(
        ERRORS,
        &TrackingErrorsMsg {
            t_s,
            seq,
            e1_m: er.e1_m.into(),
            e2_m_s: er.e2_m_s.into(),
            e3_rad: er.e3_rad,
            e4_rad_s: er.e4_rad_s,
            e5_rad: er.e5_rad,
            e6_rad_s: er.e6_rad_s,
            e7_rad: er.e7_rad,
            e8_rad_s: er.e8_rad_s,
        },
    )?;
    let a = &tick.adaptive;
    put(
        ADAPTIVE,
        &AdaptiveMsg {
            t_s,
            seq,
            mass_kg: a.mass_kg,
            inertia_kg_m2: a.inertia_kg_m2.into(),
            omega_hat: a.omega_hat.into(),
            delta_omega: a.delta_omega.into(),
            mass_min_kg: a.mass_bounds_kg[0],
            mass_max_kg: a.mass_bounds_kg[1],
        },
    )?;
    if let Some(s) = &tick.setpoint {
        put(
            SETPOINT,
            &SetpointMsg {
                t_s,
                seq,
                att_w_flu: s.att_w_flu.into(),
                euler_zxy_rad: s.att_w_flu.into(),
                thrust_n: s.thrust_n,
                thrust_norm: s.thrust_norm,
                sent_t_s: s.sent.as_secs_f64(),
            },
        )?;
    }
    if let Some(ap) = &tick.autopilot {
        put(
            AUTOPILOT,
            &AutopilotMsg {
                t_s,
                seq,
                att_w_flu: ap.att_w_flu.into(),
                euler_zxy_rad: ap.att_w_flu.into(),
                custom_mode: ap.custom_mode,
                base_mode: ap.base_mode,
                armed: ap.armed,
                mode: ap.mode.to_string(),
            },
        )?;
    }
    if let Some(arm) = &tick.arm {
        put(
            ARM,
            &ArmJointsMsg {
                t_s,
                seq,
                goal_rad: arm.goal_rad.into(),
                present_rad: arm.present_rad.into(),
                present_vel_rad_s: arm.present_vel_rad_s.into(),
                payload_held: arm.payload_held,
            },
        )?;
    }
    if let Some(p) = &tick.policy {
        put(
            POLICY,
            &PolicyMsg {
                t_s,
                seq,
                observation: f32s(p.obs()),
                action: f32s(&p.action),
                shielded: p.shielded,
            },
        )?;
    }
    put(
        TIMING,
        &TimingMsg {
            t_s,
            seq,
            compute_us: tick.timing.compute_us,
            mocap_to_setpoint_us: tick.timing.mocap_to_setpoint_us,
            mocap_age_ms: tick.timing.mocap_age_ms,
            queue_delay_us: tick.timing.queue_delay_us,
            frame: tick.timing.frame,
            log_dropped,
        },
    )?;
    Ok(())
}

/// An event as a `foxglove.Log` message.
pub fn encode_event(ev: &record::Event, clock: ClockMap) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(&LogMsg {
        timestamp: Time::from_unix_ns(clock.unix_ns(ev.stamp)),
        level: ev.level as u8,
        message: ev.message.to_string(),
        name: ev.source.to_string(),
        file: String::new(),
        line: 0,
        t_s: ev.stamp.as_secs_f64(),
    })
}

/// Object-safe serialisation, so `encode_tick` can push messages of different types
/// through one closure.
mod erased {
    pub trait Ser {
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error>;
    }
    impl<T: serde::Serialize> Ser for T {
        fn to_json(&self) -> Result<Vec<u8>, serde_json::Error> {
            serde_json::to_vec(self)
        }
    }
}
