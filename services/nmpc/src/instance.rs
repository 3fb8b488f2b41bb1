//! One problem as JSON, for `safenav nmpc solve --instance FILE.json [--json] [--deployed]`
//! and for comparing solvers on the same problem.
//!
//! Input: `{"N": 20, "x0": [x, y, θ], "xr": [[x, y, θ], … N + 1 rows], "ur": [[v, ω], … N
//! rows], "obstacles": [{"c": [x, y], "v": [vx, vy], "r": r}, …], "constraint": "hard" |
//! "soft"}`, optionally `"guess_U": [[v, ω], … N rows]` (the initial controls; default `ur`
//! clamped to the bounds). Obstacle i is at `c + v·k·Δt` at step k; Δt = 0.1 s, robot radius
//! 0, `d_safe` = 0.5 m, the default bounds (`0 ≤ x ≤ 4`, `−2 ≤ y ≤ 2`, `|v| ≤ 0.15`,
//! `|ω| ≤ 0.8`), A = diag(1, 1, 0.1), B = diag(0.1, 0.5), λ = 60.
//!
//! Convention: the objective is the paper's as written: `Σ_{k=1..N} ‖x_k − x^r_k‖²_A +
//! Σ_{k=0..N−1} ‖u_k − u^r_k‖²_B + λ Σ_{k=1..N} Σ_i φ(d_{i,k})`, literal φ for every obstacle
//! at every distance, angles subtracted without wrapping. By default that is what is solved
//! (from the initial controls); `deployed` solves the service's formulation instead (φ with
//! its C¹ cutoff, the best of the plain start and a start along the replanned reference) and
//! still reports the literal objective of its answer (and the deployed one).
//!
//! Output: `{"status", "objective", "X", "U", "iterations", "solve_time_ms", …}` with
//! status `solved` | `acceptable` | `infeasible` (the service's Halted: the constraints need
//! more slack than the tolerance) | `failed`.

use crate::config::NmpcConfig;
use crate::planner::{Plan, Planner};
use crate::problem::{ConstraintMode, Control, Obstacle, Potential, Problem, Solution, SqpSettings, State};
use crate::reference::{Keep, Polyline, follow_line};
use crate::sqp::Sqp;
use serde::Deserialize;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// `--help` text for `safenav nmpc solve`: the input format and the objective convention.
pub const SOLVE_HELP: &str = "\
Solves one NMPC problem and prints the solution.

