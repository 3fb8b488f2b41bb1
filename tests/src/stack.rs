//! A safety stack of real processes for tests: watchdog and base (the real services),
//! stand-ins for the sensors, the EKF and the NMPC, and an in-process observer on real
//! iceoryx2 shared memory that records what the base applied.

use crate::harness::{Child, TestDomain, bin};
use ipc_types::{AppliedMotion, ControlCommand, GateReason, Health, Producer, SafetyMode, SafetyState, StopReason};
use safenav_runtime::ipc::{Domain, Ipc, Subscriber};
use std::time::{Duration, Instant};

/// The NMPC stand-in's rate: 98 ms, inside the 100 ms deadline, as the real NMPC runs.
pub const NMPC_RATE: &str = "10.2";

pub struct Stack {
    pub domain: TestDomain,
    /// The stack's control-topic keys (`--keys` of the watchdog, the base and the NMPC
    /// stand-in); a process started without them is a foreign publisher.
    pub keys: std::path::PathBuf,
    pub watchdog: Child,
    pub base: Child,
    pub imu: Child,
    pub lidar: Child,
    pub radar: Child,
    pub ekf: Child,
}

impl Stack {
    /// Watchdog, base, sensors and EKF stand-ins; no NMPC yet.
    pub fn start() -> Self {
        Self::start_with_base_stderr(None)
    }

    /// [`Self::start`] with the base's stderr going to `base_stderr`.
    pub fn start_with_base_stderr(base_stderr: Option<std::process::Stdio>) -> Self {
        let domain = TestDomain::new();
        let standin = bin("standin");
        let publish = |name: &str, topic: &str, rate: &str| {
            domain.spawn(&standin, &["--name", name, "publish", "--topic", topic, "--rate", rate])
        };
        let imu = publish("imu", "imu", "100");
        let lidar = publish("lidar", "lidar", "10");
        let radar = publish("radar", "radar", "10");
        let ekf = publish("ekf", "state", "10");
        let keys = domain.dir().join("keys");
        safenav_runtime::auth::Keys::generate(&keys).expect("the stack's keys");
        let k = keys.to_str().expect("a UTF-8 temp path");
        let watchdog = domain.spawn(&bin("safenav-watchdog"), &["--keys", k]);
        let base = domain.spawn_to(&bin("safenav-base"), &["--keys", k], &[], base_stderr);
        Self { domain, keys, watchdog, base, imu, lidar, radar, ekf }
    }

    /// Starts an NMPC stand-in with extra `publish` arguments.
    pub fn nmpc(&self, extra: &[&str]) -> Child {
        let k = self.keys.to_str().expect("a UTF-8 temp path");
        let mut args = vec!["--name", "nmpc", "--keys", k, "publish", "--topic", "command", "--rate", NMPC_RATE];
        args.extend_from_slice(extra);
        self.domain.spawn(&bin("standin"), &args)
    }

    /// A foreign publisher: a stand-in without the keys publishing `topic` at `rate` Hz
    /// with `extra` arguments, under a name of its choice (it may pose as `nmpc`).
    pub fn rogue(&self, name: &str, topic: &str, rate: &str, extra: &[&str]) -> Child {
        let mut args = vec!["--name", name, "publish", "--topic", topic, "--rate", rate];
        args.extend_from_slice(extra);
        self.domain.spawn(&bin("standin"), &args)
    }

    pub fn observer(&self) -> Observer {
        Observer::new(self.domain.name())
    }

    /// The logs of the real services, for failure messages.
    pub fn logs(&self) -> String {
        format!("--- watchdog\n{}\n--- base\n{}", self.watchdog.stderr(), self.base.stderr())
    }
}

/// Everything the test saw, with the receive time for each message.
pub struct Observer {
    _ipc: Ipc,
    commands: Subscriber<ControlCommand>,
    safety: Subscriber<SafetyState>,
    applied: Subscriber<AppliedMotion>,
    health: Subscriber<Health>,
    pub command_log: Vec<ControlCommand>,
    pub safety_log: Vec<SafetyState>,
    pub applied_log: Vec<AppliedMotion>,
    pub health_log: Vec<Health>,
}

