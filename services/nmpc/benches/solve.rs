//! `cargo bench -p safenav-nmpc --bench solve`: solve times of the NMPC.
//!
//! 1. Closed loops (the controller as the service runs it: replanning, warm start, SQP
//!    capped at the configured iterations) over a fixed scenario set — free space, three
//!    static obstacles, a moving obstacle, ten obstacles — for N = 10, 20, 40: p50 / p99 /
//!    max of the time per control step and of the SQP iterations, and the run's outcome.
//! 2. Fixed instances (snapshots of those loops: state, reference, obstacles, warm start),
//!    solved to convergence by this SQP and, side by side, by CasADi + Ipopt (tight
//!    tolerance) through `benches/ipopt_reference.py` when `python3` with `casadi` is
//!    available (`SAFENAV_PYTHON` overrides the interpreter): median / p99 time, iterations,
//!    the time ratio and the objective gap, on the deployed formulation.
//!
//! `SAFENAV_BENCH_QUICK=1` runs only N = 20; `SAFENAV_BENCH_LOOPS_ONLY=1` only part 1.

use safenav_nmpc::instance::{instance_json, solution_json};
use safenav_nmpc::metrics::error_floor;
use safenav_nmpc::problem::{Control, Potential, Problem, Solution};
use safenav_nmpc::sim::{self, Scenario};
use safenav_nmpc::{Controller, NmpcConfig, Sqp, State};
use safenav_runtime::summary::Summary;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn summary(v: &mut Vec<f64>) -> Summary {
    Summary::of(v).unwrap_or(Summary {
        count: 0,
        mean: f64::NAN,
        p50: f64::NAN,
        p90: f64::NAN,
        p99: f64::NAN,
        max: f64::NAN,
    })
}

fn free_space() -> Scenario {
    Scenario { name: "free space", start: State::default(), obstacles: Vec::new(), max_time_s: 60.0 }
}

/// One closed loop; returns the snapshots (problem, warm guess) of every 10th step.
fn closed_loop(sc: &Scenario, cfg: &NmpcConfig, snapshots: &mut Vec<(String, Problem, Vec<Control>)>) {
    let run = sim::run(sc, cfg);
    let goal = cfg.goal();
    let mut t: Vec<f64> = run.solve_times.iter().map(|d| ms(*d)).collect();
    let mut it: Vec<f64> = run.iterations.iter().map(|&i| i as f64).collect();
    let (ts, is) = (summary(&mut t), summary(&mut it));
    let (rmse, ..) = run.path_error(sc.start, goal);
    let statics: Vec<_> = sc.obstacles.iter().filter(|o| o.obstacle.velocity == [0.0; 2]).map(|o| o.obstacle).collect();
    let floor = error_floor(&statics, cfg.constraints.d_safe_m, sc.start.position(), goal.position()).0;
    let ratio = if floor > 0.0 { format!("{:.3}", rmse / floor) } else { "-".into() };
    println!(
        "{:<12} N={:<2} steps {:>4}  step ms p50 {:>6.3} p99 {:>6.3} max {:>6.3}  SQP it p50 {:>3} p99 {:>3}  goal {:>6}  rmse {:.3} /floor {:>5}  clearance {:.3}  stops {}",
        sc.name,
        cfg.model.horizon,
        t.len(),
        ts.p50,
        ts.p99,
        ts.max,
        is.p50,
        is.p99,
        run.time_to_goal.map_or("never".into(), |t| format!("{t:.1}s")),
        rmse,
        ratio,
        run.min_clearance,
        run.stops
    );
    // Re-run to collect snapshots at the same states.
    let mut ctl = Controller::new(cfg.clone());
    let dt = cfg.model.dt_s;
    let mut state = sc.start;
    let mut obstacles = Vec::new();
    for i in 0..run.statuses.len() {
        let t = i as f64 * dt;
        obstacles.clear();
        obstacles.extend(sc.obstacles.iter().filter_map(|o| o.at(t)));
        let warm: Vec<Control> = ctl.last_problem().1.u.clone();
        let cmd = ctl.step(state, &obstacles);
        if i % 10 == 5 && matches!(cmd.status, ipc_types::SolverStatus::Solved | ipc_types::SolverStatus::Acceptable) {
            let (p, _) = ctl.last_problem();
            let guess = if warm.len() == p.horizon() {
                let mut g: Vec<Control> = warm[1..].to_vec();
                g.push(warm[warm.len() - 1]);
                g
            } else {
                p.u_ref.clone()
            };
            snapshots.push((format!("{} N={} step {i}", sc.name, p.horizon()), p.clone(), guess));
        }
        state = safenav_nmpc::model::exact_motion(state, cmd.control, dt);
    }
}

