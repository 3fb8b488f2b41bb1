//! # safenav watchdog
//!
//! Decides whether the robot may move, and says so on `safenav/safety/state` at every
//! decision and at least every `publish_period_ms`. The base applies motion only while the
//! latest verdict is `run` (and stops on its own if verdicts stop coming).
//!
//! ## It forces a stop when
//! - no `ControlCommand` arrived within `command.deadline_ms` + `jitter_tolerance_ms`
//!   (iceoryx2 WaitSet deadline on the command topic's listener, not polling), or the last
//!   command's `valid_until_ns` passed that long ago. A command a few ms late is a
//!   scheduling delay, not a fault: the base has zeroed the wheels at `valid_until_ns` by
//!   itself and takes the late command at once, with no latched stop;
//! - a command is invalid: rejected by validation (NaN, …), stamped in the future, or beyond
//!   `command.v_max_mps` / `command.omega_max_radps`;
//! - the NMPC reports `Failed` / `NoInput` (stop) or `Halted` (mode `halted`: no feasible
//!   path);
//! - the `StateEstimate` is older than `estimate.max_age_ms` or flagged stale;
//! - a watched sensor stream (`sensors.*_max_age_ms`, 0 = not watched) is older than its
//!   maximum age, or the estimate flags it stale;
//! - a watched process (`processes.watch`, by service name) exited or died: its pidfd
//!   (pid from its `Health` messages) wakes the watchdog the moment it ends; iceoryx2's
//!   dead-node scan (every 500 ms, in a thread) and the dead-notifier events of the watched
//!   topics back that up. The reaction never waits for the deadline.
//!
//! ## Resume
//! Only when no cause is active any more **and** the NMPC has delivered
//! `command.resume_after` consecutive fresh, valid, solved commands (default 3). Any bad
//! command, missed deadline or death restarts the count. After an invalid command, also not
//! before `command.invalid_hold_ms` without one: a rogue or corrupt publisher on the topic
//! keeps the robot stopped, even when it falls quiet for a few of the NMPC's periods.
//!
//! ## Health counters
//! `counters = [stops, resumes, deadline misses, invalid commands]`.
//!
//! ## Config (TOML, every key optional)
//! ```toml
//! publish_period_ms = 20
//! [command]
//! deadline_ms = 100
//! jitter_tolerance_ms = 10
//! v_max_mps = 0.15
//! omega_max_radps = 0.8
//! resume_after = 3
//! invalid_hold_ms = 1000
//! future_tolerance_ms = 5
//! [estimate]
//! max_age_ms = 250
//! [sensors]
//! imu_max_age_ms = 100
//! lidar_max_age_ms = 400
//! radar_max_age_ms = 500
//! [processes]
//! watch = ["nmpc", "ekf", "imu", "lidar", "radar"]
//! ```
//!
//! ## Exit codes
//! 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

pub mod procmon;

use ipc_types::{
    ControlCommand, SafetyMode, SafetyState, SolverStatus, StateEstimate, StopReason, WATCHED_INPUTS, WatchedInput,
    stale,
};
use safenav_runtime::config::{Config, Invalid, count_in};
use serde::Deserialize;

const MS: u64 = 1_000_000;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommandConfig {
    pub deadline_ms: u64,
    /// A command this much later than `deadline_ms` (or than its `valid_until_ns`) is not
    /// yet a missed deadline: a few ms of scheduling delay on a loaded machine. The base
    /// still zeroes the wheels at `valid_until_ns` on its own, so a hung or dead NMPC means
    /// zero applied within `command_valid_ms` of its last command whatever this is; it only
    /// spares the latched stop (and its `resume_after` commands) for a late-by-a-hair one.
    pub jitter_tolerance_ms: u64,
    pub v_max_mps: f64,
    pub omega_max_radps: f64,
    pub resume_after: u32,
    pub invalid_hold_ms: u64,
    pub future_tolerance_ms: u64,
}

