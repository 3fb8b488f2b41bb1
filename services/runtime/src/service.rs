//! The service skeleton every safenav process runs on.
//!
//! ```text
//! let mut rt = Runtime::start(Producer::Ekf, &args.common)?;   // logging, signals, node, health
//! let mut imu = rt.ipc().subscriber::<ImuSample>()?;
//! let ws = rt.ipc().waitset()?;
//! let imu_guard = ws.attach_notification(imu.listener())?;
//! rt.ready();                                                    // READY=1
//! let exit = rt.run(&ws, None, |wake, stats| { … CallbackProgression::Continue })?;
//! ```
//!
//! [`Runtime::run`] sleeps in the WaitSet until an attachment fires, a signal arrives, or
//! the next health / systemd-watchdog instant; it returns on SIGTERM/SIGINT. Because the
//! systemd watchdog ping comes from this loop, a hung callback (not just a dead process) is
//! caught by `WatchdogSec=`.

use crate::ipc::{Domain, Ipc, IpcError, Publisher, Received, Svc};
use crate::shutdown::Shutdown;
use crate::{logging, systemd};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use ipc_types::{Health, HealthState, Producer};
use signal_hook::consts::SIGTERM;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Options every service binary accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// TOML configuration file; defaults apply to everything it does not set.
    #[arg(long, env = "SAFENAV_CONFIG")]
    pub config: Option<PathBuf>,
    /// iceoryx2 domain: processes of one stack share it, parallel stacks must not.
    #[arg(long, env = Domain::ENV, default_value = Domain::DEFAULT)]
    pub domain: String,
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `debug,iceoryx2=warn`.
    #[arg(long, env = "SAFENAV_LOG")]
    pub log: Option<String>,
    /// Directory of the control topics' keys (command.key, safety.key; see `auth`);
    /// default: systemd's $CREDENTIALS_DIRECTORY.
    #[arg(long, env = "SAFENAV_KEYS")]
    pub keys: Option<PathBuf>,
}

/// Why a service's start-up failed; maps to an exit code.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("{0}")]
    Ipc(#[from] IpcError),
    #[error("installing signal handlers: {0}")]
    Signals(std::io::Error),
    #[error("control-topic key: {0}")]
    Key(#[from] crate::auth::KeyError),
}

impl StartError {
    pub fn exit_code(&self) -> i32 {
        match self {
            StartError::Config(_) => crate::exit::CONFIG,
            StartError::Ipc(_) => crate::exit::UNAVAILABLE,
            StartError::Signals(_) => crate::exit::SOFTWARE,
            StartError::Key(_) => crate::exit::CONFIG,
        }
    }
}

/// Counters that end up in the service's [`Health`] message.
#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub messages_in: u64,
    pub messages_out: u64,
    pub rejected_in: u64,
    /// Foreign samples on authenticated topics (ignored).
    pub foreign_in: u64,
    pub errors: u64,
    /// Service-specific, documented by each service.
    pub counters: [u64; 4],
    pub last_error: String,
    pub state: Option<HealthState>,
}

impl Stats {
    pub fn count(&mut self, r: &Received) {
        self.messages_in += r.accepted as u64;
        self.rejected_in += r.rejected as u64;
        self.foreign_in += r.foreign as u64;
    }

    /// Records an error (also logged by the caller).
    pub fn error(&mut self, text: impl Into<String>) {
        self.errors += 1;
        self.last_error = text.into();
    }
}

/// What woke the event loop.
#[derive(Debug, Clone, Copy)]
pub enum Wake<'a> {
    /// A WaitSet attachment fired (data, a missed deadline, an interval).
    Event(&'a WaitSetAttachmentId<Svc>),
    /// The [`Timer`] passed to [`Runtime::run`] is due.
    Timer,
}

impl Wake<'_> {
    /// Data arrived on (or the interval of) this attachment.
    pub fn has_event_from(&self, guard: &WaitSetGuard<'_, '_, Svc>) -> bool {
        matches!(self, Wake::Event(id) if id.has_event_from(guard))
    }

    /// This attachment's deadline passed without data.
    pub fn has_missed_deadline(&self, guard: &WaitSetGuard<'_, '_, Svc>) -> bool {
        matches!(self, Wake::Event(id) if id.has_missed_deadline(guard))
    }
}

/// A one-shot wake-up at a `CLOCK_MONOTONIC` instant, settable from inside the callback.
#[derive(Debug, Default)]
pub struct Timer(std::cell::Cell<Option<u64>>);

impl Timer {
    /// Wake at `at_ns` (replaces an earlier setting).
    pub fn set_at_ns(&self, at_ns: u64) {
        self.0.set(Some(at_ns));
    }

    pub fn clear(&self) {
        self.0.set(None);
    }

    pub fn due_ns(&self) -> Option<u64> {
        self.0.get()
    }

    fn take_if_due(&self, now_ns: u64) -> bool {
        match self.0.get() {
            Some(at) if at <= now_ns => {
                self.0.set(None);
                true
            }
            _ => false,
        }
    }
}

