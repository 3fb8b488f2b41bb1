//! # safenav base: the motion gate
//!
//! Motion leaves the software here and nowhere else. On every input and every
//! `output_period_ms`, the base decides what the wheels get ([`gate`]):
//!
//! | condition (checked in this order) | applied | `GateReason` |
//! | --- | --- | --- |
//! | no `SafetyState` within `watchdog_timeout_ms` (dead or hung watchdog) | zero | `WatchdogSilent` |
//! | the watchdog's mode is not `run` | zero | `WatchdogStop` |
//! | no valid command yet, or the last one was rejected | zero | `NoCommand` / `CommandInvalid` |
//! | the command's `valid_until_ns` has passed | zero | `CommandStale` |
//! | the command exceeds `v_max_mps` / `omega_max_radps` | zero | `CommandInvalid` |
//! | otherwise | the command | `Applied` |
//!
//! A stop is immediate: zero goes out the moment the decision changes. The command's
//! expiry is a one-shot timer, so a stale non-zero command is never applied, not even for
//! one output period. Whatever was applied is published on `safenav/base/applied` with
//! stamps (`trigger_stamp_ns` = the command's stamp when applied), so stop latency can be
//! measured from outside.
//!
//! ## Backends
//! [`MotorBackend`]: `simulator` (the simulator's wheel model consumes the `applied`
//! topic, so there is nothing more to send) now; a serial motor controller later.
//!
//! ## Health counters
//! `counters = [commands applied, forced zeros (decisions to stop), watchdog-silent events,
//! stale commands]`.
//!
//! ## Config (TOML, every key optional)
//! ```toml
//! backend = "simulator"
//! wheel_base_m = 0.30
//! wheel_radius_m = 0.05
//! v_max_mps = 0.15
//! omega_max_radps = 0.8
//! watchdog_timeout_ms = 60
//! output_period_ms = 20
//! ```
//!
//! ## Exit codes
//! 0 on SIGTERM/SIGINT (after applying zero), 69 when iceoryx2 or the backend is
//! unavailable, 78 on a bad config.

use ipc_types::{AppliedMotion, ControlCommand, GateReason, SafetyMode, SafetyState};
use safenav_runtime::config::{Config, Invalid, in_range};
use serde::Deserialize;

const MS: u64 = 1_000_000;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Simulator,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaseConfig {
    pub backend: BackendKind,
    pub wheel_base_m: f64,
    pub wheel_radius_m: f64,
    pub v_max_mps: f64,
    pub omega_max_radps: f64,
    pub watchdog_timeout_ms: u64,
    pub output_period_ms: u64,
}

impl Default for BaseConfig {
    fn default() -> Self {
        Self {
            backend: BackendKind::Simulator,
            wheel_base_m: 0.30,
            wheel_radius_m: 0.05,
            v_max_mps: 0.15,
            omega_max_radps: 0.8,
            watchdog_timeout_ms: 60,
            output_period_ms: 20,
        }
    }
}

impl Config for BaseConfig {
    fn validate(&self) -> Result<(), Invalid> {
        // A small robot's geometry: 1e-300 made wheel speeds of 1e300 rad/s, 1e300 made 0.
        in_range("wheel_base_m", self.wheel_base_m, 0.05, 2.0)?;
        in_range("wheel_radius_m", self.wheel_radius_m, 0.01, 0.5)?;
        safenav_runtime::config::motion_limits("", self.v_max_mps, self.omega_max_radps)?;
        if self.watchdog_timeout_ms == 0 || self.watchdog_timeout_ms > 1000 {
            return Err(Invalid::new(
                "watchdog_timeout_ms",
                format!("must be 1..=1000 ms, got {}", self.watchdog_timeout_ms),
            ));
        }
        if self.output_period_ms == 0 || self.output_period_ms > 100 {
            return Err(Invalid::new("output_period_ms", format!("must be 1..=100 ms, got {}", self.output_period_ms)));
        }
        Ok(())
    }
}

