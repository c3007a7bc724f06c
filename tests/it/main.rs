//! All integration tests of the `osprey` package in one binary: one link instead of one per
//! file keeps `cargo test` fast and the target directory small (CI links on 2 cores).

mod cli_arm;
mod cli_config;
mod cli_fly_log;
mod cli_fly_stop;
mod cli_mocap;
mod cli_policy;
mod cli_realtime;
mod cli_tune;
mod closed_loop_point_mass;
mod common;
mod control_attitude;
mod control_baselines;
mod control_position;
mod docs_commands;
mod dynamixel_packets;
mod dynamixel_pty;
mod estimate;
mod flight_log;
mod hw_files;
mod live;
mod mavlink_bad_input;
mod mavlink_transports;
mod natnet_captures;
mod natnet_robustness;
mod parser_props;
mod review;
mod sitl_expect;
mod sitl_fast;
mod sitl_servo_plant;
mod sitl_suite;
mod sitl_wire;
mod train;
mod traj;
mod wall_clock_jump;
