//! Ctrl-C / SIGTERM → a flag the runtime polls each tick (it then lands). The handler only
//! stores to atomics, which is async-signal-safe.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
/// The first signal received (0: none).
static WHICH: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    let _ = WHICH.compare_exchange(0, sig, Ordering::AcqRel, Ordering::Acquire);
    if let Some(f) = FLAG.get() {
        f.store(true, Ordering::Release);
    }
}

/// The stop flag, set by SIGINT and SIGTERM from now on.
pub fn stop_flag() -> Arc<AtomicBool> {
    let f = FLAG
        .get_or_init(|| Arc::new(AtomicBool::new(false)))
        .clone();
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: installing a handler that only performs atomic stores on values initialised
    // before installation (OnceLock and a static above).
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    f
}

/// The name of the first stop signal received, if any ("SIGINT (Ctrl-C)", "SIGTERM").
pub fn received() -> Option<&'static str> {
    match WHICH.load(Ordering::Acquire) {
        0 => None,
        libc::SIGINT => Some("SIGINT (Ctrl-C)"),
        libc::SIGTERM => Some("SIGTERM"),
        _ => Some("a stop signal"),
    }
}
