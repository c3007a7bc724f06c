//! The MCAP flight log (DESIGN.md principle 8: log enough to replay).
//!
//! * [`record`] — what the flight path hands over: a `Copy` [`Tick`] per control tick and
//!   the odd [`Event`].
//! * [`channels`] — topics, JSON Schemas and JSON messages (shared by writer and reader).
//! * [`writer`] — [`FlightLog`]: bounded queue → own thread → `foxglove` MCAP writer, zstd
//!   chunks flushed at least every 0.5 s; a full queue drops and counts, never blocks.
//! * [`reader`] — [`reader::read_file`]: everything back, with an explicit report of a
//!   truncated, unclosed or foreign file.
//! * [`scene`] — the 3-D scene: `/tf` and `/scene` (Foxglove's protobuf schemas).
//! * `live` (feature `live`) — the same channels served live over the Foxglove WebSocket
//!   protocol (`--live`), fed by the writer thread through a bounded, counted queue.
//!
//! Channels (`json` + `jsonschema` unless said; Foxglove and PlotJuggler plot them as they
//! are):
//!
//! | topic | schema | per tick |
//! |---|---|---|
//! | `/mocap/vehicle`, `/mocap/target` | `foxglove.PoseInFrame` | yes (target if configured) |
//! | `/estimate` | `osprey.StateEstimate` | yes |
//! | `/reference` | `osprey.Reference` | yes |
//! | `/control/errors` | `osprey.TrackingErrors` (e1..e8) | yes |
//! | `/control/adaptive` | `osprey.AdaptiveEstimates` (m̂, Î, ω̂, δω) | yes |
//! | `/setpoint` | `osprey.AttitudeSetpoint` | when one was sent |
//! | `/autopilot` | `osprey.AutopilotState` | once heard |
//! | `/arm/joints` | `osprey.ArmJoints` | with an arm |
//! | `/policy` | `osprey.PolicyStep` | when the policy ran |
//! | `/timing` | `osprey.TickTiming` | yes |
//! | `/events` | `foxglove.Log` | as they happen |
//! | `/tf` | `foxglove.FrameTransforms` (protobuf): world → base → link1 → link2 → end_effector, setpoint, reference, target | yes |
//! | `/scene` | `foxglove.SceneUpdate` (protobuf): vehicle, links, payload, target, paths, geofence | 1 Hz and on change |
//!
//! Metadata `osprey`: format_version, osprey_version, git_rev, scenario, mode, model_sha256,
//! config_toml (effective config), clock_offset_ns, created_utc. Metadata `osprey.end`:
//! counts written and dropped, and the run's own counters (`run.*`, from `runtime::run`). A wire-SITL log also carries the simulator's truth and
//! scorecard ([`sitl`]: `/sitl/tick`, `/sitl/truth`, metadata `osprey.sitl`).

pub mod channels;
pub mod live;
pub mod reader;
pub mod record;
pub mod scene;
pub mod sitl;
pub mod writer;

pub use record::{Event, Level, Tick};
pub use writer::{
    ClockEpoch, Dropped, FlightLog, LogError, LogMetadata, LogOptions, LogSender, LogSummary,
    ROOM_PROBE_BYTES, check_room,
};