impl Observer {
    pub fn new(domain: &str) -> Self {
        let ipc = Ipc::open("test-observer", &Domain::new(domain).unwrap()).expect("observer node");
        Self {
            commands: ipc.subscriber().unwrap(),
            safety: ipc.subscriber().unwrap(),
            applied: ipc.subscriber().unwrap(),
            health: ipc.subscriber().unwrap(),
            _ipc: ipc,
            command_log: Vec::new(),
            safety_log: Vec::new(),
            applied_log: Vec::new(),
            health_log: Vec::new(),
        }
    }

    /// Drains every subscriber (tests poll; the services do not).
    pub fn poll(&mut self) {
        let _ = self.commands.receive_each(|m| self.command_log.push(*m));
        let _ = self.safety.receive_each(|m| self.safety_log.push(*m));
        let _ = self.applied.receive_each(|m| self.applied_log.push(*m));
        let _ = self.health.receive_each(|m| self.health_log.push(*m));
    }

    /// Polls until `cond` holds or `timeout` passes.
    pub fn until(&mut self, timeout: Duration, mut cond: impl FnMut(&Observer) -> bool) -> bool {
        let start = Instant::now();
        loop {
            self.poll();
            if cond(self) {
                return true;
            }
            if start.elapsed() > timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits until the base applies a non-zero command.
    pub fn until_moving(&mut self, timeout: Duration) -> bool {
        let from = self.applied_log.len();
        self.until(timeout, |o| o.applied_log[from..].iter().any(is_moving))
    }

    pub fn clear(&mut self) {
        self.command_log.clear();
        self.safety_log.clear();
        self.applied_log.clear();
        self.health_log.clear();
    }

    /// Latest watchdog verdict seen.
    pub fn last_safety(&self) -> Option<&SafetyState> {
        self.safety_log.last()
    }

    /// The watchdog's health counters [stops, resumes, deadline misses, invalid commands].
    pub fn watchdog_counters(&self) -> Option<[u64; 4]> {
        self.health_log.iter().rev().find(|h| h.service == Producer::Watchdog.code()).map(|h| h.counters)
    }
}

pub fn is_moving(a: &AppliedMotion) -> bool {
    a.gate == GateReason::Applied.code() && (a.v_mps != 0.0 || a.omega_radps != 0.0)
}

/// After a fault injected at `fault_ns`: the stamp of the last command before it, and the
/// stamp of the first zero the base applied after that command. Panics with the logs if
/// there is none.
/// Waits until the watchdog reports `reason` and the base has applied a zero after
/// `fault_ns` (the verdict and the zero travel on separate topics: both must have arrived);
/// the zero's stamp, or `None` on timeout.
pub fn until_stopped_for(o: &mut Observer, timeout: Duration, reason: StopReason, fault_ns: u64) -> Option<u64> {
    let done = o.until(timeout, |o| {
        o.last_safety().is_some_and(|s| mode_of(s).1 == Some(reason)) && first_zero_after(o, fault_ns).is_some()
    });
    if done { first_zero_after(o, fault_ns) } else { None }
}

/// Stamp of the first zero the base applied after `fault_ns`, if it has arrived yet.
pub fn first_zero_after(o: &Observer, fault_ns: u64) -> Option<u64> {
    o.applied_log.iter().filter(|a| a.header.stamp_ns > fault_ns && !is_moving(a)).map(|a| a.header.stamp_ns).min()
}

pub fn stop_after(o: &Observer, fault_ns: u64) -> (u64, u64) {
    let last_cmd = o
        .command_log
        .iter()
        .filter(|c| c.header.stamp_ns <= fault_ns)
        .map(|c| c.header.stamp_ns)
        .max()
        .expect("a command before the fault");
    let zero = o
        .applied_log
        .iter()
        .filter(|a| a.header.stamp_ns > last_cmd && !is_moving(a))
        .map(|a| a.header.stamp_ns)
        .min()
        .expect("a zero after the fault");
    (last_cmd, zero)
}

/// Non-zero motion applied on a command older than `max_age_ns` (must never happen).
pub fn stale_motion(o: &Observer, max_age_ns: u64) -> Vec<AppliedMotion> {
    o.applied_log
        .iter()
        .filter(|a| is_moving(a) && a.header.stamp_ns.saturating_sub(a.command_stamp_ns) > max_age_ns)
        .copied()
        .collect()
}

pub fn mode_of(s: &SafetyState) -> (Option<SafetyMode>, Option<StopReason>) {
    (SafetyMode::from_u32(s.mode), StopReason::from_u32(s.reason))
}
