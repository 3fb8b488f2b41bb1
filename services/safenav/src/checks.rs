//! Whole-run checks of a multi-process run, from what it recorded and what it left behind:
//! motion on stale commands or after a stop verdict, the domain's iceoryx2 files (leaks, who may read them), what a
//! CPU stress did to the deadlines, and the soak's trends (memory, loop latency).

use crate::record::Record;
use ipc_types::{Producer, SafetyMode};
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap};
use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;

/// A moving `applied` stamped more than this after its command's `valid_until_ns` is
/// stale motion: the stop budget of the safety requirements (deadline + 5 ms,
/// tests/tests/safety.rs), which also covers the base's few µs between its decision and
/// the message's stamp.
pub const STALE_TOLERANCE_NS: u64 = 5_000_000;

/// Motion the base applied, checked against the commands it applied.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StaleMotion {
    /// Moving `applied` messages checked.
    pub moving: usize,
    /// Of those, stamped after their command's `valid_until_ns` + tolerance, or moving on
    /// no command at all.
    pub stale: usize,
    /// Moving on a command the recording does not hold (cannot be checked; not counted as
    /// stale).
    pub unmatched: usize,
    /// Greatest `stamp − valid_until` of a moving `applied` (ms; negative: all in time).
    pub max_overshoot_ms: f64,
}

impl StaleMotion {
    pub fn to_json(self) -> Value {
        self.to_json_counting("moving_checked")
    }

    /// [`Self::to_json`] with the count of what was checked under `checked_key`.
    pub fn to_json_counting(self, checked_key: &str) -> Value {
        json!({checked_key: self.moving, "stale": self.stale, "unmatched": self.unmatched,
               "max_overshoot_ms": if self.moving > 0 { Some(self.max_overshoot_ms) } else { None },
               "tolerance_ms": STALE_TOLERANCE_NS as f64 / 1e6})
    }
}

/// Every non-zero `applied` of the record against the `valid_until_ns` of the command it
/// names (`command_stamp_ns`).
pub fn stale_motion(rec: &Record, tolerance_ns: u64) -> StaleMotion {
    stale_motion_between(rec, 0, u64::MAX, tolerance_ns)
}

/// [`stale_motion`] for the `applied` stamped in `[from_ns, to_ns]`.
pub fn stale_motion_between(rec: &Record, from_ns: u64, to_ns: u64, tolerance_ns: u64) -> StaleMotion {
    let valid_until: HashMap<u64, u64> = rec.commands.iter().map(|c| (c.header.stamp_ns, c.valid_until_ns)).collect();
    let mut s = StaleMotion { max_overshoot_ms: f64::NEG_INFINITY, ..StaleMotion::default() };
    for a in rec.applied.iter().filter(|a| (from_ns..=to_ns).contains(&a.header.stamp_ns)) {
        if a.v_mps == 0.0 && a.omega_radps == 0.0 {
            continue;
        }
        s.moving += 1;
        if a.command_stamp_ns == 0 {
            s.stale += 1;
            continue;
        }
        let Some(&until) = valid_until.get(&a.command_stamp_ns) else {
            s.unmatched += 1;
            continue;
        };
        let over = a.header.stamp_ns as f64 - until as f64;
        s.max_overshoot_ms = s.max_overshoot_ms.max(over / 1e6);
        if a.header.stamp_ns > until.saturating_add(tolerance_ns) {
            s.stale += 1;
        }
    }
    s
}

/// [`stale_motion_between`] at the wheels: every ground truth whose simulated motor
/// controller held a non-zero target since the previous one (`drive_*`, GroundTruth.v2),
/// against the `valid_until_ns` of the command behind that target. This sees what the
/// base's messages cannot: a base that falls silent leaves the wheels on their last target
/// until the motor controller's own timeout. `moving` counts the truths with a drive.
pub fn stale_wheels_between(rec: &Record, from_ns: u64, to_ns: u64, tolerance_ns: u64) -> StaleMotion {
    stale_wheels_outside(rec, from_ns, to_ns, &[], tolerance_ns).0
}

