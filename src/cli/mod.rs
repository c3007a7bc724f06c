//! The command line: one file per subcommand; each exposes `run(args) -> Result<ExitCode>`.
//!
//! Exit codes: 0 success, 1 runtime failure, 2 usage or configuration error (clap's own
//! usage errors exit 2 as well).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod arm;
pub mod check;
pub mod config;
pub mod fly;
mod live;
mod live_watch;
pub mod mocap;
mod realtime;
pub mod review;
mod signals;
pub mod sitl;
pub mod train;
pub mod tune;

#[derive(Debug, Parser)]
#[command(name = "osprey", version = osprey::VERSION, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check, show or document configuration files.
    #[command(subcommand)]
    Config(config::ConfigCmd),
    /// Listen to OptiTrack Motive (NatNet) or decode a capture of its traffic.
    #[command(subcommand)]
    Mocap(mocap::MocapCmd),
    /// Check or move the Dynamixel arm on its serial bus.
    #[command(subcommand)]
    Arm(arm::ArmCmd),
    /// Fly a scenario in the simulator and print its scorecard.
    Sitl(sitl::SitlArgs),
    /// Fly a mission on the real vehicle (preflight first; Ctrl-C lands).
    Fly(fly::FlyArgs),
    /// Preflight checks against the real devices, without arming.
    Check(check::CheckArgs),
    /// Sweep the mass projection bounds and adaptive/robust gains in the fast SITL; recommend a setting.
    Tune(tune::TuneArgs),
    /// Review a flight log: scorecard, HTML report with the paper's figures, PNGs.
    Review(review::ReviewArgs),
    /// Train the DDPG arm policy (`--features train`), or evaluate a model (`--eval`).
    Train(train::TrainArgs),
    /// Watch a `--live` stream from the command line (a Foxglove WebSocket client).
    #[command(subcommand)]
    Live(LiveCmd),
}

#[derive(Debug, Subcommand)]
pub enum LiveCmd {
    /// Connect to a `--live` server, subscribe to every channel and print each one's rate
    /// every second, then the totals when the server closes (or after --seconds).
    Watch(live_watch::WatchArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Config(cmd) => config::run(cmd),
        Command::Mocap(cmd) => mocap::run(cmd),
        Command::Arm(cmd) => arm::run(cmd),
        Command::Sitl(args) => sitl::run(args),
        Command::Fly(args) => fly::run(args),
        Command::Check(args) => check::run(args),
        Command::Review(args) => review::run(args),
        Command::Train(args) => train::run(args),
        Command::Tune(args) => tune::run(args),
        Command::Live(LiveCmd::Watch(args)) => live_watch::watch(args),
    }
}

/// Exit code 0 = ok, 1 = runtime failure, 2 = usage/config error.
pub const EXIT_RUNTIME: u8 = 1;
pub const EXIT_USAGE: u8 = 2;

pub fn exit_code_for(e: &anyhow::Error) -> ExitCode {
    let config_error = e
        .chain()
        .any(|c| c.downcast_ref::<osprey::config::ConfigError>().is_some());
    ExitCode::from(if config_error {
        EXIT_USAGE
    } else {
        EXIT_RUNTIME
    })
}

/// The progress bar of `osprey tune` and `osprey sitl --suite` (stderr; hidden when it is not
/// a terminal).
pub(crate) fn flights_bar(total: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} flights ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}
