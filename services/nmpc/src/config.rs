//! `NmpcConfig`: the TOML configuration (shipped as `config/nmpc.toml`), every key optional
//! with the paper's values as defaults.

use crate::planner::PlannerSettings;
use crate::problem::{Bounds, ConstraintMode, Potential, SqpSettings, State, Weights};
use crate::route::RouteSettings;
use safenav_runtime::config::{Config, Invalid, count_in, in_range, positive, positive_at_most, show};
use serde::Deserialize;
use std::time::Duration;

/// The prediction model.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Euler step Δt (s).
    pub dt_s: f64,
    /// Horizon N (1..=40).
    pub horizon: usize,
    /// The robot's own radius (m), subtracted from every obstacle distance.
    pub robot_radius_m: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self { dt_s: 0.1, horizon: 20, robot_radius_m: 0.0 }
    }
}

/// Which potential the deployed cost uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PotentialKind {
    /// `φ` with a C¹ cutoff at `potential_cutoff_m` (the default).
    Cutoff,
    /// The paper's `φ` at every distance (parks the robot at the start: see the crate docs).
    Literal,
    /// No potential.
    None,
}

/// The objective.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostConfig {
    /// Diagonal of A (x, y, θ).
    pub state_weights: [f64; 3],
    /// Diagonal of B (v, ω).
    pub control_weights: [f64; 2],
    /// λ, the weight of the potential.
    pub lambda: f64,
    pub potential: PotentialKind,
    /// Obstacle distance (to the surface, m) beyond which the potential is zero.
    pub potential_cutoff_m: f64,
}

impl Default for CostConfig {
    fn default() -> Self {
        Self {
            state_weights: [1.0, 1.0, 0.1],
            control_weights: [0.1, 0.5],
            lambda: 60.0,
            potential: PotentialKind::Cutoff,
            potential_cutoff_m: 0.52,
        }
    }
}

/// The constraints.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConstraintConfig {
    /// Least distance to an obstacle's surface (m).
    pub d_safe_m: f64,
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
    /// `|v| ≤ v_max_mps`.
    pub v_max_mps: f64,
    /// `|ω| ≤ omega_max_radps`.
    pub omega_max_radps: f64,
    /// Within `d_safe` of an obstacle already, require only getting no closer, so that the
    /// robot can move out instead of halting there for good ([`crate::Problem::escape`]).
    pub escape_inside_d_safe: bool,
    /// Every obstacle is grown by this many σ of the estimated robot position (the largest
    /// axis of its covariance), by at most `position_margin_max_m`: obstacles are placed
    /// through the robot's pose, so d_safe kept from the estimate holds for the real robot
    /// while the estimate is as good as its covariance says. (The paper leaves the
    /// covariance out of the NMPC.)
    pub position_sigmas: f64,
    pub position_margin_max_m: f64,
}

impl Default for ConstraintConfig {
    fn default() -> Self {
        let b = Bounds::default();
        Self {
            d_safe_m: 0.5,
            x_min_m: b.x_min,
            x_max_m: b.x_max,
            y_min_m: b.y_min,
            y_max_m: b.y_max,
            v_max_mps: b.v_max,
            omega_max_radps: b.omega_max,
            escape_inside_d_safe: true,
            position_sigmas: 2.0,
            position_margin_max_m: 0.10,
        }
    }
}

/// Where to go.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReferenceConfig {
    /// Speed along the path (m/s).
    pub speed_mps: f64,
    /// Goal pose `[x, y, θ]`.
    pub goal: [f64; 3],
    /// Points `[x, y]` between the start pose (the first estimate) and the goal.
    pub waypoints: Vec<[f64; 2]>,
    /// At the goal when the position is this close (m): the command is a stop.
    pub goal_tolerance_m: f64,
    /// Look-ahead (m) of the path follower that turns the planned path into the horizon's
    /// reference trajectory ([`crate::reference::follow_line`]).
    pub lookahead_m: f64,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        Self { speed_mps: 0.15, goal: [4.0, 0.0, 0.0], waypoints: Vec::new(), goal_tolerance_m: 0.05, lookahead_m: 0.1 }
    }
}