/// What to send to the wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub v_mps: f64,
    pub omega_radps: f64,
    pub gate: GateReason,
    /// `seq` and `stamp_ns` of the command applied (0 when zero is forced).
    pub command_seq: u64,
    pub command_stamp_ns: u64,
}

impl Motion {
    pub const fn zero(gate: GateReason) -> Self {
        Self { v_mps: 0.0, omega_radps: 0.0, gate, command_seq: 0, command_stamp_ns: 0 }
    }

    pub fn is_zero(&self) -> bool {
        self.v_mps == 0.0 && self.omega_radps == 0.0
    }
}

/// The latest inputs the gate decides on.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs {
    /// The last validated command (`None` after a rejected one).
    pub command: Option<ControlCommand>,
    /// A command was rejected since the last valid one.
    pub command_rejected: bool,
    /// The last verdict and when it arrived (receive time: a hung watchdog's last message
    /// must not look fresh because it was stamped recently before hanging).
    pub safety: Option<(SafetyState, u64)>,
}

/// The motion gate's decision (see the table in the crate docs).
pub fn gate(cfg: &BaseConfig, inputs: &Inputs, now_ns: u64) -> Motion {
    let Some((safety, received_ns)) = inputs.safety else {
        return Motion::zero(GateReason::WatchdogSilent);
    };
    if now_ns.saturating_sub(received_ns) > cfg.watchdog_timeout_ms * MS
        || now_ns.saturating_sub(safety.header.stamp_ns) > cfg.watchdog_timeout_ms * MS
    {
        return Motion::zero(GateReason::WatchdogSilent);
    }
    if SafetyMode::from_u32(safety.mode) != Some(SafetyMode::Run) {
        return Motion::zero(GateReason::WatchdogStop);
    }
    if inputs.command_rejected {
        return Motion::zero(GateReason::CommandInvalid);
    }
    let Some(cmd) = inputs.command else {
        return Motion::zero(GateReason::NoCommand);
    };
    if now_ns >= cmd.valid_until_ns {
        return Motion::zero(GateReason::CommandStale);
    }
    if !(cmd.v_mps.abs() <= cfg.v_max_mps * (1.0 + 1e-9) && cmd.omega_radps.abs() <= cfg.omega_max_radps * (1.0 + 1e-9))
    {
        return Motion::zero(GateReason::CommandInvalid);
    }
    Motion {
        v_mps: cmd.v_mps,
        omega_radps: cmd.omega_radps,
        gate: GateReason::Applied,
        command_seq: cmd.header.seq,
        command_stamp_ns: cmd.header.stamp_ns,
    }
}

/// What the base publishes for `m`: the motion, its wheel speeds and its gate; when `m`
/// applies `first_of` for the first time, that command's stamps (hop and sensor-to-wheel
/// latency are measured on those). Seq, stamp and producer are the publisher's.
pub fn applied_message(cfg: &BaseConfig, m: &Motion, first_of: Option<&ControlCommand>) -> AppliedMotion {
    let (left, right) = wheel_speeds(cfg, m.v_mps, m.omega_radps);
    let mut out = AppliedMotion {
        v_mps: m.v_mps,
        omega_radps: m.omega_radps,
        wheel_left_radps: left,
        wheel_right_radps: right,
        command_seq: m.command_seq,
        command_stamp_ns: m.command_stamp_ns,
        gate: m.gate.code(),
        ..AppliedMotion::default()
    };
    if let (GateReason::Applied, Some(c)) = (m.gate, first_of) {
        out.header.trigger_stamp_ns = c.header.stamp_ns;
        out.header.source_stamp_ns = c.header.source_stamp_ns;
    }
    out
}