impl CommandConfig {
    /// How old the last command may be before the deadline counts as missed (ns):
    /// `deadline_ms` + `jitter_tolerance_ms`. The WaitSet deadline is this long.
    pub fn late_limit_ns(&self) -> u64 {
        (self.deadline_ms + self.jitter_tolerance_ms) * MS
    }
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            deadline_ms: 100,
            jitter_tolerance_ms: 10,
            v_max_mps: 0.15,
            omega_max_radps: 0.8,
            resume_after: 3,
            invalid_hold_ms: 1000,
            future_tolerance_ms: 5,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimateConfig {
    pub max_age_ms: u64,
}

impl Default for EstimateConfig {
    fn default() -> Self {
        Self { max_age_ms: 250 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    pub imu_max_age_ms: u64,
    pub lidar_max_age_ms: u64,
    pub radar_max_age_ms: u64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self { imu_max_age_ms: 100, lidar_max_age_ms: 400, radar_max_age_ms: 500 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessConfig {
    pub watch: Vec<String>,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self { watch: ["nmpc", "ekf", "imu", "lidar", "radar"].map(String::from).to_vec() }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WatchdogConfig {
    pub publish_period_ms: u64,
    pub command: CommandConfig,
    pub estimate: EstimateConfig,
    pub sensors: SensorConfig,
    pub processes: ProcessConfig,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            publish_period_ms: 20,
            command: CommandConfig::default(),
            estimate: EstimateConfig::default(),
            sensors: SensorConfig::default(),
            processes: ProcessConfig::default(),
        }
    }
}

impl Config for WatchdogConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let c = &self.command;
        if c.deadline_ms == 0 || c.deadline_ms > 10_000 {
            return Err(Invalid::new("command.deadline_ms", format!("must be 1..=10000 ms, got {}", c.deadline_ms)));
        }
        if c.jitter_tolerance_ms > c.deadline_ms / 2 {
            return Err(Invalid::new(
                "command.jitter_tolerance_ms",
                format!(
                    "must be at most half of command.deadline_ms ({}), got {}",
                    c.deadline_ms, c.jitter_tolerance_ms
                ),
            ));
        }
        safenav_runtime::config::motion_limits("command.", c.v_max_mps, c.omega_max_radps)?;
        if self.publish_period_ms == 0 || self.publish_period_ms > c.deadline_ms {
            return Err(Invalid::new(
                "publish_period_ms",
                format!("must be 1..=command.deadline_ms ({}), got {}", c.deadline_ms, self.publish_period_ms),
            ));
        }
        // Watched by service name as the health messages give it: a name that matches no
        // service would watch nothing, silently, and the NMPC's death must always stop at once.
        let known: Vec<String> = ipc_types::Producer::ALL
            .iter()
            .filter(|p| {
                !matches!(p, ipc_types::Producer::Tool | ipc_types::Producer::Test | ipc_types::Producer::Watchdog)
            })
            .map(|p| p.as_str().to_lowercase())
            .collect();
        if let Some((i, w)) = self.processes.watch.iter().enumerate().find(|(_, w)| !known.contains(w)) {
            return Err(Invalid::new(
                format!("processes.watch[{i}]"),
                format!("{w:?} is no service (one of {})", known.join(", ")),
            ));
        }
        if !self.processes.watch.iter().any(|w| w == "nmpc") {
            return Err(Invalid::new(
                "processes.watch",
                "must include \"nmpc\": the commander's death stops the robot at once",
            ));
        }
        // Ages and holds past a minute are typos that watch nothing (i64::MAX overflowed
        // the age comparison's stamp arithmetic).
        count_in("estimate.max_age_ms", self.estimate.max_age_ms, 1, 60_000)?;
        count_in("command.resume_after", u64::from(c.resume_after), 1, 1000)?;
        count_in("command.invalid_hold_ms", c.invalid_hold_ms, 0, 60_000)?;
        count_in("command.future_tolerance_ms", c.future_tolerance_ms, 0, c.deadline_ms)?;
        let s = &self.sensors;
        for (key, v) in [
            ("sensors.imu_max_age_ms", s.imu_max_age_ms),
            ("sensors.lidar_max_age_ms", s.lidar_max_age_ms),
            ("sensors.radar_max_age_ms", s.radar_max_age_ms),
        ] {
            count_in(key, v, 0, 60_000)?;
        }
        Ok(())
    }
}

/// A change of mode, for logs and counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// Left `run` (or changed between stop modes) because of `reason`.
    Stopped { mode: SafetyMode, reason: StopReason, ran_for_ns: u64 },
    /// Back to `run` after `stopped_for_ns`.
    Resumed { was: StopReason, stopped_for_ns: u64 },
}

/// The watchdog's decision logic, free of I/O and clocks: every call gets `now_ns`.
#[derive(Debug)]
pub struct Watchdog {
    cfg: WatchdogConfig,
    mode: SafetyMode,
    reason: StopReason,
    since_ns: u64,
    /// Consecutive fresh, valid, solved commands since the last disturbance.
    fresh: u32,
    /// When the last invalid command came.
    last_invalid_ns: Option<u64>,
    stops: u32,
    /// The last disturbance that needs `resume_after` good commands to clear.
    latched: Option<StopReason>,
    command: Option<(u64, u64, SolverStatus)>, // stamp, valid_until, status
    estimate: Option<(u64, u32)>,              // stamp, stale flags
    sensors: [Option<u64>; 3],                 // imu, lidar, radar stamps
    /// Health counters: stops, resumes, deadline misses, invalid commands.
    pub counters: [u64; 4],
}

impl Watchdog {
    pub fn new(cfg: WatchdogConfig, now_ns: u64) -> Self {
        Self {
            cfg,
            mode: SafetyMode::Stopped,
            reason: StopReason::Startup,
            since_ns: now_ns,
            fresh: 0,
            last_invalid_ns: None,
            stops: 0,
            latched: Some(StopReason::Startup),
            command: None,
            estimate: None,
            sensors: [None; 3],
            counters: [0; 4],
        }
    }