/// How [`Runtime::run`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// SIGTERM or SIGINT.
    Signal(i32),
    /// The callback returned [`CallbackProgression::Stop`].
    Stopped,
}

pub struct Runtime {
    producer: Producer,
    ipc: Ipc,
    shutdown: std::rc::Rc<Shutdown>,
    keys: crate::auth::Keys,
    health: Publisher<Health>,
    pub stats: Stats,
    started: Instant,
    loops: u64,
    health_period: Duration,
    next_health: Instant,
    watchdog_period: Option<Duration>,
    next_watchdog: Instant,
}

/// A service's start, as every `main` begins: its config (`--config`, the defaults without
/// one), then its runtime. On failure the reason is on stderr, prefixed with `bin`, and the
/// error is the exit code to return (78 for a bad config, 69 without iceoryx2, …).
pub fn start_service<C: crate::config::Config>(
    bin: &str,
    producer: Producer,
    args: &CommonArgs,
) -> Result<(C, Runtime), std::process::ExitCode> {
    let cfg = crate::config::load::<C>(args.config.as_deref()).map_err(|e| {
        eprintln!("{bin}: {e}");
        std::process::ExitCode::from(crate::exit::CONFIG as u8)
    })?;
    let rt = Runtime::start(producer, args).map_err(|e| {
        eprintln!("{bin}: {e}");
        std::process::ExitCode::from(e.exit_code() as u8)
    })?;
    Ok((cfg, rt))
}

impl Runtime {
    /// Logging, signal handlers, the iceoryx2 node (with dead-node cleanup) and the health
    /// publisher. The node is named after the producer in lower case (`ekf`, `nmpc`, …):
    /// the watchdog recognises dead processes by these names.
    pub fn start(producer: Producer, args: &CommonArgs) -> Result<Self, StartError> {
        Self::start_named(producer, &producer.as_str().to_lowercase(), args)
    }

    pub fn start_named(producer: Producer, name: &str, args: &CommonArgs) -> Result<Self, StartError> {
        logging::init(name, args.log.as_deref(), logging::Output::Queued);
        let shutdown = std::rc::Rc::new(Shutdown::install().map_err(StartError::Signals)?);
        let keys = match crate::auth::Keys::dir(args.keys.as_deref()) {
            Some(dir) => crate::auth::Keys::load_dir(&dir)?,
            None => crate::auth::Keys::default(),
        };
        let domain = Domain::new(&args.domain)?;
        let ipc = Ipc::open(name, &domain)?;
        let health = ipc.publisher::<Health>(producer)?;
        let now = Instant::now();
        // Ping systemd at half its timeout, as sd_watchdog_enabled(3) recommends.
        let watchdog_period = systemd::watchdog_timeout().map(|t| t / 2);
        tracing::info!(domain = domain.name(), pid = std::process::id(), "{name} starting");
        let mut rt = Self {
            producer,
            ipc,
            shutdown,
            keys,
            health,
            stats: Stats { state: Some(HealthState::Starting), ..Stats::default() },
            started: now,
            loops: 0,
            health_period: Duration::from_secs(1),
            next_health: now,
            watchdog_period,
            next_watchdog: now,
        };
        rt.publish_health();
        Ok(rt)
    }

    pub fn ipc(&self) -> &Ipc {
        &self.ipc
    }

    /// The control topics' keys this process was given.
    pub fn keys(&self) -> crate::auth::Keys {
        self.keys
    }

    /// The control topics' key named `which` ("command" or "safety"), for a service that
    /// signs or verifies with it; without one it says once, as a warning, that the topic
    /// goes unauthenticated (anyone who can publish on it is obeyed).
    pub fn control_key(&self, which: &str) -> Option<crate::auth::Key> {
        let key = match which {
            "command" => self.keys.command,
            _ => self.keys.safety,
        };
        if key.is_none() {
            tracing::warn!(
                "no {which} key (--keys, SAFENAV_KEYS or systemd credentials): the {which} topic is not authenticated, any publisher on it is obeyed"
            );
        }
        key
    }

    pub fn producer(&self) -> Producer {
        self.producer
    }

    /// A shutdown was requested (for loops that do not use [`run`](Self::run)).
    pub fn shutdown_requested(&self) -> Option<i32> {
        self.shutdown.requested()
    }

    /// Ports are open: tell systemd and the health topic.
    pub fn ready(&mut self) {
        systemd::ready();
        self.set_state(HealthState::Ok);
        tracing::info!("{} ready", self.producer);
    }

    /// Changes the health state; published at once when it differs.
    pub fn set_state(&mut self, state: HealthState) {
        if self.stats.state != Some(state) {
            self.stats.state = Some(state);
            systemd::status(state.as_str());
            self.publish_health();
        }
    }

