//! All integration tests of `osprey-sitl` in one binary (one link, a small target directory).

mod fc_loopback;
mod fc_plant;
mod firmware_ardupilot;
mod firmware_failsafes;
mod firmware_px4;
mod guards_fast;
mod inner_fidelity;
mod motive_loopback;
mod motive_plant;
mod plant_conservation;
mod plant_ground;
mod plant_hover;
mod plant_model;
mod plant_params;
mod plant_payload;
mod plant_wind;
mod security;
mod tune_wire;
mod wire_durability;
mod wire_faults;
mod wire_policy;
mod wire_realtime;
mod wire_sitl;
mod wire_soak;
mod world_lockstep;
