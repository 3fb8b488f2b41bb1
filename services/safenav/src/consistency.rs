//! `safenav consistency`: the robot-state EKF's Monte-Carlo consistency test (Bar-Shalom,
//! Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*, §5.4).
//!
//! One run cannot show consistency: its errors are slow (a heading offset fixed at the start
//! for the whole run, odometry drift that wanders for tens of seconds), so its NEES samples
//! are far from independent and a band computed as if they were is much too narrow. Here
//! the same scenario runs in fast mode under N noise seeds; at each time step the NEES is
//! averaged over the N runs, which are independent, and that average must lie in the
//! two-sided 95 % band of χ²(N·n)/N for about 95 % of the steps.

use crate::evaluate;
use crate::record::Record;
use ipc_types::stale;
use safenav_runtime::exit;
use safenav_sim::scenario::Scenario;
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct ConsistencyArgs {
    /// Scenario name (config/scenarios/NAME.toml) or path of a scenario file.
    #[arg(long, default_value = "experiment")]
    pub scenario: String,
    /// Monte-Carlo runs, each with its own noise seed (2 to 10000).
    #[arg(long, default_value_t = 30, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(2..=10_000))]
    pub runs: usize,
    /// Seed of the first run (the others follow it).
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Simulated seconds per run at most (default: the scenario's duration). The test
    /// covers the steps every run reached: the runs end at their goal.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Folder for consistency.json, consistency.md and nees_mc.png (default:
    /// runs/consistency-SCENARIO-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// An EKF config file to test instead of the one tuned to the simulated base (its start
    /// pose and σ are the scenario's), e.g. config/ekf.toml for the shipped defaults.
    #[arg(long)]
    pub ekf: Option<PathBuf>,
    /// Runs at once (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress line.
    #[arg(long)]
    pub headless: bool,
    /// Print consistency.json to stdout at the end.
    #[arg(long)]
    pub json: bool,
}

/// The grid the runs are compared on (fast mode publishes an estimate every 50 ms).
const STEP_NS: u64 = 100_000_000;

/// Published state components: x, y, yaw, v, ω.
pub const COMPONENTS: [&str; 5] = ["x", "y", "yaw", "v", "omega"];

/// One estimate of one run on the grid: the NEES of the pose (3 dof), of the whole state
/// (5 dof), and each component's own (1 dof).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub step: u32,
    pub pose: f64,
    pub state: f64,
    pub component: [f64; 5],
}

/// A run's samples on the grid, against its own ground truth.
pub fn samples(rec: &Record) -> Vec<Sample> {
    let mut out: Vec<Sample> = Vec::new();
    let Some(t0) = rec.truth.first().map(|t| t.header.stamp_ns) else { return out };
    for s in rec.states.iter().filter(|s| s.stale & stale::ESTIMATE == 0) {
        let since = s.header.stamp_ns.saturating_sub(t0);
        if !since.is_multiple_of(STEP_NS) || out.last().is_some_and(|l| u64::from(l.step) * STEP_NS >= since) {
            continue;
        }
        let Some(n) = rec.truth_interp(s.header.stamp_ns).and_then(|t| evaluate::state_nees(s, &t)) else {
            continue;
        };
        out.push(Sample { step: (since / STEP_NS) as u32, pose: n.pose, state: n.state, component: n.component });
    }
    out
}

/// Where the run-averaged NEES of one quantity lies against its band.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub dof: usize,
    /// The per-step band of the average over the runs.
    pub band: [f64; 2],
    /// Mean over the steps of the run-averaged NEES (the dof when consistent).
    pub mean: f64,
    pub inside: f64,
    pub above: f64,
    pub below: f64,
    /// Per step, the run-averaged NEES.
    pub series: Vec<f64>,
}

impl Verdict {
    fn of(series: Vec<f64>, dof: usize, runs: usize) -> Self {
        let band = evaluate::mean_nees_band(dof as f64, runs);
        let n = series.len().max(1) as f64;
        let frac = |f: &dyn Fn(f64) -> bool| series.iter().filter(|&&v| f(v)).count() as f64 / n;
        Self {
            dof,
            band,
            mean: series.iter().sum::<f64>() / n,
            inside: frac(&|v| v >= band[0] && v <= band[1]),
            above: frac(&|v| v > band[1]),
            below: frac(&|v| v < band[0]),
            series,
        }
    }

