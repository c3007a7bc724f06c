//! `osprey config check FILE`, `osprey config show [FILE]`, `osprey config reference`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Subcommand;
use osprey::config::{Config, reference};

#[derive(Debug, Subcommand)]
pub enum ConfigCmd {
    /// Parse and validate FILE; exit 0 if it is usable, 2 naming every bad key if not.
    Check { file: PathBuf },
    /// Print the effective configuration (FILE, or the defaults) with defaults filled in.
    Show { file: Option<PathBuf> },
    /// Print the reference of every key (docs/src/configuration.md's table) as Markdown.
    Reference,
}

pub fn run(cmd: ConfigCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ConfigCmd::Check { file } => {
            Config::load(&file)?;
            println!("{}: ok", file.display());
        }
        ConfigCmd::Show { file } => {
            let config = match file {
                Some(f) => Config::load(&f)?,
                None => Config::default(),
            };
            print!("{}", config.to_toml_string()?);
        }
        ConfigCmd::Reference => print!("{}", reference::markdown()),
    }
    Ok(ExitCode::SUCCESS)
}