/// Wheel angular speeds (left, right) in rad/s for a unicycle command: differential drive,
/// REP 103 (positive ω turns left, so the right wheel runs faster).
pub fn wheel_speeds(cfg: &BaseConfig, v_mps: f64, omega_radps: f64) -> (f64, f64) {
    let half = cfg.wheel_base_m / 2.0;
    ((v_mps - omega_radps * half) / cfg.wheel_radius_m, (v_mps + omega_radps * half) / cfg.wheel_radius_m)
}

#[derive(Debug, thiserror::Error)]
#[error("motor backend {backend}: {reason}")]
pub struct BackendError {
    pub backend: &'static str,
    pub reason: String,
}

/// Where wheel speeds go.
pub trait MotorBackend {
    fn name(&self) -> &'static str;
    /// Sets the wheel speeds (rad/s). Called on every decision and every output period.
    fn apply(&mut self, left_radps: f64, right_radps: f64) -> Result<(), BackendError>;
}

/// The window between the base reading the verdicts and stamping what it applied, plus the
/// verdict's hop: a verdict published inside it cannot have been seen. An RT base at the
/// top priority needs microseconds; 0.25 ms leaves room for a cache-cold wake-up.
pub const VERDICT_READ_WINDOW_NS: u64 = 250_000;

/// Motion applied after a verdict other than `run` was published (the gate's first rule,
/// checked from outside on the recorded `applied` and `safety` topics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotionAfterStop {
    /// Moving `applied` messages checked.
    pub moving: usize,
    /// Of those, stamped more than `window_ns` after a verdict other than `run` with no
    /// `run` verdict published in between.
    pub after_stop: usize,
    /// The worst of them: how long after that verdict (ms).
    pub max_lag_ms: Option<f64>,
    /// Moving after a stop as far as the record shows, but with verdicts missing from it
    /// there (a gap in their seq: a recorder or observer not scheduled for a whole buffer),
    /// so a run verdict may have come in between: the record cannot tell, and says so.
    pub unchecked: usize,
}

/// [`MotionAfterStop`] of `applied` against `verdicts` (both as recorded; sorted here by
/// stamp). An `applied` before the first verdict is the gate's `WatchdogSilent` case and is
/// counted as after a stop.
pub fn motion_after_stop(applied: &[AppliedMotion], verdicts: &[SafetyState], window_ns: u64) -> MotionAfterStop {
    let mut v: Vec<(u64, bool, u64)> =
        verdicts.iter().map(|s| (s.header.stamp_ns, s.mode == SafetyMode::Run.code(), s.header.seq)).collect();
    v.sort_unstable_by_key(|&(t, _, _)| t);
    let mut out = MotionAfterStop::default();
    for a in applied.iter().filter(|a| a.v_mps != 0.0 || a.omega_radps != 0.0) {
        out.moving += 1;
        // The newest verdict the base must have read before it stamped `a`, and those
        // published since: a run verdict among them may have been read already.
        let seen = v.partition_point(|&(t, _, _)| t.saturating_add(window_ns) <= a.header.stamp_ns);
        let upto = v.partition_point(|&(t, _, _)| t <= a.header.stamp_ns);
        let run = (seen > 0 && v[seen - 1].1) || v[seen..upto].iter().any(|&(_, run, _)| run);
        // Verdicts missing right after the judged one (or before the first recorded).
        let gap = match (seen.checked_sub(1).map(|k| v[k]), v.get(seen)) {
            (Some(judged), Some(next)) => next.2 != judged.2 + 1,
            (None, Some(first)) => first.2 > 1,
            _ => false,
        };
        if !run && gap {
            out.unchecked += 1;
        } else if !run {
            out.after_stop += 1;
            let since = if seen > 0 { v[seen - 1].0 } else { 0 };
            let lag = a.header.stamp_ns.saturating_sub(since) as f64 / 1e6;
            out.max_lag_ms = Some(out.max_lag_ms.map_or(lag, |m: f64| m.max(lag)));
        }
    }
    out
}