/// The SQP.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverConfig {
    /// Most SQP iterations (QPs) per control step.
    pub max_iterations: u32,
    /// Real-time iteration: one QP per step when its full step is feasible (warm-started,
    /// the iterates converge over the steps); more only when it is not.
    pub real_time: bool,
    /// Wall-clock cap per control step (ms), well inside the 100 ms deadline.
    pub time_limit_ms: u64,
    /// Converged when the largest control step is below this.
    pub step_tolerance: f64,
    /// L1 penalty of the constraint slack (per metre per stage).
    pub slack_weight: f64,
    /// A plan needing more violation than this (m) is infeasible: Halted.
    pub infeasibility_tolerance_m: f64,
    pub qp_max_iterations: u32,
    pub qp_tolerance: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            max_iterations: 3,
            real_time: true,
            time_limit_ms: 40,
            step_tolerance: 1e-4,
            slack_weight: 1e4,
            infeasibility_tolerance_m: 1e-3,
            qp_max_iterations: 40,
            qp_tolerance: 1e-6,
        }
    }
}

/// The service loop.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Control period (ms): 2 ms inside the watchdog's 100 ms command deadline.
    pub period_ms: u64,
    /// `valid_until_ns` = publish time + this (ms).
    pub command_valid_ms: u64,
    /// An estimate older than this (ms) is no input: the command is a stop.
    pub estimate_max_age_ms: u64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self { period_ms: 98, command_valid_ms: 100, estimate_max_age_ms: 250 }
    }
}

/// Everything the `nmpc` service reads from its TOML file.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmpcConfig {
    #[serde(rename = "loop")]
    pub control_loop: LoopConfig,
    pub model: ModelConfig,
    pub cost: CostConfig,
    pub constraints: ConstraintConfig,
    pub reference: ReferenceConfig,
    /// The reference replanner ([`crate::planner`]).
    pub planner: PlannerSettings,
    /// The route planner, for when the replanner finds no passable side ([`crate::route`]).
    pub route: RouteSettings,
    pub solver: SolverConfig,
}

impl NmpcConfig {
    pub fn bounds(&self) -> Bounds {
        let c = &self.constraints;
        Bounds {
            x_min: c.x_min_m,
            x_max: c.x_max_m,
            y_min: c.y_min_m,
            y_max: c.y_max_m,
            v_max: c.v_max_mps,
            omega_max: c.omega_max_radps,
        }
    }

    pub fn weights(&self) -> Weights {
        Weights { state: self.cost.state_weights, control: self.cost.control_weights, lambda: self.cost.lambda }
    }

    pub fn potential(&self) -> Potential {
        match self.cost.potential {
            PotentialKind::Cutoff => Potential::Cutoff { distance_m: self.cost.potential_cutoff_m },
            PotentialKind::Literal => Potential::Literal,
            PotentialKind::None => Potential::None,
        }
    }

    pub fn constraint_mode(&self) -> ConstraintMode {
        ConstraintMode::Hard
    }

    pub fn sqp_settings(&self) -> SqpSettings {
        let s = &self.solver;
        SqpSettings {
            max_iterations: s.max_iterations,
            real_time: s.real_time,
            time_limit: Duration::from_millis(s.time_limit_ms),
            step_tolerance: s.step_tolerance,
            slack_weight: s.slack_weight,
            slack_weight_quadratic: SqpSettings::default().slack_weight_quadratic,
            infeasibility_tolerance: s.infeasibility_tolerance_m,
            qp_max_iterations: s.qp_max_iterations,
            qp_tolerance: s.qp_tolerance,
        }
    }

    pub fn planner_settings(&self) -> PlannerSettings {
        self.planner
    }

    pub fn goal(&self) -> State {
        let g = self.reference.goal;
        State::new(g[0], g[1], g[2])
    }
}

impl NmpcConfig {
    /// The default config with no wall-clock limit on a solve, for tests of the controller's
    /// logic: a loaded machine running a debug build must not decide them by cutting a solve
    /// at 40 ms (release solves in a few ms; the live stack's deadlines are tested with real
    /// processes). Not a valid deployed config (`solver.time_limit_ms` ≥ the period).
    #[cfg(test)]
    pub(crate) fn untimed() -> Self {
        let mut cfg = Self::default();
        cfg.solver.time_limit_ms = 60_000;
        cfg
    }
}

