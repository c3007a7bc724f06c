//! NatNet client: OptiTrack Motive's streaming protocol, versions 3.0 through 4.x.
//!
//! * [`message`] — datagram header, message ids, command packets
//! * [`server_info`] — NAT_SERVERINFO (id 1): version and high-resolution clock frequency
//! * [`model_def`] — NAT_MODELDEF (id 5): rigid-body names → ids
//! * [`frame`] — NAT_FRAMEOFDATA (id 7): rigid bodies and the frame's clocks
//! * [`pose`] — Motive → world frame (position and orientation) and latencies
//! * [`socket`] — a non-blocking UDP socket with kernel arrival stamps, queue depth and the
//!   kernel's drop count
//! * [`client`] — the UDP client: command channel (connect, model definitions, keep-alive),
//!   multicast or unicast data, source filtering, draining to the newest frame, counters
//!
//! # Why our own codec and not the `natnet` crate (0.1.0)
//!
//! The crate is careful work (decoder, encoder, synthetic server) and decodes the 518 real
//! frames of `testdata/natnet/traffic.pcapng`, but:
//!
//! 1. It accepts exactly 3.0, 3.1, 4.0 and 4.1 and refuses any other minor. Motive 3.1 and
//!    later announce 4.1 and up; a Motive update that bumps the minor would stop the vehicle
//!    from flying although the 4.1 layout, where every section carries its byte size, lets a
//!    decoder skip whatever a later minor appends. We accept 4.1–4.x with that layout (as
//!    OptiTrack's own sample clients do) and still refuse < 3.0 and ≥ 5.0, naming the version.
//! 2. It needs Rust 1.92; this workspace promises 1.85.
//! 3. The flight path needs one thing from a frame — rigid bodies plus the suffix's clocks —
//!    decoded without allocating, each failure a typed error we count by kind. A ~400-line
//!    decoder that does only that is easier to audit for "no panic, no out-of-bounds read"
//!    than 7 000 lines written for every data type, and it decodes a one-body frame in
//!    tens of nanoseconds (see `benches/natnet_decode.rs`).
//! 4. The emulated Motive (`sitl/src/motive`) needs an encoder for 3.x and 4.1 that shares
//!    its layout rules with the decoder; keeping both here keeps them in step.
//!
//! Skeleton bones, assets, labeled markers, force plates and devices are walked over (3.x) or
//! skipped by size (4.1+), counted, not decoded.

pub mod capture;
pub mod client;
pub mod error;
pub mod frame;
pub mod message;
pub mod model_def;
pub mod monitor;
pub mod pose;
pub mod seen;
pub mod server_info;
pub mod socket;
pub mod version;
pub mod wire;

pub use client::{ClientError, ClientOptions, DrainStats, NatNetClient, Received};
pub use error::{DecodeError, ErrorKind, PacketCounters};
pub use frame::{FrameOfData, FrameSuffix, RigidBodyData};
pub use message::MessageId;
pub use model_def::{ModelDefinitions, RigidBodyDescription};
pub use pose::{
    BodyError, BodyPose, FrameTiming, LatencyCheck, MAX_SYSTEM_LATENCY_S, MocapSample, PoseError,
    body_by_name, check_latency, frame_timing, world_pose,
};
pub use server_info::ServerInfo;
pub use socket::{ArrivalSource, StampedSocket};
pub use version::{Layout, NatNetVersion};
