//! `osprey`: parse the command line, run the subcommand, map the outcome to an exit code.
use std::process::ExitCode;

use clap::Parser;

mod cli;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    // Hidden switch for the docs test (tests/it/docs_commands.rs): the command line parsed,
    // so every command the documentation shows is one clap accepts. Usage errors have
    // already exited 2 inside `parse`.
    if std::env::var_os("OSPREY_PARSE_ONLY").is_some_and(|v| v == "1") {
        return ExitCode::SUCCESS;
    }
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            cli::exit_code_for(&e)
        }
    }
}
