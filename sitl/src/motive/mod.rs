//! Emulated OptiTrack Motive: a NatNet server that sends real NatNet datagrams over UDP.
//!
//! It answers the command channel as Motive does (NAT_CONNECT → NAT_SERVERINFO,
//! NAT_REQUEST_MODELDEF → NAT_MODELDEF, NAT_KEEPALIVE, NAT_ECHOREQUEST → NAT_ECHORESPONSE)
//! and streams NAT_FRAMEOFDATA in the NatNet 3.x, 4.0 or 4.1 layout, Y-up or Z-up, to the
//! multicast group or to each unicast client that connected. Frames are built with the
//! encoder in `osprey::io::natnet`, whose layout rules the decoder shares, and decoded in the
//! tests by the real client over real sockets.
//!
//! Poses come from a caller-supplied [`PoseSource`] ([`PlantSource`] reads the coupled plant;
//! tests also use closures or the [`ChannelSource`]), in the world frame (z up, body FLU); the server
//! converts them to Motive's frame through `osprey::frames` and adds what the scenario
//! asks for: latency (the frame's tick stamps, and the real send time), position and
//! rotation noise, occlusion (tracking-valid false), dropouts (no frames) and packet loss.

mod plant_source;
// The one seeded generator lives at the crate root; the old path stays.
pub use crate::rng;
mod server;
mod source;

pub use plant_source::{ObjectBody, PlantBodies, PlantSource};
pub use server::{Body, MotiveConfig, MotiveHandle, MotiveServer, MotiveStats, Transport};
pub use source::{ChannelSource, PoseSource, PoseUpdate, SourcePose};
