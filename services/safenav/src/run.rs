//! `safenav run`: the whole stack on the simulator, each part its own process, supervised
//! the way systemd would (restart on crash, ordered shutdown on Ctrl-C / SIGTERM, no orphan
//! left behind), until the goal is reached or the scenario's time is up; then the report.

use crate::evaluate::{self, ErrorStats, Percentiles};
use crate::record::{LidarMin, Record};
use ipc_types::{
    AppliedMotion, ControlCommand, GroundTruth, Health, LidarScan, Producer, SafetyMode, SafetyState, SolverStatus,
    StateEstimate, stale,
};
use safenav_runtime::exit;
use safenav_runtime::ipc::{Domain, Ipc, Subscriber};
use safenav_runtime::shutdown::Shutdown;
use safenav_sim::scenario::Scenario;
use serde_json::json;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The EKF's start-position σ on the simulator, which puts the robot exactly at the
/// scenario's start (the shipped 1 cm is for a robot put down by hand).
pub const SIM_START_SIGMA_M: f64 = 0.001;

/// The process floor on every state for the simulated base (the paper's Q σ is 0.001):
/// what `safenav consistency` needs beyond the model on this base, measured over 20 seeds
/// of the experiment (x NEES 1.5 at 1e-4, 0.3 at the paper's value; 1.1 here).
pub const SIM_FLOOR: f64 = 0.0003;

/// The EKF's config for a run on the simulator: the scenario's start, and the filter tuned
/// to the simulated base, as one tunes it to a real one (the shipped defaults are loose
/// for a real base; on this one they are conservative, NEES 1.5 for the pose's 3 dof):
/// - the applied speed misses the true one by the wheels' slip: σ = slip · v_max / √2
///   (two wheels, independent);
/// - the yaw rate strays from the command's response by their differential slip, a
///   Gauss–Markov process of σ_ω = v_max · slip · √2 / wheel base and correlation time
///   τ: a random walk of √(2 σ_ω² / τ) rad/s²/√s over short spans;
/// - the floor [`SIM_FLOOR`].
pub fn sim_ekf_toml(sc: &Scenario) -> String {
    let [x, y, yaw] = sc.robot.start;
    let p = sc.robot_params();
    // The top speed the NMPC holds the robot to (the paper's 0.15 m/s).
    let v_max = safenav_nmpc::config::ConstraintConfig::default().v_max_mps;
    let slip = p.slip_sigma.max(1e-4);
    let command_v = slip * v_max / 2f64.sqrt();
    let sigma_w = v_max * slip * 2f64.sqrt() / p.wheel_base_m;
    let yaw_accel = (2.0 * sigma_w * sigma_w / p.slip_correlation_s.max(1e-3)).sqrt();
    format!(
        "start = [{x:?}, {y:?}, {yaw:?}]\nstart_sigma_m = {SIM_START_SIGMA_M:?}\nactuator_lag_s = {:?}\n\n\
         [filter]\ncommand_v_mps = {command_v:?}\nyaw_accel_following = {yaw_accel:?}\nfloor = {SIM_FLOOR:?}\n",
        p.actuator_lag_s
    )
}

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Scenario name (config/scenarios/NAME.toml) or path of a scenario file.
    #[arg(long, default_value = "experiment")]
    pub scenario: String,
    /// Run folder (default: runs/SCENARIO-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress line.
    #[arg(long)]
    pub headless: bool,
    /// Print report.json to stdout at the end.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many seconds (default: the scenario's duration); 0 < S ≤ 86400.
    #[arg(long, value_parser = run_seconds)]
    pub timeout: Option<f64>,
    /// One process on simulated time, as fast as it computes: the same simulator models,
    /// LiDAR assembler, EKF, NMPC, watchdog logic and gate, without ptys and iceoryx2.
    #[arg(long)]
    pub fast: bool,
    /// A fault at simulated time T, repeatable: kill:SERVICE@T, stop:SERVICE@T+D (SIGSTOP
    /// for D s), unplug:DEVICE@T+D, corrupt:DEVICE@T+D (also stall, drop, error, reboot).
    /// SERVICE: lidar, imu, radar, ekf, nmpc, watchdog, base; DEVICE: rplidar, bno055,
    /// a121. Each appears in report.json's faults with its detection, stop and resumption
    /// times.
    #[arg(long = "inject", value_name = "KIND:TARGET@T[+D]")]
    pub inject: Vec<crate::inject::Injection>,
    /// After the run, the EKF's Monte-Carlo consistency test on its scenario (`safenav
    /// consistency`, fast mode, this many seeds; 0: none) goes into the report with its
    /// figure nees_mc.png. scripts/run.sh sets 20.
    #[arg(long, env = "SAFENAV_CONSISTENCY_RUNS", default_value_t = 0,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=10_000))]
    pub consistency_runs: usize,
    /// The iceoryx2 domain of the stack (default `run<pid>`); `safenav faults` gives each of
    /// its runs its own, so one run's files cannot hide another's leak.
    #[arg(skip)]
    pub domain: Option<String>,
}

/// What a finished run hands back: its exit code and, when it ran, the report and the
/// record it was made from.
pub struct Executed {
    pub code: i32,
    pub report: Option<serde_json::Value>,
    pub record: Option<Record>,
    pub out: PathBuf,
}

/// Which of the safety chain's processes run under `SCHED_FIFO` (report.json `realtime`).
fn realtime_of(procs: &[Supervised]) -> serde_json::Value {
    let chain: Vec<&Supervised> = procs
        .iter()
        .filter(|p| safenav_runtime::realtime::priority_of(&p.program.to_string_lossy()).is_some())
        .collect();
    let granted: Vec<&str> =
        chain.iter().filter(|p| p.pid().is_some_and(safenav_runtime::realtime::granted)).map(|p| p.name).collect();
    serde_json::json!({"policy": "SCHED_FIFO", "wanted": chain.iter().map(|p| p.name).collect::<Vec<_>>(), "granted": granted})
}

/// One supervised process.
struct Supervised {
    name: &'static str,
    program: PathBuf,
    args: Vec<String>,
    child: Option<Child>,
    restarts: u32,
    log: PathBuf,
}

impl Supervised {
    fn spawn(&mut self, domain: &str) -> std::io::Result<()> {
        let log = File::options().create(true).append(true).open(&self.log)?;
        let mut cmd = Command::new(&self.program);
        // The scheduling the systemd unit gives it, where this launcher may give it.
        if let Some(priority) = safenav_runtime::realtime::priority_of(&self.program.to_string_lossy()) {
            safenav_runtime::realtime::apply(&mut cmd, priority);
        }
        let child = cmd
            .args(&self.args)
            .env(Domain::ENV, domain)
            .env("SAFENAV_LOG", std::env::var("SAFENAV_LOG").unwrap_or_else(|_| "info".into()))
            .env_remove("NOTIFY_SOCKET")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()?;
        self.child = Some(child);
        Ok(())
    }

    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(|c| c.id())
    }

    /// Alive and not stopped (a SIGSTOPped process is alive but does nothing).
    fn running(&mut self) -> bool {
        let Some(c) = self.child.as_mut() else { return false };
        if !matches!(c.try_wait(), Ok(None)) {
            return false;
        }
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", c.id())).unwrap_or_default();
        let state = stat.rfind(')').and_then(|i| stat[i + 1..].split_whitespace().next());
        !matches!(state, Some("T" | "t" | "Z" | "X") | None)
    }
}

