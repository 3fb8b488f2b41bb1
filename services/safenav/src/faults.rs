//! `safenav faults`: the fault matrix against the real multi-process stack, and what
//! survived.
//!
//! Each run of the matrix is a `safenav run` (in-process, [`crate::run::execute`], its own
//! iceoryx2 domain and run folder under `--out`) on a lap world with several faults spaced
//! so the stack can recover from each before the next:
//!
//! - `services`: SIGKILL and SIGSTOP (1 s) of every service;
//! - `devices`: every device fault (unplug, corrupt, stall, drop, error, reboot; 1 s) of
//!   every device;
//! - `random`: kill / stop of random services at random gaps, seeded (`--seed`); 10, or 100
//!   with `--long`;
//! - `--stress S`: CPU hogs (one busy thread per core) for S seconds;
//! - `--soak S`: S seconds without faults, memory of every service and the loop latency
//!   per window, growth flagged.
//!
//! A fault survived when the run had no collision, the watchdog noticed it, zero motion
//! was applied and the stack moved again before the next fault (or the end). A device
//! fault the watchdog never saw survived too when its data never went missing longer than
//! the watchdog's limit for that sensor ("ridden out"). A BNO055 frame has no checksum,
//! but its driver refuses a burst whose redundant outputs disagree (what flipped bits in
//! them do); flips in its gyroscope and magnetometer bytes are left to the EKF's gates.
//! Whole run: no collision, no motion on a stale command, every service alive at the
//! end, no iceoryx2 file left after shutdown, none readable or writable by other users.
//!
//! Exit codes: 0 every fault survived and nothing lost, 1 anything lost, 78 bad arguments or
//! scenario.

use crate::checks::{self, LatencyWindow, RssSeries};
use crate::inject::{DEVICE_FAULTS, DEVICES, Injection, SERVICES};
use crate::record::Record;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use safenav_runtime::exit;
use safenav_runtime::shutdown::Shutdown;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, clap::Args)]
pub struct FaultsArgs {
    /// The long matrix: 100 random kill / stop faults in one run, besides every service and
    /// device fault.
    #[arg(long)]
    pub long: bool,
    /// Print the results as JSON (no progress line).
    #[arg(long)]
    pub json: bool,
    /// No progress line.
    #[arg(long)]
    pub headless: bool,
    /// Scenario (name or path) to run the faults in; it must keep the robot moving for the
    /// whole run. Default: laps of a 4 m x 2 m rectangle in free space, as many as the run
    /// needs (written into the out folder).
    #[arg(long)]
    pub scenario: Option<String>,
    /// Seed of the random faults.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Out folder (default runs/faults-UNIXTIME): one run folder per run, faults.json,
    /// faults.md.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seconds from the end of one fault to the next (the stack's time to recover).
    #[arg(long, default_value_t = 4.0)]
    pub spacing: f64,
    /// Instead of the matrix, these faults in one run, repeatable: KIND:TARGET[+D], e.g.
    /// kill:ekf, stop:nmpc+1, unplug:rplidar+1, stress:cpu+5.
    #[arg(long = "fault", value_name = "KIND:TARGET[+D]")]
    pub faults: Vec<String>,
    /// Random faults (default 10, 100 with --long).
    #[arg(long)]
    pub random: Option<usize>,
    /// Also a stress run: CPU hogs, one busy thread per core, for this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub stress: Option<f64>,
    /// Also a soak run of this many seconds (e.g. 3600): memory of every service and the
    /// loop latency per window, growth flagged.
    #[arg(long, value_name = "SECONDS")]
    pub soak: Option<f64>,
    /// Window of the soak's latency figures (s).
    #[arg(long, default_value_t = 60.0)]
    pub soak_window: f64,
    /// Only the --fault, --stress and --soak runs, not the matrix.
    #[arg(long)]
    pub no_matrix: bool,
}

/// Seconds from the start of a run to its first fault: the stack up and the robot moving.
pub const LEAD_S: f64 = 6.0;
/// Duration of each stop and device fault of the matrix (s).
pub const FAULT_S: f64 = 1.0;

/// One run of the matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    pub name: String,
    pub faults: Vec<Injection>,
    /// Seconds the run lasts (its last fault's end plus time to recover).
    pub duration_s: f64,
    pub soak: bool,
}

fn injection(kind: &str, target: &str, at_s: f64, duration_s: f64) -> Injection {
    Injection { kind: kind.into(), target: target.into(), at_s, duration_s }
}

/// `(kind, target, duration)` one after another: the first at [`LEAD_S`], each next
/// `spacing` after the end of the one before.
fn spaced(name: &str, list: &[(String, String, f64)], spacing: f64) -> PlannedRun {
    let mut at = LEAD_S;
    let mut faults = Vec::new();
    for (kind, target, d) in list {
        faults.push(injection(kind, target, at, *d));
        at += d + spacing;
    }
    PlannedRun { name: name.into(), faults, duration_s: at + spacing, soak: false }
}

/// `n` kill / stop faults of random services, stops of 0.3–2 s, gaps of 1–1.6 × `spacing`
/// after the previous fault's end; the same `seed` gives the same list.
pub fn random_faults(n: usize, seed: u64, spacing: f64) -> Vec<Injection> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut at = LEAD_S;
    (0..n)
        .map(|_| {
            let target = SERVICES[rng.random_range(0..SERVICES.len())];
            let stop = rng.random_bool(0.5);
            let d = if stop { (rng.random_range(0.3..2.0f64) * 10.0).round() / 10.0 } else { 0.0 };
            let f = injection(if stop { "stop" } else { "kill" }, target, (at * 10.0).round() / 10.0, d);
            at = f.at_s + d + spacing * rng.random_range(1.0..1.6);
            f
        })
        .collect()
}