Input (JSON): {\"N\": 20, \"x0\": [x, y, θ], \"xr\": [[x, y, θ], … N + 1 rows], \"ur\": [[v, ω], … N rows],
\"obstacles\": [{\"c\": [x, y], \"v\": [vx, vy], \"r\": r}, …], \"constraint\": \"hard\" | \"soft\"},
optionally \"guess_U\": [[v, ω], … N rows] (initial controls; default ur). Obstacle i is at c + v·k·Δt at
step k; Δt = 0.1 s, robot radius 0, d_safe = 0.5 m, 0 ≤ x ≤ 4, −2 ≤ y ≤ 2, |v| ≤ 0.15, |ω| ≤ 0.8.

Objective (the paper's, as written): Σ_{k=1..N} ‖x_k − xr_k‖²_A + Σ_{k=0..N−1} ‖u_k − ur_k‖²_B
+ λ Σ_{k=1..N} Σ_i φ(d_ik), A = diag(1, 1, 0.1), B = diag(0.1, 0.5), λ = 60,
φ(d) = (1/(d + 0.1))² + 10 e^(−d) for every obstacle at every distance, d_ik = |p_k − c_i(k)| − r_i;
state and obstacle terms over k = 1..N, control terms over k = 0..N−1, angles not wrapped.
By default this is what is solved; --deployed solves the service's formulation (φ with its C¹ cutoff,
the better of the plain start and a start along the replanned reference) and still reports the
literal objective of its answer (and the deployed one as deployed_objective).

Output: {\"status\": solved | acceptable | infeasible | failed, \"objective\", \"X\" (N + 1 rows),
\"U\" (N rows), \"iterations\", \"solve_time_ms\", …}; infeasible = the service's Halted.";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObstacleJson {
    c: [f64; 2],
    #[serde(default)]
    v: [f64; 2],
    r: f64,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum ConstraintJson {
    Hard,
    Soft,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct InstanceJson {
    #[serde(rename = "N")]
    n: usize,
    x0: [f64; 3],
    xr: Vec<[f64; 3]>,
    ur: Vec<[f64; 2]>,
    #[serde(default)]
    obstacles: Vec<ObstacleJson>,
    #[serde(default = "hard")]
    constraint: ConstraintJson,
    #[serde(default, rename = "guess_U")]
    guess_u: Option<Vec<[f64; 2]>>,
}

fn hard() -> ConstraintJson {
    ConstraintJson::Hard
}

/// A parsed instance: the problem (literal formulation) and the initial controls.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    pub problem: Problem,
    pub guess: Vec<Control>,
}

/// Parses and checks an instance; errors say which field is wrong.
pub fn parse_instance(text: &str) -> Result<Instance, String> {
    let j: InstanceJson = serde_json::from_str(text).map_err(|e| format!("instance: {e}"))?;
    if j.n == 0 || j.n > crate::MAX_HORIZON {
        return Err(format!("instance: N = {} must be in 1..={}", j.n, crate::MAX_HORIZON));
    }
    if j.xr.len() != j.n + 1 {
        return Err(format!("instance: xr has {} rows, N + 1 = {} needed", j.xr.len(), j.n + 1));
    }
    if j.ur.len() != j.n {
        return Err(format!("instance: ur has {} rows, N = {} needed", j.ur.len(), j.n));
    }
    // What the live NMPC can be given: a state estimate carries at most MAX_TRACKS (10 000
    // obstacles ran far past the solver's time limit).
    if j.obstacles.len() > ipc_types::MAX_TRACKS {
        return Err(format!(
            "instance: {} obstacles; at most {} (what a state estimate carries)",
            j.obstacles.len(),
            ipc_types::MAX_TRACKS
        ));
    }
    let st = |a: [f64; 3]| State::new(a[0], a[1], a[2]);
    let mut p = Problem::paper(st(j.x0), j.n);
    p.x_ref = j.xr.iter().map(|a| st(*a)).collect();
    p.u_ref = j.ur.iter().map(|a| Control::new(a[0], a[1])).collect();
    p.obstacles = j.obstacles.iter().map(|o| Obstacle { center: o.c, velocity: o.v, radius: o.r }).collect();
    p.constraint = match j.constraint {
        ConstraintJson::Hard => ConstraintMode::Hard,
        ConstraintJson::Soft => ConstraintMode::Soft,
    };
    p.check().map_err(|e| format!("instance: {e}"))?;
    let guess = match j.guess_u {
        Some(g) if g.len() != j.n => return Err(format!("instance: guess_U has {} rows, N = {} needed", g.len(), j.n)),
        Some(g) => g.iter().map(|a| Control::new(a[0], a[1])).collect(),
        None => p.u_ref.clone(),
    };
    if guess.iter().any(|u| !u.is_finite()) {
        return Err("instance: guess_U is not finite".into());
    }
    Ok(Instance { problem: p, guess })
}

/// SQP settings for solving one instance to convergence (not a real-time step).
pub fn converged_settings() -> SqpSettings {
    SqpSettings {
        max_iterations: 300,
        time_limit: Duration::from_secs(10),
        step_tolerance: 1e-7,
        qp_tolerance: 1e-8,
        qp_max_iterations: 100,
        ..SqpSettings::default()
    }
}

/// Solves an instance: the literal formulation, or (`deployed`) the service's, into `out`.
pub fn solve_instance(inst: &Instance, deployed: bool, sqp: &mut Sqp, out: &mut Solution) -> Duration {
    let start = Instant::now();
    if !deployed {
        sqp.solve(&inst.problem, Some(&inst.guess), out);
        out.solve_time = start.elapsed();
        return out.solve_time;
    }
    let cfg = NmpcConfig::default();
    let mut p = inst.problem.clone();
    p.potential = cfg.potential();
    p.escape = cfg.constraints.escape_inside_d_safe;
    sqp.solve(&p, Some(&inst.guess), out);
    // A second start along the reference bent around the obstacles.
    let mut pts = vec![p.x0.position()];
    pts.extend(p.x_ref.iter().skip(1).map(State::position));
    if let Ok(path) = Polyline::new(&pts) {
        let mut planner = Planner::new(cfg.planner_settings());
        let plan = planner.plan(&path, 0.0, p.x0.position(), &p.obstacles, p.d_safe + p.robot_radius, &p.bounds);
        if matches!(plan, Plan::Ready { groups, .. } if groups > 0) {
            let speed = (path.length() / (p.dt * p.horizon() as f64)).clamp(0.01, p.bounds.v_max);
            let (mut xg, mut ug) = (Vec::new(), Vec::new());
            let r = &cfg.reference;
            let keep = Keep { obstacles: &p.obstacles, distance: p.d_safe + p.robot_radius };
            follow_line(
                planner.detour(),
                p.x0,
                speed,
                r.lookahead_m,
                0.0,
                p.dt,
                p.horizon(),
                &p.bounds,
                Some(keep),
                &mut xg,
                &mut ug,
            );
            let mut other = Solution::with_horizon(p.horizon());
            sqp.solve(&p, Some(&ug), &mut other);
            let better = other.status.is_usable() && (!out.status.is_usable() || other.objective < out.objective);
            let iterations = out.iterations + other.iterations;
            let qp_iterations = out.qp_iterations + other.qp_iterations;
            if better {
                *out = other;
            }
            out.iterations = iterations;
            out.qp_iterations = qp_iterations;
        }
    }
    out.solve_time = start.elapsed();
    out.solve_time
}

/// `safenav nmpc solve` (see [`SOLVE_HELP`]): parses `text`, solves (literal, or the deployed formulation) and
/// returns the JSON answer described in the module docs.
pub fn solve_instance_json(text: &str, deployed: bool) -> Result<Value, String> {
    let inst = parse_instance(text)?;
    let mut sqp = Sqp::new(converged_settings());
    let mut sol = Solution::with_horizon(inst.problem.horizon());
    let t = solve_instance(&inst, deployed, &mut sqp, &mut sol);
    Ok(solution_json(&sol, deployed, t))
}

/// The JSON form of a solution.
pub fn solution_json(sol: &Solution, deployed: bool, solve_time: Duration) -> Value {
    let num = |v: f64| if v.is_finite() { json!(v) } else { Value::Null };
    let mut out = json!({
        "status": sol.status.as_str(),
        "formulation": if deployed { "deployed" } else { "literal" },
        "objective": num(sol.literal_objective),
        "X": sol.x.iter().map(|s| [s.x, s.y, s.theta]).collect::<Vec<_>>(),
        "U": sol.u.iter().map(|u| [u.v, u.omega]).collect::<Vec<_>>(),
        "iterations": sol.iterations,
        "qp_iterations": sol.qp_iterations,
        "solve_time_ms": solve_time.as_secs_f64() * 1e3,
        "max_violation_m": num(sol.max_violation),
        "min_clearance_m": num(sol.min_clearance),
        "message": sol.message,
    });
    if deployed {
        out["deployed_objective"] = num(sol.objective);
        out["potential_cutoff_m"] = match NmpcConfig::default().potential() {
            Potential::Cutoff { distance_m } => json!(distance_m),
            _ => Value::Null,
        };
    }
    out
}

/// An instance as JSON (the input format), e.g. to hand the same problem to another solver.
pub fn instance_json(p: &Problem, guess: Option<&[Control]>) -> Value {
    let mut v = json!({
        "N": p.horizon(),
        "x0": [p.x0.x, p.x0.y, p.x0.theta],
        "xr": p.x_ref.iter().map(|s| [s.x, s.y, s.theta]).collect::<Vec<_>>(),
        "ur": p.u_ref.iter().map(|u| [u.v, u.omega]).collect::<Vec<_>>(),
        "obstacles": p.obstacles.iter().map(|o| json!({"c": o.center, "v": o.velocity, "r": o.radius})).collect::<Vec<_>>(),
        "constraint": if p.constraint == ConstraintMode::Hard { "hard" } else { "soft" },
    });
    if let Some(g) = guess {
        v["guess_U"] = json!(g.iter().map(|u| [u.v, u.omega]).collect::<Vec<_>>());
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The issue's case: from (0, 0, 0) along the line at 0.15 m/s, posts at x = 1 and 2.
    fn paper_instance() -> String {
        let n = 20;
        let xr: Vec<[f64; 3]> = (0..=n).map(|k| [0.015 * k as f64, 0.0, 0.0]).collect();
        let ur: Vec<[f64; 2]> = (0..n).map(|_| [0.15, 0.0]).collect();
        json!({
            "N": n, "x0": [0.0, 0.0, 0.0], "xr": xr, "ur": ur,
            "obstacles": [{"c": [1.0, 0.0], "v": [0.0, 0.0], "r": 0.1}, {"c": [2.0, 0.0], "v": [0.0, 0.0], "r": 0.1}],
            "constraint": "hard"
        })
        .to_string()
    }

    #[test]
    fn literal_formulation_parks_at_the_start() {
        let out = solve_instance_json(&paper_instance(), false).unwrap();
        assert_eq!(out["status"], "solved", "{out}");
        assert_eq!(out["X"].as_array().unwrap().len(), 21);
        assert_eq!(out["U"].as_array().unwrap().len(), 20);
        let last = &out["X"][20];
        // The potential (λ|φ′| ≈ 364 at 0.9 m) outweighs tracking: it barely moves, and what
        // it does it does away from the posts, against x ≥ 0.
        assert!(last[0].as_f64().unwrap() < 0.05, "{last}");
        // The reported objective is the literal one of the returned (X, U).
        let inst = parse_instance(&paper_instance()).unwrap();
        let st = |v: &Value| State::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap());
        let x: Vec<State> = out["X"].as_array().unwrap().iter().map(st).collect();
        let u: Vec<Control> = out["U"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| Control::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap()))
            .collect();
        let j = crate::cost::literal_objective(&inst.problem, &x, &u);
        assert!((j - out["objective"].as_f64().unwrap()).abs() < 1e-9 * j.abs());
    }

    #[test]
    fn deployed_formulation_moves_and_reports_both_objectives() {
        let out = solve_instance_json(&paper_instance(), true).unwrap();
        assert!(matches!(out["status"].as_str(), Some("solved" | "acceptable")), "{out}");
        assert!(out["X"][20][0].as_f64().unwrap() > 0.2, "{}", out["X"][20]);
        let literal = out["objective"].as_f64().unwrap();
        let deployed = out["deployed_objective"].as_f64().unwrap();
        assert!(literal > deployed, "the literal cost counts every obstacle at every distance");
        assert!(out["min_clearance_m"].as_f64().unwrap() >= 0.5 - 1e-6);
    }

    #[test]
    fn bad_instances_are_errors_naming_the_field() {
        let bad = |t: &str| solve_instance_json(t, false).unwrap_err();
        assert!(bad("{").contains("instance"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        v["xr"].as_array_mut().unwrap().pop();
        assert!(bad(&v.to_string()).contains("xr"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        v["N"] = json!(41);
        assert!(bad(&v.to_string()).contains("N = 41"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        v["constraint"] = json!("sometimes");
        assert!(bad(&v.to_string()).contains("constraint") || bad(&v.to_string()).contains("variant"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        v["extra"] = json!(1);
        assert!(bad(&v.to_string()).contains("extra"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        v["obstacles"][0]["r"] = json!(-1.0);
        assert!(bad(&v.to_string()).contains("obstacle 0"));
        let mut v: Value = serde_json::from_str(&paper_instance()).unwrap();
        let one = v["obstacles"][0].clone();
        v["obstacles"] = Value::Array(vec![one; 10_000]);
        assert!(bad(&v.to_string()).contains("10000 obstacles; at most 64"), "{}", bad(&v.to_string()));
    }

    #[test]
    fn an_instance_round_trips_through_json() {
        let inst = parse_instance(&paper_instance()).unwrap();
        let again = parse_instance(&instance_json(&inst.problem, Some(&inst.guess)).to_string()).unwrap();
        assert_eq!(again, inst);
    }
}