impl Drop for Supervised {
    /// A process still ours when its handle goes (the launcher failed after starting it:
    /// an unwritable log, devices that never appeared, IPC refused) is stopped, not left
    /// running under PID 1: SIGTERM, half a second, SIGKILL. `stop_all` has already taken
    /// the children of a run that ended normally.
    fn drop(&mut self) {
        let Some(mut c) = self.child.take() else { return };
        if matches!(c.try_wait(), Ok(Some(_))) {
            return;
        }
        // SAFETY: kill(2) on our own, not yet reaped child.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGCONT);
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_millis(500);
        while Instant::now() < deadline && matches!(c.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

/// The binaries live next to this one (target/release or the install prefix).
fn sibling(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from(name));
    exe.parent().map_or_else(|| PathBuf::from(name), |d| d.join(name))
}

pub(crate) fn find_scenario(spec: &str) -> Result<PathBuf, String> {
    let direct = PathBuf::from(spec);
    if direct.is_file() {
        return Ok(direct);
    }
    let file = format!("{spec}.toml");
    let mut candidates =
        vec![PathBuf::from("config/scenarios").join(&file), PathBuf::from("/etc/safenav/scenarios").join(&file)];
    if let Ok(exe) = std::env::current_exe() {
        // target/<profile>/safenav → the repository's config/.
        if let Some(root) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
            candidates.push(root.join("config/scenarios").join(&file));
        }
    }
    // The source tree this binary was built from (a build with its own target dir).
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios").join(&file));
    candidates.into_iter().find(|p| p.is_file()).ok_or_else(|| {
        format!("no scenario {spec:?}: not a file, and not in config/scenarios or /etc/safenav/scenarios")
    })
}

pub fn run(args: &RunArgs, shutdown: &Shutdown) -> Result<i32, Box<dyn std::error::Error>> {
    let done = execute(args, shutdown)?;
    if let Some(report) = &done.report {
        print_report(args.json, &done.out, report)?;
    }
    Ok(done.code)
}

/// The run without printing: the run folder is written, the report and record returned.
pub fn execute(args: &RunArgs, shutdown: &Shutdown) -> Result<Executed, Box<dyn std::error::Error>> {
    let refused = |code| Executed { code, report: None, record: None, out: PathBuf::new() };
    let scenario_path = match find_scenario(&args.scenario) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(refused(exit::CONFIG));
        }
    };
    let scenario: Scenario = match safenav_runtime::config::load(Some(&scenario_path)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(refused(exit::CONFIG));
        }
    };
    let layout = crate::coverage::layout(&scenario.lidar_driver(), &scenario.radar_driver());
    if let Some(w) = crate::coverage::warning(&layout) {
        tracing::warn!(scenario = %scenario.name, "sensor coverage: {w}");
    }
    let out = crate::output::folder(args.out.as_deref(), &scenario.name);
    let (logs, cfg_dir, dev) = (out.join("logs"), out.join("config"), out.join("dev"));
    for d in [&logs, &cfg_dir, &dev] {
        crate::output::create_dir(d)?;
    }
    crate::replay::save_scenario(&scenario_path, &out)?;
    if args.fast {
        if !args.inject.is_empty() {
            eprintln!("safenav: --inject needs the multi-process run (faults kill and stop processes); drop --fast");
            return Ok(refused(exit::USAGE));
        }
        return run_fast(args, &scenario, &out, shutdown);
    }
    let domain_name = args.domain.clone().unwrap_or_else(|| format!("run{}", std::process::id()));
    let domain = Domain::new(&domain_name)?;
    let configs = write_configs(&scenario, &cfg_dir)?;
    let s = |v: &str| v.to_string();
    let dev_s = dev.to_string_lossy().into_owned();
    let spec = |name: &'static str, bin: &str, args: Vec<String>| Supervised {
        name,
        program: sibling(bin),
        args,
        child: None,
        restarts: 0,
        log: logs.join(format!("{name}.log")),
    };
    // Start order: the simulator (devices), drivers, estimator, controller, safety.
    let mut sim_args = vec![s("--scenario"), scenario_path.to_string_lossy().into_owned(), s("--links"), dev_s.clone()];
    for f in args.inject.iter().filter(|f| f.is_device_fault()) {
        sim_args.extend([s("--fault"), f.sim_argument()]);
    }
    let mut procs = vec![spec("sim", "safenav-sim", sim_args)];
    procs[0].spawn(&domain_name)?;
    let start = Instant::now();
    while !["rplidar", "bno055", "a121"].iter().all(|d| dev.join(d).exists()) {
        if start.elapsed() > Duration::from_secs(10) {
            return Err(
                format!("the simulator did not create its devices; see {}", logs.join("sim.log").display()).into()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    procs.push(spec(
        "lidar",
        "safenav-rplidar",
        vec![s("--device"), format!("{dev_s}/rplidar"), s("--config"), configs.rplidar],
    ));
    procs.push(spec("imu", "safenav-bno055", vec![s("--device"), format!("{dev_s}/bno055")]));
    procs.push(spec(
        "radar",
        "safenav-a121",
        vec![s("--device"), format!("{dev_s}/a121"), s("--config"), configs.a121],
    ));
    procs.push(spec("ekf", "safenav-ekf", vec![s("--config"), configs.ekf]));
    // Fresh control-topic keys for this stack, for the three that sign or verify: no other
    // process may command the wheels or allow them to move.
    let keys_dir = cfg_dir.join("keys");
    safenav_runtime::auth::Keys::generate(&keys_dir)
        .map_err(|cause| crate::output::OutputError { path: keys_dir.clone(), cause })?;
    let keys = keys_dir.to_string_lossy().into_owned();
    procs.push(spec("nmpc", "safenav-nmpc", vec![s("--config"), configs.nmpc, s("--keys"), keys.clone()]));
    procs.push(spec("watchdog", "safenav-watchdog", vec![s("--keys"), keys.clone()]));
    procs.push(spec("base", "safenav-base", vec![s("--keys"), keys]));
    for p in procs.iter_mut().skip(1) {
        p.spawn(&domain_name)?;
    }
    let realtime = realtime_of(&procs);
    if realtime["granted"].as_array().is_some_and(|g| g.is_empty()) {
        tracing::warn!(
            "real-time scheduling not permitted (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO): base, watchdog and \
             NMPC run time-shared, and their timing will degrade under load"
        );
    }
    let ipc = Ipc::open("safenav-run", &domain)?;
    let mut rec = Record::default();
    let mut tape = crate::recording::Tape::create(&out.join("recording.mcap"));
    let mut faults = Faults::new(&args.inject);
    let mut probes = Probes::new(&domain_name);
    let outcome = supervise(
        &ipc,
        &scenario,
        args,
        shutdown,
        &mut procs,
        &domain_name,
        &mut rec,
        &mut tape,
        &mut faults,
        &mut probes,
    );
    let cpu = resources(&procs);
    let alive: std::collections::BTreeMap<_, _> = procs.iter_mut().map(|p| (p.name, p.running())).collect();
    let running_end = crate::checks::ipc_files(&domain_name);
    faults.end_stress();
    stop_all(&mut procs);
    // What the services did not clean up themselves (one killed by the shutdown's SIGKILL),
    // then this process's own node; whatever is left after that has leaked.
    let reclaimed = ipc.cleanup_dead_nodes();
    drop(ipc);
    let after = crate::checks::ipc_files(&domain_name);
    let outcome = outcome?;
    let restarts = procs.iter().map(|p| (p.name, p.restarts)).collect();
    let mut report = build_report(&scenario, &rec, &outcome, &restarts, &cpu);
    report["faults"] = faults.report(&rec);
    report["stale_motion"] = crate::checks::stale_motion(&rec, crate::checks::STALE_TOLERANCE_NS).to_json();
    report["stale_motion_wheels"] = crate::checks::stale_wheels_report(&rec, &faults.base_down());
    report["motion_after_stop"] = crate::checks::motion_after_stop(&rec);
    report["alive_at_end"] = json!(alive);
    report["realtime"] = realtime;
    report["ipc"] =
        crate::checks::ipc_report(&domain_name, probes.running_start.as_deref(), &running_end, &after, reclaimed);
    report["resources_samples"] = json!(probes.samples);
    report["recording"] = crate::recording::for_report(tape.finish(), &out.join("recording.mcap"), &rec);
    report["plots"] = crate::plots::for_report(&scenario, &rec, &out);
    report["estimation"]["nees"]["monte_carlo"] =
        crate::consistency::for_report(&scenario, args.consistency_runs, out.as_ref());
    write_report(out.as_ref(), &report)?;
    let code = exit_code(&report, &outcome);
    Ok(Executed { code, report: Some(report), record: Some(rec), out })
}

/// A run's exit: [`exit::UNSAFE`] if it was unsafe ([`crate::checks::safety_findings`]), whatever else it did; otherwise OK when
/// it was interrupted (Ctrl-C is the user's choice; what ran is written); with the
/// scenario's `[expect]` section, OK only when every expectation passed (FAILURE naming
/// the ones that did not); without, OK when it reached its goal, FAILURE when it missed it.
fn exit_code(report: &serde_json::Value, outcome: &Outcome) -> i32 {
    // A check the report lacks (a fast run has only collisions) counts as passed.
    let found = crate::checks::safety_findings(report, false);
    let expectations = report["expectations"].as_array().map_or(0, Vec::len);
    let failed = crate::expect::failures(report);
    if !found.is_empty() {
        eprintln!("safenav: the run was unsafe: {}", found.join("; "));
        exit::UNSAFE
    } else if outcome.interrupted {
        exit::OK
    } else if expectations > 0 {
        if failed.is_empty() {
            exit::OK
        } else {
            eprintln!("safenav: {} of {expectations} expectations failed: {}", failed.len(), failed.join("; "));
            exit::FAILURE
        }
    } else if outcome.reached {
        exit::OK
    } else {
        exit::FAILURE
    }
}

/// report.json and report.md into the run folder.
pub(crate) fn write_report(out: &Path, report: &serde_json::Value) -> Result<(), crate::output::OutputError> {
    // A serde_json::Value always serialises.
    let json = serde_json::to_string_pretty(report).unwrap_or_default();
    crate::output::write(&out.join("report.json"), json)?;
    crate::output::write(&out.join("report.md"), report_markdown(report))
}

/// One of report.json and report.md to stdout.
pub(crate) fn print_report(json_out: bool, out: &Path, report: &serde_json::Value) -> std::io::Result<()> {
    if json_out {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        println!("{}", report_markdown(report));
        println!("run folder: {}", out.display());
    }
    Ok(())
}

/// What the launcher samples while the stack runs: resident memory of every service
/// (every 10 s; the soak's figures) and the domain's iceoryx2 files once the stack is up.
struct Probes {
    domain: String,
    next_sample_s: f64,
    samples: Vec<serde_json::Value>,
    /// The domain's files 5 s after the first ground truth (the stack is up).
    running_start: Option<Vec<crate::checks::IpcFile>>,
}

impl Probes {
    const PERIOD_S: f64 = 10.0;

    fn new(domain: &str) -> Self {
        Self { domain: domain.into(), next_sample_s: Self::PERIOD_S, samples: Vec::new(), running_start: None }
    }

    fn poll(&mut self, rec: &Record, procs: &[Supervised]) {
        let Some(t) = rec.truth.last().map(|t| rec.secs(t.header.stamp_ns)) else { return };
        if self.running_start.is_none() && t >= 5.0 {
            self.running_start = Some(crate::checks::ipc_files(&self.domain));
        }
        if t >= self.next_sample_s {
            self.next_sample_s += Self::PERIOD_S;
            let rss: std::collections::BTreeMap<_, _> = resources(procs).into_iter().map(|(n, _, r)| (n, r)).collect();
            self.samples.push(json!({"t_s": t, "rss_mb": rss}));
        }
    }
}

/// `--fast`: the in-process pipeline on simulated time ([`crate::fast`]), same report.
fn run_fast(
    args: &RunArgs,
    sc: &Scenario,
    out: &Path,
    shutdown: &Shutdown,
) -> Result<Executed, Box<dyn std::error::Error>> {
    let cfg = match crate::fast::Configs::for_scenario(sc) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(Executed { code: exit::CONFIG, report: None, record: None, out: out.to_path_buf() });
        }
    };
    let limit = args.timeout.unwrap_or(sc.duration_s);
    let headless = args.headless;
    let stop = || shutdown.requested().is_some();
    // Each core's lines into logs/, as the live services' are (issue 21: a fast run's
    // logs/ was empty, and a halt's reason was nowhere but the report).
    let logs = out.join("logs");
    let cores = [
        ("safenav_nmpc", "nmpc.log"),
        ("safenav_ekf", "ekf.log"),
        ("safenav_watchdog", "watchdog.log"),
        ("safenav_base", "base.log"),
        ("safenav_sim", "sim.log"),
    ];
    let (rec, outcome) = safenav_runtime::logging::to_files(&logs, &cores, || {
        crate::fast::simulate_until(
            sc,
            cfg,
            limit,
            |t, rec| {
                if let (Some(g), Some(st), Some(c)) = (rec.truth.last(), rec.states.last(), rec.commands.last()) {
                    tracing::debug!(
                        t,
                        truth = ?(g.pose.x, g.pose.y, g.pose.yaw),
                        estimate = ?(st.pose.x, st.pose.y, st.pose.yaw),
                        status = ?ipc_types::SolverStatus::from_u32(c.status),
                        v = c.v_mps,
                        omega = c.omega_radps,
                        tracks = st.track_count,
                        "fast run"
                    );
                }
                if !headless {
                    let (x, y) = rec.truth.last().map_or((0.0, 0.0), |g| (g.pose.x, g.pose.y));
                    eprint!("\r{} (fast) {t:>5.1}/{limit:.0} s simulated  robot ({x:>5.2}, {y:>5.2})   ", sc.name);
                }
            },
            stop,
        )
    })
    .map_err(|cause| crate::output::OutputError { path: logs.clone(), cause })?;
    if !headless {
        eprintln!();
    }
    let mut report = build_report(sc, &rec, &outcome, &Default::default(), &[]);
    let recording = out.join("recording.mcap");
    report["recording"] =
        crate::recording::for_report(crate::recording::write_record(&rec, &recording), &recording, &rec);
    report["plots"] = crate::plots::for_report(sc, &rec, out);
    report["estimation"]["nees"]["monte_carlo"] = crate::consistency::for_report(sc, args.consistency_runs, out);
    write_report(out, &report)?;
    let code = exit_code(&report, &outcome);
    Ok(Executed { code, report: Some(report), record: Some(rec), out: out.to_path_buf() })
}

