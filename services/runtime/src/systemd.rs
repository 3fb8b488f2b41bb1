//! sd_notify integration (`Type=notify`, `WatchdogSec=`). Every call is a no-op when the
//! process does not run under systemd (`NOTIFY_SOCKET` unset).

use sd_notify::NotifyState;
use std::time::Duration;

fn send(state: &[NotifyState]) {
    if let Err(e) = sd_notify::notify(false, state) {
        tracing::warn!(error = %e, "sd_notify failed");
    }
}

/// `READY=1`: the service's ports are open.
pub fn ready() {
    send(&[NotifyState::Ready]);
}

/// `STATUS=…`, shown by `systemctl status`.
pub fn status(text: &str) {
    send(&[NotifyState::Status(text)]);
}

/// `STOPPING=1`.
pub fn stopping() {
    send(&[NotifyState::Stopping]);
}

/// `WATCHDOG=1`: the main loop is alive.
pub fn watchdog() {
    send(&[NotifyState::Watchdog]);
}

/// systemd's watchdog timeout for this process, when `WatchdogSec=` is set.
pub fn watchdog_timeout() -> Option<Duration> {
    let mut usec = 0u64;
    sd_notify::watchdog_enabled(false, &mut usec).then(|| Duration::from_micros(usec))
}
