//! The flight-log reader on arbitrary bytes: MCAP records, chunk CRCs and decompression,
//! Osprey's metadata and JSON messages, truncation reporting.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use osprey::log::reader::read_bytes;

fuzz_target!(|data: &[u8]| {
    match read_bytes(data, Path::new("fuzz.mcap")) {
        Ok(log) => {
            let _ = log.describe();
            let _ = log.is_complete();
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