struct Configs {
    ekf: String,
    nmpc: String,
    rplidar: String,
    a121: String,
}

/// Per-run service configs: start pose and goal come from the scenario, and the drivers'
/// blind sector and radar mounting from its `[sensors]`.
fn write_configs(sc: &Scenario, dir: &Path) -> Result<Configs, crate::output::OutputError> {
    let ekf = dir.join("ekf.toml");
    // A restarted EKF resumes from here; a reused run folder must not hand it a pose of
    // an earlier run.
    let resume = dir.join("ekf-pose.json");
    let _ = std::fs::remove_file(&resume);
    crate::output::write(&ekf, format!("resume_file = {:?}\n{}", resume.to_string_lossy(), sim_ekf_toml(sc)))?;
    let nmpc = dir.join("nmpc.toml");
    crate::output::write(&nmpc, crate::nmpc_config::for_scenario(sc))?;
    let (rplidar_text, a121_text) = sc.driver_configs();
    let (rplidar, a121) = (dir.join("rplidar.toml"), dir.join("a121.toml"));
    crate::output::write(&rplidar, rplidar_text)?;
    crate::output::write(&a121, a121_text)?;
    let p = |p: PathBuf| p.to_string_lossy().into_owned();
    Ok(Configs { ekf: p(ekf), nmpc: p(nmpc), rplidar: p(rplidar), a121: p(a121) })
}