    pub fn config(&self) -> &WatchdogConfig {
        &self.cfg
    }

    pub fn mode(&self) -> SafetyMode {
        self.mode
    }

    pub fn reason(&self) -> StopReason {
        self.reason
    }

    fn disturb(&mut self, reason: StopReason) {
        self.fresh = 0;
        self.latched = Some(reason);
    }

    /// A command that passed message validation. Checks limits and freshness itself.
    pub fn on_command(&mut self, cmd: &ControlCommand, now_ns: u64) {
        let c = &self.cfg.command;
        let tolerance = c.future_tolerance_ms * MS;
        let status = SolverStatus::from_u32(cmd.status).unwrap_or(SolverStatus::Failed);
        let within_limits =
            cmd.v_mps.abs() <= c.v_max_mps * (1.0 + 1e-9) && cmd.omega_radps.abs() <= c.omega_max_radps * (1.0 + 1e-9);
        let from_future = cmd.header.stamp_ns > now_ns + tolerance;
        if !within_limits || from_future {
            self.on_command_rejected(now_ns);
            return;
        }
        self.command = Some((cmd.header.stamp_ns, cmd.valid_until_ns, status));
        let tol = c.jitter_tolerance_ms * MS;
        let fresh =
            cmd.valid_until_ns + tol > now_ns && now_ns.saturating_sub(cmd.header.stamp_ns) <= c.late_limit_ns();
        match status {
            _ if !fresh => self.disturb(StopReason::CommandExpired),
            SolverStatus::Solved | SolverStatus::Acceptable | SolverStatus::GoalReached => {
                self.fresh = self.fresh.saturating_add(1)
            }
            SolverStatus::Halted => self.disturb(StopReason::NoFeasiblePath),
            SolverStatus::Failed | SolverStatus::NoInput => self.disturb(StopReason::SolverFailed),
        }
    }

    /// A command that failed message validation (NaN, unknown code, falling sequence, …).
    pub fn on_command_rejected(&mut self, now_ns: u64) {
        self.counters[3] += 1;
        self.last_invalid_ns = Some(now_ns);
        self.disturb(StopReason::CommandInvalid);
    }

    /// The WaitSet deadline on the command listener passed.
    pub fn on_deadline_missed(&mut self) {
        self.counters[2] += 1;
        self.disturb(StopReason::CommandDeadline);
    }

    /// A watched process died.
    pub fn on_process_died(&mut self) {
        self.disturb(StopReason::ProcessDied);
    }

    pub fn on_estimate(&mut self, state: &StateEstimate) {
        self.estimate = Some((state.header.stamp_ns, state.stale));
    }

    /// A sensor message's stamp (`which` is Imu, Lidar or Radar).
    pub fn on_sensor(&mut self, which: WatchedInput, stamp_ns: u64) {
        if let Some(i) = sensor_index(which) {
            self.sensors[i] = Some(stamp_ns);
        }
    }