fn python() -> String {
    std::env::var("SAFENAV_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn ipopt(instances: &[Value], cutoff: Option<f64>) -> Result<Vec<Value>, String> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/ipopt_reference.py");
    let input = json!({"cutoff": cutoff, "instances": instances}).to_string();
    let path = std::env::temp_dir().join(format!("safenav-nmpc-instances-{}.json", std::process::id()));
    std::fs::write(&path, input).map_err(|e| format!("writing {}: {e}", path.display()))?;
    let out = std::process::Command::new(python())
        .arg(script)
        .arg(&path)
        .output()
        .map_err(|e| format!("running {}: {e}", python()))?;
    let _ = std::fs::remove_file(&path);
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or("failed").to_string());
    }
    let v: Value = serde_json::from_slice(&out.stdout).map_err(|e| format!("ipopt output: {e}"))?;
    v["results"].as_array().cloned().ok_or_else(|| "ipopt output has no results".into())
}

fn main() {
    let quick = std::env::var("SAFENAV_BENCH_QUICK").is_ok_and(|v| v == "1");
    let horizons: &[usize] = if quick { &[20] } else { &[10, 20, 40] };
    let scenarios = [free_space(), sim::three_posts(), sim::crossing(), sim::cluttered()];
    println!("== closed loops (the service's controller; time per control step, release build)");
    let mut snapshots = Vec::new();
    for &n in horizons {
        let mut cfg = NmpcConfig::default();
        cfg.model.horizon = n;
        if let Some(it) = std::env::var("SAFENAV_BENCH_SQP_IT").ok().and_then(|v| v.parse().ok()) {
            cfg.solver.max_iterations = it;
        }
        for sc in &scenarios {
            closed_loop(sc, &cfg, &mut snapshots);
        }
    }

    if std::env::var("SAFENAV_BENCH_LOOPS_ONLY").is_ok_and(|v| v == "1") {
        return;
    }
    println!("\n== fixed instances (snapshots of the loops), deployed formulation, solved to convergence");
    let cutoff = match NmpcConfig::default().potential() {
        Potential::Cutoff { distance_m } => distance_m,
        _ => f64::NAN,
    };
    let mut sqp = Sqp::new(safenav_nmpc::instance::converged_settings());
    let mut rti = Sqp::new(NmpcConfig::default().sqp_settings());
    let mut ours = Vec::new();
    let mut sol = Solution::with_horizon(40);
    for (_, p, g) in &snapshots {
        sqp.solve(p, Some(g), &mut sol); // warm the workspace for this shape
        let reps = 5;
        let t0 = Instant::now();
        for _ in 0..reps {
            sqp.solve(p, Some(g), &mut sol);
        }
        let converged = t0.elapsed() / reps;
        let t1 = Instant::now();
        let mut rsol = Solution::with_horizon(p.horizon());
        for _ in 0..reps {
            rti.solve(p, Some(g), &mut rsol);
        }
        let step = t1.elapsed() / reps;
        ours.push((solution_json(&sol, true, converged), ms(step), rsol.iterations));
    }
    let instances: Vec<Value> = snapshots.iter().map(|(_, p, g)| instance_json(p, Some(g))).collect();
    let reference = ipopt(&instances, Some(cutoff));
    if let Err(e) = &reference {
        println!("(CasADi + Ipopt comparison skipped: {e})");
    }
    for &n in horizons {
        let idx: Vec<usize> = (0..snapshots.len()).filter(|&i| snapshots[i].1.horizon() == n).collect();
        if idx.is_empty() {
            continue;
        }
        let mut t: Vec<f64> = idx.iter().map(|&i| ours[i].0["solve_time_ms"].as_f64().unwrap_or(f64::NAN)).collect();
        let mut it: Vec<f64> = idx.iter().map(|&i| ours[i].0["iterations"].as_f64().unwrap_or(f64::NAN)).collect();
        let mut step: Vec<f64> = idx.iter().map(|&i| ours[i].1).collect();
        let mut step_it: Vec<f64> = idx.iter().map(|&i| ours[i].2 as f64).collect();
        let (ts, is, ss, sis) = (summary(&mut t), summary(&mut it), summary(&mut step), summary(&mut step_it));
        println!(
            "N={n:<2} {:>3} instances  SQP converged: ms p50 {:.3} p99 {:.3}, iterations p50 {} p99 {}  | one control step (cap {}): ms p50 {:.3} p99 {:.3}, it p50 {}",
            idx.len(),
            ts.p50,
            ts.p99,
            is.p50,
            is.p99,
            NmpcConfig::default().solver.max_iterations,
            ss.p50,
            ss.p99,
            sis.p50
        );
        if let Ok(r) = &reference {
            let mut it_t: Vec<f64> = idx.iter().map(|&i| r[i]["solve_time_ms"].as_f64().unwrap_or(f64::NAN)).collect();
            let mut it_i: Vec<f64> = idx.iter().map(|&i| r[i]["iterations"].as_f64().unwrap_or(f64::NAN)).collect();
            let mut gap: Vec<f64> = idx
                .iter()
                .filter_map(|&i| {
                    let a = ours[i].0["deployed_objective"].as_f64()?;
                    let b = r[i]["objective"].as_f64()?;
                    // Relative to the optimum, or to 0.01 when the optimum is ~0 (the
                    // reference itself is feasible there).
                    Some((a - b) / b.abs().max(0.01) * 100.0)
                })
                .collect();
            if std::env::var("SAFENAV_BENCH_DETAIL").is_ok_and(|v| v == "1") {
                for &i in &idx {
                    let (a, b) = (&ours[i].0, &r[i]);
                    println!(
                        "   {:<28} ours {:>12.6} {:<10} it {:>3} {:<40} | ipopt {:>12.6} {} it {}",
                        snapshots[i].0,
                        a["deployed_objective"].as_f64().unwrap_or(f64::NAN),
                        a["status"].as_str().unwrap_or(""),
                        a["iterations"],
                        a["message"].as_str().unwrap_or(""),
                        b["objective"].as_f64().unwrap_or(f64::NAN),
                        b["status"].as_str().unwrap_or(""),
                        b["iterations"]
                    );
                }
            }
            let worse = gap.iter().filter(|g| **g > 1.0).count();
            let best = gap.iter().copied().fold(f64::INFINITY, f64::min);
            let (its, iis, gs) = (summary(&mut it_t), summary(&mut it_i), summary(&mut gap));
            println!(
                "      Ipopt (tol 1e-10): ms p50 {:.3} p99 {:.3}, iterations p50 {} p99 {}  | time ratio Ipopt/ours p50 {:.1}× (converged) {:.1}× (control step)  | objective gap ours−Ipopt: p50 {:+.4}% max {:+.4}% min {:+.4}%, {} of {} worse than 1%",
                its.p50,
                its.p99,
                iis.p50,
                iis.p99,
                its.p50 / ts.p50,
                its.p50 / ss.p50,
                gs.p50,
                gs.max,
                best,
                worse,
                gap.len()
            );
        }
    }

    println!(
        "\n== the paper's problem as written (straight reference at 0.15 m/s, literal φ) and deployed, same start, to convergence"
    );
    paper_instances(horizons);
}