/// How a run ended.
pub struct Outcome {
    pub reached: bool,
    /// Simulated seconds from the first ground truth to the goal.
    pub time_to_goal_s: Option<f64>,
    pub interrupted: bool,
    /// Wall-clock seconds the run took.
    pub duration_s: f64,
}

/// Takes what arrived on `sub`: recorded, then handed to `keep`. A receive error (a
/// rejected message is logged by the subscriber) costs that message, not the run.
fn drain<M: ipc_types::topics::Message + crate::json::ToJson>(
    sub: &Subscriber<M>,
    tape: &mut crate::recording::Tape,
    mut keep: impl FnMut(&M),
) {
    let _ = sub.receive_each(|m| {
        tape.record(m);
        keep(m);
    });
}

// The run's whole state, each piece its own argument.
#[allow(clippy::too_many_arguments)]
fn supervise(
    ipc: &Ipc,
    sc: &Scenario,
    args: &RunArgs,
    shutdown: &Shutdown,
    procs: &mut [Supervised],
    domain: &str,
    rec: &mut Record,
    tape: &mut crate::recording::Tape,
    faults: &mut Faults,
    probes: &mut Probes,
) -> Result<Outcome, Box<dyn std::error::Error>> {
    let truth = ipc.subscriber::<GroundTruth>()?;
    let states = ipc.subscriber::<StateEstimate>()?;
    let commands = ipc.subscriber::<ControlCommand>()?;
    let safety = ipc.subscriber::<SafetyState>()?;
    let lidar = ipc.subscriber::<LidarScan>()?;
    let health = ipc.subscriber::<Health>()?;
    let applied = ipc.subscriber::<AppliedMotion>()?;
    // Recorded only, every topic: the sensors for replay.
    let imu = ipc.subscriber::<ipc_types::ImuSample>()?;
    let radar = ipc.subscriber::<ipc_types::RadarDetections>()?;
    let limit = args.timeout.unwrap_or(sc.duration_s);
    let goal = sc.goal.waypoints.last().copied().unwrap_or([sc.robot.start[0], sc.robot.start[1]]);
    let start = Instant::now();
    let mut last_progress = Instant::now();
    loop {
        // Everything goes on the tape; what the report needs also into the record.
        drain(&imu, tape, |m| rec.imu.push(*m));
        drain(&radar, tape, |m| rec.radar.push(*m));
        drain(&truth, tape, |m| rec.truth.push(*m));
        drain(&states, tape, |m| rec.states.push(*m));
        drain(&commands, tape, |m| rec.commands.push(*m));
        drain(&safety, tape, |m| rec.safety.push(*m));
        drain(&health, tape, |m| rec.health.push(*m));
        drain(&applied, tape, |m| rec.applied.push(*m));
        drain(&lidar, tape, |m| rec.push_scan(m));
        // Restart what crashed, as systemd's Restart=always would; the simulator ending
        // cleanly means the scenario's time is up.
        let mut scenario_over = false;
        for p in procs.iter_mut() {
            if let Some(c) = p.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                if p.name == "sim" && status.success() {
                    scenario_over = true;
                    continue;
                }
                tracing::warn!(service = p.name, %status, "exited; restarting");
                p.restarts += 1;
                std::thread::sleep(Duration::from_millis(200));
                p.spawn(domain)?;
            }
        }
        faults.inject(rec, procs);
        probes.poll(rec, procs);
        let elapsed = start.elapsed().as_secs_f64();
        let here = rec.truth.last();
        let at_goal = here.is_some_and(|t| {
            (t.pose.x - goal[0]).hypot(t.pose.y - goal[1]) < sc.goal.tolerance_m && t.speed_mps.abs() < 0.02
        });
        if !args.headless && last_progress.elapsed() > Duration::from_millis(500) {
            last_progress = Instant::now();
            let (x, y, v) = here.map_or((0.0, 0.0, 0.0), |t| (t.pose.x, t.pose.y, t.speed_mps));
            let mode = rec.safety.last().and_then(|s| SafetyMode::from_u32(s.mode)).map_or("-", |m| m.as_str());
            eprint!(
                "\r{} {elapsed:>5.1}/{limit:.0} s  robot ({x:>5.2}, {y:>5.2}) {v:>4.2} m/s  {mode:<8}  goal {:>4.2} m   ",
                sc.name,
                here.map_or(f64::NAN, |t| (t.pose.x - goal[0]).hypot(t.pose.y - goal[1]))
            );
        }
        if at_goal || scenario_over || elapsed > limit || shutdown.requested().is_some() {
            if !args.headless {
                eprintln!();
            }
            let t0 = rec.truth.first().map_or(0.0, |t| t.sim_time_s);
            return Ok(Outcome {
                reached: at_goal,
                time_to_goal_s: if at_goal { here.map(|t| t.sim_time_s - t0) } else { None },
                interrupted: shutdown.requested().is_some(),
                duration_s: elapsed,
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The run's `--inject` faults: when each happened, for the report.
struct Faults {
    list: Vec<crate::inject::Injection>,
    /// CLOCK_MONOTONIC ns at which each fault started, once it did.
    fired_ns: Vec<Option<u64>>,
    /// A stopped process has been continued, a stress ended.
    continued: Vec<bool>,
    /// CLOCK_MONOTONIC ns of the simulator's time 0, from its first ground truth.
    sim_epoch_ns: Option<u64>,
    /// The CPU hogs of a `stress:cpu` fault while one runs.
    hogs: Option<crate::inject::Hogs>,
}

impl Faults {
    /// A process fault or a stress waits up to this long past its time for the robot to be
    /// moving: hitting a stack that is already stopped (a debug build's missed deadlines)
    /// would prove nothing. Device faults run on the simulator's own schedule.
    const ARM_SLACK_S: f64 = 3.0;

    fn new(list: &[crate::inject::Injection]) -> Self {
        Self {
            list: list.to_vec(),
            fired_ns: vec![None; list.len()],
            continued: vec![false; list.len()],
            sim_epoch_ns: None,
            hogs: None,
        }
    }

    fn signal(procs: &[Supervised], name: &str, sig: i32) -> bool {
        match procs.iter().find(|p| p.name == name).and_then(Supervised::pid) {
            // SAFETY: kill(2) on our own child.
            Some(pid) => unsafe { libc::kill(pid as i32, sig) == 0 },
            None => false,
        }
    }

    /// Fires what is due at the simulator's current time.
    fn inject(&mut self, rec: &Record, procs: &[Supervised]) {
        if self.list.is_empty() {
            return;
        }
        let Some(epoch) = self.sim_epoch_ns.or_else(|| {
            let t = rec.truth.first()?;
            Some(t.header.stamp_ns.saturating_sub((t.sim_time_s * 1e9) as u64))
        }) else {
            return;
        };
        self.sim_epoch_ns = Some(epoch);
        let now = ipc_types::now_ns();
        let sim_s = now.saturating_sub(epoch) as f64 / 1e9;
        let moving = rec.applied.last().is_some_and(|a| a.v_mps != 0.0 || a.omega_radps != 0.0)
            && rec.safety.last().is_some_and(|s| s.mode == SafetyMode::Run.code());
        for i in 0..self.list.len() {
            let f = &self.list[i];
            if f.is_device_fault() {
                // The simulator's device does it on its own clock.
                if self.fired_ns[i].is_none() && sim_s >= f.at_s {
                    self.fired_ns[i] = Some(epoch + (f.at_s * 1e9) as u64);
                }
                continue;
            }
            let due = sim_s >= f.at_s && (moving || sim_s >= f.at_s + Self::ARM_SLACK_S);
            if self.fired_ns[i].is_none() && due {
                let fired = if f.kind == "stress" {
                    self.hogs = Some(crate::inject::Hogs::start());
                    true
                } else if f.is_process_fault() {
                    let sig = if f.kind == "kill" { libc::SIGKILL } else { libc::SIGSTOP };
                    Self::signal(procs, &f.target, sig)
                } else {
                    false
                };
                if fired {
                    tracing::warn!(kind = %f.kind, target = %f.target, at_s = sim_s, "fault injected");
                    self.fired_ns[i] = Some(now);
                }
            }
            let Some(fired) = self.fired_ns[i] else { continue };
            let over = now >= fired + (f.duration_s * 1e9) as u64;
            if f.kind == "stop" && !self.continued[i] && over {
                self.continued[i] = Self::signal(procs, &f.target, libc::SIGCONT);
            }
            if f.kind == "stress" && !self.continued[i] && over {
                self.continued[i] = true;
                self.end_stress();
            }
        }
    }

    /// The hogs end with the run at the latest.
    fn end_stress(&mut self) {
        if let Some(h) = self.hogs.take() {
            tracing::info!(threads = h.threads(), "stress over");
        }
    }

    /// When the base was dead or hung by a fault: from the fault to its end (a kill's is at
    /// once; the restarted base applies zero first) plus the motor controller's own timeout
    /// and the truth's 20 ms period, with 30 ms to spare.
    fn base_down(&self) -> Vec<(u64, u64)> {
        let timeout_ns = (safenav_sim::robot::RobotParams::default().command_timeout_s * 1e9) as u64;
        let restart_ns = 50_000_000;
        self.list
            .iter()
            .zip(&self.fired_ns)
            .filter(|(f, _)| f.is_process_fault() && f.target == "base")
            .filter_map(|(f, fired)| fired.map(|at| (at, at + (f.duration_s * 1e9) as u64 + timeout_ns + restart_ns)))
            .collect()
    }

    fn report(&self, rec: &Record) -> serde_json::Value {
        let entries: Vec<serde_json::Value> = self
            .list
            .iter()
            .zip(&self.fired_ns)
            .map(|(f, fired)| match fired {
                Some(at) => {
                    let end = at + (f.duration_s * 1e9) as u64;
                    let mut v = crate::inject::outcome(f, *at, end, rec);
                    if f.kind == "stress" {
                        v["stress"] = crate::checks::stress_window(rec, *at, end);
                    }
                    v
                }
                None => json!({"kind": f.kind, "target": f.target, "at_s": f.at_s, "injected": false,
                               "why": "the run ended before its time"}),
            })
            .collect();
        serde_json::Value::Array(entries)
    }
}

/// CPU (% of one core, since start) and resident memory (MB) per service, from /proc.
fn resources(procs: &[Supervised]) -> Vec<(&'static str, f64, f64)> {
    let tick = 100.0; // USER_HZ on Linux
    procs
        .iter()
        .filter_map(|p| {
            let pid = p.pid()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            let rest = &stat[stat.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            let cpu_s = (f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / tick;
            let started_ticks: f64 = f.get(19)?.parse().ok()?;
            let uptime: f64 = std::fs::read_to_string("/proc/uptime").ok()?.split_whitespace().next()?.parse().ok()?;
            let alive_s = (uptime - started_ticks / tick).max(1e-3);
            let rss_kb: f64 = std::fs::read_to_string(format!("/proc/{pid}/status"))
                .ok()?
                .lines()
                .find(|l| l.starts_with("VmRSS:"))?
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            Some((p.name, 100.0 * cpu_s / alive_s, rss_kb / 1024.0))
        })
        .collect()
}

/// SIGTERM in reverse start order, then SIGKILL what is left after 2 s.
fn stop_all(procs: &mut [Supervised]) {
    for p in procs.iter().rev() {
        if let Some(pid) = p.pid() {
            // SAFETY: kill(2) on our own child. A stopped one (stop:…) must run to hear SIGTERM.
            unsafe {
                libc::kill(pid as i32, libc::SIGCONT);
                libc::kill(pid as i32, libc::SIGTERM);
            }
        }
    }
    let deadline = Instant::now() + Duration::from_secs(2);
    for p in procs.iter_mut().rev() {
        if let Some(mut c) = p.child.take() {
            while Instant::now() < deadline && matches!(c.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// How often the watchdog entered `halted` (the NMPC found no feasible path).
pub fn halts(safety: &[SafetyState]) -> usize {
    safety
        .windows(2)
        .filter(|w| w[1].mode == SafetyMode::Halted.code() && w[0].mode != SafetyMode::Halted.code())
        .count()
}

/// `--timeout`: a number of seconds in (0, the longest scenario]; `inf` or NaN would run
/// (and record) for ever.
fn run_seconds(s: &str) -> Result<f64, String> {
    let max = safenav_sim::scenario::MAX_DURATION_S;
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= max => Ok(v),
        Ok(v) => Err(format!("must be more than 0 and at most {max} seconds, got {v}")),
        Err(e) => Err(format!("not a number of seconds: {e}")),
    }
}

/// The controller's halts, episode by episode (consecutive Halted commands): when each
/// began and ended (`null`: still halted at the end of the run), and its reason.
pub fn halt_episodes(rec: &Record) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    let mut open: Option<(f64, u32)> = None;
    for c in &rec.commands {
        let halted = c.status == SolverStatus::Halted.code();
        match (open, halted) {
            (None, true) => open = Some((rec.secs(c.header.stamp_ns), c.halt_reason)),
            (Some((t0, reason)), false) => {
                let t1 = rec.secs(c.header.stamp_ns);
                out.push(episode(t0, Some(t1), reason));
                open = None;
            }
            _ => {}
        }
    }
    if let Some((t0, reason)) = open {
        out.push(episode(t0, None, reason));
    }
    out
}

fn episode(t0: f64, t1: Option<f64>, reason: u32) -> serde_json::Value {
    let reason = ipc_types::HaltReason::from_u32(reason).map_or("unknown", ipc_types::HaltReason::label);
    json!({"start_s": t0, "end_s": t1, "duration_s": t1.map(|t| t - t0), "reason": reason})
}

pub(crate) fn build_report(
    sc: &Scenario,
    rec: &Record,
    outcome: &Outcome,
    restarts: &std::collections::BTreeMap<&'static str, u32>,
    cpu: &[(&'static str, f64, f64)],
) -> serde_json::Value {
    let reference: Vec<[f64; 2]> =
        std::iter::once([sc.robot.start[0], sc.robot.start[1]]).chain(sc.goal.waypoints.iter().copied()).collect();
    let driven: Vec<[f64; 2]> = rec.truth.iter().map(|t| [t.pose.x, t.pose.y]).collect();
    let clearance: Vec<f64> = rec.truth.iter().map(|t| t.min_range_m).collect();
    let d_safe = 0.5;
    let mut circles: Vec<([f64; 2], f64)> = Vec::new();
    for o in &sc.obstacles {
        match o.shape {
            safenav_sim::scenario::ShapeKind::Circle => circles.push((o.center, o.radius_m)),
            // A box as the stadium inside it: circles of its half-depth along its long axis,
            // 2 cm apart. Inside the box, so the floor stays a lower bound (its circumscribed
            // circle made a 2.5 m wall a 1.25 m disc and the floor larger than any path).
            safenav_sim::scenario::ShapeKind::Box => {
                let (long, short, along) = if o.size[0] >= o.size[1] {
                    (o.size[0], o.size[1], o.yaw_deg.to_radians())
                } else {
                    (o.size[1], o.size[0], o.yaw_deg.to_radians() + std::f64::consts::FRAC_PI_2)
                };
                let (h, reach) = (short / 2.0, (long - short) / 2.0);
                let n = (2.0 * reach / 0.02).ceil().max(1.0) as usize;
                for k in 0..=n {
                    let u = -reach + 2.0 * reach * k as f64 / n as f64;
                    circles.push(([o.center[0] + u * along.cos(), o.center[1] + u * along.sin()], h));
                }
            }
        }
    }
    // People where they stand when passed: where each was when the robot drew level with
    // them along the reference (a person who crossed and walked on, or left before, does
    // not block the path; one passed twice counts twice).
    let ids: Vec<u32> = (0..sc.people.len()).map(|j| (sc.obstacles.len() + 1 + j) as u32).collect();
    let mut ahead: Vec<Option<bool>> = vec![None; ids.len()];
    let total: f64 = reference.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
    let mut station = 0.0;
    for t in &rec.truth {
        let robot = [t.pose.x, t.pose.y];
        if let Some((s, _)) = evaluate::project(&reference, robot, station - 0.3, station + 0.6) {
            station = s;
        }
        for (j, id) in ids.iter().enumerate() {
            let o = t.obstacles.iter().take(t.obstacle_count as usize).find(|o| o.id == *id && o.active != 0);
            let Some(o) = o else {
                ahead[j] = None;
                continue;
            };
            let Some((s, _)) = evaluate::project(&reference, o.position, station - 2.0, station + 2.0) else {
                continue;
            };
            // Beyond either end of the reference a person is never drawn level with.
            if s <= 1e-6 || s >= total - 1e-6 {
                ahead[j] = None;
                continue;
            }
            let now_ahead = s > station;
            if ahead[j] == Some(true) && !now_ahead {
                circles.push((o.position, sc.people[j].radius_m));
            }
            ahead[j] = Some(now_ahead);
        }
    }
    let n = 2001;
    let path = evaluate::error_stats(&evaluate::path_error(&reference, &driven, n));
    let floor = evaluate::error_stats(&evaluate::path_error_floor(&reference, &circles, d_safe, n));
    let (mut pos, mut vel, mut blind_lidar) = (Vec::new(), Vec::new(), Vec::new());
    for s in rec.states.iter().filter(|s| s.stale & stale::ESTIMATE == 0) {
        if let Some(t) = rec.truth_interp(s.header.stamp_ns) {
            pos.push((s.pose.x - t.pose.x).hypot(s.pose.y - t.pose.y));
            vel.push((s.speed_mps - t.speed_mps).abs());
        }
    }
    // The blind sector, every 0.1 s an obstacle is in it within 2 m: what the estimate
    // represented there against the truth, steps with nothing represented included.
    let blind = blind_steps(sc, rec, |ns| rec.secs(ns));
    let blind_ekf: Vec<f64> = blind.iter().map(|b| b.error_m()).collect();
    let blind_covered = blind.iter().filter(|b| b.covered()).count();
    for &LidarMin { stamp_ns: stamp, range_m: lidar_min } in &rec.lidar_min {
        if let Some(t) = rec.truth_at(stamp)
            && sc.in_blind_sector(t.min_range_bearing_rad)
            && t.min_range_m.is_finite()
            && lidar_min.is_finite()
        {
            // The LiDAR's minimum is to any surface (walls too) and from its centre: the
            // paper's comparison of what each source reports as "the nearest thing".
            blind_lidar.push((lidar_min - t.min_range_m).abs());
        }
    }
    let stats = |v: &[f64]| evaluate::error_stats(v).map(|e: ErrorStats| json!({"mean": e.mean, "sd": e.sd}));
    let imu_only = imu_only_errors(sc, rec);
    let nees = nees_report(rec);
    let solve_ms: Vec<f64> = rec.commands.iter().map(|c| c.solve_time_us as f64 / 1000.0).collect();
    let e2e_us: Vec<f64> =
        rec.commands.iter().map(|c| c.header.stamp_ns.saturating_sub(c.header.source_stamp_ns) as f64 / 1e3).collect();
    let hop_us: Vec<f64> = rec
        .commands
        .iter()
        .filter(|c| c.header.trigger_stamp_ns != 0)
        .map(|c| c.header.stamp_ns.saturating_sub(c.header.trigger_stamp_ns) as f64 / 1e3)
        .collect();
    // How old the estimate was when the NMPC began the solve it answered: the command's
    // stamp less its solve time, less the estimate's stamp (issue 17: p99 ≤ 5 ms).
    let age_at_solve_us: Vec<f64> = rec
        .commands
        .iter()
        .filter(|c| c.header.trigger_stamp_ns != 0)
        .map(|c| {
            let started = c.header.stamp_ns.saturating_sub(c.solve_time_us as u64 * 1000);
            started.saturating_sub(c.header.trigger_stamp_ns) as f64 / 1e3
        })
        .collect();
    let ekf_hop: Vec<f64> = rec
        .states
        .iter()
        .filter(|s| s.header.trigger_stamp_ns != 0)
        .map(|s| s.header.stamp_ns.saturating_sub(s.header.trigger_stamp_ns) as f64 / 1e3)
        .collect();
    let pct =
        |v: &[f64]| evaluate::percentiles(v).map(|p: Percentiles| json!({"p50": p.p50, "p99": p.p99, "max": p.max}));
    let watchdog = rec.health.iter().rev().find(|h| h.service == Producer::Watchdog.code());
    let halts = halts(&rec.safety);
    let mut report = json!({
        "scenario": sc.name,
        "reached_goal": outcome.reached,
        "time_to_goal_s": outcome.time_to_goal_s,
        "duration_s": outcome.duration_s,
        "interrupted": outcome.interrupted,
        "collisions": evaluate::collisions(&clearance, sc.robot.radius_m),
        "min_clearance_m": clearance.iter().copied().fold(f64::INFINITY, f64::min),
        "path_error_m": path.map(|e| json!({"mean": e.mean, "max": e.max, "rmse": e.rmse, "sd": e.sd})),
        "path_error_floor_m": floor.map(|e| json!({"mean": e.mean, "rmse": e.rmse})),
        "halts": halts,
        "halt_episodes": halt_episodes(rec),
        "estimation": {
            "position_error_m": stats(&pos),
            "imu_only_position_error_m": stats(&imu_only),
            "nees": nees,
            "velocity_error_mps": stats(&vel),
            "blind_spot_range_error_m": {"ekf": stats(&blind_ekf), "lidar": stats(&blind_lidar)},
            "blind_sector": {
                "steps": blind.len(),
                "covered_steps": blind_covered,
                "covered_fraction": (!blind.is_empty()).then(|| blind_covered as f64 / blind.len() as f64),
                "hit_m": evaluate::BLIND_HIT_M,
                "within_m": evaluate::BLIND_WITHIN_M,
            },
        },
        "coverage": crate::coverage::to_json(&crate::coverage::layout(&sc.lidar_driver(), &sc.radar_driver())),
        "latency_us": {
            "ekf_hop": pct(&ekf_hop),
            "nmpc_hop": pct(&hop_us),
            "estimate_age_at_solve": pct(&age_at_solve_us),
            "source_to_command": pct(&e2e_us),
        },
        "nmpc_solve_ms": pct(&solve_ms),
        "deadline_misses": watchdog.map(|h| h.counters[2]),
        "watchdog_stops": watchdog.map(|h| h.counters[0]),
        "faults": [],
        "restarts": restarts,
        "cpu_percent": cpu.iter().map(|(n, c, _)| (*n, *c)).collect::<std::collections::BTreeMap<_, _>>(),
        "rss_mb": cpu.iter().map(|(n, _, r)| (*n, *r)).collect::<std::collections::BTreeMap<_, _>>(),
    });
    // The scenario's [expect] section judged on the figures above.
    let verdicts = crate::expect::check(&sc.expect, &report);
    report["expectations"] = serde_json::to_value(&verdicts).unwrap_or_default();
    report
}

/// The blind-sector evaluation of a run ([`evaluate::blind_sector_steps`]) with the
/// scenario's blanked sector and walls, its times by `secs`; also what the Fig. 4 plot draws.
pub fn blind_steps(sc: &Scenario, rec: &Record, secs: impl Fn(u64) -> f64) -> Vec<evaluate::BlindStep> {
    let walls = sc.world().walls;
    evaluate::blind_sector_steps(&rec.truth, &rec.states, &walls, |b| sc.in_blind_sector(b), secs)
}

/// The paper's IMU-only dead reckoning, integrated from the recorded IMU samples of this
/// same run, against the ground truth at each sample.
fn imu_only_errors(sc: &Scenario, rec: &Record) -> Vec<f64> {
    let mut dr = safenav_ekf::baseline::ImuDeadReckoning::new([sc.robot.start[0], sc.robot.start[1]]);
    let start_yaw = sc.robot.start[2].to_radians();
    rec.imu
        .iter()
        .filter_map(|s| {
            dr.push(s, start_yaw);
            rec.truth_interp(s.header.source_stamp_ns)
                .map(|t| (dr.position[0] - t.pose.x).hypot(dr.position[1] - t.pose.y))
        })
        .collect()
}

/// NEES of the robot state against the ground truth: of the pose (x, y, yaw), the
/// consistency figure, and of the whole published state (x, y, yaw, v, ω) with each
/// component's own. Successive estimates (20 Hz) share most of their information, so the
/// band for the average takes one estimate per second as the independent samples.
///
/// Speed and yaw rate are compared with 50 Hz ground truth; while the base steps its
/// speed (3 m/s² for 50 ms) a few milliseconds of timing are worth many of their σ, so
/// their NEES is reported, not taken as the consistency test.
fn nees_report(rec: &Record) -> serde_json::Value {
    let (mut pose, mut full, mut pose_1hz) = (Vec::new(), Vec::new(), Vec::new());
    let mut component: [Vec<f64>; 5] = Default::default();
    let mut next_s = f64::NEG_INFINITY;
    for s in rec.states.iter().filter(|s| s.stale & stale::ESTIMATE == 0) {
        let Some(n) = rec.truth_interp(s.header.stamp_ns).and_then(|t| evaluate::state_nees(s, &t)) else {
            continue;
        };
        pose.push(n.pose);
        full.push(n.state);
        for i in 0..5 {
            component[i].push(n.component[i]);
        }
        let at = rec.secs(s.header.stamp_ns);
        if at >= next_s {
            pose_1hz.push(n.pose);
            next_s = at + 1.0;
        }
    }
    if pose.is_empty() {
        return serde_json::Value::Null;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let band = evaluate::mean_nees_band(3.0, pose_1hz.len());
    let one = [evaluate::chi2_quantile(3.0, 0.025), evaluate::chi2_quantile(3.0, 0.975)];
    let inside = pose.iter().filter(|&&n| n >= one[0] && n <= one[1]).count() as f64 / pose.len() as f64;
    let m1 = mean(&pose_1hz);
    // Below the band the filter claims less than it knows (safe, loose); above it, more
    // (its covariance cannot be trusted for margins).
    let verdict = if m1 >= band[0] && m1 <= band[1] {
        "consistent"
    } else if m1 > band[1] {
        "overconfident"
    } else {
        "conservative"
    };
    json!({
        "pose": {
            "dof": 3,
            "mean": mean(&pose),
            "mean_1hz": m1,
            "samples_1hz": pose_1hz.len(),
            "band_95_of_mean_1hz": band,
            "consistent": verdict == "consistent",
            "verdict": verdict,
            "fraction_inside_per_sample_band_95": inside,
        },
        "state": {
            "dof": 5,
            "mean": mean(&full),
            "per_component_mean": {
                "x": mean(&component[0]), "y": mean(&component[1]), "yaw": mean(&component[2]),
                "v": mean(&component[3]), "omega": mean(&component[4]),
            },
        },
    })
}

fn report_markdown(r: &serde_json::Value) -> String {
    let f = |v: &serde_json::Value| v.as_f64().map_or("–".to_string(), |x| format!("{x:.3}"));
    let mut s = String::new();
    s += &format!("# safenav run: {}\n\n", r["scenario"].as_str().unwrap_or("?"));
    s += &format!(
        "goal reached: **{}** in {} s · collisions {} · min clearance {} m (d_safe 0.5) · halts {}\n\n",
        r["reached_goal"],
        f(&r["time_to_goal_s"]),
        r["collisions"],
        f(&r["min_clearance_m"]),
        r["halts"]
    );
    if let Some(eps) = r["halt_episodes"].as_array().filter(|e| !e.is_empty()) {
        s += "halts (controller): ";
        let list: Vec<String> = eps
            .iter()
            .take(12)
            .map(|e| match e["end_s"].as_f64() {
                Some(t1) => format!(
                    "{} {:.1}–{t1:.1} s",
                    e["reason"].as_str().unwrap_or("?"),
                    e["start_s"].as_f64().unwrap_or(0.0)
                ),
                None => format!(
                    "{} from {:.1} s to the end",
                    e["reason"].as_str().unwrap_or("?"),
                    e["start_s"].as_f64().unwrap_or(0.0)
                ),
            })
            .collect();
        s += &list.join(" · ");
        if eps.len() > 12 {
            s += &format!(" · … {} more", eps.len() - 12);
        }
        s += "\n\n";
    }
    s += &crate::expect::markdown(&r["expectations"]);
    let cov = &r["coverage"];
    if let Some(u) = cov["uncovered_deg"].as_array() {
        let list: Vec<String> = u.iter().map(|i| format!("{}–{}°", i[0], i[1])).collect();
        s += &format!(
            "sensor coverage: {}\n\n",
            if list.is_empty() {
                "every bearing seen".into()
            } else {
                format!("no sensor sees bearings {}", list.join(", "))
            }
        );
    }
    if let Some(w) = cov["warning"].as_str() {
        s += &format!("**warning**: {w}\n\n");
    }
    if let (Some(wanted), Some(granted)) = (r["realtime"]["wanted"].as_array(), r["realtime"]["granted"].as_array()) {
        let names = |v: &Vec<serde_json::Value>| v.iter().filter_map(|n| n.as_str()).collect::<Vec<_>>().join(", ");
        s += &if granted.len() == wanted.len() {
            format!("real-time: SCHED_FIFO for {}\n\n", names(granted))
        } else {
            format!(
                "**real-time not permitted** for {} (of {}): their timing degrades under load\n\n",
                wanted.len() - granted.len(),
                names(wanted)
            )
        };
    }
    s += "| figure | safenav | floor | paper |\n|---|---|---|---|\n";
    s += &format!(
        "| path error mean / max / RMSE (m) | {} / {} / {} | {} / – / {} | sim 0.50 / 1.02 / 0.62, exp 0.35 / 0.75 / 0.40 |\n",
        f(&r["path_error_m"]["mean"]),
        f(&r["path_error_m"]["max"]),
        f(&r["path_error_m"]["rmse"]),
        f(&r["path_error_floor_m"]["mean"]),
        f(&r["path_error_floor_m"]["rmse"]),
    );
    let e = &r["estimation"];
    s += &format!(
        "| position error mean / SD (m) | {} / {} | | EKF 0.367 / 0.434, IMU only 6.4 / 5.13 |\n",
        f(&e["position_error_m"]["mean"]),
        f(&e["position_error_m"]["sd"])
    );
    s += &format!(
        "| IMU-only position error mean / SD (m) | {} / {} | | 6.4 / 5.13 |\n",
        f(&e["imu_only_position_error_m"]["mean"]),
        f(&e["imu_only_position_error_m"]["sd"])
    );
    let c = &e["nees"]["state"]["per_component_mean"];
    s += &format!(
        "| NEES of this run: pose (3 dof), 1 Hz mean [95 % band if the samples were independent; they are not], verdict; per component x, y, yaw, v, ω (1 each) | {} [{} – {}] {}; {}, {}, {}, {}, {} | | – |\n",
        f(&e["nees"]["pose"]["mean_1hz"]),
        f(&e["nees"]["pose"]["band_95_of_mean_1hz"][0]),
        f(&e["nees"]["pose"]["band_95_of_mean_1hz"][1]),
        e["nees"]["pose"]["verdict"].as_str().unwrap_or("–"),
        f(&c["x"]),
        f(&c["y"]),
        f(&c["yaw"]),
        f(&c["v"]),
        f(&c["omega"]),
    );
    let mc = &e["nees"]["monte_carlo"];
    if mc.is_object() && mc.get("error").is_none() {
        let row = |v: &serde_json::Value| {
            format!(
                "{} [{} – {}], {:.0} % of steps inside, {}",
                f(&v["mean"]),
                f(&v["band_95"][0]),
                f(&v["band_95"][1]),
                100.0 * v["fraction_inside"].as_f64().unwrap_or(0.0),
                v["verdict"].as_str().unwrap_or("–")
            )
        };
        s += &format!(
            "| NEES, Monte Carlo ({} fast runs, run-averaged per 0.1 s step): pose (3 dof); state (5 dof) | {}; {} | | – |\n",
            mc["runs"],
            row(&mc["pose"]),
            row(&mc["state"])
        );
    }
    s += &format!("| speed error mean (m/s) | {} | | 0.038 |\n", f(&e["velocity_error_mps"]["mean"]));
    s += &format!(
        "| blind-spot range error mean / SD (m) | EKF {} / {}, LiDAR {} / {} | | EKF 0.25 / 0.11, LiDAR 0.435 / 0.177 |\n",
        f(&e["blind_spot_range_error_m"]["ekf"]["mean"]),
        f(&e["blind_spot_range_error_m"]["ekf"]["sd"]),
        f(&e["blind_spot_range_error_m"]["lidar"]["mean"]),
        f(&e["blind_spot_range_error_m"]["lidar"]["sd"])
    );
    let bs = &e["blind_sector"];
    s += &format!(
        "| blind-sector coverage: 0.1 s steps with an obstacle in the sector within {} m, represented within {} m | {} of {} ({}) | | – |\n",
        bs["within_m"],
        bs["hit_m"],
        bs["covered_steps"],
        bs["steps"],
        bs["covered_fraction"].as_f64().map_or("–".into(), |c| format!("{:.1} %", 100.0 * c))
    );
    s += &format!(
        "| NMPC solve p50 / p99 (ms) | {} / {} | | 40–55 (CasADi + Ipopt, Pi 4) |\n",
        f(&r["nmpc_solve_ms"]["p50"]),
        f(&r["nmpc_solve_ms"]["p99"])
    );
    s += &format!(
        "| sensor → command p50 / p99 (µs) | {} / {} | | loop 10 Hz |\n",
        f(&r["latency_us"]["source_to_command"]["p50"]),
        f(&r["latency_us"]["source_to_command"]["p99"])
    );
    s += &format!("\nwatchdog stops {} · deadline misses {}\n", r["watchdog_stops"], r["deadline_misses"]);
    if let Some(faults) = r["faults"].as_array().filter(|f| !f.is_empty()) {
        s += "\n| fault | at (s) | detected after (ms) | zero motion applied after (ms) | wheels stopped after (ms) | moving again after (ms) |\n|---|---|---|---|---|---|\n";
        for x in faults {
            s += &format!(
                "| {}:{} | {} | {} | {} | {} | {} |\n",
                x["kind"].as_str().unwrap_or("?"),
                x["target"].as_str().unwrap_or("?"),
                f(&x["at_s"]),
                f(&x["detected_after_ms"]),
                f(&x["stopped_after_ms"]),
                f(&x["wheels_stopped_after_ms"]),
                f(&x["resumed_after_ms"]),
            );
        }
    }
    s += &crate::recording::markdown(&r["recording"]);
    s += &crate::plots::markdown(&r["plots"]);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unsafe_run_is_named_and_a_missing_check_is_not_a_finding() {
        let safe = json!({"collisions": 0, "stale_motion": {"stale": 0}, "stale_motion_wheels": {"stale": 0},
                          "motion_after_stop": {"after_stop": 0}, "alive_at_end": {"ekf": true}});
        assert!(crate::checks::safety_findings(&safe, false).is_empty());
        assert!(crate::checks::safety_findings(&json!({"collisions": 0}), false).is_empty(), "a fast run's report");
        let bad = json!({"collisions": 2, "stale_motion": {"stale": 0}, "stale_motion_wheels": {"stale": 5},
                         "motion_after_stop": {"after_stop": 1}, "alive_at_end": {"ekf": false, "base": true}});
        let f = crate::checks::safety_findings(&bad, false).join(" | ");
        for says in
            ["2 collisions", "stale command in 5 truths", "1 moving after a stop", "not running at the end: ekf"]
        {
            assert!(f.contains(says), "{f}");
        }
        let reached = Outcome { reached: true, time_to_goal_s: Some(1.0), interrupted: false, duration_s: 1.0 };
        assert_eq!(exit_code(&bad, &reached), exit::UNSAFE);
        assert_eq!(exit_code(&safe, &reached), exit::OK);
        assert_eq!(exit_code(&safe, &Outcome { reached: false, ..reached }), exit::FAILURE);
    }

    /// A launcher that fails after starting a child leaves no orphan: dropping the handle
    /// stops the process (it was left under PID 1 before).
    #[test]
    fn a_dropped_supervised_process_is_stopped() {
        let dir = std::env::temp_dir().join(format!("safenav-orphan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut p = Supervised {
            name: "sleeper",
            program: PathBuf::from("sleep"),
            args: vec!["30".into()],
            child: None,
            restarts: 0,
            log: dir.join("sleeper.log"),
        };
        p.spawn("unused").unwrap();
        let pid = p.pid().unwrap() as i32;
        let t = Instant::now();
        drop(p);
        assert!(t.elapsed() < Duration::from_secs(2), "stopping took {:?}", t.elapsed());
        // SAFETY: signal 0 only asks whether the process exists.
        let alive = unsafe { libc::kill(pid, 0) } == 0;
        assert!(!alive, "pid {pid} outlived its handle");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The report's estimation figures on a fast run of the paper's experiment: the pose
    /// NEES never overconfident, the heading consistent, and the paper's IMU-only dead
    /// reckoning, integrated from the same run's IMU samples, worse than the fused estimate.
    #[test]
    fn the_report_measures_consistency_and_the_imu_only_baseline() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/experiment.toml");
        let sc: Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        let cfg = crate::fast::Configs::for_scenario(&sc).unwrap();
        let (rec, outcome) = crate::fast::simulate(&sc, cfg, 30.0, |_, _| {});
        let r = build_report(&sc, &rec, &outcome, &Default::default(), &[]);
        let e = &r["estimation"];
        let nees = &e["nees"]["pose"];
        // One run's samples are correlated (the heading offset is one draw for the whole
        // run), so its band is too narrow to judge by; `consistency::tests` runs the
        // Monte-Carlo test. Measured over these 30 s: pose NEES 2.50 in [2.31, 3.78]; x 0.89,
        // y 1.33, yaw 1.70, v 0.55, ω 1.23 (with the shipped, paper-floored tuning the pose
        // was 1.25, x and y 0.07 and 0.22).
        println!("pose NEES {nees}; per component {}", e["nees"]["state"]["per_component_mean"]);
        assert_ne!(nees["verdict"], "overconfident", "{nees}");
        let yaw = e["nees"]["state"]["per_component_mean"]["yaw"].as_f64().unwrap();
        assert!((0.5..2.0).contains(&yaw), "yaw NEES {yaw:.2}: {}", e["nees"]);
        let fraction = nees["fraction_inside_per_sample_band_95"].as_f64().unwrap();
        // Per sample, 95 % would be inside the band if every sample were independent and
        // the covariance exact: measured 91 %.
        assert!(fraction > 0.85, "{nees}");
        let fused = e["position_error_m"]["mean"].as_f64().unwrap();
        let imu_only = e["imu_only_position_error_m"]["mean"].as_f64().unwrap();
        assert!(imu_only > 2.0 * fused, "IMU only {imu_only:.3} m vs fused {fused:.3} m");
    }
}