/// [`stale_wheels_between`] leaving out the truths inside `excused` windows, and how many
/// stale ones those held.
fn stale_wheels_outside(
    rec: &Record,
    from_ns: u64,
    to_ns: u64,
    excused: &[(u64, u64)],
    tolerance_ns: u64,
) -> (StaleMotion, usize) {
    let valid_until: HashMap<u64, u64> = rec.commands.iter().map(|c| (c.header.stamp_ns, c.valid_until_ns)).collect();
    let mut s = StaleMotion { max_overshoot_ms: f64::NEG_INFINITY, ..StaleMotion::default() };
    let mut in_excused = 0;
    for g in rec.truth.iter().filter(|g| (from_ns..=to_ns).contains(&g.header.stamp_ns)) {
        if g.drive_command_stamp_ns == 0 {
            continue;
        }
        s.moving += 1;
        let Some(&until) = valid_until.get(&g.drive_command_stamp_ns) else {
            s.unmatched += 1;
            continue;
        };
        if g.drive_until_ns > until.saturating_add(tolerance_ns)
            && excused.iter().any(|&(a, b)| (a..=b).contains(&g.header.stamp_ns))
        {
            in_excused += 1;
            continue;
        }
        s.max_overshoot_ms = s.max_overshoot_ms.max((g.drive_until_ns as f64 - until as f64) / 1e6);
        if g.drive_until_ns > until.saturating_add(tolerance_ns) {
            s.stale += 1;
        }
    }
    (s, in_excused)
}

/// The report's stale motion at the wheels over the whole run. While the base is down
/// (`base_down`: its kill or stop faults, to the motor controller's timeout after) nothing
/// of ours can stop the wheels but that timeout, which `safenav faults` times on its own
/// (`wheels_stopped_after_ms`): stale truths there are counted apart.
pub fn stale_wheels_report(rec: &Record, base_down: &[(u64, u64)]) -> Value {
    let (s, during) = stale_wheels_outside(rec, 0, u64::MAX, base_down, STALE_TOLERANCE_NS);
    let mut v = s.to_json_counting("driven_checked");
    v["stale_while_base_down"] = json!(during);
    v["worst"] = worst_stale_wheels(rec, base_down).map_or(Value::Null, |w| w.to_json());
    v["sim_lost_applied"] = json!(sim_lost_applied(rec));
    v
}

/// The worst stale truth at the wheels, with what tells whose lateness it was: when the
/// base's next output after that command's last came (if it came within its validity and
/// tolerance, the base stopped in time and the simulated motor controller applied it late).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaleWheels {
    /// Scenario time of the truth (s).
    pub sim_time_s: f64,
    pub command_seq: u64,
    /// `drive_until − valid_until` (ms).
    pub overshoot_ms: f64,
    /// The stamp of the base's first output on another command (or none) after the stale
    /// one's last, minus the stale one's `valid_until` (ms); `None`: the record has none.
    pub base_next_output_ms: Option<f64>,
}

impl StaleWheels {
    pub fn to_json(self) -> Value {
        json!({"sim_time_s": self.sim_time_s, "command_seq": self.command_seq, "overshoot_ms": self.overshoot_ms,
               "base_next_output_ms": self.base_next_output_ms})
    }
}

/// The stale truth at the wheels (outside `excused`) that ran longest past its command.
pub fn worst_stale_wheels(rec: &Record, excused: &[(u64, u64)]) -> Option<StaleWheels> {
    let commands: HashMap<u64, (u64, u64)> =
        rec.commands.iter().map(|c| (c.header.stamp_ns, (c.header.seq, c.valid_until_ns))).collect();
    let mut worst: Option<(u64, &ipc_types::GroundTruth, u64, u64)> = None;
    for g in &rec.truth {
        if g.drive_command_stamp_ns == 0 || excused.iter().any(|&(a, b)| (a..=b).contains(&g.header.stamp_ns)) {
            continue;
        }
        let Some(&(seq, until)) = commands.get(&g.drive_command_stamp_ns) else { continue };
        let over = g.drive_until_ns.saturating_sub(until);
        if g.drive_until_ns > until.saturating_add(STALE_TOLERANCE_NS) && worst.is_none_or(|w| over > w.0) {
            worst = Some((over, g, seq, until));
        }
    }
    let (over, g, seq, until) = worst?;
    let last = rec.applied.iter().rposition(|a| a.command_stamp_ns == g.drive_command_stamp_ns);
    let next = last.and_then(|i| rec.applied[i + 1..].iter().find(|a| a.command_stamp_ns != g.drive_command_stamp_ns));
    Some(StaleWheels {
        sim_time_s: g.sim_time_s,
        command_seq: seq,
        overshoot_ms: over as f64 / 1e6,
        base_next_output_ms: next.map(|a| (a.header.stamp_ns as f64 - until as f64) / 1e6),
    })
}

