//! `--live [ADDR:PORT]` and `--live-wait SECS`, shared by `osprey fly` and `osprey sitl`.

use std::net::SocketAddr;
use std::time::Duration;

use clap::Args;
use osprey::log::live::{DEFAULT_ADDR, LiveOptions};

#[derive(Debug, Clone, Args, Default)]
pub struct LiveArgs {
    /// Serve the flight's channels live over the Foxglove WebSocket protocol (open Foxglove,
    /// "Open connection", ws://ADDR:PORT). Without a value, loopback: 127.0.0.1:8765; any
    /// other address (0.0.0.0:8765 to watch from another machine) is logged as a warning.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<SocketAddr>,
    /// With --live: hold the start of the flight up to SECS for a client to subscribe (a
    /// lockstep SITL flight is over in seconds).
    #[arg(long, value_name = "SECS", requires = "live")]
    pub live_wait: Option<f64>,
}

impl LiveArgs {
    /// The options, with the address proven bindable now (see `LiveOptions::probe`); the
    /// error is printed, and the caller exits with a usage error.
    pub fn checked(&self) -> Result<Option<LiveOptions>, ()> {
        let Some(o) = self.options() else {
            return Ok(None);
        };
        if !o.is_loopback() {
            eprintln!(
                "warning: live telemetry bound to {} (not loopback): anyone who can reach this \
                 machine there can watch the flight",
                o.addr
            );
        }
        match o.probe() {
            Ok(()) => Ok(Some(o)),
            Err(e) => {
                eprintln!(
                    "error: {e}: {}",
                    std::error::Error::source(&e)
                        .map(|s| s.to_string())
                        .unwrap_or_default()
                );
                Err(())
            }
        }
    }

    pub fn options(&self) -> Option<LiveOptions> {
        let addr = self.live?;
        let mut o = LiveOptions::new(addr);
        o.wait_for_client = self
            .live_wait
            .filter(|s| s.is_finite() && *s > 0.0)
            .map(Duration::from_secs_f64);
        Some(o)
    }
}

// The default address the flag documents is the library's.
const _: () = assert!(DEFAULT_ADDR.port() == 8765);