    /// What stops the robot right now, ignoring latched disturbances.
    fn active_cause(&self, now_ns: u64) -> Option<StopReason> {
        let c = &self.cfg.command;
        match self.command {
            None => return Some(StopReason::Startup),
            Some((stamp, valid_until, status)) => {
                if now_ns.saturating_sub(stamp) > c.late_limit_ns() {
                    return Some(StopReason::CommandDeadline);
                }
                if now_ns >= valid_until + c.jitter_tolerance_ms * MS {
                    return Some(StopReason::CommandExpired);
                }
                match status {
                    SolverStatus::Halted => return Some(StopReason::NoFeasiblePath),
                    SolverStatus::Failed | SolverStatus::NoInput => return Some(StopReason::SolverFailed),
                    _ => {}
                }
            }
        }
        match self.estimate {
            None => return Some(StopReason::EstimateStale),
            Some((stamp, flags)) => {
                if now_ns.saturating_sub(stamp) > self.cfg.estimate.max_age_ms * MS || flags & stale::ESTIMATE != 0 {
                    return Some(StopReason::EstimateStale);
                }
                let flagged = flags & (stale::IMU | stale::LIDAR | stale::RADAR);
                for (i, max_ms) in self.sensor_limits().into_iter().enumerate() {
                    if max_ms == 0 {
                        continue;
                    }
                    let bit = [stale::IMU, stale::LIDAR, stale::RADAR][i];
                    let too_old = self.sensors[i].is_none_or(|s| now_ns.saturating_sub(s) > max_ms * MS);
                    if too_old || flagged & bit != 0 {
                        return Some(StopReason::SensorStale);
                    }
                }
            }
        }
        None
    }

    fn sensor_limits(&self) -> [u64; 3] {
        let s = &self.cfg.sensors;
        [s.imu_max_age_ms, s.lidar_max_age_ms, s.radar_max_age_ms]
    }

    /// Re-decides after any input; returns the change of mode, if any.
    pub fn evaluate(&mut self, now_ns: u64) -> Option<Transition> {
        let active = self.active_cause(now_ns);
        if self.mode == SafetyMode::Run {
            // A fresh disturbance (deadline, invalid command, death) names the stop better
            // than the condition it caused.
            let reason = self.latched.or(active)?;
            return Some(self.enter_stop(reason, now_ns));
        }
        // Stopped or halted: resume only with no active cause and enough good commands.
        let held =
            self.last_invalid_ns.is_some_and(|t| now_ns.saturating_sub(t) < self.cfg.command.invalid_hold_ms * MS);
        if active.is_none() && self.fresh >= self.cfg.command.resume_after && !held {
            let was = self.reason;
            let stopped_for_ns = now_ns.saturating_sub(self.since_ns);
            self.mode = SafetyMode::Run;
            self.reason = StopReason::None;
            self.since_ns = now_ns;
            self.latched = None;
            self.counters[1] += 1;
            return Some(Transition::Resumed { was, stopped_for_ns });
        }
        let reason = active.or(self.latched).unwrap_or(self.reason);
        let mode = if reason == StopReason::NoFeasiblePath { SafetyMode::Halted } else { SafetyMode::Stopped };
        if mode != self.mode {
            return Some(self.enter_stop(reason, now_ns));
        }
        self.reason = reason;
        None
    }

    fn enter_stop(&mut self, reason: StopReason, now_ns: u64) -> Transition {
        let ran_for_ns = if self.mode == SafetyMode::Run { now_ns.saturating_sub(self.since_ns) } else { 0 };
        if self.mode == SafetyMode::Run {
            self.stops += 1;
            self.counters[0] += 1;
        }
        self.mode = if reason == StopReason::NoFeasiblePath { SafetyMode::Halted } else { SafetyMode::Stopped };
        self.reason = reason;
        self.since_ns = now_ns;
        self.fresh = 0;
        if self.latched.is_none() {
            self.latched = Some(reason);
        }
        Transition::Stopped { mode: self.mode, reason, ran_for_ns }
    }