    /// Consistent when at least 90 % of the steps are inside the band (95 % expected; the
    /// steps are correlated, so the fraction is noisier than a binomial one); otherwise
    /// the side the filter errs on.
    pub fn word(&self) -> &'static str {
        if self.inside >= 0.9 {
            "consistent"
        } else if self.above > self.below {
            "overconfident"
        } else {
            "conservative"
        }
    }

    fn to_json(&self) -> serde_json::Value {
        json!({
            "dof": self.dof, "band_95": self.band, "mean": self.mean,
            "fraction_inside": self.inside, "fraction_above": self.above, "fraction_below": self.below,
            "verdict": self.word(),
        })
    }
}

/// The test over the runs' samples, on the steps every run has.
#[derive(Debug, Clone, PartialEq)]
pub struct MonteCarlo {
    pub runs: usize,
    pub steps: Vec<u32>,
    pub pose: Verdict,
    pub state: Verdict,
    pub component: Vec<Verdict>,
}

pub fn monte_carlo(runs: &[Vec<Sample>]) -> Option<MonteCarlo> {
    let n = runs.len();
    if n == 0 {
        return None;
    }
    let lookup: Vec<std::collections::HashMap<u32, &Sample>> =
        runs.iter().map(|r| r.iter().map(|s| (s.step, s)).collect()).collect();
    let steps: Vec<u32> = runs[0].iter().map(|s| s.step).filter(|k| lookup.iter().all(|m| m.contains_key(k))).collect();
    if steps.is_empty() {
        return None;
    }
    let avg = |f: &dyn Fn(&Sample) -> f64| -> Vec<f64> {
        steps.iter().map(|k| lookup.iter().map(|m| f(m[k])).sum::<f64>() / n as f64).collect()
    };
    Some(MonteCarlo {
        runs: n,
        pose: Verdict::of(avg(&|s| s.pose), 3, n),
        state: Verdict::of(avg(&|s| s.state), 5, n),
        component: (0..5).map(|i| Verdict::of(avg(&|s| s.component[i]), 1, n)).collect(),
        steps,
    })
}

impl MonteCarlo {
    pub fn to_json(&self, scenario: &str, seeds: [u64; 2]) -> serde_json::Value {
        let secs = |k: Option<&u32>| k.map(|&k| f64::from(k) * STEP_NS as f64 / 1e9);
        json!({
            "scenario": scenario,
            "runs": self.runs,
            "seeds": seeds,
            "steps": self.steps.len(),
            "step_s": STEP_NS as f64 / 1e9,
            "span_s": [secs(self.steps.first()), secs(self.steps.last())],
            "pose": self.pose.to_json(),
            "state": self.state.to_json(),
            "component": COMPONENTS.iter().zip(&self.component).map(|(c, v)| (c.to_string(), v.to_json())).collect::<serde_json::Map<_, _>>(),
        })
    }

    pub fn markdown(&self, scenario: &str, seeds: [u64; 2]) -> String {
        let mut s = format!(
            "# EKF consistency, Monte Carlo: {scenario}\n\n{} fast-mode runs (seeds {}–{}), {} steps of {} s (every run's span). \
             At each step the NEES is averaged over the runs; the band is that average's two-sided 95 % band, χ²(N·n)/N.\n\n",
            self.runs,
            seeds[0],
            seeds[1],
            self.steps.len(),
            STEP_NS as f64 / 1e9
        );
        s += "| quantity | dof | band | mean | inside | above | below | verdict |\n|---|---|---|---|---|---|---|---|\n";
        let row = |name: &str, v: &Verdict| {
            format!(
                "| {name} | {} | {:.2} – {:.2} | {:.2} | {:.0} % | {:.0} % | {:.0} % | {} |\n",
                v.dof,
                v.band[0],
                v.band[1],
                v.mean,
                100.0 * v.inside,
                100.0 * v.above,
                100.0 * v.below,
                v.word()
            )
        };
        s += &row("pose (x, y, yaw)", &self.pose);
        s += &row("state (x, y, yaw, v, ω)", &self.state);
        for (c, v) in COMPONENTS.iter().zip(&self.component) {
            s += &row(c, v);
        }
        s += "\n![run-averaged NEES](nees_mc.png)\n";
        s
    }
}

