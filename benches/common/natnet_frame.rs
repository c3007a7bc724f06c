//! A one-body NatNet 4.1 frame with four labeled markers, as the emulated Motive sends it
//! (shared by the NatNet benches through `#[path]`).

use osprey::io::natnet::frame::{LabeledMarker, MarkerExtras};
use osprey::io::natnet::{FrameOfData, NatNetVersion, RigidBodyData};

/// The datagram of frame `number`.
pub fn one_body_41(number: i32) -> Vec<u8> {
    let mut f = FrameOfData {
        frame_number: number,
        ..Default::default()
    };
    f.rigid_bodies.push(RigidBodyData {
        id: 1,
        pos_m: [0.17, 1.45, -0.73],
        quat_xyzw: [-0.05, 0.51, 0.04, -0.86],
        mean_error_m: 0.0005,
        params: 1,
    });
    let extras = MarkerExtras {
        labeled: vec![LabeledMarker::default(); 4],
        ..Default::default()
    };
    let mut out = Vec::new();
    f.encode(&extras, NatNetVersion::V4_1, &mut out)
        .expect("4.1 is supported");
    out
}