impl Config for NmpcConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let l = &self.control_loop;
        if l.period_ms == 0 || l.period_ms > l.command_valid_ms {
            return Err(Invalid::new(
                "loop.period_ms",
                format!("must be 1..=loop.command_valid_ms ({}), got {}", l.command_valid_ms, l.period_ms),
            ));
        }
        if l.command_valid_ms == 0 || l.command_valid_ms > 1000 {
            return Err(Invalid::new("loop.command_valid_ms", format!("must be 1..=1000, got {}", l.command_valid_ms)));
        }
        count_in("loop.estimate_max_age_ms", l.estimate_max_age_ms, 1, 60_000)?;
        let m = &self.model;
        in_range("model.dt_s", m.dt_s, 1e-3, 1.0)?;
        if m.horizon == 0 || m.horizon > crate::MAX_HORIZON {
            return Err(Invalid::new(
                "model.horizon",
                format!("must be 1..={}, got {}", crate::MAX_HORIZON, m.horizon),
            ));
        }
        // Every number finite and bounded: a weight of 1e300 squares to inf in the QP.
        in_range("model.robot_radius_m", m.robot_radius_m, 0.0, 2.0)?;
        let c = &self.cost;
        for (i, w) in c.state_weights.iter().enumerate() {
            positive_at_most(&format!("cost.state_weights[{i}]"), *w, 1e6)?;
        }
        for (i, w) in c.control_weights.iter().enumerate() {
            positive_at_most(&format!("cost.control_weights[{i}]"), *w, 1e6)?;
        }
        in_range("cost.lambda", c.lambda, 0.0, 1e6)?;
        let k = &self.constraints;
        in_range("constraints.d_safe_m", k.d_safe_m, 0.0, 5.0)?;
        in_range("constraints.position_sigmas", k.position_sigmas, 0.0, 10.0)?;
        in_range("constraints.position_margin_max_m", k.position_margin_max_m, 0.0, 1.0)?;
        safenav_runtime::config::motion_limits("constraints.", k.v_max_mps, k.omega_max_radps)?;
        if c.potential == PotentialKind::Cutoff
            && !(c.potential_cutoff_m.is_finite() && c.potential_cutoff_m > k.d_safe_m && c.potential_cutoff_m <= 20.0)
        {
            return Err(Invalid::new(
                "cost.potential_cutoff_m",
                format!("must be in (constraints.d_safe_m ({}), 20], got {}", k.d_safe_m, show(c.potential_cutoff_m)),
            ));
        }
        // A bound may be infinite on its own side only (no bound); +inf as a minimum or
        // -inf as a maximum leaves no workspace at all.
        for (key, v, wrong) in [
            ("constraints.x_min_m", k.x_min_m, f64::INFINITY),
            ("constraints.x_max_m", k.x_max_m, f64::NEG_INFINITY),
            ("constraints.y_min_m", k.y_min_m, f64::INFINITY),
            ("constraints.y_max_m", k.y_max_m, f64::NEG_INFINITY),
        ] {
            if v.is_nan() || v == wrong {
                return Err(Invalid::new(
                    key,
                    format!("must be a number (inf / -inf on its own side for none), got {v}"),
                ));
            }
        }
        if k.x_min_m >= k.x_max_m {
            return Err(Invalid::new("constraints.x_max_m", "must be > constraints.x_min_m"));
        }
        if k.y_min_m >= k.y_max_m {
            return Err(Invalid::new("constraints.y_max_m", "must be > constraints.y_min_m"));
        }
        let r = &self.reference;
        positive("reference.speed_mps", r.speed_mps)?;
        if r.speed_mps > k.v_max_mps {
            return Err(Invalid::new(
                "reference.speed_mps",
                format!("must be ≤ constraints.v_max_mps ({}), got {}", k.v_max_mps, r.speed_mps),
            ));
        }
        if r.goal.iter().any(|v| !v.is_finite()) {
            return Err(Invalid::new("reference.goal", "must be finite [x, y, θ]"));
        }
        in_range("reference.goal[2]", r.goal[2], -std::f64::consts::TAU, std::f64::consts::TAU)?;
        let b = self.bounds();
        if b.position_violation(r.goal[0], r.goal[1]) > 0.0 {
            return Err(Invalid::new("reference.goal", "must lie inside the constraints' x / y bounds"));
        }
        for (i, w) in r.waypoints.iter().enumerate() {
            if w.iter().any(|v| !v.is_finite()) {
                return Err(Invalid::new(format!("reference.waypoints[{i}]"), "must be finite [x, y]"));
            }
        }
        positive_at_most("reference.goal_tolerance_m", r.goal_tolerance_m, 10.0)?;
        in_range("reference.lookahead_m", r.lookahead_m, 0.01, 2.0)?;
        let p = &self.planner;
        in_range("planner.margin_m", p.margin_m, 0.0, 5.0)?;
        positive_at_most("planner.slope", p.slope, 100.0)?;
        in_range("planner.resolution_m", p.resolution_m, 1e-3, 1.0)?;
        positive("planner.lookahead_m", p.lookahead_m)?;
        if p.lookahead_m / p.resolution_m > 20_000.0 {
            return Err(Invalid::new("planner.lookahead_m", "more than 20000 samples: raise planner.resolution_m"));
        }
        in_range("planner.hysteresis", p.hysteresis, 0.0, 100.0)?;
        in_range("planner.preference", p.preference, 0.0, 100.0)?;
        in_range("planner.bend_radius_m", p.bend_radius_m, 0.0, 2.0)?;
        let q = &self.route;
        in_range("route.resolution_m", q.resolution_m, 0.01, 0.5)?;
        in_range("route.replan_period_s", q.replan_period_s, self.model.dt_s, 10.0)?;
        in_range("route.switch_gain", q.switch_gain, 0.0, 0.9)?;
        if !(1_000..=1_000_000).contains(&q.max_cells) {
            return Err(Invalid::new("route.max_cells", format!("must be 1000..=1000000, got {}", q.max_cells)));
        }
        let s = &self.solver;
        if s.max_iterations == 0 {
            return Err(Invalid::new("solver.max_iterations", "must be at least 1"));
        }
        if s.time_limit_ms == 0 || s.time_limit_ms >= l.period_ms {
            return Err(Invalid::new(
                "solver.time_limit_ms",
                format!("must be 1..loop.period_ms ({}), got {}", l.period_ms, s.time_limit_ms),
            ));
        }
        positive_at_most("solver.step_tolerance", s.step_tolerance, 1.0)?;
        positive_at_most("solver.slack_weight", s.slack_weight, 1e9)?;
        positive_at_most("solver.infeasibility_tolerance_m", s.infeasibility_tolerance_m, 1.0)?;
        if s.qp_max_iterations == 0 {
            return Err(Invalid::new("solver.qp_max_iterations", "must be at least 1"));
        }
        in_range("solver.qp_tolerance", s.qp_tolerance, 1e-12, 1e-2)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn shipped_file_is_the_defaults() {
        let text = include_str!("../../../config/nmpc.toml");
        let parsed: NmpcConfig = safenav_runtime::config::parse(text, Path::new("config/nmpc.toml")).unwrap();
        assert_eq!(parsed, NmpcConfig::default());
        NmpcConfig::default().validate().unwrap();
    }

    #[test]
    fn bad_values_name_their_key() {
        let p = |t: &str| safenav_runtime::config::parse::<NmpcConfig>(t, Path::new("n.toml")).unwrap_err().to_string();
        assert!(p("[constraints]\nd_safe_m = -0.5\n").contains("constraints.d_safe_m"));
        assert!(p("[constraints]\nv_max_mps = 0.0\n").contains("constraints.v_max_mps"));
        assert!(p("[model]\nhorizon = 41\n").contains("model.horizon"));
        assert!(p("[cost]\npotential_cutoff_m = 0.4\n").contains("cost.potential_cutoff_m"));
        assert!(p("[reference]\ngoal = [5.0, 0.0, 0.0]\n").contains("reference.goal"));
        assert!(p("[solver]\ntime_limit_ms = 98\n").contains("solver.time_limit_ms"));
        assert!(p("[model]\nhorizn = 3\n").contains("horizn"));
        assert!(p("[cost]\npotential = \"quadratic\"\n").contains("cost.potential"));
        assert!(p("[route]\nresolution_m = 0.0\n").contains("route.resolution_m"));
        assert!(p("[route]\nmax_cells = 1e12\n").contains("max_cells"));
        assert!(p("[route]\nreplan_period_s = inf\n").contains("route.replan_period_s"));
    }

    #[test]
    fn sections_override_defaults() {
        let c: NmpcConfig = safenav_runtime::config::parse(
            "[model]\nhorizon = 40\n[reference]\nwaypoints = [[1.0, 1.0]]\n[cost]\npotential = \"literal\"\n",
            Path::new("n.toml"),
        )
        .unwrap();
        assert_eq!(c.model.horizon, 40);
        assert_eq!(c.reference.waypoints, vec![[1.0, 1.0]]);
        assert_eq!(c.potential(), Potential::Literal);
        assert_eq!(c.constraints, ConstraintConfig::default());
    }
}