pub fn run(args: &ConsistencyArgs) -> Result<i32, Box<dyn std::error::Error>> {
    if args.runs < 2 {
        eprintln!("safenav: --runs must be at least 2, got {}", args.runs);
        return Ok(exit::USAGE);
    }
    let path = match crate::run::find_scenario(&args.scenario) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(exit::CONFIG);
        }
    };
    let sc: Scenario = match safenav_runtime::config::load(Some(&path)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(exit::CONFIG);
        }
    };
    let limit = args.seconds.unwrap_or(sc.duration_s);
    if limit.is_nan() || limit <= 0.0 {
        eprintln!("safenav: --seconds must be positive, got {limit}");
        return Ok(exit::USAGE);
    }
    if let Err(e) = crate::fast::Configs::for_scenario(&sc) {
        eprintln!("safenav: {e}");
        return Ok(exit::CONFIG);
    }
    let ekf = match &args.ekf {
        None => None,
        Some(p) => match safenav_runtime::config::load::<safenav_ekf::config::EkfConfig>(Some(p)) {
            Ok(c) => Some(c),
            Err(e) => {
                eprintln!("safenav: {e}");
                return Ok(exit::CONFIG);
            }
        },
    };
    let seeds = [args.first_seed, args.first_seed + args.runs as u64 - 1];
    let jobs = crate::pool::jobs(args.jobs);
    // The output folder first: one that cannot be made is refused before minutes of runs.
    let out = crate::output::folder(args.out.as_deref(), &format!("consistency-{}", sc.name));
    crate::output::create_dir(&out)?;
    let runs = simulate_seeds(&sc, ekf.as_ref(), limit, seeds[0], args.runs, jobs, !args.headless)?;
    let Some(mc) = monte_carlo(&runs) else {
        eprintln!("safenav: the runs share no estimate to compare (did any run start?)");
        return Ok(exit::FAILURE);
    };
    let report = mc.to_json(&sc.name, seeds);
    crate::output::write(&out.join("consistency.json"), serde_json::to_string_pretty(&report)?)?;
    crate::output::write(&out.join("consistency.md"), mc.markdown(&sc.name, seeds))?;
    if let Err(e) = crate::plots::monte_carlo_nees(&mc, STEP_NS as f64 / 1e9, &out.join("nees_mc.png")) {
        tracing::warn!("nees_mc.png not drawn: {e}");
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", mc.markdown(&sc.name, seeds).replace("\n![run-averaged NEES](nees_mc.png)\n", ""));
        println!("\n{}", out.display());
    }
    Ok(if mc.state.word() == "consistent" && mc.pose.word() == "consistent" { exit::OK } else { exit::FAILURE })
}

/// For a run's report: the test on the run's scenario in fast mode under `runs` seeds
/// (from 1), with its figure nees_mc.png in `out`; Null when `runs` < 2.
pub fn for_report(sc: &Scenario, runs: usize, out: &Path) -> serde_json::Value {
    if runs < 2 {
        return serde_json::Value::Null;
    }
    let jobs = crate::pool::jobs(None);
    let started = std::time::Instant::now();
    let samples = match simulate_seeds(sc, None, sc.duration_s, 1, runs, jobs, false) {
        Ok(s) => s,
        Err(e) => return json!({ "error": e }),
    };
    let Some(mc) = monte_carlo(&samples) else { return json!({ "error": "the runs share no estimate" }) };
    let mut v = mc.to_json(&sc.name, [1, runs as u64]);
    v["mode"] = json!("fast, no faults");
    v["compute_s"] = json!(started.elapsed().as_secs_f64());
    match crate::plots::monte_carlo_nees(&mc, STEP_NS as f64 / 1e9, &out.join("nees_mc.png")) {
        Ok(()) => v["figure"] = json!("nees_mc.png"),
        Err(e) => tracing::warn!("nees_mc.png not drawn: {e}"),
    }
    v
}

