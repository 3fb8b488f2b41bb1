//! `tracing` set-up: journald when started by systemd (`JOURNAL_STREAM` set), stderr
//! otherwise. The filter comes from `--log` / `SAFENAV_LOG` (EnvFilter syntax, e.g.
//! `info,safenav_watchdog=debug`), default `info`. iceoryx2 logs through the same subscriber
//! (its `tracing` feature), at warning level and above unless the filter asks for more.

use tracing_subscriber::EnvFilter;
use tracing_subscriber::prelude::*;

/// Installs the global subscriber; later calls are ignored.
pub fn init(identifier: &str, filter: Option<&str>) {
    let filter_text = filter.map(str::to_owned).unwrap_or_else(|| "info".to_owned());
    let filter = EnvFilter::try_new(&filter_text).unwrap_or_else(|e| {
        eprintln!("{identifier}: invalid log filter {filter_text:?} ({e}); using `info`");
        EnvFilter::new("info")
    });
    let iox_level = if filter_text.contains("trace") || filter_text.contains("debug") {
        iceoryx2::prelude::LogLevel::Debug
    } else {
        iceoryx2::prelude::LogLevel::Warn
    };
    iceoryx2::prelude::set_log_level(iox_level);

    if std::env::var_os("JOURNAL_STREAM").is_some()
        && let Ok(journald) = tracing_journald::layer()
    {
        let journald = journald.with_syslog_identifier(identifier.to_owned());
        let _ = tracing_subscriber::registry().with(filter).with(journald).try_init();
        return;
    }
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false);
    let _ = tracing_subscriber::registry().with(filter).with(stderr).try_init();
}