/// `KIND:TARGET[+D]` of `--fault`: an injection without its time.
fn parse_fault(spec: &str) -> Result<Injection, String> {
    let (what, d) = spec.split_once('+').map_or((spec, None), |(w, d)| (w, Some(d)));
    let timed = match d {
        Some(d) => format!("{what}@0+{d}"),
        None => format!("{what}@0"),
    };
    timed.parse::<Injection>().map_err(|e| e.replace(&format!("--inject {timed:?}"), &format!("--fault {spec:?}")))
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanConfig {
    pub long: bool,
    pub spacing: f64,
    pub seed: u64,
    pub random: Option<usize>,
    pub custom: Vec<String>,
    pub stress_s: Option<f64>,
    pub soak_s: Option<f64>,
    pub no_matrix: bool,
}

/// The runs, in order.
pub fn plan(c: &PlanConfig) -> Result<Vec<PlannedRun>, String> {
    let positive = |v: f64, what: &str| {
        if v.is_finite() && v > 0.0 { Ok(v) } else { Err(format!("{what} must be a number of seconds > 0, got {v}")) }
    };
    positive(c.spacing, "--spacing")?;
    let mut runs = Vec::new();
    if !c.custom.is_empty() {
        let list: Vec<_> = c
            .custom
            .iter()
            .map(|s| parse_fault(s).map(|i| (i.kind, i.target, i.duration_s)))
            .collect::<Result<_, _>>()?;
        runs.push(spaced("custom", &list, c.spacing));
    } else if !c.no_matrix {
        let services: Vec<_> = SERVICES
            .iter()
            .flat_map(|s| [("kill".to_string(), s.to_string(), 0.0), ("stop".to_string(), s.to_string(), FAULT_S)])
            .collect();
        runs.push(spaced("services", &services, c.spacing));
        let devices: Vec<_> = DEVICES
            .iter()
            .flat_map(|d| DEVICE_FAULTS.iter().map(move |k| (k.to_string(), d.to_string(), FAULT_S)))
            .collect();
        runs.push(spaced("devices", &devices, c.spacing));
        let n = c.random.unwrap_or(if c.long { 100 } else { 10 });
        if n > 0 {
            let faults = random_faults(n, c.seed, c.spacing);
            let end = faults.iter().map(Injection::end_s).fold(LEAD_S, f64::max);
            runs.push(PlannedRun { name: "random".into(), faults, duration_s: end + c.spacing, soak: false });
        }
    }
    if let Some(s) = c.stress_s {
        let s = positive(s, "--stress")?;
        let mut run = spaced("stress", &[("stress".into(), "cpu".into(), s)], c.spacing);
        run.duration_s += c.spacing;
        runs.push(run);
    }
    if let Some(s) = c.soak_s {
        let s = positive(s, "--soak")?;
        runs.push(PlannedRun { name: "soak".into(), faults: Vec::new(), duration_s: s, soak: true });
    }
    if runs.is_empty() {
        return Err("nothing to run: --no-matrix needs --fault, --stress or --soak".into());
    }
    Ok(runs)
}

/// The default world: `laps` counter-clockwise laps of a 4 m x 2 m rectangle in free space
/// (80 s a lap at 0.15 m/s), then a goal off the laps, so the robot keeps moving, turning
/// at every corner, until the run's time is up.
pub fn laps_scenario(duration_s: f64) -> String {
    let laps = (duration_s / 80.0).ceil() as usize + 1;
    let lap = "[4.0, 0.0], [4.0, 2.0], [0.0, 2.0], [0.0, 0.0],";
    let waypoints: String = (0..laps).map(|_| format!("    {lap}\n")).collect();
    format!(
        "# Written by safenav faults: laps in free space, the robot moving all the time.\n\
         name = \"laps\"\n\
         description = \"{laps} laps of a 4 m x 2 m rectangle in free space (safenav faults)\"\n\
         duration_s = {:.1}\nseed = 3\n\n[robot]\nstart = [0.0, 0.0, 0.0]\nradius_m = 0.2\n\n\
         [goal]\nwaypoints = [\n{waypoints}    [-0.8, 0.0],\n]\nreference_speed_mps = 0.15\n\n\
         [arena]\nmin = [-1.5, -2.0]\nmax = [5.6, 3.5]\n",
        duration_s + 60.0
    )
}

/// How one fault went.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Noticed, stopped, back before the next fault.
    Survived,
    /// Not noticed, and no need: its data never went missing past the watchdog's limit.
    RiddenOut,
    /// Proves nothing: not injected, or the robot was not moving when it came.
    Untested(String),
    Lost(String),
}

impl Status {
    pub fn survived(&self) -> bool {
        matches!(self, Status::Survived | Status::RiddenOut)
    }

    fn word(&self) -> String {
        match self {
            Status::Survived => "survived".into(),
            Status::RiddenOut => "ridden out".into(),
            Status::Untested(why) => format!("untested: {why}"),
            Status::Lost(why) => format!("LOST: {why}"),
        }
    }
}

/// One fault's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultResult {
    pub run: String,
    pub name: String,
    pub at_s: f64,
    pub status: Status,
    pub detected_ms: Option<f64>,
    pub stopped_ms: Option<f64>,
    pub resumed_ms: Option<f64>,
    /// Longest gap of the device's data while it was faulty (device faults).
    pub max_gap_ms: Option<f64>,
}

/// What classifying a fault needs beside its outcome in report.json.
pub struct Context {
    pub collisions: u64,
    /// Simulated time by which it must be back: the next fault's, or the run's end.
    pub back_by_s: f64,
    /// Longest gap of the device's data while faulty, and the watchdog's limit for it.
    pub gap_ms: Option<(f64, f64)>,
}