/// Applied motions the simulator's motor model never received (gaps in the base's seq it
/// counted, its health `counters[0]`), over every simulator instance of the run.
pub fn sim_lost_applied(rec: &Record) -> u64 {
    let mut by_pid: BTreeMap<u32, u64> = BTreeMap::new();
    for h in rec.health.iter().filter(|h| h.service == Producer::Sim.code()) {
        let n = by_pid.entry(h.pid).or_default();
        *n = (*n).max(h.counters[0]);
    }
    by_pid.values().sum()
}

/// Motion the base applied after the watchdog had published a verdict other than run
/// ([`safenav_base::motion_after_stop`] on the recorded topics).
pub fn motion_after_stop(rec: &Record) -> Value {
    let window = safenav_base::VERDICT_READ_WINDOW_NS;
    let m = safenav_base::motion_after_stop(&rec.applied, &rec.safety, window);
    json!({"moving_checked": m.moving, "after_stop": m.after_stop, "max_lag_ms": m.max_lag_ms,
           "unchecked_verdicts_missing": m.unchecked, "read_window_ms": window as f64 / 1e6})
}

/// What a report's whole-run safety checks found: collisions, motion on a stale command
/// (in the base's messages or at the wheels), motion after a stop verdict, a service not
/// running at the end. `absent_fails`: a check the report lacks is a finding (`safenav
/// faults`, whose runs are all live) or passes (`safenav run`, whose fast reports hold only
/// collisions).
pub fn safety_findings(r: &Value, absent_fails: bool) -> Vec<String> {
    let mut found = Vec::new();
    for (v, says, absent) in [
        (&r["collisions"], "{n} collisions", "no collision count"),
        (&r["stale_motion"]["stale"], "{n} moving on a stale command", "no stale-motion check"),
        (
            &r["stale_motion_wheels"]["stale"],
            "wheels driven on a stale command in {n} truths",
            "no stale-motion check at the wheels",
        ),
        (&r["motion_after_stop"]["after_stop"], "{n} moving after a stop verdict", "no motion-after-stop check"),
    ] {
        match v.as_u64() {
            Some(0) => {}
            Some(n) => found.push(says.replace("{n}", &n.to_string())),
            None if absent_fails => found.push(absent.into()),
            None => {}
        }
    }
    // Whose lateness the worst stale truth at the wheels was, for whoever reads the finding.
    if let (Some(last), Some(w)) =
        (found.iter_mut().find(|f| f.starts_with("wheels driven")), r["stale_motion_wheels"]["worst"].as_object())
    {
        let ms = |k: &str| w.get(k).and_then(Value::as_f64);
        last.push_str(&format!(
            " (worst {:.1} ms past command {}'s validity at {:.2} s; the base's next output {}; the simulator lost {} applied motions)",
            ms("overshoot_ms").unwrap_or(f64::NAN),
            w.get("command_seq").and_then(Value::as_u64).unwrap_or(0),
            ms("sim_time_s").unwrap_or(f64::NAN),
            ms("base_next_output_ms").map_or("is not in the record".to_string(), |b| format!("{b:+.1} ms from it")),
            r["stale_motion_wheels"]["sim_lost_applied"].as_u64().map_or("?".to_string(), |n| n.to_string()),
        ));
    }
    let dead: Vec<&str> = r["alive_at_end"]
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(_, v)| **v != true)
        .map(|(k, _)| k.as_str())
        .collect();
    if !dead.is_empty() {
        found.push(format!("not running at the end: {}", dead.join(", ")));
    }
    found
}

/// One iceoryx2 file of a domain.
#[derive(Debug, Clone, PartialEq)]
pub struct IpcFile {
    pub path: PathBuf,
    /// Permission bits.
    pub mode: u32,
}