/// The simulator's wheel model subscribes to `safenav/base/applied`, which the base
/// publishes for every backend: nothing further to send.
#[derive(Debug, Default)]
pub struct SimulatorBackend;

impl MotorBackend for SimulatorBackend {
    fn name(&self) -> &'static str {
        "simulator"
    }
    fn apply(&mut self, _left: f64, _right: f64) -> Result<(), BackendError> {
        Ok(())
    }
}

pub fn backend(kind: BackendKind) -> Box<dyn MotorBackend> {
    match kind {
        BackendKind::Simulator => Box::new(SimulatorBackend),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{Header, SolverStatus};

    const NOW: u64 = 10_000 * MS;

    /// A verdict as recorded: its publisher's seq counts from 1.
    fn verdict(mode: SafetyMode, stamp: u64, seq: u64) -> SafetyState {
        let mut v = safety(mode, stamp).0;
        v.header.seq = seq;
        v
    }

    fn moving_at(stamp: u64) -> AppliedMotion {
        AppliedMotion { header: Header { stamp_ns: stamp, ..Default::default() }, v_mps: 0.1, ..Default::default() }
    }

    #[test]
    fn motion_after_a_stop_verdict_is_found_and_the_read_window_is_not() {
        let w = VERDICT_READ_WINDOW_NS;
        let verdicts = [verdict(SafetyMode::Run, NOW, 1), verdict(SafetyMode::Stopped, NOW + 20 * MS, 2)];
        // Moving under run, inside the read window of the stop, and 2 ms after the stop.
        let applied = [moving_at(NOW + 10 * MS), moving_at(NOW + 20 * MS + w / 2), moving_at(NOW + 22 * MS)];
        let m = motion_after_stop(&applied, &verdicts, w);
        assert_eq!((m.moving, m.after_stop), (3, 1));
        assert!((m.max_lag_ms.unwrap() - 2.0).abs() < 1e-9, "{m:?}");
        // A zero is never a violation, a run verdict after the stop allows motion again,
        // and motion before any verdict is after none.
        let zero =
            AppliedMotion { header: Header { stamp_ns: NOW + 30 * MS, ..Default::default() }, ..Default::default() };
        let again = [verdicts[0], verdicts[1], verdict(SafetyMode::Run, NOW + 40 * MS, 3)];
        let m = motion_after_stop(&[zero, moving_at(NOW + 41 * MS), moving_at(NOW - MS)], &again, w);
        assert_eq!((m.moving, m.after_stop), (2, 1));
        // Motion right after a run verdict that ended a stop is the base obeying it.
        let m = motion_after_stop(&[moving_at(NOW + 40 * MS + w / 10)], &again, w);
        assert_eq!(m.after_stop, 0, "{m:?}");
        // A verdict missing from the record after the stop (seq 2, then 4): the record
        // cannot tell whether a run came between; counted apart, never as obeyed.
        let gappy = [verdicts[0], verdicts[1], verdict(SafetyMode::Stopped, NOW + 60 * MS, 4)];
        let m = motion_after_stop(&[moving_at(NOW + 50 * MS), moving_at(NOW + 70 * MS)], &gappy, w);
        assert_eq!((m.after_stop, m.unchecked), (1, 1), "{m:?}");
        assert_eq!(motion_after_stop(&[], &again, w), MotionAfterStop::default());
    }

    fn safety(mode: SafetyMode, stamp: u64) -> (SafetyState, u64) {
        (
            SafetyState {
                header: Header { stamp_ns: stamp, ..Default::default() },
                mode: mode.code(),
                ..Default::default()
            },
            stamp,
        )
    }

    fn cmd(v: f64, valid_until: u64) -> ControlCommand {
        ControlCommand {
            header: Header { seq: 7, stamp_ns: NOW - 10 * MS, ..Default::default() },
            v_mps: v,
            omega_radps: 0.2,
            valid_until_ns: valid_until,
            status: SolverStatus::Solved.code(),
            ..Default::default()
        }
    }

    fn inputs(c: Option<ControlCommand>, s: Option<(SafetyState, u64)>) -> Inputs {
        Inputs { command: c, command_rejected: false, safety: s }
    }

    #[test]
    fn applies_a_valid_fresh_command_under_run() {
        let cfg = BaseConfig::default();
        let m = gate(&cfg, &inputs(Some(cmd(0.1, NOW + 90 * MS)), Some(safety(SafetyMode::Run, NOW - MS))), NOW);
        assert_eq!(
            m,
            Motion {
                v_mps: 0.1,
                omega_radps: 0.2,
                gate: GateReason::Applied,
                command_seq: 7,
                command_stamp_ns: NOW - 10 * MS
            }
        );
    }

    #[test]
    fn every_failure_gives_zero_with_its_reason() {
        let cfg = BaseConfig::default();
        let c = Some(cmd(0.1, NOW + 90 * MS));
        let run = Some(safety(SafetyMode::Run, NOW - MS));
        let cases = [
            (inputs(c, None), GateReason::WatchdogSilent),
            (inputs(c, Some(safety(SafetyMode::Run, NOW - 61 * MS))), GateReason::WatchdogSilent),
            (inputs(c, Some(safety(SafetyMode::Stopped, NOW - MS))), GateReason::WatchdogStop),
            (inputs(c, Some(safety(SafetyMode::Halted, NOW - MS))), GateReason::WatchdogStop),
            (inputs(None, run), GateReason::NoCommand),
            (inputs(Some(cmd(0.1, NOW)), run), GateReason::CommandStale),
            (inputs(Some(cmd(0.2, NOW + 90 * MS)), run), GateReason::CommandInvalid),
            (inputs(Some(cmd(f64::NAN, NOW + 90 * MS)), run), GateReason::CommandInvalid),
            (Inputs { command: c, command_rejected: true, safety: run }, GateReason::CommandInvalid),
        ];
        for (i, (inp, want)) in cases.iter().enumerate() {
            let m = gate(&cfg, inp, NOW);
            assert_eq!(m, Motion::zero(*want), "case {i}");
        }
    }

    #[test]
    fn a_recently_stamped_verdict_received_long_ago_is_silence() {
        let cfg = BaseConfig::default();
        let (s, _) = safety(SafetyMode::Run, NOW - MS);
        let m = gate(&cfg, &inputs(Some(cmd(0.1, NOW + 90 * MS)), Some((s, NOW - 100 * MS))), NOW);
        assert_eq!(m.gate, GateReason::WatchdogSilent);
    }

    #[test]
    fn differential_drive_kinematics() {
        let cfg = BaseConfig::default();
        let (l, r) = wheel_speeds(&cfg, 0.15, 0.0);
        assert!((l - 3.0).abs() < 1e-12 && (r - 3.0).abs() < 1e-12);
        let (l, r) = wheel_speeds(&cfg, 0.0, 1.0);
        assert!((l + 3.0).abs() < 1e-12 && (r - 3.0).abs() < 1e-12, "turning left spins the right wheel forward");
    }

    #[test]
    fn config_validation_names_keys() {
        let bad = |t: &str| {
            safenav_runtime::config::parse::<BaseConfig>(t, std::path::Path::new("b.toml")).unwrap_err().to_string()
        };
        assert!(bad("v_max_mps = 0.0").contains("`v_max_mps`"));
        assert!(bad("watchdog_timeout_ms = 0").contains("`watchdog_timeout_ms`"));
        assert!(bad("backend = \"serial\"").contains("backend"));
    }
}

#[cfg(test)]
mod shipped_config {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/base.toml");
        let cfg: super::BaseConfig = safenav_runtime::config::load(Some(&path)).unwrap();
        assert_eq!(cfg, super::BaseConfig::default());
    }
}