    /// The verdict to publish (header filled in by the publisher).
    pub fn safety_state(&self, now_ns: u64) -> SafetyState {
        let mut ages = [u64::MAX; WATCHED_INPUTS];
        let age = |stamp: Option<u64>| stamp.map_or(u64::MAX, |s| now_ns.saturating_sub(s));
        ages[slot(WatchedInput::Command)] = age(self.command.map(|c| c.0));
        ages[slot(WatchedInput::Estimate)] = age(self.estimate.map(|e| e.0));
        for (w, stamp) in [WatchedInput::Imu, WatchedInput::Lidar, WatchedInput::Radar].into_iter().zip(self.sensors) {
            ages[slot(w)] = age(stamp);
        }
        SafetyState {
            mode: self.mode.code(),
            reason: self.reason.code(),
            since_ns: self.since_ns,
            stops_total: self.stops,
            fresh_commands: self.fresh,
            input_age_ns: ages,
            ..SafetyState::default()
        }
    }
}

fn slot(w: WatchedInput) -> usize {
    (w.code() - 1) as usize
}

fn sensor_index(w: WatchedInput) -> Option<usize> {
    match w {
        WatchedInput::Imu => Some(0),
        WatchedInput::Lidar => Some(1),
        WatchedInput::Radar => Some(2),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Header;

    const T0: u64 = 1_000_000_000;

    fn cmd(stamp: u64, status: SolverStatus, v: f64) -> ControlCommand {
        ControlCommand {
            header: Header { seq: 1, stamp_ns: stamp, source_stamp_ns: stamp, ..Default::default() },
            v_mps: v,
            valid_until_ns: stamp + 100 * MS,
            status: status.code(),
            ..Default::default()
        }
    }

    fn state(stamp: u64, stale_flags: u32) -> StateEstimate {
        StateEstimate {
            header: Header { stamp_ns: stamp, ..Default::default() },
            stale: stale_flags,
            ..Default::default()
        }
    }

    /// A watchdog fed healthy inputs at 10 Hz up to `until`, returning the time reached.
    fn feed(w: &mut Watchdog, from: u64, until: u64) -> u64 {
        let mut t = from;
        while t < until {
            w.on_command(&cmd(t, SolverStatus::Solved, 0.1), t);
            w.on_estimate(&state(t, 0));
            for s in [WatchedInput::Imu, WatchedInput::Lidar, WatchedInput::Radar] {
                w.on_sensor(s, t);
            }
            w.evaluate(t);
            t += 100 * MS;
        }
        t
    }

    #[test]
    fn starts_stopped_and_runs_after_n_fresh_commands() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        assert_eq!(w.mode(), SafetyMode::Stopped);
        assert_eq!(w.reason(), StopReason::Startup);
        let t = feed(&mut w, T0, T0 + 200 * MS); // two commands: not yet
        assert_eq!(w.mode(), SafetyMode::Stopped);
        feed(&mut w, t, t + 100 * MS); // the third
        assert_eq!(w.mode(), SafetyMode::Run);
        assert_eq!(w.counters[1], 1);
    }

    #[test]
    fn missed_deadline_stops_and_needs_fresh_commands_again() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        assert_eq!(w.mode(), SafetyMode::Run);
        w.on_deadline_missed();
        let tr = w.evaluate(t);
        assert!(matches!(tr, Some(Transition::Stopped { reason: StopReason::CommandDeadline, .. })), "{tr:?}");
        assert_eq!(w.counters[0], 1);
        let t = feed(&mut w, t, t + 200 * MS);
        assert_eq!(w.mode(), SafetyMode::Stopped, "two good commands are not enough");
        feed(&mut w, t, t + 100 * MS);
        assert_eq!(w.mode(), SafetyMode::Run);
    }