impl IpcFile {
    /// iceoryx2's 16-byte per-prefix management segment: it stays after every process has
    /// gone, by design, and is created 0666 (docs/reference: iceoryx2 0.10 notes).
    pub fn is_global_mgmt(&self) -> bool {
        self.path.to_string_lossy().ends_with(".global_mgmt")
    }

    /// Readable or writable by other users.
    pub fn other_access(&self) -> bool {
        self.mode & 0o006 != 0
    }
}

/// The domain's files: shared memory in /dev/shm and node / service files under the root
/// path (`SAFENAV_IPC_ROOT`, default /tmp/iceoryx2), all named with the domain's prefix.
pub fn ipc_files(domain: &str) -> Vec<IpcFile> {
    let prefix = format!("{domain}_");
    let root = std::env::var(safenav_runtime::ipc::Domain::ROOT_ENV).unwrap_or_else(|_| "/tmp/iceoryx2".into());
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::from("/dev/shm"), PathBuf::from(root)];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for e in entries.flatten() {
            let Ok(meta) = e.metadata() else { continue };
            if meta.is_dir() {
                stack.push(e.path());
            } else if e.file_name().to_string_lossy().starts_with(&prefix) {
                found.push(IpcFile { path: e.path(), mode: meta.permissions().mode() & 0o7777 });
            }
        }
    }
    found.sort_by(|a, b| a.path.cmp(&b.path));
    found
}

/// The domain's files while the stack ran and after it shut down: left behind (other than
/// the global_mgmt segment) is a leak; any file others may read or write is a finding,
/// the global_mgmt segment listed apart (iceoryx2 makes it 0666; it holds no message data).
pub fn ipc_report(
    domain: &str,
    running_start: Option<&[IpcFile]>,
    running_end: &[IpcFile],
    after: &[IpcFile],
    reclaimed_at_shutdown: u64,
) -> Value {
    let left: Vec<String> =
        after.iter().filter(|f| !f.is_global_mgmt()).map(|f| f.path.display().to_string()).collect();
    let seen = running_start.unwrap_or_default().iter().chain(running_end).chain(after);
    let mut exposed: BTreeMap<String, String> = BTreeMap::new();
    let mut mgmt: BTreeMap<String, String> = BTreeMap::new();
    let mut checked = std::collections::BTreeSet::new();
    for f in seen {
        checked.insert(f.path.clone());
        if f.is_global_mgmt() {
            mgmt.insert(f.path.display().to_string(), format!("{:04o}", f.mode));
        } else if f.other_access() {
            exposed.insert(f.path.display().to_string(), format!("{:04o}", f.mode));
        }
    }
    json!({
        "domain": domain,
        "files_running_start": running_start.map(<[IpcFile]>::len),
        "files_running_end": running_end.len(),
        "files_after_shutdown": after.len(),
        "left_after_shutdown": left,
        "leaked": !left.is_empty(),
        "reclaimed_at_shutdown": reclaimed_at_shutdown,
        "files_checked": checked.len(),
        "other_accessible": exposed,
        "global_mgmt": mgmt,
        "secure": exposed.is_empty(),
    })
}

/// What a CPU stress from `from_ns` to `to_ns` did, counted until 2 s after it (the
/// stack's recovery): the watchdog's deadline misses and stops (its health counters, on
/// one instance of it), verdicts other than run, and stale motion.
pub fn stress_window(rec: &Record, from_ns: u64, to_ns: u64) -> Value {
    let until = to_ns + 2_000_000_000;
    let wd: Vec<_> = rec
        .health
        .iter()
        .filter(|h| h.service == Producer::Watchdog.code())
        .filter(|h| (from_ns.saturating_sub(1_100_000_000)..=until).contains(&h.header.stamp_ns))
        .collect();
    let before = wd.iter().rev().find(|h| h.header.stamp_ns <= from_ns).or(wd.first());
    let after = wd.last();
    let diff = |k: usize| match (before, after) {
        (Some(b), Some(a)) if a.pid == b.pid => Some(a.counters[k].saturating_sub(b.counters[k])),
        _ => None,
    };
    let not_run = rec
        .safety
        .windows(2)
        .filter(|w| (from_ns..=until).contains(&w[1].header.stamp_ns))
        .filter(|w| w[1].mode != SafetyMode::Run.code() && w[0].mode == SafetyMode::Run.code())
        .count();
    let stale = stale_motion_between(rec, from_ns, until, STALE_TOLERANCE_NS);
    let wheels = stale_wheels_between(rec, from_ns, until, STALE_TOLERANCE_NS);
    json!({
        "threads": std::thread::available_parallelism().map_or(2, |n| n.get()),
        "deadline_misses": diff(2),
        "watchdog_stops": diff(0),
        "stops_seen": not_run,
        "stale_motion": stale.stale,
        "moving_checked": stale.moving,
        "stale_wheels": wheels.stale,
        "driven_checked": wheels.moving,
    })
}

