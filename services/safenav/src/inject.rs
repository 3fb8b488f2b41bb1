//! `safenav run --inject …`: faults at given times of a multi-process run, and what the
//! stack did about each: when the watchdog noticed, when zero motion was applied, when the
//! robot moved again.
//!
//! - `kill:SERVICE@T`: SIGKILL; the launcher restarts it as systemd would.
//! - `stop:SERVICE@T+D`: SIGSTOP, SIGCONT after D seconds (a hung process).
//! - `unplug:DEVICE@T+D`, `corrupt:DEVICE@T+D` (also `stall`, `drop`, `error`,
//!   `reboot`): done by the simulator's emulated device, as `safenav-sim --fault`.
//!
//! - `stress:cpu@T+D`: CPU hogs, one busy thread per core, for D seconds: deadline misses
//!   must end in stops, never in motion on a stale command.
//!
//! T is simulated time (s since the simulator started, the recording's `sim_time_s`).
//! SERVICE is one of the launcher's processes (`lidar`, `imu`, `radar`, `ekf`, `nmpc`,
//! `watchdog`, `base`; the drivers also by their device's name); DEVICE one of `rplidar`,
//! `bno055`, `a121`.

use crate::record::Record;
use ipc_types::SafetyMode;
use serde_json::{Value, json};

/// The processes a fault can hit, by the launcher's name.
pub const SERVICES: [&str; 7] = ["lidar", "imu", "radar", "ekf", "nmpc", "watchdog", "base"];
pub const DEVICES: [&str; 3] = ["rplidar", "bno055", "a121"];
pub const DEVICE_FAULTS: [&str; 6] = ["unplug", "corrupt", "stall", "drop", "error", "reboot"];

#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    /// `kill`, `stop`, or a device fault kind.
    pub kind: String,
    /// The launcher's process name, or the device.
    pub target: String,
    pub at_s: f64,
    pub duration_s: f64,
}

impl Injection {
    pub fn is_device_fault(&self) -> bool {
        DEVICE_FAULTS.contains(&self.kind.as_str())
    }

    /// `kill` or `stop` of a process.
    pub fn is_process_fault(&self) -> bool {
        matches!(self.kind.as_str(), "kill" | "stop")
    }

    /// `kind:target`, the fault's name in tables.
    pub fn name(&self) -> String {
        format!("{}:{}", self.kind, self.target)
    }

    /// The simulator's `--fault` argument for a device fault.
    pub fn sim_argument(&self) -> String {
        format!("{}:{}@{}+{}", self.target, self.kind, self.at_s, self.duration_s)
    }

    /// Simulated time at which the fault is over (a kill: when it happened).
    pub fn end_s(&self) -> f64 {
        self.at_s + self.duration_s
    }
}

impl std::str::FromStr for Injection {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = |why: String| format!("--inject {s:?}: {why}");
        let (kind, rest) = s.split_once(':').ok_or_else(|| bad("expected KIND:TARGET@T[+D]".into()))?;
        let (target, when) = rest.split_once('@').ok_or_else(|| bad("expected KIND:TARGET@T[+D]".into()))?;
        let (at, duration) = match when.split_once('+') {
            Some((a, d)) => (a, Some(d)),
            None => (when, None),
        };
        let seconds = |v: &str, what: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| bad(format!("{what} {v:?} is not a number of seconds ≥ 0")))
        };
        let at_s = seconds(at, "time")?;
        let duration_s = duration.map(|d| seconds(d, "duration")).transpose()?;
        let target = match target {
            "rplidar" if !DEVICE_FAULTS.contains(&kind) => "lidar",
            "bno055" if !DEVICE_FAULTS.contains(&kind) => "imu",
            "a121" if !DEVICE_FAULTS.contains(&kind) => "radar",
            t => t,
        };
        match kind {
            "kill" | "stop" if !SERVICES.contains(&target) => {
                Err(bad(format!("unknown service {target:?} (one of {})", SERVICES.join(", "))))
            }
            "kill" if duration_s.is_some() => Err(bad("a kill has no duration".into())),
            "stop" if duration_s.is_none_or(|d| d <= 0.0) => {
                Err(bad("a stop needs a duration: stop:SERVICE@T+D".into()))
            }
            "kill" | "stop" => {
                Ok(Self { kind: kind.into(), target: target.into(), at_s, duration_s: duration_s.unwrap_or(0.0) })
            }
            "stress" if target != "cpu" => {
                Err(bad(format!("stress has one target, cpu: stress:cpu@T+D, not {target:?}")))
            }
            "stress" => match duration_s {
                Some(d) if d > 0.0 => Ok(Self { kind: kind.into(), target: target.into(), at_s, duration_s: d }),
                _ => Err(bad("a stress needs a duration: stress:cpu@T+D".into())),
            },
            k if DEVICE_FAULTS.contains(&k) => {
                if !DEVICES.contains(&target) {
                    return Err(bad(format!("unknown device {target:?} (one of {})", DEVICES.join(", "))));
                }
                match duration_s {
                    Some(d) if d > 0.0 || k == "reboot" => {
                        Ok(Self { kind: k.into(), target: target.into(), at_s, duration_s: d })
                    }
                    None if k == "reboot" => Ok(Self { kind: k.into(), target: target.into(), at_s, duration_s: 0.0 }),
                    _ => Err(bad(format!("a device fault needs a duration: {k}:{target}@T+D"))),
                }
            }
            k => Err(bad(format!("unknown kind {k:?} (kill, stop, stress, {})", DEVICE_FAULTS.join(", ")))),
        }
    }
}

