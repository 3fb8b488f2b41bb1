//! `safenav-watchdog`: see the crate documentation (`lib.rs`) for behaviour and config.

use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::topics::Message;
use ipc_types::{
    ControlCommand, Health, ImuSample, LidarScan, Producer, RadarDetections, SafetyMode, SafetyState, StateEstimate,
    WatchedInput, now_ns,
};
use safenav_runtime::ipc::{IpcError, Publisher, Received, Subscriber};
use safenav_runtime::service::{CommonArgs, Exit, Runtime, Stats, start_service};
use safenav_watchdog::procmon::ProcessMonitor;
use safenav_watchdog::{Transition, Watchdog, WatchdogConfig};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "safenav-watchdog",
    version,
    about = "Forces a stop when the controller, the estimate or a sensor fails"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<WatchdogConfig>("safenav-watchdog", Producer::Watchdog, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let result = run(&mut rt, cfg);
    ExitCode::from(rt.finish(result) as u8)
}

fn attach(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

fn run(rt: &mut Runtime, cfg: WatchdogConfig) -> Result<Exit, IpcError> {
    let deadline = Duration::from_nanos(cfg.command.late_limit_ns());
    let tick_period = Duration::from_millis(cfg.publish_period_ms);
    let watched = cfg.processes.watch.clone();
    let commands = rt.ipc().subscriber::<ControlCommand>()?.authenticated(rt.control_key("command"));
    let states = rt.ipc().subscriber::<StateEstimate>()?;
    let imu = rt.ipc().subscriber::<ImuSample>()?;
    let lidar = rt.ipc().subscriber::<LidarScan>()?;
    let radar = rt.ipc().subscriber::<RadarDetections>()?;
    let mut safety = rt.ipc().publisher::<SafetyState>(Producer::Watchdog)?.signing(rt.control_key("safety"));
    let ws = rt.ipc().waitset()?;
    let cmd_guard = ws.attach_deadline(commands.listener(), deadline).map_err(attach)?;
    let state_guard = ws.attach_notification(states.listener()).map_err(attach)?;
    let imu_guard = ws.attach_notification(imu.listener()).map_err(attach)?;
    let lidar_guard = ws.attach_notification(lidar.listener()).map_err(attach)?;
    let radar_guard = ws.attach_notification(radar.listener()).map_err(attach)?;
    let health = rt.ipc().subscriber::<Health>()?;
    let health_guard = ws.attach_notification(health.listener()).map_err(attach)?;
    let monitor =
        ProcessMonitor::new().map_err(|e| IpcError { what: "process monitor".into(), cause: e.to_string() })?;
    let exit_guard = ws.attach_notification(&monitor).map_err(attach)?;
    let dead_nodes = DeadNodeFeed::start(rt.ipc().reaper(), REAP_PERIOD)
        .map_err(|e| IpcError { what: "dead-node scanner".into(), cause: e.to_string() })?;
    let dead_guard = ws.attach_notification(&dead_nodes).map_err(attach)?;
    let tick = ws.attach_interval(tick_period).map_err(attach)?;

    let mut wd = Watchdog::new(cfg, now_ns());
    // (stamp, source stamp) of the command that triggers the next verdict, if one does.
    let mut last_command = (0u64, 0u64);
    publish(&mut safety, &wd, last_command);
    rt.ready();
    tracing::info!(
        deadline_ms = deadline.as_millis() as u64,
        watched = ?watched,
        "watchdog running; the robot stays stopped until {} fresh commands",
        wd.config().command.resume_after
    );

    rt.run(&ws, None, |wake, stats| {
        let now = now_ns();
        let mut publish_now = false;
        if wake.has_event_from(&cmd_guard) {
            let received = commands.receive_each(|c| {
                tracing::debug!(seq = c.header.seq, age_ms = ms(now.saturating_sub(c.header.stamp_ns)), "command");
                wd.on_command(c, now);
                last_command = (c.header.stamp_ns, c.header.source_stamp_ns);
            });
            match received {
                Ok(r) => {
                    stats.count(&r);
                    if r.rejected > 0 {
                        wd.on_command_rejected(now);
                    }
                    if r.publisher_died {
                        tracing::warn!("the command publisher died");
                        wd.on_process_died();
                    }
                }
                Err(e) => stats.error(e.to_string()),
            }
            publish_now = true;
        }
        if wake.has_missed_deadline(&cmd_guard) {
            tracing::debug!("command deadline missed");
            wd.on_deadline_missed();
            publish_now = true;
        }
        if wake.has_event_from(&state_guard) {
            let mut latest = None;
            let r = states.receive_each(|s| latest = Some(*s));
            if let Some(s) = latest {
                wd.on_estimate(&s);
            }
            account(stats, &mut wd, r, "estimate");
        }
        for (fired, which, received) in [
            (wake.has_event_from(&imu_guard), WatchedInput::Imu, &|| newest_stamp(&imu) as _),
            (wake.has_event_from(&lidar_guard), WatchedInput::Lidar, &|| newest_stamp(&lidar)),
            (wake.has_event_from(&radar_guard), WatchedInput::Radar, &|| newest_stamp(&radar)),
        ] as [(bool, WatchedInput, &dyn Fn() -> Newest); 3]
        {
            if !fired {
                continue;
            }
            let (r, newest) = received();
            if let Some(stamp) = newest {
                if stamp > now + wd.config().command.future_tolerance_ms * 1_000_000 {
                    tracing::warn!(sensor = %which, ahead_ms = ms(stamp - now), "ignoring a sensor stamp from the future");
                } else {
                    wd.on_sensor(which, stamp);
                }
            }
            account(stats, &mut wd, r, which.as_str());
        }
        if wake.has_event_from(&health_guard) {
            let r = health.receive_each(|h| {
                let Some(name) = Producer::from_u32(h.service).map(|p| p.as_str().to_lowercase()) else { return };
                if watched.contains(&name) {
                    match monitor.watch(&name, h.pid) {
                        Ok(true) => tracing::info!(process = name, pid = h.pid, "watching process"),
                        Ok(false) => {}
                        Err(e) => tracing::warn!(process = name, pid = h.pid, "cannot watch process: {e}"),
                    }
                }
            });
            if let Ok(r) = r {
                stats.count(&r);
            }
        }
        if wake.has_event_from(&exit_guard) {
            for (name, pid) in monitor.take_exited() {
                tracing::warn!(process = name, pid, "watched process exited");
                wd.on_process_died();
            }
        }
        if wake.has_event_from(&dead_guard) {
            let dead = dead_nodes.take();
            let died: Vec<_> = dead.iter().filter(|n| watched.contains(n)).collect();
            if !died.is_empty() {
                tracing::warn!(processes = ?died, "dead iceoryx2 nodes of watched processes");
                wd.on_process_died();
            }
        }
        if wake.has_event_from(&tick) {
            publish_now = true;
        }
        let now = now_ns();
        let transition = wd.evaluate(now);
        publish_now |= transition.is_some();
        stats.counters = wd.counters;
        stats.state = Some(if wd.mode() == SafetyMode::Run {
            ipc_types::HealthState::Ok
        } else {
            ipc_types::HealthState::Degraded
        });
        if publish_now {
            publish(&mut safety, &wd, last_command);
            // Only a verdict right after a command is that command's hop.
            last_command = (0, 0);
        }
        // The verdict first, then the log.
        if let Some(t) = transition {
            log_transition(&t, &wd.safety_state(now));
        }
        CallbackProgression::Continue
    })
}

/// How often iceoryx2's (costly, ~1 ms) dead-node scan runs, in its own thread.
const REAP_PERIOD: Duration = Duration::from_millis(500);

/// iceoryx2's dead-node scan in a background thread: it reclaims what dead processes left in
/// shared memory (which makes iceoryx2 emit the dead-notifier events) and reports their node
/// names through a socket the WaitSet watches. The backstop behind the pidfd monitor.
#[derive(Debug)]
struct DeadNodeFeed {
    read: std::os::unix::net::UnixStream,
    fd: FileDescriptor,
}

impl DeadNodeFeed {
    fn start(reaper: safenav_runtime::ipc::Reaper, period: Duration) -> std::io::Result<Self> {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        let (read, mut write) = std::os::unix::net::UnixStream::pair()?;
        read.set_nonblocking(true)?;
        std::thread::Builder::new().name("dead-node-scan".into()).spawn(move || {
            loop {
                std::thread::sleep(period);
                for name in reaper.reap() {
                    if writeln!(write, "{name}").is_err() {
                        return;
                    }
                }
            }
        })?;
        let fd = FileDescriptor::non_owning_new(read.as_raw_fd()).ok_or_else(|| std::io::Error::other("bad fd"))?;
        Ok(Self { read, fd })
    }

    /// Node names reported since the last call.
    fn take(&self) -> Vec<String> {
        use std::io::Read;
        let mut text = String::new();
        let _ = (&self.read).read_to_string(&mut text);
        text.lines().map(str::to_owned).collect()
    }
}

impl FileDescriptorBased for DeadNodeFeed {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for DeadNodeFeed {}

type Newest = (Result<Received, IpcError>, Option<u64>);

/// Drains a sensor topic; only the newest stamp matters to the watchdog.
fn newest_stamp<M: Message>(sub: &Subscriber<M>) -> Newest {
    let mut newest = None;
    let r = sub.receive_each(|m| newest = Some(m.header().stamp_ns));
    (r, newest)
}

/// Counts a receive result; a dead publisher is a dead process.
fn account(stats: &mut Stats, wd: &mut Watchdog, r: Result<Received, IpcError>, what: &str) {
    match r {
        Ok(r) => {
            stats.count(&r);
            if r.publisher_died {
                tracing::warn!("the {what} publisher died");
                wd.on_process_died();
            }
        }
        Err(e) => stats.error(e.to_string()),
    }
}

fn publish(safety: &mut Publisher<SafetyState>, wd: &Watchdog, (stamp, source): (u64, u64)) {
    let now = now_ns();
    let mut s = wd.safety_state(now);
    s.header.trigger_stamp_ns = stamp;
    s.header.source_stamp_ns = source;
    if let Err(e) = safety.publish(&s) {
        tracing::error!("publishing the safety state: {e}");
    }
}

fn log_transition(t: &Transition, s: &SafetyState) {
    let age = |w: WatchedInput| {
        let a = s.input_age_ns[(w.code() - 1) as usize];
        if a == u64::MAX { "never".to_string() } else { format!("{:.1} ms", ms(a)) }
    };
    let ages = format!(
        "ages: command {}, estimate {}, imu {}, lidar {}, radar {}",
        age(WatchedInput::Command),
        age(WatchedInput::Estimate),
        age(WatchedInput::Imu),
        age(WatchedInput::Lidar),
        age(WatchedInput::Radar)
    );
    match *t {
        Transition::Stopped { mode, reason, ran_for_ns } => tracing::warn!(
            mode = %mode,
            reason = %reason,
            ran_for_s = ran_for_ns as f64 / 1e9,
            stops_total = s.stops_total,
            "STOP ({reason}); {ages}"
        ),
        Transition::Resumed { was, stopped_for_ns } => tracing::info!(
            was = %was,
            stopped_for_s = stopped_for_ns as f64 / 1e9,
            "RESUME after {:.3} s stopped ({was}); {ages}",
            stopped_for_ns as f64 / 1e9
        ),
    }
}
