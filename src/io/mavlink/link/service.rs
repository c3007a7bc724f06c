//! The link's service thread: our heartbeat out (on the two-clock rule below), frames in —
//! decoded, verified, routed to a GCS when one is configured — and the autopilot's state,
//! telemetry and events absorbed from them.

use super::*;

pub(super) fn send_locked(
    shared: &Shared,
    tx: &mut Sender,
    msg: &MavMessage,
) -> Result<(), LinkError> {
    let Sender { sock, enc, buf, .. } = tx;
    let n = enc.encode(msg, buf);
    let frame = buf.get(..n).unwrap_or(&[]);
    match sock.send(frame) {
        Ok(true) => {
            shared.counters.frames.fetch_add(1, Ordering::Relaxed);
            Ok(())
        }
        Ok(false) => {
            shared.counters.no_peer.fetch_add(1, Ordering::Relaxed);
            Err(LinkError::NoPeer {
                endpoint: shared.endpoint_name.clone(),
            })
        }
        Err(source) => {
            shared.counters.errors.fetch_add(1, Ordering::Relaxed);
            Err(LinkError::Send {
                endpoint: shared.endpoint_name.clone(),
                source,
            })
        }
    }
}

pub(super) fn forward_to_autopilot(shared: &Shared, bytes: &[u8]) {
    let mut tx = lock(&shared.tx);
    match tx.send_raw(bytes) {
        Ok(true) => {}
        Ok(false) => {
            shared.counters.no_peer.fetch_add(1, Ordering::Relaxed);
        }
        Err(_) => {
            shared.counters.errors.fetch_add(1, Ordering::Relaxed);
        }
    }
}

pub(super) fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// The service thread: heartbeat out, frames in, until the link is dropped.
pub(super) fn service(shared: Arc<Shared>, mut rx: RxHalf, mut parser: FrameParser) {
    let mut buf = vec![0u8; 65_536];
    let mut next_hb = Instant::now();
    // The heartbeat is due after a period of the wall clock or of the flight clock, whichever
    // passes first. On the vehicle they are one clock. In a lockstep simulation the flight
    // clock runs faster than the wall, and the autopilot counts our heartbeat's age on it:
    // real ArduPilot with a GCS failsafe on the companion (FS_GCS_ENABLE) saw a 1 Hz
    // wall-clock heartbeat as one every 5 s and refused to arm ("GCS failsafe on").
    let period_ns = u64::try_from(shared.opts.heartbeat_period.as_nanos()).unwrap_or(u64::MAX);
    let mut next_hb_flight = shared.opts.clock.now().ns;
    let datagram = shared.opts.endpoint.is_datagram();
    let mut last_peer: Option<SocketAddr> = None;
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        let flight_ns = shared.opts.clock.now().ns;
        if now >= next_hb || flight_ns >= next_hb_flight {
            next_hb_flight = flight_ns.saturating_add(period_ns);
            let hb = heartbeat();
            let mut tx = lock(&shared.tx);
            if send_locked(&shared, &mut tx, &hb).is_ok() {
                shared.counters.heartbeats.fetch_add(1, Ordering::Relaxed);
                if let Some(r) = &shared.router {
                    // Let the GCS see the companion too.
                    let n = tx.enc_last_len();
                    r.to_gcs(tx.buf.get(..n).unwrap_or(&[]));
                }
            }
            drop(tx);
            next_hb = now + shared.opts.heartbeat_period;
        }
        check_heartbeat_timeout(&shared, now);
        match rx.recv(&mut buf) {
            Ok(Received::Nothing) => {}
            Ok(Received::Datagram { len, from }) => {
                if !datagram {
                    continue;
                }
                let data = buf.get(..len).unwrap_or(&[]);
                let mut handled = Vec::new();
                parser.push_datagram(data, &mut |f, m| handled.push((owned(&f), m)));
                // udpin answers whoever spoke last — but only a sender whose frames were
                // accepted as the autopilot's (ids, signature): one stray or hostile datagram
                // must not redirect the setpoint stream.
                let learn = (last_peer != Some(from)).then_some(from);
                if absorb(&shared, &parser, len, handled, learn) {
                    last_peer = Some(from);
                }
            }
            Ok(Received::Stream { len }) => {
                let data = buf.get(..len).unwrap_or(&[]);
                let mut handled = Vec::new();
                parser.push_stream(data, &mut |f, m| handled.push((owned(&f), m)));
                absorb(&shared, &parser, len, handled, None);
            }
            Err(_) => {
                lock(&shared.state).rx_io_errors += 1;
                // Don't spin on a persistent error (serial unplugged, TCP closed).
                std::thread::sleep(transport::RECV_POLL);
            }
        }
    }
    lock(&shared.state).alive = false;
    shared.cond.notify_all();
}

/// A frame's header fields and bytes, detached from the receive buffer.
struct OwnedFrame {
    sysid: u8,
    compid: u8,
    msg_id: u32,
    bytes: Vec<u8>,
}

fn owned(f: &FrameInfo<'_>) -> OwnedFrame {
    OwnedFrame {
        sysid: f.sysid,
        compid: f.compid,
        msg_id: f.msg_id,
        bytes: f.bytes.to_vec(),
    }
}