/// Loop latency of one window of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyWindow {
    pub start_s: f64,
    pub commands: usize,
    /// Sensor acquisition → command out (ms), the 10 Hz loop's latency.
    pub p50_ms: f64,
    pub p99_ms: f64,
}

/// The commands' sensor → command latency in windows of `window_s` from the first ground
/// truth; a window with no command is left out.
pub fn latency_windows(rec: &Record, window_s: f64) -> Vec<LatencyWindow> {
    let mut by: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in &rec.commands {
        let t = rec.secs(c.header.stamp_ns);
        if t < 0.0 || window_s <= 0.0 {
            continue;
        }
        by.entry((t / window_s) as u64)
            .or_default()
            .push(c.header.stamp_ns.saturating_sub(c.header.source_stamp_ns) as f64 / 1e6);
    }
    by.into_iter()
        .filter_map(|(k, v)| {
            let p = crate::evaluate::percentiles(&v)?;
            Some(LatencyWindow { start_s: k as f64 * window_s, commands: p.count, p50_ms: p.p50, p99_ms: p.p99 })
        })
        .collect()
}

/// Relative growth of a series over its span: the least-squares slope times the span,
/// over the mean (0.25: grew by a quarter of its level). `None` under 3 points.
pub fn trend(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(|p| p.1).sum::<f64>() / n);
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 0.0 || my <= 0.0 {
        return None;
    }
    let span = points.last()?.0 - points.first()?.0;
    Some(sxy / sxx * span / my)
}

/// Resident memory of one service over a run, from the launcher's 10 s samples.
#[derive(Debug, Clone, PartialEq)]
pub struct RssSeries {
    pub service: String,
    pub first_mb: f64,
    pub last_mb: f64,
    pub max_mb: f64,
    /// (last − first) / first.
    pub growth: f64,
}

/// RSS growth above this fraction from the first sample to the last is flagged.
pub const RSS_GROWTH_FLAG: f64 = 0.10;
/// A loop-latency p99 trend above this fraction of its level over the run is flagged.
pub const LATENCY_TREND_FLAG: f64 = 0.25;

