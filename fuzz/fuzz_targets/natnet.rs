//! NatNet datagrams as the mocap client receives them: the message header, then the decoder
//! for that message id, under the protocol version chosen by the first byte (a client
//! decodes with the server's announced version, so any version can meet any bytes).
#![no_main]

use libfuzzer_sys::fuzz_target;
use osprey::io::natnet::message::{self, MessageId};
use osprey::io::natnet::{FrameOfData, ModelDefinitions, NatNetVersion, ServerInfo};

const VERSIONS: [NatNetVersion; 4] = [
    NatNetVersion::V3_0,
    NatNetVersion::V3_1,
    NatNetVersion::V4_0,
    NatNetVersion::V4_1,
];

fuzz_target!(|data: &[u8]| {
    let Some((&sel, datagram)) = data.split_first() else {
        return;
    };
    let version = VERSIONS[usize::from(sel) % VERSIONS.len()];
    let Ok(layout) = version.layout() else {
        return;
    };
    let Ok((id, payload)) = message::split(datagram) else {
        return;
    };
    match id {
        MessageId::FrameOfData => {
            // The client reuses one frame across datagrams: decode twice into the same one.
            let mut f = FrameOfData::default();
            let first = f.decode_into(payload, layout).is_ok();
            let again = f.decode_into(payload, layout).is_ok();
            assert_eq!(first, again, "decoding is not a function of the bytes");
        }
        MessageId::ModelDef => {
            let _ = ModelDefinitions::decode(payload, version);
        }
        MessageId::ServerInfo => {
            if let Ok(info) = ServerInfo::decode(payload) {
                let _ = info.version().layout();
                let _ = info.app_version_text();
            }
        }
        MessageId::EchoResponse => {
            let _ = message::decode_echo_response(payload);
        }
        _ => {}
    }
});