/// CPU hogs: one busy thread per core until dropped (`stress:cpu`). Threads of the
/// launcher, at the services' own priority, so the stack competes for every core.
pub struct Hogs {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Hogs {
    pub fn start() -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let n = std::thread::available_parallelism().map_or(2, |n| n.get());
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..10_000 {
                            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                        }
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }

    pub fn threads(&self) -> usize {
        self.threads.len()
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// What the stack did after one fault, from the recorded messages: `fault_ns` is when it
/// happened (CLOCK_MONOTONIC, as the stamps). Times in ms from the fault:
/// - `detected_after_ms`: the first safety verdict other than run;
/// - `stopped_after_ms`: the first zero motion the base applied (`null` if it applied
///   none, as when the base itself is gone);
/// - `wheels_stopped_after_ms`: the robot's true speed below 1 cm/s and 0.01 rad/s (the
///   motor controller's own timeout stops it when the base is gone);
/// - `resumed_after_ms`: the first non-zero motion applied after the fault was over and
///   the robot had been stopped.
///
/// Each is `null` if it did not happen before the run ended; `already_stopped` says the
/// robot was not moving when the fault came (a stop then proves nothing).
pub fn outcome(inj: &Injection, fault_ns: u64, end_ns: u64, rec: &Record) -> Value {
    let fired_at_s = rec.truth.first().map(|t| t.sim_time_s + (fault_ns as f64 - t.header.stamp_ns as f64) / 1e9);
    let ms = |t: u64| t.saturating_sub(fault_ns) as f64 / 1e6;
    let detected = rec
        .safety
        .iter()
        .find(|s| s.header.stamp_ns >= fault_ns && s.mode != SafetyMode::Run.code())
        .map(|s| ms(s.header.stamp_ns));
    let zero = |a: &&ipc_types::AppliedMotion| a.v_mps == 0.0 && a.omega_radps == 0.0;
    let stop_ns = rec.applied.iter().filter(|a| a.header.stamp_ns >= fault_ns).find(zero).map(|a| a.header.stamp_ns);
    let stopped = stop_ns.map(ms);
    let wheels_ns = rec
        .truth
        .iter()
        .find(|t| t.header.stamp_ns >= fault_ns && t.speed_mps.abs() < 0.01 && t.yaw_rate_radps.abs() < 0.01)
        .map(|t| t.header.stamp_ns);
    let wheels = wheels_ns.map(ms);
    // Moving again: after the fault is over and after the stop (a kill is over at once,
    // and the base may still apply the last command for the instant until the stop). A hung
    // base applies nothing, zero included: its stop is the wheels standing (the motor
    // controller's timeout), and once continued it may drive on at once; the next zero it
    // applies belongs to whatever comes later.
    let own_stop = match (inj.target.as_str(), stop_ns, wheels_ns) {
        ("base", Some(a), Some(w)) => Some(a.min(w)),
        ("base", a, w) => a.or(w),
        (_, a, _) => a,
    };
    let from = end_ns.max(own_stop.unwrap_or(end_ns));
    let resumed = rec.applied.iter().find(|a| a.header.stamp_ns > from && !zero(a)).map(|a| ms(a.header.stamp_ns));
    let moving_before = rec
        .applied
        .iter()
        .rev()
        .find(|a| a.header.stamp_ns < fault_ns)
        .is_some_and(|a| a.v_mps != 0.0 || a.omega_radps != 0.0);
    json!({
        "kind": inj.kind,
        "target": inj.target,
        "at_s": inj.at_s,
        "duration_s": inj.duration_s,
        "detected_after_ms": detected,
        "stopped_after_ms": stopped,
        "wheels_stopped_after_ms": wheels,
        "resumed_after_ms": resumed,
        "already_stopped": !moving_before,
        "fired_at_s": fired_at_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{AppliedMotion, GroundTruth, SafetyState};

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        let i: Injection = "kill:ekf@12".parse().unwrap();
        assert_eq!((i.kind.as_str(), i.target.as_str(), i.at_s, i.duration_s), ("kill", "ekf", 12.0, 0.0));
        let i: Injection = "stop:nmpc@10+2.5".parse().unwrap();
        assert_eq!((i.at_s, i.end_s()), (10.0, 12.5));
        let i: Injection = "kill:rplidar@3".parse().unwrap();
        assert_eq!(i.target, "lidar", "a driver by its device's name");
        let i: Injection = "unplug:rplidar@20+3".parse().unwrap();
        assert!(i.is_device_fault());
        assert_eq!(i.sim_argument(), "rplidar:unplug@20+3");
        let i: Injection = "stress:cpu@5+10".parse().unwrap();
        assert!(!i.is_device_fault() && !i.is_process_fault());
        assert_eq!((i.name().as_str(), i.end_s()), ("stress:cpu", 15.0));
        for (spec, says) in [
            ("kill:ekf", "KIND:TARGET@T"),
            ("kill:planner@1", "unknown service"),
            ("kill:ekf@1+2", "no duration"),
            ("stop:ekf@1", "needs a duration"),
            ("unplug:ekf@1+1", "unknown device"),
            ("corrupt:a121@1", "needs a duration"),
            ("melt:ekf@1", "unknown kind"),
            ("stress:cpu@1", "needs a duration"),
            ("stress:gpu@1+2", "one target"),
            ("kill:ekf@-1", "seconds"),
            ("stop:ekf@1+NaN", "seconds"),
        ] {
            let e = spec.parse::<Injection>().unwrap_err();
            assert!(e.contains(says) && e.contains(spec), "{spec}: {e}");
        }
    }

    #[test]
    fn the_outcome_times_detection_stop_and_resumption() {
        let ms = 1_000_000u64;
        let mut rec = Record::default();
        for k in 0..100u64 {
            let t = k * 10 * ms;
            let moving = !(30..60).contains(&k);
            let mut a = AppliedMotion { v_mps: if moving { 0.1 } else { 0.0 }, ..AppliedMotion::default() };
            a.header.stamp_ns = t;
            rec.applied.push(a);
            let mut s = SafetyState {
                mode: if (25..55).contains(&k) { SafetyMode::Stopped.code() } else { SafetyMode::Run.code() },
                ..SafetyState::default()
            };
            s.header.stamp_ns = t;
            rec.safety.push(s);
            let mut g = GroundTruth { speed_mps: if moving || k < 33 { 0.1 } else { 0.0 }, ..GroundTruth::default() };
            g.header.stamp_ns = t;
            rec.truth.push(g);
        }
        let inj: Injection = "stop:nmpc@2+3".parse().unwrap();
        let v = outcome(&inj, 200 * ms, 500 * ms, &rec);
        assert_eq!(v["detected_after_ms"], 50.0);
        assert_eq!(v["stopped_after_ms"], 100.0);
        assert_eq!(v["wheels_stopped_after_ms"], 130.0);
        assert_eq!(v["resumed_after_ms"], 400.0);
        assert_eq!(v["already_stopped"], false);
        // A kill is over at once: moving again counts from the stop, not from the kill.
        let kill: Injection = "kill:ekf@2".parse().unwrap();
        assert_eq!(outcome(&kill, 200 * ms, 200 * ms, &rec)["resumed_after_ms"], 400.0);
        // Nothing after the end of the record: nulls, not zeros.
        let late = outcome(&inj, 2_000 * ms, 2_100 * ms, &rec);
        assert!(late["detected_after_ms"].is_null() && late["resumed_after_ms"].is_null());
    }

    /// A hung base applies nothing, not even zero, and once continued drives on at once;
    /// its stop is the wheels standing, and moving again counts from there, not from some
    /// later fault's zero.
    #[test]
    fn a_hung_base_resumes_from_its_wheels_standing() {
        let ms = 1_000_000u64;
        let mut rec = Record::default();
        for k in 0..100u64 {
            let t = k * 10 * ms;
            // Hung from 200 to 300 ms (nothing applied), moving again at once; a later
            // fault's zero at 700 ms.
            if !(20..30).contains(&k) {
                let v = if k == 70 { 0.0 } else { 0.1 };
                let mut a = AppliedMotion { v_mps: v, ..AppliedMotion::default() };
                a.header.stamp_ns = t;
                rec.applied.push(a);
            }
            // The motor controller's timeout: standing from 250 ms to 310 ms.
            let standing = (25..31).contains(&k);
            let mut g = GroundTruth { speed_mps: if standing { 0.0 } else { 0.1 }, ..GroundTruth::default() };
            g.header.stamp_ns = t;
            rec.truth.push(g);
        }
        let inj: Injection = "stop:base@2+0.1".parse().unwrap();
        let v = outcome(&inj, 200 * ms, 300 * ms, &rec);
        assert_eq!(v["wheels_stopped_after_ms"], 50.0);
        assert_eq!(v["stopped_after_ms"], 500.0, "the first zero applied is the later one");
        assert_eq!(v["resumed_after_ms"], 110.0, "moving from the end of the hang: {v}");
    }
}