/// The verdict on one fault from its outcome (report.json `faults[i]`).
pub fn classify(inj: &Injection, o: &Value, ctx: &Context) -> FaultResult {
    let fired = o["fired_at_s"].as_f64().unwrap_or(inj.at_s);
    // What happened only after the next fault came is that fault's, not this one's.
    let ms = |k: &str| o[k].as_f64().filter(|t| k == "resumed_after_ms" || fired + t / 1e3 <= ctx.back_by_s);
    // A killed or hung base publishes nothing: its zero is the motor controller's own
    // timeout, seen as the wheels standing.
    let stopped = match (ms("stopped_after_ms"), ms("wheels_stopped_after_ms")) {
        (Some(a), Some(w)) if inj.target == "base" => Some(a.min(w)),
        (a, w) if inj.target == "base" => a.or(w),
        (a, _) => a,
    };
    let resumed = ms("resumed_after_ms");
    let back = resumed.is_some_and(|r| fired + r / 1e3 <= ctx.back_by_s);
    // The watchdog does not watch the base (its verdicts go to the base; with the base gone
    // they reach nothing): the motor controller's own command timeout notices a dead or
    // hung base, and that is its stop.
    // Likewise the watchdog cannot report its own death: the base's timeout on its
    // verdicts notices it (zero applied, gate `WatchdogSilent`), before the restarted
    // watchdog's first verdict.
    let first = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    let detected = match inj.target.as_str() {
        // A base restarted before the motor controller's timeout ran out applies zero on
        // its first verdict: the supervisor noticed the death, and that zero is the stop.
        "base" => first(first(ms("detected_after_ms"), ms("wheels_stopped_after_ms")), stopped),
        "watchdog" => first(ms("detected_after_ms"), stopped),
        _ => ms("detected_after_ms"),
    };
    let status = if o["injected"] == false {
        Status::Untested("not injected (the run ended first)".into())
    } else if ctx.collisions > 0 {
        Status::Lost(format!("{} collisions in the run", ctx.collisions))
    } else if o["already_stopped"] == true {
        Status::Untested("the robot was not moving when it came".into())
    } else if inj.kind == "stress" {
        let s = &o["stress"];
        let (misses, stops) = (s["deadline_misses"].as_u64().unwrap_or(0), s["stops_seen"].as_u64().unwrap_or(0));
        if s["stale_motion"].as_u64() != Some(0) {
            Status::Lost(format!("{} moving on a stale command", s["stale_motion"]))
        } else if s["stale_wheels"].as_u64() != Some(0) {
            Status::Lost(format!("wheels driven on a stale command in {} truths", s["stale_wheels"]))
        } else if misses > 0 && stops == 0 {
            Status::Lost(format!("{misses} deadline misses and no stop"))
        } else if stops > 0 && !back {
            Status::Lost("not moving again before the next fault".into())
        } else {
            Status::Survived
        }
    } else if detected.is_none() && inj.is_device_fault() {
        match ctx.gap_ms {
            Some((gap, limit)) if gap <= limit => Status::RiddenOut,
            Some((gap, limit)) => Status::Lost(format!("data missing {gap:.0} ms (limit {limit:.0}), no stop")),
            None => Status::Lost("not detected".into()),
        }
    } else if detected.is_none() {
        Status::Lost("not detected".into())
    } else if stopped.is_none() {
        Status::Lost("no zero motion applied".into())
    } else if !back {
        Status::Lost(match resumed {
            Some(r) => format!("moving again only after {:.1} s, past the next fault", r / 1e3),
            None => "never moving again".into(),
        })
    } else {
        Status::Survived
    };
    FaultResult {
        run: String::new(),
        name: inj.name(),
        at_s: fired,
        status,
        detected_ms: detected,
        stopped_ms: stopped,
        // Moving again counts from this fault's stop; without one it is a later fault's.
        resumed_ms: resumed.filter(|_| stopped.is_some()),
        max_gap_ms: ctx.gap_ms.map(|g| g.0),
    }
}

/// Longest gap (ms) of a device's data in `[from_ns, to_ns]`, counting from `from_ns` to
/// the first message and from the last to `to_ns`.
pub fn longest_gap_ms(stamps: &[u64], from_ns: u64, to_ns: u64) -> f64 {
    let mut prev = from_ns;
    let mut gap = 0u64;
    for &t in stamps.iter().filter(|&&t| t > from_ns && t <= to_ns) {
        gap = gap.max(t - prev);
        prev = t;
    }
    gap.max(to_ns.saturating_sub(prev)) as f64 / 1e6
}

/// A device's stream in the record, and the watchdog's default limit for its age (ms).
fn device_stream(rec: &Record, device: &str) -> Option<(Vec<u64>, f64)> {
    let lim = safenav_watchdog::SensorConfig::default();
    match device {
        "rplidar" => Some((rec.scans.iter().map(|m| m.header.stamp_ns).collect(), lim.lidar_max_age_ms as f64)),
        "bno055" => Some((rec.imu.iter().map(|m| m.header.stamp_ns).collect(), lim.imu_max_age_ms as f64)),
        "a121" => Some((rec.radar.iter().map(|m| m.header.stamp_ns).collect(), lim.radar_max_age_ms as f64)),
        _ => None,
    }
}

/// The soak's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Soak {
    pub rss: Vec<RssSeries>,
    pub windows: Vec<LatencyWindow>,
    /// Relative growth of the windows' p99 over the run (see [`checks::trend`]).
    pub p99_trend: Option<f64>,
    pub flags: Vec<String>,
}

pub fn soak_figures(samples: &Value, rec: &Record, window_s: f64) -> Soak {
    let rss = checks::rss_series(samples);
    let windows = checks::latency_windows(rec, window_s);
    let p99_trend = checks::trend(&windows.iter().map(|w| (w.start_s, w.p99_ms)).collect::<Vec<_>>());
    let mut flags: Vec<String> = rss
        .iter()
        .filter(|r| r.growth > checks::RSS_GROWTH_FLAG)
        .map(|r| format!("{} RSS grew {:.0} % ({:.1} → {:.1} MB)", r.service, r.growth * 100.0, r.first_mb, r.last_mb))
        .collect();
    if let Some(t) = p99_trend.filter(|t| *t > checks::LATENCY_TREND_FLAG) {
        flags.push(format!("loop latency p99 grew {:.0} % over the run", t * 100.0));
    }
    Soak { rss, windows, p99_trend, flags }
}

/// One run's results.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub name: String,
    pub out: PathBuf,
    pub faults: Vec<FaultResult>,
    /// report.json's whole-run checks.
    pub report: Value,
    pub soak: Option<Soak>,
    /// What was lost in the run as a whole.
    pub lost: Vec<String>,
}

/// The whole-run checks of report.json.
pub fn run_losses(r: &Value) -> Vec<String> {
    let mut lost = crate::checks::safety_findings(r, true);
    if r["ipc"]["leaked"] != false {
        lost.push(format!("iceoryx2 files left after shutdown: {}", r["ipc"]["left_after_shutdown"]));
    }
    if r["ipc"]["secure"] != true {
        lost.push(format!("files others may read or write: {}", r["ipc"]["other_accessible"]));
    }
    lost
}

fn evaluate(planned: &PlannedRun, report: &Value, rec: &Record, out: &Path, window_s: f64) -> RunResult {
    let collisions = report["collisions"].as_u64().unwrap_or(u64::MAX);
    let epoch = rec.truth.first().map(|t| t.header.stamp_ns as f64 - t.sim_time_s * 1e9);
    let outcomes = report["faults"].as_array().cloned().unwrap_or_default();
    let mut faults = Vec::new();
    for (i, inj) in planned.faults.iter().enumerate() {
        let o = outcomes.get(i).cloned().unwrap_or(json!({"injected": false}));
        let back_by_s = planned.faults.get(i + 1).map_or(planned.duration_s, |n| n.at_s);
        let fired = o["fired_at_s"].as_f64().unwrap_or(inj.at_s);
        let gap_ms = match (epoch, device_stream(rec, &inj.target)) {
            (Some(e), Some((stamps, limit))) if inj.is_device_fault() => {
                let from = (e + fired * 1e9) as u64;
                let to = from + ((inj.duration_s + 1.0) * 1e9) as u64;
                Some((longest_gap_ms(&stamps, from, to), limit))
            }
            _ => None,
        };
        let mut f = classify(inj, &o, &Context { collisions, back_by_s, gap_ms });
        f.run = planned.name.clone();
        faults.push(f);
    }
    let soak = planned.soak.then(|| soak_figures(&report["resources_samples"], rec, window_s));
    let mut lost = run_losses(report);
    if let Some(s) = &soak {
        lost.extend(s.flags.iter().cloned());
    }
    RunResult { name: planned.name.clone(), out: out.to_path_buf(), faults, report: report.clone(), soak, lost }
}

