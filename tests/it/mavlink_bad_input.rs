//! Bad input on the autopilot link, over a real UDP socket on loopback: random bytes,
//! truncated frames, wrong CRCs, unknown message ids, frames from an unexpected system id and
//! unsigned frames when signing is required are skipped and counted; every valid frame still
//! arrives; the link neither panics nor stalls.
//!
//! The "autopilot" here is a plain socket writing frames with the `mavlink` crate's writer.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{
    ATTITUDE_QUATERNION_DATA, HEARTBEAT_DATA, MavAutopilot, MavMessage, MavType,
};
use mavlink::{MavHeader, SigningConfig, SigningData};
use osprey::config::AutopilotProfile;
use osprey::io::mavlink::{Endpoint, Link, LinkOptions, SigningKey, SigningOptions};

/// Deterministic garbage from the project's one seeded generator.
struct Rng(osprey::rng::Rng);
impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0.next_u64() % n
    }
    fn fill(&mut self, out: &mut Vec<u8>, n: usize) {
        for _ in 0..n {
            out.push(self.0.next_u64() as u8);
        }
    }
}

fn att(i: u32) -> MavMessage {
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: i,
        q1: 1.0,
        ..ATTITUDE_QUATERNION_DATA::DEFAULT
    })
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        ..HEARTBEAT_DATA::DEFAULT
    })
}

fn frame(sysid: u32, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut out = Vec::new();
    let h = MavHeader {
        system_id: sysid,
        component_id: 1,
        sequence: seq,
    };
    mavlink::write_v2_msg(&mut out, h, msg).unwrap();
    out
}

fn udpin_link(signing: Option<SigningOptions>) -> (Link, SocketAddr) {
    let mut o = LinkOptions::new(
        Endpoint::UdpIn {
            bind: "127.0.0.1:0".parse().unwrap(),
        },
        AutopilotProfile::Px4,
    );
    o.signing = signing;
    let link = Link::open(o).unwrap();
    let addr = link.local_addr().unwrap();
    (link, addr)
}

