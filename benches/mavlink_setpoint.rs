//! Encode + send of one attitude setpoint on a real UDP socket (target ≤ 5 µs median), plus
//! the encode alone (target ≤ 1 µs) and the signed variant. A thread drains the receiving
//! socket so the kernel's buffer never fills. Decode: one datagram through `FrameParser`
//! (scan, CRC, optional signature check, message parse) — the SET_ATTITUDE_TARGET as the
//! autopilot side reads it, and ATTITUDE, the telemetry the companion reads most often.

use std::hint::black_box;
use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use osprey::config::AutopilotProfile;
use osprey::frames::EulerZxy;
use osprey::io::mavlink::frame::{FrameEncoder, FrameParser, MAX_FRAME_LEN, RxSigning};
use osprey::io::mavlink::setpoint::{self, AttitudeSetpoint};
use osprey::io::mavlink::signing::{Signer, Verifier};
use osprey::io::mavlink::{Endpoint, Link, LinkOptions, MavMessage, SigningKey, SigningOptions};

fn sp() -> AttitudeSetpoint {
    AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.05, -0.1, 0.7).to_quaternion(),
        thrust_norm: 0.45,
    }
}

fn sink() -> (UdpSocket, Arc<AtomicBool>, std::thread::JoinHandle<()>) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    let r = s.try_clone().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let h = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !st.load(Ordering::Relaxed) {
            let _ = r.recv_from(&mut buf);
        }
    });
    (s, stop, h)
}

fn bench(c: &mut Criterion) {
    c.bench_function("setpoint_encode", |b| {
        let mut enc = FrameEncoder::new(1, 191, None);
        let mut buf = [0u8; MAX_FRAME_LEN];
        b.iter(|| {
            let m = setpoint::attitude_target(black_box(&sp()), 1, 1, 0).unwrap();
            black_box(enc.encode(&MavMessage::SET_ATTITUDE_TARGET(m), &mut buf))
        })
    });

    decode(c);

    for signed in [false, true] {
        let (s, stop, h) = sink();
        let mut o = LinkOptions::new(
            Endpoint::UdpOut {
                peer: s.local_addr().unwrap(),
            },
            AutopilotProfile::Px4,
        );
        if signed {
            o.signing = Some(SigningOptions {
                key: SigningKey::from_bytes([9; 32]),
                link_id: 0,
                require_signed: false,
            });
        }
        let link = Link::open(o).unwrap();
        let name = if signed {
            "setpoint_encode_send_udp_signed"
        } else {
            "setpoint_encode_send_udp"
        };
        c.bench_function(name, |b| {
            b.iter(|| link.send_attitude_target(black_box(&sp())).unwrap())
        });
        drop(link);
        stop.store(true, Ordering::Relaxed);
        h.join().unwrap();
    }
}

fn decode(c: &mut Criterion) {
    let attitude = MavMessage::ATTITUDE(mavlink::dialects::ardupilotmega::ATTITUDE_DATA {
        time_boot_ms: 1234,
        roll: 0.05,
        pitch: -0.1,
        yaw: 0.7,
        rollspeed: 0.01,
        pitchspeed: -0.02,
        yawspeed: 0.003,
    });
    let setpoint =
        MavMessage::SET_ATTITUDE_TARGET(setpoint::attitude_target(&sp(), 1, 1, 0).unwrap());
    let key = SigningKey::from_bytes([9; 32]);
    for (name, msg, signed) in [
        ("setpoint_decode", &setpoint, false),
        ("setpoint_decode_signed", &setpoint, true),
        ("attitude_decode", &attitude, false),
    ] {
        let signer = signed.then(|| Signer::new(key.clone(), 0));
        let mut enc = FrameEncoder::new(1, 191, signer);
        let mut buf = [0u8; MAX_FRAME_LEN];
        // A fresh frame per iteration: signed frames carry a timestamp that must increase
        // (replay protection), so the frames are encoded ahead, untimed, in batches.
        let frames: Vec<Vec<u8>> = (0..4096)
            .map(|_| {
                let n = enc.encode(msg, &mut buf);
                buf[..n].to_vec()
            })
            .collect();
        let rx = signed.then(|| RxSigning {
            verifier: Verifier::new(key.clone()),
            require: true,
        });
        let mut parser = FrameParser::new(rx);
        let mut i = 0usize;
        let mut got = 0u64;
        c.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) % frames.len();
                if i == 0 && signed {
                    // Back to the first frame: a new parser, or the replay check refuses it.
                    parser = FrameParser::new(Some(RxSigning {
                        verifier: Verifier::new(key.clone()),
                        require: true,
                    }));
                }
                parser.push_datagram(black_box(&frames[i]), &mut |_, m| {
                    got += 1;
                    black_box(m);
                })
            })
        });
        assert!(got > 0, "{name}: nothing decoded");
        assert_eq!(parser.counts().bad_signature, 0, "{name}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