    #[test]
    fn silence_alone_stops_through_the_age_check() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        // The last command was at t - 100 ms, valid until t: a few ms late is scheduling
        // jitter (the base holds zero meanwhile), more than the tolerance a stop.
        assert_eq!(w.evaluate(t - 100 * MS + 99 * MS), None);
        let inputs_at = |w: &mut Watchdog, t: u64| {
            w.on_estimate(&state(t, 0));
            for s in [WatchedInput::Imu, WatchedInput::Lidar, WatchedInput::Radar] {
                w.on_sensor(s, t);
            }
        };
        inputs_at(&mut w, t + 9 * MS);
        assert_eq!(w.evaluate(t + 9 * MS), None, "9 ms late is within the jitter tolerance");
        inputs_at(&mut w, t + 11 * MS);
        let tr = w.evaluate(t + 11 * MS);
        assert!(matches!(tr, Some(Transition::Stopped { reason: StopReason::CommandDeadline, .. })), "{tr:?}");
        // A command 105 ms after the one before it keeps the robot running.
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        let late = t - 100 * MS + 105 * MS;
        inputs_at(&mut w, late);
        w.on_command(&cmd(late, SolverStatus::Solved, 0.1), late + MS);
        assert_eq!(w.evaluate(late + MS), None, "a 105 ms gap is not a stop");
        assert_eq!(w.mode(), SafetyMode::Run);
    }

    #[test]
    fn out_of_limit_and_future_commands_stop() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_command(&cmd(t, SolverStatus::Solved, 0.5), t);
        assert!(matches!(w.evaluate(t), Some(Transition::Stopped { reason: StopReason::CommandInvalid, .. })));
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_command(&cmd(t + 50 * MS, SolverStatus::Solved, 0.1), t);
        assert!(matches!(w.evaluate(t), Some(Transition::Stopped { reason: StopReason::CommandInvalid, .. })));
        assert_eq!(w.counters[3], 1);
    }

    #[test]
    fn rejected_command_stops() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_command_rejected(t);
        assert!(matches!(w.evaluate(t), Some(Transition::Stopped { reason: StopReason::CommandInvalid, .. })));
    }

    /// A rogue publisher that falls quiet for a few periods does not let motion resume on
    /// the NMPC's good commands in between: only a second without invalid ones does.
    #[test]
    fn an_invalid_command_holds_the_stop_for_a_while() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        assert_eq!(w.mode(), SafetyMode::Run);
        w.on_command(&cmd(t, SolverStatus::Solved, 0.5), t);
        assert!(matches!(w.evaluate(t), Some(Transition::Stopped { reason: StopReason::CommandInvalid, .. })));
        // Five good commands, 500 ms: still held.
        let t = feed(&mut w, t + 100 * MS, t + 600 * MS);
        assert_eq!(w.mode(), SafetyMode::Stopped);
        // Past the hold (1 s after the invalid one), the next good command resumes.
        let t = feed(&mut w, t, t + 600 * MS);
        assert_eq!(w.mode(), SafetyMode::Run, "at {} ms", (t - T0) / MS);
    }

    #[test]
    fn stale_estimate_and_silent_sensor_stop() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_estimate(&state(t - 100 * MS, stale::ESTIMATE));
        assert!(matches!(
            w.evaluate(t - 100 * MS),
            Some(Transition::Stopped { reason: StopReason::EstimateStale, .. })
        ));

        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        // Keep commands and estimate fresh, let the IMU fall silent.
        let last_imu = t - 100 * MS;
        let mut now = t;
        while now <= last_imu + 150 * MS {
            w.on_command(&cmd(now, SolverStatus::Solved, 0.1), now);
            w.on_estimate(&state(now, 0));
            w.on_sensor(WatchedInput::Lidar, now);
            w.on_sensor(WatchedInput::Radar, now);
            w.evaluate(now);
            now += 10 * MS;
        }
        assert_eq!(w.mode(), SafetyMode::Stopped);
        assert_eq!(w.reason(), StopReason::SensorStale);
        let s = w.safety_state(now);
        assert!(s.input_age_ns[slot(WatchedInput::Imu)] > 100 * MS);
    }

    #[test]
    fn halted_solver_halts_and_resumes_when_a_path_reappears() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let mut t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_command(&cmd(t, SolverStatus::Halted, 0.0), t);
        assert!(matches!(w.evaluate(t), Some(Transition::Stopped { mode: SafetyMode::Halted, .. })));
        assert_eq!(w.safety_state(t).mode, SafetyMode::Halted.code());
        t += 100 * MS;
        feed(&mut w, t, t + 300 * MS);
        assert_eq!(w.mode(), SafetyMode::Run);
    }

    #[test]
    fn a_dead_process_stops_at_once() {
        let mut w = Watchdog::new(WatchdogConfig::default(), T0);
        let t = feed(&mut w, T0, T0 + MS * 1000);
        w.on_process_died();
        let tr = w.evaluate(t - 95 * MS);
        assert!(matches!(tr, Some(Transition::Stopped { reason: StopReason::ProcessDied, .. })), "{tr:?}");
    }

    #[test]
    fn config_errors_name_the_key() {
        let bad = |text: &str| {
            safenav_runtime::config::parse::<WatchdogConfig>(text, std::path::Path::new("w.toml"))
                .unwrap_err()
                .to_string()
        };
        assert!(bad("[command]\ndeadline_ms = 0\n").contains("command.deadline_ms"));
        assert!(bad("[processes]\nwatch = []\n").contains("processes.watch"));
        assert!(bad("[processes]\nwatch = [\"nmpc\", \"planner\"]\n").contains("processes.watch[1]"));
        assert!(bad("[command]\nv_max_mps = -1.0\n").contains("command.v_max_mps"));
        assert!(bad("[command]\nresume_after = 0\n").contains("command.resume_after"));
        assert!(bad("[command]\ndeadlin_ms = 100\n").contains("deadlin_ms"));
        assert!(bad("publish_period_ms = 500\n").contains("publish_period_ms"));
    }
}

#[cfg(test)]
mod shipped_config {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/watchdog.toml");
        let cfg: super::WatchdogConfig = safenav_runtime::config::load(Some(&path)).unwrap();
        assert_eq!(cfg, super::WatchdogConfig::default());
    }
}