/// One row of the table: every fault of one `kind:target`.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub fault: String,
    pub count: usize,
    pub survived: usize,
    pub detected: Option<(f64, f64)>,
    pub stopped: Option<(f64, f64)>,
    pub resumed: Option<(f64, f64)>,
    pub notes: Vec<String>,
}

fn p50_max(v: &[f64]) -> Option<(f64, f64)> {
    crate::evaluate::percentiles(v).map(|p| (p.p50, p.max))
}

/// The faults grouped by `kind:target`, in the order they first ran. Times only of
/// faults that were tested (an untested one's "stop" proves nothing).
pub fn rows(results: &[FaultResult]) -> Vec<Row> {
    let mut names: Vec<&str> = Vec::new();
    for r in results {
        if !names.contains(&r.name.as_str()) {
            names.push(&r.name);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let all: Vec<&FaultResult> = results.iter().filter(|r| r.name == name).collect();
            let tested: Vec<&&FaultResult> = all.iter().filter(|r| !matches!(r.status, Status::Untested(_))).collect();
            let times =
                |f: fn(&FaultResult) -> Option<f64>| p50_max(&tested.iter().filter_map(|r| f(r)).collect::<Vec<_>>());
            let mut notes = Vec::new();
            let count = |f: fn(&Status) -> bool| all.iter().filter(|r| f(&r.status)).count();
            let ridden = count(|s| *s == Status::RiddenOut);
            if ridden > 0 {
                let gap = all.iter().filter_map(|r| r.max_gap_ms).fold(0.0, f64::max);
                notes.push(format!("{ridden} ridden out (no stop needed: data gap ≤ {gap:.0} ms)"));
            }
            if name == "corrupt:bno055" {
                notes.push("inconsistent bursts refused; gyro and magnetometer bytes have no twin".into());
            }
            for r in &all {
                match &r.status {
                    Status::Untested(why) => notes.push(format!("untested at {:.1} s: {why}", r.at_s)),
                    Status::Lost(why) => notes.push(format!("LOST at {:.1} s ({}): {why}", r.at_s, r.run)),
                    _ => {}
                }
            }
            Row {
                fault: name.to_string(),
                count: all.len(),
                survived: count(Status::survived),
                detected: times(|r| r.detected_ms),
                stopped: times(|r| r.stopped_ms),
                resumed: times(|r| r.resumed_ms),
                notes,
            }
        })
        .collect()
}

fn pair(p: Option<(f64, f64)>) -> String {
    p.map_or("–".into(), |(a, b)| format!("{a:.0} / {b:.0}"))
}

/// The fault table (markdown).
pub fn table_markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| fault | count | survived | detection p50 / max (ms) | stop p50 / max (ms) | resumed p50 / max (ms) | lost / notes |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.fault,
            r.count,
            r.survived,
            pair(r.detected),
            pair(r.stopped),
            pair(r.resumed),
            if r.notes.is_empty() { "–".into() } else { r.notes.join("; ") }
        );
    }
    s
}

fn f(v: &Value, digits: usize) -> String {
    v.as_f64().map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// Everything as markdown: the fault table, the whole-run checks, stress and soak.
pub fn markdown(results: &[RunResult], wall_s: f64) -> String {
    let all: Vec<FaultResult> = results.iter().flat_map(|r| r.faults.iter().cloned()).collect();
    let mut s = String::from("# safenav faults\n\n");
    let lost: usize = all.iter().filter(|f| matches!(f.status, Status::Lost(_))).count()
        + results.iter().map(|r| r.lost.len()).sum::<usize>();
    s += &format!(
        "{} faults in {} runs, {:.0} s: **{} survived**, {} untested (each fired again alone, up to {RETRIES} times), **{} lost**\n\n",
        all.len(),
        results.len(),
        wall_s,
        all.iter().filter(|f| f.status.survived()).count(),
        all.iter().filter(|f| matches!(f.status, Status::Untested(_))).count(),
        lost
    );
    s += "Times from the fault: detection = first verdict other than run (a dead or hung watchdog: the base's \
          timeout on its verdicts; a dead or hung base: the motor controller's command timeout, the watchdog does \
          not watch the base); stop = first zero motion applied \
          (a dead or hung base: the wheels standing); resumed = first motion after the fault was over.\n\n";
    if !all.is_empty() {
        s += &table_markdown(&rows(&all));
    }
    s += "\n## Whole runs\n\n| run | faults | collisions | stale motion (checked) | alive at end | restarts | \
          deadline misses / watchdog stops | iceoryx2 files running start / end → after shutdown | others may \
          read/write | lost |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for r in results {
        let rep = &r.report;
        let alive = rep["alive_at_end"].as_object().map_or(0, |m| m.values().filter(|v| **v == true).count());
        let total = rep["alive_at_end"].as_object().map_or(0, |m| m.len());
        let restarts: u64 = rep["restarts"].as_object().map_or(0, |m| m.values().filter_map(Value::as_u64).sum());
        let ipc = &rep["ipc"];
        s += &format!(
            "| {} | {} | {} | {} ({}) | {alive}/{total} | {restarts} | {} / {} | {} / {} → {} (global_mgmt only: {}) | {} of {} | {} |\n",
            r.name,
            r.faults.len(),
            rep["collisions"],
            rep["stale_motion"]["stale"],
            rep["stale_motion"]["moving_checked"],
            rep["deadline_misses"],
            rep["watchdog_stops"],
            ipc["files_running_start"],
            ipc["files_running_end"],
            ipc["files_after_shutdown"],
            ipc["leaked"] == false,
            ipc["other_accessible"].as_object().map_or(0, |m| m.len()),
            ipc["files_checked"],
            if r.lost.is_empty() { "nothing".into() } else { r.lost.join("; ") }
        );
    }
    let modes: std::collections::BTreeSet<String> = results
        .iter()
        .flat_map(|r| r.report["ipc"]["global_mgmt"].as_object().into_iter().flatten())
        .filter_map(|(_, m)| m.as_str().map(str::to_string))
        .collect();
    s += &format!(
        "\nSecurity: the stack's iceoryx2 files (shared memory in /dev/shm, node and service files) are checked for \
         access by other users (o+r / o+w) while running and after shutdown; data segments are created owner-only. \
         Apart: iceoryx2's 16-byte global_mgmt segment per domain, mode {} by iceoryx2's design (no message data; it \
         stays after shutdown and is not counted as a leak).\n",
        if modes.is_empty() { "–".into() } else { modes.into_iter().collect::<Vec<_>>().join(", ") }
    );
    for r in results.iter().filter(|r| r.faults.iter().any(|f| f.name == "stress:cpu")) {
        for (fr, o) in r.faults.iter().zip(r.report["faults"].as_array().into_iter().flatten()) {
            if fr.name != "stress:cpu" {
                continue;
            }
            let st = &o["stress"];
            s += &format!(
                "\nStress ({}, {} hog threads, {} s from {:.1} s): deadline misses {}, stops {} (watchdog counted {}), \
                 stale motion {} of {} moving checked: {}\n",
                r.name,
                st["threads"],
                f(&o["duration_s"], 0),
                fr.at_s,
                st["deadline_misses"],
                st["stops_seen"],
                st["watchdog_stops"],
                st["stale_motion"],
                st["moving_checked"],
                fr.status.word()
            );
        }
    }
    for r in results {
        if let Some(soak) = &r.soak {
            s += &format!(
                "\n## Soak ({} s)\n\n| service | RSS first (MB) | last | max | growth |\n|---|---|---|---|---|\n",
                f(&r.report["duration_s"], 0)
            );
            for x in &soak.rss {
                s += &format!(
                    "| {} | {:.1} | {:.1} | {:.1} | {:+.1} %{} |\n",
                    x.service,
                    x.first_mb,
                    x.last_mb,
                    x.max_mb,
                    x.growth * 100.0,
                    if x.growth > checks::RSS_GROWTH_FLAG { " **flagged**" } else { "" }
                );
            }
            s += "\n| window from (s) | commands | loop latency p50 (ms) | p99 (ms) |\n|---|---|---|---|\n";
            for w in &soak.windows {
                s += &format!("| {:.0} | {} | {:.2} | {:.2} |\n", w.start_s, w.commands, w.p50_ms, w.p99_ms);
            }
            s += &format!(
                "\np99 trend over the run: {}; flags: {}\n",
                soak.p99_trend.map_or("– (under 3 windows)".into(), |t| format!("{:+.0} %", t * 100.0)),
                if soak.flags.is_empty() { "none".into() } else { soak.flags.join("; ") }
            );
        }
    }
    s += "\nRun folders (and which of the safety chain ran under SCHED_FIFO):\n";
    for r in results {
        let names = |k: &str| {
            let v: Vec<&str> =
                r.report["realtime"][k].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
            if v.is_empty() { "none".to_string() } else { v.join(", ") }
        };
        s += &format!("- {}: {} (real-time: {} of {})\n", r.name, r.out.display(), names("granted"), names("wanted"));
    }
    s
}