    /// Runs the event loop until SIGTERM/SIGINT or the callback stops it. The callback gets
    /// every WaitSet wake-up ([`Wake::Event`]) and, when `timer` is given and due,
    /// [`Wake::Timer`] (a one-shot instant, e.g. a command's expiry, that WaitSet intervals
    /// cannot express).
    pub fn run<F>(&mut self, ws: &WaitSet<Svc>, timer: Option<&Timer>, mut on_event: F) -> Result<Exit, IpcError>
    where
        F: FnMut(Wake<'_>, &mut Stats) -> CallbackProgression,
    {
        // A local handle: the guard borrows it, not `self`, which `periodic` needs.
        let shutdown = self.shutdown.clone();
        let signals = ws
            .attach_notification(&*shutdown)
            .map_err(|e| IpcError { what: "attaching the signal socket".into(), cause: format!("{e:?}") })?;
        let result = loop {
            if let Some(sig) = self.shutdown.requested() {
                break Ok(Exit::Signal(sig));
            }
            let mut timeout = self.until_periodic();
            if let Some(at) = timer.and_then(Timer::due_ns) {
                timeout = timeout.min(Duration::from_nanos(at.saturating_sub(ipc_types::now_ns())));
            }
            let stats = &mut self.stats;
            let outcome = ws.wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&signals) {
                        shutdown.drain();
                        return CallbackProgression::Stop;
                    }
                    on_event(Wake::Event(&id), stats)
                },
                timeout,
            );
            self.loops += 1;
            match outcome {
                Ok(WaitSetRunResult::StopRequest) if self.shutdown.requested().is_none() => {
                    break Ok(Exit::Stopped);
                }
                Ok(_) => {}
                Err(e) => {
                    break Err(IpcError { what: "waiting in the event loop".into(), cause: format!("{e:?}") });
                }
            }
            if let Some(t) = timer
                && t.take_if_due(ipc_types::now_ns())
                && on_event(Wake::Timer, &mut self.stats) == CallbackProgression::Stop
            {
                break Ok(Exit::Stopped);
            }
            self.periodic();
        };
        drop(signals);
        result
    }

    fn until_periodic(&self) -> Duration {
        let now = Instant::now();
        let mut next = self.next_health;
        if self.watchdog_period.is_some() {
            next = next.min(self.next_watchdog);
        }
        next.saturating_duration_since(now)
    }

    /// Health and systemd watchdog when due. Called by `run`; call it yourself in loops
    /// that do not use `run`.
    pub fn periodic(&mut self) {
        let now = Instant::now();
        if let Some(period) = self.watchdog_period
            && now >= self.next_watchdog
        {
            systemd::watchdog();
            self.next_watchdog = now + period;
        }
        if now >= self.next_health {
            self.publish_health();
        } else if let Err(e) = self.health.deliver_history() {
            tracing::debug!("delivering health history: {e}");
        }
    }

    fn publish_health(&mut self) {
        self.next_health = Instant::now() + self.health_period;
        let s = &self.stats;
        let health = Health {
            service: self.producer.code(),
            state: s.state.unwrap_or(HealthState::Starting).code(),
            pid: std::process::id(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            loop_count: self.loops,
            messages_in: s.messages_in,
            messages_out: s.messages_out,
            rejected_in: s.rejected_in,
            foreign_in: s.foreign_in.min(u32::MAX as u64) as u32,
            errors: s.errors,
            counters: s.counters,
            ..Health::default()
        };
        let last_error = s.last_error.clone();
        if let Err(e) = self.health.publish_with(|h| {
            *h = health;
            h.set_last_error(&last_error);
        }) {
            tracing::warn!(error = %e, "health publish failed");
        }
    }

    /// Sleeps for `d` (or until a shutdown request) while keeping health and the systemd
    /// watchdog going: for device drivers between reconnect attempts and init steps.
    pub fn sleep(&mut self, d: Duration) {
        let until = Instant::now() + d;
        while self.shutdown.requested().is_none() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            self.periodic();
            std::thread::sleep(left.min(Duration::from_millis(5)));
        }
    }

    /// A device link failed for the `n`-th time in a row: into the health message always,
    /// into the log for the first three and then one in twenty, so an unplugged device does
    /// not flood the journal.
    pub fn link_failed(&mut self, device: &std::path::Path, n: u32, error: &dyn std::fmt::Display) {
        if n <= 3 || n.is_multiple_of(20) {
            tracing::error!(device = %device.display(), failures = n, "{error}; reconnecting");
        }
        self.stats.error(error.to_string());
        self.set_state(HealthState::Error);
    }

    /// [`Runtime::finish`] for a loop that returns only when a signal asked it to (the
    /// drivers' reconnect loops): SIGTERM if the signal went unrecorded.
    pub fn finish_signalled(self) -> i32 {
        let signal = self.shutdown_requested().unwrap_or(SIGTERM);
        self.finish(Ok(Exit::Signal(signal)))
    }

    /// Final health (`Stopping`), `STOPPING=1`, and the exit code for `main`.
    pub fn finish(mut self, exit: Result<Exit, IpcError>) -> i32 {
        systemd::stopping();
        self.set_state(ipc_types::HealthState::Stopping);
        match exit {
            Ok(Exit::Signal(sig)) => {
                tracing::info!(signal = sig, "{} stopped by signal", self.producer);
                crate::exit::OK
            }
            Ok(Exit::Stopped) => crate::exit::OK,
            Err(e) => {
                tracing::error!("{} failed: {e}", self.producer);
                crate::exit::UNAVAILABLE
            }
        }
    }
}