pub(super) fn check_heartbeat_timeout(shared: &Shared, now: Instant) {
    let mut st = lock(&shared.state);
    if let Some(last) = st.status.last_heartbeat {
        let silent = now.duration_since(last);
        if !st.status.lost && silent > shared.opts.heartbeat_timeout {
            st.status.lost = true;
            st.events.push(
                now,
                LinkEvent::HeartbeatLost {
                    silent_s: silent.as_secs_f64(),
                },
            );
            drop(st);
            shared.cond.notify_all();
        }
    }
}

/// Take in the frames of one read; `learn`: a new datagram sender, who becomes the udpin peer
/// if one of its frames is accepted (returns whether it did).
fn absorb(
    shared: &Shared,
    parser: &FrameParser,
    len: usize,
    frames: Vec<(OwnedFrame, MavMessage)>,
    learn: Option<SocketAddr>,
) -> bool {
    let now = Instant::now();
    let mut replies = Vec::new();
    let mut accepted = false;
    {
        let mut st = lock(&shared.state);
        st.rx = parser.counts();
        st.rx_bytes += len as u64;
        for (f, msg) in frames {
            // Lock onto the first autopilot heard if no system id was configured.
            if st.target_system.is_none()
                && let MavMessage::HEARTBEAT(hb) = &msg
                && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            {
                st.target_system = Some(f.sysid);
                st.status.sysid = f.sysid;
            }
            if st.target_system != Some(f.sysid) {
                st.unexpected_sysid += 1;
                continue;
            }
            if let Some(r) = &shared.router {
                r.to_gcs(&f.bytes);
            }
            // 0 = MAV_COMP_ID_ALL: any component of the autopilot's system.
            let comp = shared.opts.target_component;
            if comp != 0 && f.compid != comp {
                st.unexpected_component += 1;
                continue;
            }
            accepted = true;
            *st.msg_counts.entry(f.msg_id).or_insert(0) += 1;
            handle(shared, &mut st, &f, msg, now, &mut replies);
        }
    }
    let learned = match learn {
        Some(from) if accepted => {
            lock(&shared.tx).sock.learn_peer(from);
            true
        }
        _ => false,
    };
    shared.cond.notify_all();
    for m in replies {
        let mut tx = lock(&shared.tx);
        let _ = send_locked(shared, &mut tx, &m);
    }
    learned
}

fn handle(
    shared: &Shared,
    st: &mut State,
    f: &OwnedFrame,
    msg: MavMessage,
    now: Instant,
    replies: &mut Vec<MavMessage>,
) {
    let o = &shared.opts;
    match msg {
        MavMessage::HEARTBEAT(hb) if f.compid == o.target_component => {
            for e in st.status.on_heartbeat(&hb, o.profile, now) {
                st.events.push(now, e);
            }
        }
        // Acks addressed to someone else (a GCS) are theirs; 0 means broadcast/old firmware.
        MavMessage::COMMAND_ACK(ack)
            if ack.target_system == 0 || ack.target_system == o.own_system =>
        {
            st.acks.push((ack.command, ack.result, now));
        }
        MavMessage::PARAM_VALUE(p) => {
            let name = char_array_str(&p.param_id);
            st.params.insert(name, (p.param_value, p.param_type, now));
        }
        MavMessage::STATUSTEXT(t) => {
            let text = char_array_str(&t.text);
            if st.statustexts.len() >= 32 {
                st.statustexts.pop_front();
            }
            st.statustexts.push_back((now, text.clone()));
            st.events.push(
                now,
                LinkEvent::StatusText {
                    severity: t.severity as u8,
                    text,
                },
            );
        }
        MavMessage::ATTITUDE_QUATERNION(a) => {
            st.status.on_attitude_time(a.time_boot_ms);
            let q = Quaternion::new(
                f64::from(a.q1),
                f64::from(a.q2),
                f64::from(a.q3),
                f64::from(a.q4),
            );
            if q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-3 {
                st.telemetry.attitude = Some(AttitudeReport {
                    at: now,
                    time_boot_ms: a.time_boot_ms,
                    q_ned_frd: UnitQuaternion::from_quaternion(q),
                    rates_frd_rad_s: Vector3::new(
                        f64::from(a.rollspeed),
                        f64::from(a.pitchspeed),
                        f64::from(a.yawspeed),
                    ),
                });
            }
        }
        MavMessage::LOCAL_POSITION_NED(p) => {
            st.telemetry.local_position = Some(LocalPositionReport {
                at: now,
                time_boot_ms: p.time_boot_ms,
                pos_ned_m: Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)),
                vel_ned_m_s: Vector3::new(f64::from(p.vx), f64::from(p.vy), f64::from(p.vz)),
            });
        }
        MavMessage::SYS_STATUS(s) => {
            // u16::MAX: "not sent by autopilot".
            if s.voltage_battery != u16::MAX {
                st.telemetry.battery_v = Some(f64::from(s.voltage_battery) * 1e-3);
            }
            if s.battery_remaining >= 0 {
                st.telemetry.battery_remaining_pct = Some(s.battery_remaining);
            }
        }
        MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
            let ns = i64::try_from(o.clock.now().ns).unwrap_or(i64::MAX);
            replies.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: ns,
                ts1: t.ts1,
                target_system: f.sysid,
                target_component: f.compid,
            }));
        }
        _ => {}
    }
}

impl Sender {
    /// Length of the frame last encoded into `buf` (the heartbeat, for the GCS copy).
    fn enc_last_len(&self) -> usize {
        self.enc.last_len()
    }
}