/// Wait until the link has read `bytes` bytes: proves it keeps up (no stall) and paces the
/// sender so the kernel's receive buffer never overflows (UDP would drop silently).
fn wait_read(link: &Link, bytes: u64) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while link.stats().rx_bytes < bytes {
        assert!(
            Instant::now() < deadline,
            "link stalled: read {} of {bytes} bytes",
            link.stats().rx_bytes
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn ten_megabytes_of_garbage_interleaved_with_valid_frames() {
    let (link, addr) = udpin_link(None);
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut rng = Rng(osprey::rng::Rng::new(0x9E37_79B9_7F4A_7C15));
    let (mut valid, mut bad_crc, mut unknown, mut foreign, mut trunc_end) = (0u32, 0, 0, 0, 0);
    let mut garbage = 0usize;
    let mut sent = 0u64;
    let mut seq = 0u8;
    while garbage < 10 * 1024 * 1024 {
        let mut dg = Vec::with_capacity(64 * 1024);
        while dg.len() < 56 * 1024 {
            seq = seq.wrapping_add(1);
            match rng.below(6) {
                0 | 1 => {
                    let n = 200 + rng.below(4000) as usize;
                    rng.fill(&mut dg, n);
                    garbage += n;
                }
                2 => {
                    dg.extend(frame(1, seq, &att(valid)));
                    valid += 1;
                }
                3 => {
                    let mut f = frame(1, seq, &att(u32::MAX));
                    let last = f.len() - 1;
                    f[last] ^= 0x5A;
                    dg.extend(f);
                    bad_crc += 1;
                }
                4 => {
                    // A well-formed v2 frame whose id (0x7A_BCDE) no dialect defines.
                    let mut f = frame(1, seq, &att(u32::MAX));
                    f[7..10].copy_from_slice(&[0xDE, 0xBC, 0x7A]);
                    dg.extend(f);
                    unknown += 1;
                }
                _ => {
                    dg.extend(frame(42, seq, &att(u32::MAX)));
                    foreign += 1;
                }
            }
        }
        // Every datagram ends in a frame cut short.
        let f = frame(1, seq, &att(u32::MAX));
        let cut = 1 + rng.below(f.len() as u64 - 2) as usize;
        dg.extend_from_slice(&f[..cut]);
        trunc_end += 1;
        ap.send_to(&dg, addr).unwrap();
        sent += dg.len() as u64;
        wait_read(&link, sent);
    }
    // A heartbeat after all that is still understood: the service thread is alive and in sync.
    ap.send_to(&frame(1, 0, &heartbeat()), addr).unwrap();
    link.wait_for_autopilot(Duration::from_secs(3)).unwrap();

    let s = link.stats();
    eprintln!(
        "garbage {garbage} B in {sent} B; valid {valid}, bad crc {bad_crc}, unknown {unknown}, foreign {foreign}, truncated {trunc_end}; counted {:?}, unexpected_sysid {}",
        s.rx, s.unexpected_sysid
    );
    assert_eq!(
        link.message_count(31),
        u64::from(valid),
        "every valid frame arrives"
    );
    assert!(s.rx.bad_crc >= bad_crc);
    assert!(s.rx.unknown_id >= unknown);
    assert!(s.rx.truncated >= trunc_end);
    assert!(s.unexpected_sysid >= foreign);
    assert!(s.rx.bytes_skipped >= garbage as u64);
}

#[test]
fn each_kind_of_bad_frame_is_counted_exactly_over_udp() {
    let (link, addr) = udpin_link(None);
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    let good = frame(1, 1, &att(7));
    let mut bad_crc = good.clone();
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 1;
    let mut unknown = good.clone();
    unknown[7..10].copy_from_slice(&[0xDE, 0xBC, 0x7A]);
    let foreign = frame(9, 1, &att(8));
    let truncated = good[..n - 3].to_vec();
    let mut sent = 0;
    for dg in [
        &bad_crc,
        &good,
        &unknown,
        &foreign,
        &truncated,
        &b"\x00\x01\x02"[..].to_vec(),
    ] {
        ap.send_to(dg, addr).unwrap();
        sent += dg.len() as u64;
    }
    wait_read(&link, sent);
    let s = link.stats();
    assert_eq!(s.rx.bad_crc, 1);
    assert_eq!(s.rx.unknown_id, 1);
    assert_eq!(s.rx.truncated, 1);
    assert_eq!(s.unexpected_sysid, 1);
    assert_eq!(link.message_count(31), 1);
    assert_eq!(
        s.rx.frames_ok, 2,
        "the good frame and the foreign one decode"
    );
}

#[test]
fn unsigned_and_wrongly_signed_frames_are_dropped_and_counted_when_signing_is_required() {
    let key = [0x11u8; 32];
    let (link, addr) = udpin_link(Some(SigningOptions {
        key: SigningKey::from_bytes(key),
        link_id: 0,
        require_signed: true,
    }));
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    let ours = SigningData::from_config(SigningConfig::new(key, 3, true, false));
    let other = SigningData::from_config(SigningConfig::new([0x22; 32], 3, true, false));
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let mut sent = 0u64;
    let (mut signed, mut unsigned, mut wrong) = (0u64, 0u64, 0u64);
    for i in 0..300u32 {
        let mut out = Vec::new();
        match i % 3 {
            0 => {
                mavlink::write_v2_msg_signed(&mut out, h, &att(i), Some(&ours)).unwrap();
                signed += 1;
            }
            1 => {
                mavlink::write_v2_msg(&mut out, h, &att(i)).unwrap();
                unsigned += 1;
            }
            _ => {
                mavlink::write_v2_msg_signed(&mut out, h, &att(i), Some(&other)).unwrap();
                wrong += 1;
            }
        }
        ap.send_to(&out, addr).unwrap();
        sent += out.len() as u64;
        if i % 50 == 0 {
            wait_read(&link, sent);
        }
    }
    wait_read(&link, sent);
    let s = link.stats();
    assert_eq!(link.message_count(31), signed);
    assert_eq!(s.rx.unsigned_rejected, unsigned);
    assert_eq!(s.rx.bad_signature, wrong);
}