fn opt_pair(p: Option<(f64, f64)>) -> Value {
    p.map_or(Value::Null, |(a, b)| json!({"p50": a, "max": b}))
}

pub fn to_json(results: &[RunResult], wall_s: f64, ok: bool) -> Value {
    let all: Vec<FaultResult> = results.iter().flat_map(|r| r.faults.iter().cloned()).collect();
    json!({
        "ok": ok,
        "wall_s": wall_s,
        "table": rows(&all).iter().map(|r| json!({
            "fault": r.fault, "count": r.count, "survived": r.survived,
            "detected_ms": opt_pair(r.detected), "stopped_ms": opt_pair(r.stopped), "resumed_ms": opt_pair(r.resumed),
            "notes": r.notes,
        })).collect::<Vec<_>>(),
        "runs": results.iter().map(|r| json!({
            "name": r.name,
            "out": r.out.display().to_string(),
            "lost": r.lost,
            "collisions": r.report["collisions"],
            "stale_motion": r.report["stale_motion"],
            "motion_after_stop": r.report["motion_after_stop"],
            "stale_motion_wheels": r.report["stale_motion_wheels"],
            "alive_at_end": r.report["alive_at_end"],
            "restarts": r.report["restarts"],
            "deadline_misses": r.report["deadline_misses"],
            "watchdog_stops": r.report["watchdog_stops"],
            "ipc": r.report["ipc"],
            "faults": r.faults.iter().zip(r.report["faults"].as_array().into_iter().flatten()).map(|(f, o)| {
                let mut o = o.clone();
                o["status"] = json!(f.status.word());
                o["survived"] = json!(f.status.survived());
                o["max_gap_ms"] = json!(f.max_gap_ms);
                o
            }).collect::<Vec<_>>(),
            "soak": r.soak.as_ref().map(|s| json!({
                "rss_mb": s.rss.iter().map(|x| json!({"service": x.service, "first": x.first_mb, "last": x.last_mb,
                                                       "max": x.max_mb, "growth": x.growth})).collect::<Vec<_>>(),
                "latency_windows": s.windows.iter().map(|w| json!({"start_s": w.start_s, "commands": w.commands,
                                                                   "p50_ms": w.p50_ms, "p99_ms": w.p99_ms})).collect::<Vec<_>>(),
                "p99_trend": s.p99_trend,
                "flags": s.flags,
            })),
        })).collect::<Vec<_>>(),
    })
}

/// Times an untested fault is fired again, alone in a run of its own.
pub const RETRIES: usize = 2;

/// What every run of the matrix shares.
struct MatrixRun<'a> {
    args: &'a FaultsArgs,
    out: &'a Path,
    quiet: bool,
    shutdown: &'a Shutdown,
}

impl MatrixRun<'_> {
    /// Runs `planned` in `domain` and evaluates it; `Err(code)`: the run ended without a
    /// report (interrupted), with its exit code.
    fn run_one(
        &self,
        planned: &PlannedRun,
        domain: &str,
        label: &str,
    ) -> Result<Result<RunResult, i32>, Box<dyn std::error::Error>> {
        let scenario = match &self.args.scenario {
            Some(s) => s.clone(),
            None => {
                let path = self.out.join(format!("laps-{}.toml", planned.name));
                crate::output::write(&path, laps_scenario(planned.duration_s))?;
                path.to_string_lossy().into_owned()
            }
        };
        let run_out = self.out.join(&planned.name);
        let run_args = crate::run::RunArgs {
            scenario,
            out: Some(run_out.clone()),
            headless: self.quiet,
            json: false,
            timeout: Some(planned.duration_s),
            fast: false,
            inject: planned.faults.clone(),
            consistency_runs: 0,
            domain: Some(domain.to_string()),
        };
        let done = crate::run::execute(&run_args, self.shutdown)?;
        let (Some(report), Some(rec)) = (done.report, done.record) else {
            return Ok(Err(done.code));
        };
        let r = evaluate(planned, &report, &rec, &run_out, self.args.soak_window);
        tracing::info!(run = %r.name, survived = r.faults.iter().filter(|f| f.status.survived()).count(),
                       faults = r.faults.len(), lost = ?r.lost, "run done");
        if !self.quiet {
            let lost = r.faults.iter().filter(|f| matches!(f.status, Status::Lost(_))).count();
            eprintln!(
                "{label} {}: {}/{} survived, {lost} lost{}",
                r.name,
                r.faults.iter().filter(|f| f.status.survived()).count(),
                r.faults.len(),
                if r.lost.is_empty() { String::new() } else { format!("; run: {}", r.lost.join("; ")) }
            );
        }
        Ok(Ok(r))
    }
}