/// The scenario under `count` seeds from `first`, `jobs` at a time; each run's samples.
/// `ekf`: the EKF config instead of the simulated base's tuning (start from the scenario).
pub fn simulate_seeds(
    sc: &Scenario,
    ekf: Option<&safenav_ekf::config::EkfConfig>,
    limit_s: f64,
    first: u64,
    count: usize,
    jobs: usize,
    progress: bool,
) -> Result<Vec<Vec<Sample>>, String> {
    let label = format!("{} consistency", sc.name);
    let progress = progress.then(|| crate::pool::Progress { label: &label, unit: "runs" });
    crate::pool::run_indexed(count, jobs, progress, "a Monte-Carlo run panicked", |i| {
        let mut seeded = sc.clone();
        seeded.seed = first + i as u64;
        let mut cfg = crate::fast::Configs::for_scenario(&seeded).expect("checked before");
        if let Some(e) = ekf {
            cfg.ekf = safenav_ekf::config::EkfConfig {
                start: cfg.ekf.start,
                start_sigma_m: cfg.ekf.start_sigma_m,
                ..e.clone()
            };
        }
        let (rec, _) = crate::fast::simulate(&seeded, cfg, limit_s, |_, _| {});
        Ok(samples(&rec))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Runs of `steps` samples whose errors are drawn with σ `scale` times the claimed
    /// one: each component's NEES is `scale²·χ²(1)`.
    fn synthetic(runs: usize, steps: u32, scale: f64) -> Vec<Vec<Sample>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = Normal::new(0.0, scale).unwrap();
        (0..runs)
            .map(|_| {
                (0..steps)
                    .map(|step| {
                        let component: [f64; 5] = std::array::from_fn(|_| n.sample(&mut rng).powi(2));
                        Sample { step, pose: component[..3].iter().sum(), state: component.iter().sum(), component }
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn an_exact_covariance_is_consistent_and_a_wrong_one_is_called_so() {
        let mc = monte_carlo(&synthetic(30, 300, 1.0)).unwrap();
        assert_eq!((mc.pose.word(), mc.state.word()), ("consistent", "consistent"), "{mc:?}");
        assert!((mc.state.mean - 5.0).abs() < 0.2 && mc.state.inside > 0.9);
        let over = monte_carlo(&synthetic(30, 300, 1.5)).unwrap();
        assert_eq!((over.pose.word(), over.component[4].word()), ("overconfident", "overconfident"));
        let under = monte_carlo(&synthetic(30, 300, 0.6)).unwrap();
        assert_eq!(under.state.word(), "conservative");
    }

    #[test]
    fn only_the_steps_every_run_reached_are_compared() {
        let mut runs = synthetic(3, 10, 1.0);
        runs[1].truncate(6);
        runs[2].remove(2);
        let mc = monte_carlo(&runs).unwrap();
        assert_eq!(mc.steps, vec![0, 1, 3, 4, 5]);
        assert!(monte_carlo(&[]).is_none());
        assert!(monte_carlo(&[Vec::new(), Vec::new()]).is_none());
    }

    /// The whole path on the shipped experiment: a few seeds for a few seconds make samples
    /// on the grid, one per step.
    #[test]
    fn fast_runs_give_one_sample_per_step() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/experiment.toml");
        let sc: Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        let runs = simulate_seeds(&sc, None, 3.0, 1, 2, 2, false).unwrap();
        assert_eq!(runs.len(), 2);
        for r in &runs {
            assert!(r.len() >= 25, "{} samples in 3 s", r.len());
            assert!(r.windows(2).all(|w| w[1].step == w[0].step + 1), "one per 100 ms step");
            assert!(r.iter().all(|s| s.pose.is_finite() && s.state >= s.pose));
        }
        assert_ne!(runs[0], runs[1], "each run has its own noise");
    }

    /// The test itself on the shipped experiment, small enough for a debug build: 6 seeds
    /// of 12 s (4 for the shipped tuning). The filter tuned to the simulated base must be consistent in pose and
    /// state; the shipped tuning (the paper's Q floor, a real base's looser odometry) must
    /// err on the safe side only.
    #[test]
    fn the_ekf_is_consistent_on_the_simulated_base_and_conservative_with_the_shipped_tuning() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/experiment.toml");
        let sc: Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        let tuned = monte_carlo(&simulate_seeds(&sc, None, 12.0, 1, 6, 2, false).unwrap()).unwrap();
        println!(
            "tuned: pose {:?}\nstate {:?}",
            (tuned.pose.mean, tuned.pose.inside),
            (tuned.state.mean, tuned.state.inside)
        );
        assert_eq!((tuned.pose.word(), tuned.state.word()), ("consistent", "consistent"), "{tuned:?}");
        let shipped = safenav_ekf::config::EkfConfig::default();
        let loose = monte_carlo(&simulate_seeds(&sc, Some(&shipped), 12.0, 1, 4, 2, false).unwrap()).unwrap();
        println!("shipped: pose {:?}", (loose.pose.mean, loose.pose.inside, loose.pose.above));
        assert!(loose.pose.above < 0.05 && loose.state.above < 0.05, "{loose:?}");
    }
}
