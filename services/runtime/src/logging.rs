//! `tracing` set-up. Lines go to stderr; started by systemd (`JOURNAL_STREAM` set), stderr
//! is the journal's stream and each line carries its syslog priority as a `<N>` prefix,
//! which journald takes as the entry's priority (`SyslogLevelPrefix=`, on by default). The
//! filter comes from `--log` / `SAFENAV_LOG` (EnvFilter syntax, e.g.
//! `info,safenav_watchdog=debug`), default `info`. iceoryx2 logs through the same subscriber
//! (its `tracing` feature), at warning level and above unless the filter asks for more.
//!
//! A service never writes a log line itself ([`Output::Queued`]): the line goes to
//! `tracing-appender`'s worker thread through a bounded queue, and is dropped if that queue
//! is full. A write to stderr blocks while the file's disk, the pipe's reader or journald
//! lags, and the base logs as it changes the wheels' gate: the wheels must not wait for a
//! log. The queue is flushed when the process exits normally (an `atexit` handler).

use std::sync::Mutex;
use tracing::{Event, Level, Subscriber};
use tracing_appender::non_blocking::{NonBlockingBuilder, WorkerGuard};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::{self, FormatEvent, FormatFields};
use tracing_subscriber::fmt::{FmtContext, MakeWriter};
use tracing_subscriber::prelude::*;
use tracing_subscriber::registry::LookupSpan;

/// Where a process's log lines are written from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// By the thread that logs (a command-line tool: its lines stay in order with what it
    /// prints).
    Direct,
    /// By a worker thread, never blocking the thread that logs (a service).
    Queued,
}

/// Lines the queue holds before it drops new ones (tracing-appender's default).
pub const QUEUE_LINES: usize = 128_000;

/// The queued writer's worker, flushed at exit.
static WORKER: Mutex<Option<WorkerGuard>> = Mutex::new(None);

extern "C" fn flush_at_exit() {
    // Dropping the guard hands the worker what is queued and waits for it to write it.
    let guard = WORKER.lock().map(|mut w| w.take()).unwrap_or_else(|e| e.into_inner().take());
    drop(guard);
}

/// Installs the global subscriber; later calls are ignored.
pub fn init(identifier: &str, filter: Option<&str>, output: Output) {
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

    let journal = std::env::var_os("JOURNAL_STREAM").is_some();
    match output {
        Output::Direct => install(filter, journal, std::io::stderr),
        Output::Queued => {
            let (writer, guard) =
                NonBlockingBuilder::default().lossy(true).buffered_lines_limit(QUEUE_LINES).finish(std::io::stderr());
            if let Ok(mut w) = WORKER.lock()
                && w.is_none()
            {
                *w = Some(guard);
                // SAFETY: registers a plain `extern "C" fn` that takes no arguments.
                unsafe { libc::atexit(flush_at_exit) };
            }
            install(filter, journal, writer)
        }
    }
}

fn install<W>(filter: EnvFilter, journal: bool, writer: W)
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    if journal {
        // journald stamps each entry itself.
        let format = SyslogPrefix(format::format().without_time().with_target(false));
        let layer = tracing_subscriber::fmt::layer().with_ansi(false).with_writer(writer).event_format(format);
        let _ = tracing_subscriber::registry().with(filter).with(layer).try_init();
    } else {
        let layer = tracing_subscriber::fmt::layer()
            .with_writer(writer)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_target(false);
        let _ = tracing_subscriber::registry().with(filter).with(layer).try_init();
    }
}

/// Runs `f` with its thread's events going to files only: an event whose target starts
/// with a prefix of `targets` to `dir/FILE` (INFO and above, no colour, no wall time: a fast
/// run is on simulated time, which its spans give), any other nowhere. What a fast run's
/// cores log lands in its `logs/` as a live run's services' lines do, and the terminal
/// keeps the tool's own lines.
pub fn to_files<R>(
    dir: &std::path::Path,
    targets: &[(&'static str, &str)],
    f: impl FnOnce() -> R,
) -> std::io::Result<R> {
    use tracing_subscriber::Layer;
    use tracing_subscriber::filter::filter_fn;
    let mut layers = Vec::new();
    for &(prefix, file) in targets {
        let path = dir.join(file);
        let w = std::fs::File::create(&path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        layers.push(
            tracing_subscriber::fmt::layer()
                .with_ansi(false)
                .without_time()
                .with_writer(std::sync::Mutex::new(w))
                .with_filter(filter_fn(move |m| {
                    m.is_span() || (m.target().starts_with(prefix) && *m.level() <= Level::INFO)
                }))
                .boxed(),
        );
    }
    let subscriber = tracing_subscriber::registry().with(layers);
    Ok(tracing::subscriber::with_default(subscriber, f))
}

/// The syslog priority journald reads from a line's `<N>` prefix (sd-daemon(3)).
pub fn syslog_priority(level: Level) -> u8 {
    match level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

/// A format that puts the event's [`syslog_priority`] before what `F` writes.
struct SyslogPrefix<F>(F);

impl<S, N, F> FormatEvent<S, N> for SyslogPrefix<F>
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
    F: FormatEvent<S, N>,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: format::Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        write!(writer, "<{}>", syslog_priority(*event.metadata().level()))?;
        self.0.format_event(ctx, writer, event)
    }
}