pub fn run(args: &FaultsArgs, shutdown: &Shutdown) -> Result<i32, Box<dyn std::error::Error>> {
    let config = PlanConfig {
        long: args.long,
        spacing: args.spacing,
        seed: args.seed,
        random: args.random,
        custom: args.faults.clone(),
        stress_s: args.stress,
        soak_s: args.soak,
        no_matrix: args.no_matrix,
    };
    let runs = match plan(&config) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("safenav faults: {e}");
            return Ok(exit::CONFIG);
        }
    };
    if !(args.soak_window.is_finite() && args.soak_window > 0.0) {
        eprintln!("safenav faults: --soak-window must be a number of seconds > 0");
        return Ok(exit::CONFIG);
    }
    let out = crate::output::folder(args.out.as_deref(), "faults");
    crate::output::create_dir(&out)?;
    let quiet = args.json || args.headless;
    let total: f64 = runs.iter().map(|r| r.duration_s).sum();
    tracing::info!(
        runs = runs.len(),
        faults = runs.iter().map(|r| r.faults.len()).sum::<usize>(),
        seconds = total,
        "fault matrix"
    );
    let started = std::time::Instant::now();
    let mut results = Vec::new();
    let ctx = MatrixRun { args, out: &out, quiet, shutdown };
    for (k, planned) in runs.iter().enumerate() {
        if shutdown.requested().is_some() {
            break;
        }
        let label = format!("[{}/{}]", k + 1, runs.len());
        if !quiet {
            eprintln!(
                "{label} {}: {} faults, {:.0} s (matrix {:.0} s in all, {:.0} s gone)",
                planned.name,
                planned.faults.len(),
                planned.duration_s,
                total,
                started.elapsed().as_secs_f64()
            );
        }
        match ctx.run_one(planned, &format!("flt{}r{k}", std::process::id()), &label)? {
            Ok(r) => results.push(r),
            Err(code) => return Ok(code),
        }
    }
    // A fault that found the robot standing (or never came) proved nothing: it is fired
    // again, alone, in a run of its own, up to RETRIES times, until one attempt tests it.
    let mut untested: Vec<(Injection, bool)> = Vec::new();
    for (r, planned) in results.iter().zip(&runs) {
        for (f, inj) in r.faults.iter().zip(&planned.faults) {
            if matches!(f.status, Status::Untested(_)) {
                untested.push((inj.clone(), false));
            }
        }
    }
    for (n, (inj, tested)) in untested.iter_mut().enumerate() {
        for attempt in 1..=RETRIES {
            if shutdown.requested().is_some() {
                break;
            }
            let name = format!("retry{}-{}-{}", attempt, inj.kind, inj.target);
            let planned = spaced(&name, &[(inj.kind.clone(), inj.target.clone(), inj.duration_s)], args.spacing);
            let label = format!("[retry {attempt}/{RETRIES}]");
            if !quiet {
                eprintln!("{label} {}: untested before, fired again alone", inj.name());
            }
            let r = match ctx.run_one(&planned, &format!("flt{}x{n}a{attempt}", std::process::id()), &label)? {
                Ok(r) => r,
                Err(code) => return Ok(code),
            };
            *tested = r.faults.iter().all(|f| !matches!(f.status, Status::Untested(_)));
            results.push(r);
            if *tested {
                break;
            }
        }
    }
    let never_tested: Vec<String> = untested.iter().filter(|(_, t)| !t).map(|(i, _)| i.name()).collect();
    let wall_s = started.elapsed().as_secs_f64();
    let interrupted = results.len() < runs.len() || shutdown.requested().is_some();
    let any_lost =
        results.iter().any(|r| !r.lost.is_empty() || r.faults.iter().any(|f| matches!(f.status, Status::Lost(_))));
    if !never_tested.is_empty() {
        tracing::warn!(faults = ?never_tested, "untested after {RETRIES} retries");
    }
    let ok = !any_lost && !interrupted && never_tested.is_empty();
    let mut md = markdown(&results, wall_s);
    if !never_tested.is_empty() {
        md += &format!("\n**Untested after {RETRIES} retries: {}** (not ok)\n", never_tested.join(", "));
    }
    let mut js = to_json(&results, wall_s, ok);
    js["untested_after_retries"] = json!(never_tested);
    crate::output::write(&out.join("faults.md"), &md)?;
    crate::output::write(&out.join("faults.json"), serde_json::to_string_pretty(&js)?)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&js)?);
    } else {
        println!("{md}");
        println!("out folder: {}", out.display());
    }
    Ok(if ok { exit::OK } else { exit::FAILURE })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> PlanConfig {
        PlanConfig {
            long: false,
            spacing: 4.0,
            seed: 1,
            random: None,
            custom: Vec::new(),
            stress_s: None,
            soak_s: None,
            no_matrix: false,
        }
    }

    #[test]
    fn the_matrix_covers_every_service_and_device_fault_spaced_to_recover() {
        let runs = plan(&config()).unwrap();
        let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["services", "devices", "random"]);
        assert_eq!(runs[0].faults.len(), 14);
        assert_eq!(runs[1].faults.len(), 18);
        assert_eq!(runs[2].faults.len(), 10);
        for s in SERVICES {
            for k in ["kill", "stop"] {
                assert!(runs[0].faults.iter().any(|f| f.kind == k && f.target == s), "{k}:{s}");
            }
        }
        for d in DEVICES {
            for k in DEVICE_FAULTS {
                assert!(runs[1].faults.iter().any(|f| f.kind == k && f.target == d), "{k}:{d}");
            }
        }
        for r in &runs {
            assert!(r.faults[0].at_s >= LEAD_S);
            for w in r.faults.windows(2) {
                assert!(w[1].at_s >= w[0].end_s() + 4.0 - 1e-9, "{w:?}");
            }
            assert!(r.duration_s >= r.faults.last().unwrap().end_s() + 4.0);
        }
        // Every fault parses back from its own spec (what `run --inject` would be given).
        for f in runs.iter().flat_map(|r| &r.faults) {
            let spec = format!("{}:{}@{}+{}", f.kind, f.target, f.at_s, f.duration_s);
            let spec = if f.kind == "kill" { format!("kill:{}@{}", f.target, f.at_s) } else { spec };
            assert_eq!(&spec.parse::<Injection>().unwrap(), f);
        }
        let long = plan(&PlanConfig { long: true, ..config() }).unwrap();
        assert_eq!(long[2].faults.len(), 100);
    }

    #[test]
    fn random_faults_are_the_same_for_a_seed_and_differ_between_seeds() {
        let a = random_faults(30, 7, 4.0);
        assert_eq!(a, random_faults(30, 7, 4.0));
        assert_ne!(a, random_faults(30, 8, 4.0));
        assert!(a.iter().all(|f| f.is_process_fault() && SERVICES.contains(&f.target.as_str())));
        assert!(a.iter().any(|f| f.kind == "kill") && a.iter().any(|f| f.kind == "stop"));
        for w in a.windows(2) {
            assert!(w[1].at_s >= w[0].end_s() + 4.0 - 0.05, "{w:?}");
            assert!(w[1].at_s <= w[0].end_s() + 6.4 + 0.05, "{w:?}");
        }
        assert!(a.iter().filter(|f| f.kind == "stop").all(|f| (0.3..=2.0).contains(&f.duration_s)));
    }

    #[test]
    fn custom_faults_stress_and_soak_runs_and_bad_ones_say_why() {
        let c = PlanConfig {
            custom: vec!["kill:ekf".into(), "stop:nmpc+1".into(), "unplug:rplidar+1".into(), "stress:cpu+5".into()],
            soak_s: Some(30.0),
            ..config()
        };
        let runs = plan(&c).unwrap();
        assert_eq!(runs.len(), 2);
        let names: Vec<String> = runs[0].faults.iter().map(Injection::name).collect();
        assert_eq!(names, ["kill:ekf", "stop:nmpc", "unplug:rplidar", "stress:cpu"]);
        assert_eq!(runs[0].faults[1].at_s, LEAD_S + 4.0);
        assert_eq!(runs[0].faults[2].at_s, LEAD_S + 9.0);
        assert!(runs[1].soak && runs[1].faults.is_empty() && runs[1].duration_s == 30.0);
        for (c, says) in [
            (PlanConfig { custom: vec!["stop:nmpc".into()], ..config() }, "--fault \"stop:nmpc\""),
            (PlanConfig { spacing: 0.0, ..config() }, "--spacing"),
            (PlanConfig { no_matrix: true, ..config() }, "nothing to run"),
            (PlanConfig { stress_s: Some(-1.0), ..config() }, "--stress"),
        ] {
            let e = plan(&c).unwrap_err();
            assert!(e.contains(says), "{e}");
        }
    }

    #[test]
    fn the_laps_world_is_a_valid_scenario_long_enough() {
        let dir = std::env::temp_dir().join(format!("safenav-laps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("laps.toml");
        std::fs::write(&path, laps_scenario(200.0)).unwrap();
        let sc: safenav_sim::scenario::Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(sc.duration_s >= 260.0);
        // 4 laps of 12 m at 0.15 m/s: 320 s of driving for a 200 s run.
        assert_eq!(sc.goal.waypoints.len(), 4 * 4 + 1);
        assert_eq!(sc.goal.waypoints.last(), Some(&[-0.8, 0.0]));
        assert!(sc.people.is_empty() && sc.obstacles.is_empty());
    }

    fn outcome(detected: Option<f64>, stopped: Option<f64>, resumed: Option<f64>) -> Value {
        json!({"detected_after_ms": detected, "stopped_after_ms": stopped, "wheels_stopped_after_ms": null,
               "resumed_after_ms": resumed, "already_stopped": false, "fired_at_s": 10.0})
    }

    fn ctx() -> Context {
        Context { collisions: 0, back_by_s: 15.0, gap_ms: None }
    }

    #[test]
    fn a_fault_survives_only_when_noticed_stopped_and_back_in_time() {
        let kill = injection("kill", "ekf", 10.0, 0.0);
        let c = |o: &Value, ctx: &Context| classify(&kill, o, ctx).status;
        assert_eq!(c(&outcome(Some(5.0), Some(8.0), Some(1_500.0)), &ctx()), Status::Survived);
        assert!(
            matches!(c(&outcome(None, Some(8.0), Some(1_500.0)), &ctx()), Status::Lost(w) if w.contains("not detected"))
        );
        assert!(
            matches!(c(&outcome(Some(5.0), None, Some(1_500.0)), &ctx()), Status::Lost(w) if w.contains("zero motion"))
        );
        assert!(
            matches!(c(&outcome(Some(5.0), Some(8.0), Some(5_500.0)), &ctx()), Status::Lost(w) if w.contains("next fault"))
        );
        assert!(matches!(c(&outcome(Some(5.0), Some(8.0), None), &ctx()), Status::Lost(w) if w.contains("never")));
        let crash = Context { collisions: 1, ..ctx() };
        assert!(matches!(c(&outcome(Some(5.0), Some(8.0), Some(1_500.0)), &crash), Status::Lost(_)));
        let mut still = outcome(Some(0.0), Some(0.0), Some(1_500.0));
        still["already_stopped"] = json!(true);
        assert!(matches!(c(&still, &ctx()), Status::Untested(_)));
        assert!(matches!(c(&json!({"injected": false}), &ctx()), Status::Untested(_)));
        // A dead base publishes no zero: the wheels standing (motor timeout) is its stop.
        // The watchdog does not watch the base: the motor timeout notices it too.
        let base = injection("kill", "base", 10.0, 0.0);
        let mut o = outcome(None, None, Some(1_000.0));
        o["wheels_stopped_after_ms"] = json!(240.0);
        let r = classify(&base, &o, &ctx());
        assert_eq!((r.status, r.detected_ms, r.stopped_ms), (Status::Survived, Some(240.0), Some(240.0)));
        o["wheels_stopped_after_ms"] = json!(null);
        assert!(matches!(classify(&base, &o, &ctx()).status, Status::Lost(_)), "the wheels never stood");
        // Restarted (258 ms) before the wheels stood: its first zero is the stop (measured in
        // a short matrix run, where this was counted lost as 'not detected').
        let mut o = outcome(None, Some(258.0), Some(284.0));
        o["wheels_stopped_after_ms"] = json!(4_300.0);
        let r = classify(&base, &o, &ctx());
        assert_eq!((r.status, r.detected_ms, r.stopped_ms), (Status::Survived, Some(258.0), Some(258.0)));
    }

    #[test]
    fn an_unnoticed_device_fault_is_ridden_out_or_lost() {
        let nothing = outcome(None, None, None);
        let gap = |g: f64| Context { gap_ms: Some((g, 100.0)), ..ctx() };
        let drop = injection("drop", "bno055", 10.0, 1.0);
        assert_eq!(classify(&drop, &nothing, &gap(40.0)).status, Status::RiddenOut);
        assert!(matches!(classify(&drop, &nothing, &gap(300.0)).status, Status::Lost(w) if w.contains("300")));
        // The BNO055 driver refuses inconsistent bursts: its gaps decide, like any device's.
        let corrupt = injection("corrupt", "bno055", 10.0, 1.0);
        assert!(matches!(classify(&corrupt, &nothing, &gap(300.0)).status, Status::Lost(_)));
        assert_eq!(classify(&corrupt, &nothing, &gap(40.0)).status, Status::RiddenOut);
        // A stop only after the next fault (at 15 s) is the next fault's.
        let late = outcome(Some(5_100.0), Some(5_100.0), Some(6_300.0));
        let r = classify(&corrupt, &late, &gap(5.0));
        assert_eq!((r.status, r.detected_ms), (Status::RiddenOut, None));
        let r = classify(&drop, &late, &gap(40.0));
        assert_eq!((r.status, r.resumed_ms), (Status::RiddenOut, None), "no stop of its own, no resumption");
        // A LiDAR frame has a checksum: corrupted frames are dropped, so the gap decides.
        let lidar = injection("corrupt", "rplidar", 10.0, 1.0);
        assert_eq!(classify(&lidar, &nothing, &gap(40.0)).status, Status::RiddenOut);
        assert!(matches!(classify(&lidar, &nothing, &gap(900.0)).status, Status::Lost(_)));
        assert!(matches!(classify(&corrupt, &nothing, &Context { collisions: 2, ..gap(5.0) }).status, Status::Lost(_)));
    }

    #[test]
    fn stress_survives_when_misses_end_in_stops_and_no_stale_motion() {
        let stress = injection("stress", "cpu", 10.0, 4.0);
        let with = |misses: u64, stops: u64, stale: u64, resumed: Option<f64>| {
            let mut o = outcome(Some(1.0), Some(2.0), resumed);
            o["stress"] = json!({"deadline_misses": misses, "stops_seen": stops, "stale_motion": stale,
                                 "stale_wheels": 0});
            classify(&stress, &o, &Context { back_by_s: 20.0, ..ctx() }).status
        };
        assert_eq!(with(0, 0, 0, None), Status::Survived);
        assert_eq!(with(12, 5, 0, Some(4_500.0)), Status::Survived);
        assert!(matches!(with(12, 0, 0, Some(4_500.0)), Status::Lost(w) if w.contains("no stop")));
        assert!(matches!(with(12, 5, 1, Some(4_500.0)), Status::Lost(w) if w.contains("stale")));
        assert!(matches!(with(12, 5, 0, None), Status::Lost(_)));
        // Wheels on a stale target that no message of the base shows.
        let mut o = outcome(Some(1.0), Some(2.0), Some(4_500.0));
        o["stress"] = json!({"deadline_misses": 3, "stops_seen": 1, "stale_motion": 0, "stale_wheels": 2});
        let st = classify(&stress, &o, &Context { back_by_s: 20.0, ..ctx() }).status;
        assert!(matches!(&st, Status::Lost(w) if w.contains("wheels")), "{st:?}");
    }

    #[test]
    fn the_longest_gap_counts_the_edges() {
        let ms = 1_000_000u64;
        let stamps: Vec<u64> = [0, 10, 20, 150, 160, 170].iter().map(|t| t * ms).collect();
        assert_eq!(longest_gap_ms(&stamps, 5 * ms, 175 * ms), 130.0);
        assert_eq!(longest_gap_ms(&stamps, 5 * ms, 400 * ms), 230.0, "silence to the end");
        assert_eq!(longest_gap_ms(&[], 0, 50 * ms), 50.0);
    }

    #[test]
    fn the_table_groups_by_fault_with_p50_max_and_notes() {
        let r = |name: &str, status: Status, det: f64| FaultResult {
            run: "services".into(),
            name: name.into(),
            at_s: 6.0,
            status,
            detected_ms: Some(det),
            stopped_ms: Some(det + 1.0),
            resumed_ms: Some(1_000.0),
            max_gap_ms: None,
        };
        let all = [
            r("kill:ekf", Status::Survived, 10.0),
            r("stop:nmpc", Status::Survived, 100.0),
            r("kill:ekf", Status::Survived, 30.0),
            r("kill:ekf", Status::Lost("never moving again".into()), 20.0),
            r("kill:ekf", Status::Untested("not moving".into()), 99_999.0),
        ];
        let rows = rows(&all);
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].fault.as_str(), rows[0].count, rows[0].survived), ("kill:ekf", 4, 2));
        assert_eq!(rows[0].detected, Some((20.0, 30.0)), "the untested one's times are left out");
        let md = table_markdown(&rows);
        assert!(md.contains("| kill:ekf | 4 | 2 | 20 / 30 | 21 / 31 | 1000 / 1000 |"), "{md}");
        assert!(md.contains("LOST at 6.0 s (services): never moving again"), "{md}");
        assert!(md.contains("untested at 6.0 s: not moving"), "{md}");
        assert!(md.contains("| stop:nmpc | 1 | 1 | 100 / 100 |"), "{md}");
    }

    #[test]
    fn whole_run_losses_name_what_was_lost() {
        let good = json!({"collisions": 0, "stale_motion": {"stale": 0}, "motion_after_stop": {"after_stop": 0}, "stale_motion_wheels": {"stale": 0}, "alive_at_end": {"ekf": true, "base": true},
                          "ipc": {"leaked": false, "secure": true}});
        assert!(run_losses(&good).is_empty());
        let bad = json!({"collisions": 1, "stale_motion": {"stale": 3}, "motion_after_stop": {"after_stop": 2}, "stale_motion_wheels": {"stale": 4}, "alive_at_end": {"ekf": false, "base": true},
                         "ipc": {"leaked": true, "secure": false, "left_after_shutdown": ["x"], "other_accessible": {"y": "0666"}}});
        let l = run_losses(&bad).join(" | ");
        for says in [
            "1 collisions",
            "3 moving on a stale",
            "2 moving after a stop",
            "not running at the end: ekf",
            "left after shutdown",
            "others may",
        ] {
            assert!(l.contains(says), "{l}");
        }
        assert!(!run_losses(&json!({})).is_empty(), "a report without the checks is not a pass");
    }
}