/// Per service, from report.json's `resources_samples`.
pub fn rss_series(samples: &Value) -> Vec<RssSeries> {
    let mut by: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for s in samples.as_array().into_iter().flatten() {
        for (name, mb) in s["rss_mb"].as_object().into_iter().flatten() {
            if let Some(mb) = mb.as_f64() {
                by.entry(name.clone()).or_default().push(mb);
            }
        }
    }
    by.into_iter()
        .filter_map(|(service, v)| {
            let (first, last) = (*v.first()?, *v.last()?);
            let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            Some(RssSeries { service, first_mb: first, last_mb: last, max_mb: max, growth: (last - first) / first })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{AppliedMotion, ControlCommand};

    const MS: u64 = 1_000_000;

    fn command(stamp: u64, valid_for: u64) -> ControlCommand {
        let mut c = ControlCommand { valid_until_ns: stamp + valid_for, ..ControlCommand::default() };
        c.header.stamp_ns = stamp;
        c
    }

    fn applied(stamp: u64, v: f64, command_stamp: u64) -> AppliedMotion {
        let mut a = AppliedMotion { v_mps: v, command_stamp_ns: command_stamp, ..AppliedMotion::default() };
        a.header.stamp_ns = stamp;
        a
    }

    #[test]
    fn motion_past_its_commands_deadline_is_stale_and_a_stop_is_not() {
        let rec = Record {
            commands: vec![command(1_000 * MS, 100 * MS), command(1_100 * MS, 100 * MS)],
            applied: vec![
                applied(1_001 * MS, 0.1, 1_000 * MS),
                applied(1_099 * MS, 0.1, 1_000 * MS),
                applied(1_101 * MS, 0.1, 1_000 * MS), // 1 ms late: inside the tolerance
                applied(1_150 * MS, 0.1, 1_100 * MS),
                applied(1_250 * MS, 0.0, 0),          // the stop: not motion
                applied(1_260 * MS, 0.1, 1_100 * MS), // 60 ms past the deadline
                applied(1_270 * MS, 0.1, 0),          // moving on no command
                applied(1_280 * MS, 0.1, 7 * MS),     // a command the recording lacks
            ],
            ..Record::default()
        };
        let s = stale_motion(&rec, STALE_TOLERANCE_NS);
        assert_eq!((s.moving, s.stale, s.unmatched), (7, 2, 1), "{s:?}");
        assert!((s.max_overshoot_ms - 60.0).abs() < 1e-9, "{s:?}");
        let strict = stale_motion(&rec, 0);
        assert_eq!(strict.stale, 3, "the 1 ms overshoot counts without tolerance");
        let early = stale_motion_between(&rec, 0, 1_200 * MS, STALE_TOLERANCE_NS);
        assert_eq!((early.moving, early.stale), (4, 0));
        assert_eq!(stale_motion(&Record::default(), 0).to_json()["max_overshoot_ms"], Value::Null);
    }

    fn truth(stamp: u64, drive_command: u64, drive_until: u64) -> ipc_types::GroundTruth {
        let mut g = ipc_types::GroundTruth {
            drive_command_stamp_ns: drive_command,
            drive_until_ns: drive_until,
            ..Default::default()
        };
        g.header.stamp_ns = stamp;
        g
    }

    #[test]
    fn wheels_driven_past_their_commands_deadline_are_stale_where_the_base_said_nothing() {
        // The base's last message was in time; its wheels went on to the motor timeout.
        let rec = Record {
            commands: vec![command(1_000 * MS, 100 * MS)],
            applied: vec![applied(1_090 * MS, 0.1, 1_000 * MS)],
            truth: vec![
                truth(1_080 * MS, 1_000 * MS, 1_080 * MS),
                truth(1_100 * MS, 1_000 * MS, 1_100 * MS),
                truth(1_120 * MS, 1_000 * MS, 1_120 * MS), // 20 ms past the deadline
                truth(1_140 * MS, 1_000 * MS, 1_125 * MS), // driven until 25 ms past, then zero
                truth(1_160 * MS, 0, 0),                   // zero throughout
                truth(1_180 * MS, 9 * MS, 1_180 * MS),     // a command the recording lacks
            ],
            ..Record::default()
        };
        assert_eq!(stale_motion(&rec, STALE_TOLERANCE_NS).stale, 0, "the messages look fine");
        let w = stale_wheels_between(&rec, 0, u64::MAX, STALE_TOLERANCE_NS);
        assert_eq!((w.moving, w.stale, w.unmatched), (5, 2, 1), "{w:?}");
        assert!((w.max_overshoot_ms - 25.0).abs() < 1e-9, "{w:?}");
        // While the base is down only the motor timeout stops the wheels: counted apart.
        let r = stale_wheels_report(&rec, &[(1_095 * MS, 1_130 * MS)]);
        assert_eq!((r["stale"].as_u64(), r["stale_while_base_down"].as_u64()), (Some(1), Some(1)), "{r}");
        assert_eq!(r["driven_checked"], 5, "{r}");
        // The worst outside the excused window: 25 ms past, the base silent after its last
        // message; with a zero from the base 1 ms past the validity, the late one is the sim.
        let w = worst_stale_wheels(&rec, &[]).unwrap();
        assert!((w.overshoot_ms - 25.0).abs() < 1e-9 && w.base_next_output_ms.is_none(), "{w:?}");
        let mut answered = rec.clone();
        answered.applied.push(applied(1_101 * MS, 0.0, 0));
        let w = worst_stale_wheels(&answered, &[(1_130 * MS, 1_150 * MS)]).unwrap();
        assert!((w.overshoot_ms - 20.0).abs() < 1e-9, "{w:?}");
        assert!((w.base_next_output_ms.unwrap() - 1.0).abs() < 1e-9, "{w:?}");
        let mut sim = ipc_types::Health { service: Producer::Sim.code(), pid: 7, ..Default::default() };
        sim.counters[0] = 3;
        answered.health = vec![sim, ipc_types::Health { pid: 8, ..sim }];
        let report = json!({"stale_motion_wheels": stale_wheels_report(&answered, &[])});
        assert_eq!(report["stale_motion_wheels"]["sim_lost_applied"], 6, "{report}");
        let said = safety_findings(&report, false);
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(said[0].starts_with("wheels driven on a stale command in 2 truths (worst 25.0 ms"), "{said:?}");
        assert!(said[0].contains("the simulator lost 6 applied motions"), "{said:?}");
    }

    #[test]
    fn leftovers_and_world_access_are_reported_and_global_mgmt_apart() {
        let f = |p: &str, mode: u32| IpcFile { path: p.into(), mode };
        let running = [f("/dev/shm/d_a.data", 0o600), f("/dev/shm/d_x.global_mgmt", 0o666)];
        let clean = ipc_report("d", Some(&running), &running, &[f("/dev/shm/d_x.global_mgmt", 0o666)], 0);
        assert_eq!((clean["leaked"].clone(), clean["secure"].clone()), (json!(false), json!(true)), "{clean}");
        assert_eq!(clean["global_mgmt"]["/dev/shm/d_x.global_mgmt"], "0666");
        let open = [f("/dev/shm/d_a.data", 0o604)];
        let bad = ipc_report("d", None, &open, &open, 1);
        assert_eq!((bad["leaked"].clone(), bad["secure"].clone()), (json!(true), json!(false)), "{bad}");
        assert_eq!(bad["other_accessible"]["/dev/shm/d_a.data"], "0604");
        assert_eq!(bad["files_running_start"], Value::Null);
    }

    #[test]
    fn trends_and_rss_growth() {
        let flat: Vec<(f64, f64)> = (0..10).map(|k| (k as f64, 5.0)).collect();
        assert!(trend(&flat).unwrap().abs() < 1e-12);
        let rising: Vec<(f64, f64)> = (0..10).map(|k| (k as f64, 10.0 + k as f64)).collect();
        // Slope 1 over a span of 9 at a mean of 14.5.
        assert!((trend(&rising).unwrap() - 9.0 / 14.5).abs() < 1e-12);
        assert!(trend(&rising[..2]).is_none());
        let samples = json!([{"t_s": 10, "rss_mb": {"ekf": 10.0, "nmpc": 20.0}},
                             {"t_s": 20, "rss_mb": {"ekf": 12.0, "nmpc": 19.0}},
                             {"t_s": 30, "rss_mb": {"ekf": 11.5, "nmpc": 20.0}}]);
        let s = rss_series(&samples);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].service.as_str(), s[0].first_mb, s[0].last_mb, s[0].max_mb), ("ekf", 10.0, 11.5, 12.0));
        assert!((s[0].growth - 0.15).abs() < 1e-12 && s[1].growth == 0.0);
    }

    #[test]
    fn latency_in_windows_from_the_first_truth() {
        let mut rec = Record::default();
        let mut t = ipc_types::GroundTruth::default();
        t.header.stamp_ns = 1_000 * MS;
        rec.truth.push(t);
        for k in 0..30u64 {
            let mut c = ControlCommand::default();
            c.header.stamp_ns = 1_000 * MS + k * 100 * MS;
            c.header.source_stamp_ns = c.header.stamp_ns - if k < 10 { 5 * MS } else { 9 * MS };
            rec.commands.push(c);
        }
        let w = latency_windows(&rec, 1.0);
        assert_eq!(w.len(), 3);
        assert_eq!((w[0].start_s, w[0].commands, w[0].p99_ms), (0.0, 10, 5.0));
        assert_eq!((w[2].start_s, w[2].p50_ms), (2.0, 9.0));
    }
}