/// Instances of the kind: from poses along the way, a straight reference to the
/// goal at 0.15 m/s (time-indexed), started from the reference controls.
fn paper_instances(horizons: &[usize]) {
    let cfg = NmpcConfig::default();
    let b = cfg.bounds();
    let starts = [
        State::new(0.0, 0.0, 0.0),
        State::new(0.4, 0.5, 0.4),
        State::new(1.5, 0.62, 0.0),
        State::new(2.6, -0.62, 0.3),
        State::new(1.0, -0.7, -0.2),
        State::new(3.3, 0.3, -0.5),
    ];
    let sets = [("3 static", sim::three_posts()), ("moving", sim::crossing()), ("10 obstacles", sim::cluttered())];
    for deployed in [false, true] {
        for &n in horizons {
            let mut probs = Vec::new();
            for (_, sc) in &sets {
                for s in starts {
                    let Ok((xr, ur)) =
                        safenav_nmpc::reference::reference_from_waypoints(s, &[], cfg.goal(), 0.15, 0.1, n, &b)
                    else {
                        continue;
                    };
                    let mut p = Problem::paper(s, n);
                    p.x_ref = xr;
                    p.u_ref = ur;
                    p.obstacles = sc.obstacles.iter().filter_map(|o| o.at(0.0)).collect();
                    // Only starts that keep d_safe themselves (else no solver can).
                    let clear = p
                        .obstacles
                        .iter()
                        .all(|o| (s.x - o.center[0]).hypot(s.y - o.center[1]) - o.radius > p.d_safe + b.v_max * p.dt);
                    if clear {
                        probs.push(p);
                    }
                }
            }
            let mut sqp = Sqp::new(safenav_nmpc::instance::converged_settings());
            let mut ours = Vec::new();
            for p in &probs {
                let inst = safenav_nmpc::instance::Instance { problem: p.clone(), guess: p.u_ref.clone() };
                let mut sol = Solution::with_horizon(n);
                safenav_nmpc::instance::solve_instance(&inst, deployed, &mut sqp, &mut sol);
                let t = safenav_nmpc::instance::solve_instance(&inst, deployed, &mut sqp, &mut sol);
                ours.push(solution_json(&sol, deployed, t));
            }
            let instances: Vec<Value> = probs.iter().map(|p| instance_json(p, None)).collect();
            let cutoff = if deployed {
                match cfg.potential() {
                    Potential::Cutoff { distance_m } => Some(distance_m),
                    _ => None,
                }
            } else {
                None
            };
            let key = if deployed { "deployed_objective" } else { "objective" };
            let mut t: Vec<f64> = ours.iter().map(|o| o["solve_time_ms"].as_f64().unwrap_or(f64::NAN)).collect();
            let ts = summary(&mut t);
            print!(
                "{:<8} N={n:<2} {:>2} instances  ours ms p50 {:.3} p99 {:.3}",
                if deployed { "deployed" } else { "literal" },
                probs.len(),
                ts.p50,
                ts.p99
            );
            match ipopt(&instances, cutoff) {
                Err(e) => println!("  (Ipopt skipped: {e})"),
                Ok(r) => {
                    let mut it: Vec<f64> = r.iter().map(|v| v["solve_time_ms"].as_f64().unwrap_or(f64::NAN)).collect();
                    let its = summary(&mut it);
                    let gaps: Vec<f64> = ours
                        .iter()
                        .zip(&r)
                        .filter_map(|(a, b)| {
                            let (a, b) = (a[key].as_f64()?, b["objective"].as_f64()?);
                            Some((a - b) / b.abs().max(0.01) * 100.0)
                        })
                        .collect();
                    let worse = gaps.iter().filter(|g| **g > 1.0).count();
                    let (lo, hi) =
                        gaps.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), g| (l.min(*g), h.max(*g)));
                    println!(
                        "  | Ipopt ms p50 {:.3} p99 {:.3} (ratio {:.1}×)  | gap ours−Ipopt min {lo:+.3}% max {hi:+.3}%, {worse} worse than 1%",
                        its.p50,
                        its.p99,
                        its.p50 / ts.p50
                    );
                    if std::env::var("SAFENAV_BENCH_DETAIL").is_ok_and(|v| v == "1") {
                        for (i, (a, b)) in ours.iter().zip(&r).enumerate() {
                            println!(
                                "   #{i:<2} ours {:>14.6} {:<10} it {:>3} | ipopt {:>14.6} {} it {}",
                                a[key].as_f64().unwrap_or(f64::NAN),
                                a["status"].as_str().unwrap_or(""),
                                a["iterations"],
                                b["objective"].as_f64().unwrap_or(f64::NAN),
                                b["status"].as_str().unwrap_or(""),
                                b["iterations"]
                            );
                        }
                    }
                }
            }
        }
    }
}
