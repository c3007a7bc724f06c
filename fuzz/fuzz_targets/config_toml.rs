//! The configuration file: TOML parsing, unknown keys, ranges and cross-field rules, and the
//! error's line lookup. A config that loads must write out and load again to the same value.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use osprey::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::from_toml_str(text, Path::new("fuzz.toml")) {
        Ok(cfg) => {
            let out = cfg.to_toml_string().expect("a loaded config serialises");
            let back = Config::from_toml_str(&out, Path::new("fuzz-out.toml"))
                .expect("a written config loads");
            assert_eq!(back, cfg, "config round trip");
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
