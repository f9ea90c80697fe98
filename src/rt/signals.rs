//! SIGINT and SIGTERM as stop requests: the first ramps the platform home, the second
//! stops at once. The handler only increments an atomic, which is async-signal-safe.

use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};

use super::periodic::StopSignal;

/// The process-wide stop signal the handlers raise.
pub static PROCESS_STOP: StopSignal = StopSignal::new();

extern "C" fn on_signal(_: libc::c_int) {
    PROCESS_STOP.request();
}

/// Routes SIGINT and SIGTERM to [`PROCESS_STOP`].
pub fn install_stop_handlers() -> Result<&'static StopSignal, nix::errno::Errno> {
    let action = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only touches an atomic.
        unsafe { sigaction(signal, &action) }?;
    }
    Ok(&PROCESS_STOP)
}
