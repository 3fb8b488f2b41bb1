//! Problem data, settings and solution: plain documented types, apart from the algorithm
//! (`sqp.rs`). A [`Problem`] is one optimal-control problem over a horizon of `N` steps; a
//! [`Solution`] is what one call of [`crate::sqp::Sqp::solve`] found for it.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// A unicycle state: position (m) and heading (rad), world frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl State {
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    pub fn position(&self) -> [f64; 2] {
        [self.x, self.y]
    }
}

/// A unicycle control: forward speed (m/s) and yaw rate (rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Control {
    pub v: f64,
    pub omega: f64,
}

impl Control {
    pub const ZERO: Control = Control { v: 0.0, omega: 0.0 };

    pub const fn new(v: f64, omega: f64) -> Self {
        Self { v, omega }
    }

    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.omega.is_finite()
    }
}

/// A circular obstacle moving with constant velocity: at step `k` it is at
/// `center + velocity · k · dt`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Position now (m, world).
    pub center: [f64; 2],
    /// Velocity (m/s, world).
    pub velocity: [f64; 2],
    /// Radius (m).
    pub radius: f64,
}

impl Obstacle {
    pub const fn fixed(x: f64, y: f64, radius: f64) -> Self {
        Self { center: [x, y], velocity: [0.0, 0.0], radius }
    }

    /// The predicted centre after `t` seconds.
    pub fn at_time(&self, t: f64) -> [f64; 2] {
        [self.center[0] + self.velocity[0] * t, self.center[1] + self.velocity[1] * t]
    }

    pub fn is_valid(&self) -> bool {
        self.center.iter().chain(&self.velocity).all(|v| v.is_finite()) && self.radius.is_finite() && self.radius >= 0.0
    }
}

/// Box constraints on positions and controls. `|v| ≤ v_max`, `|ω| ≤ omega_max`; a position
/// bound of ±∞ is absent (no constraint row).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
    pub v_max: f64,
    pub omega_max: f64,
}

impl Default for Bounds {
    /// The paper's: `0 ≤ x ≤ 4`, `|v| ≤ 0.15`, `|ω| ≤ 0.8`; y in the 4 m wide lab, `±2`.
    fn default() -> Self {
        Self { x_min: 0.0, x_max: 4.0, y_min: -2.0, y_max: 2.0, v_max: 0.15, omega_max: 0.8 }
    }
}

impl Bounds {
    /// `[x ≤ x_max, x ≥ x_min, y ≤ y_max, y ≥ y_min]`: which position bounds exist.
    pub fn position_rows(&self) -> [bool; 4] {
        [self.x_max.is_finite(), self.x_min.is_finite(), self.y_max.is_finite(), self.y_min.is_finite()]
    }

    /// How far `(x, y)` is outside the position bounds (m), 0 inside.
    pub fn position_violation(&self, x: f64, y: f64) -> f64 {
        let mut v: f64 = 0.0;
        if self.x_max.is_finite() {
            v = v.max(x - self.x_max);
        }
        if self.x_min.is_finite() {
            v = v.max(self.x_min - x);
        }
        if self.y_max.is_finite() {
            v = v.max(y - self.y_max);
        }
        if self.y_min.is_finite() {
            v = v.max(self.y_min - y);
        }
        v
    }

    /// These bounds grown to contain `(x, y)`: the workspace a path from there may use. A
    /// robot a hair outside a bound (an estimate at the experiment's start on x = 0) must
    /// still have a path back in; the NMPC's position bounds are soft and lead it there.
    pub fn including(&self, x: f64, y: f64) -> Bounds {
        Bounds {
            x_min: self.x_min.min(x),
            x_max: self.x_max.max(x),
            y_min: self.y_min.min(y),
            y_max: self.y_max.max(y),
            ..*self
        }
    }

    pub fn clamp_control(&self, u: Control) -> Control {
        Control::new(u.v.clamp(-self.v_max, self.v_max), u.omega.clamp(-self.omega_max, self.omega_max))
    }
}

/// The cost weights: `A = diag(state)`, `B = diag(control)`, `λ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    pub state: [f64; 3],
    pub control: [f64; 2],
    pub lambda: f64,
}

impl Default for Weights {
    /// The paper's: `A = diag(1, 1, 0.1)`, `B = diag(0.1, 0.5)`, `λ = 60`.
    fn default() -> Self {
        Self { state: [1.0, 1.0, 0.1], control: [0.1, 0.5], lambda: 60.0 }
    }
}

/// Which repulsive potential the objective carries (see [`crate::cost::phi`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Potential {
    /// The paper's `φ(d) = (1/(d+0.1))² + 10 e^(−d)` for every obstacle at every distance.
    Literal,
    /// `φ` with a C¹ cutoff at `distance_m`: `φ(d) − φ(d_c) − φ′(d_c)(d − d_c)` below it, 0
    /// beyond, so the value and the slope are continuous and far obstacles cost nothing.
    Cutoff { distance_m: f64 },
    /// No potential (tracking and constraints only).
    None,
}

/// How `d ≥ d_safe` is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ConstraintMode {
    /// A constraint: a solution that needs slack beyond the tolerance is
    /// [`SqpStatus::Infeasible`].
    Hard,
    /// Only the slack penalty: violations are allowed (and reported), never infeasible.
    Soft,
}

/// One optimal-control problem. Index conventions: `x_ref[k]`, k = 0..=N (entry 0 is not in
/// the cost, `x_0` is fixed); `u_ref[k]`, k = 0..N−1. The objective is
/// `Σ_{k=1..N} ‖x_k − x_k^r‖²_A + Σ_{k=0..N−1} ‖u_k − u_k^r‖²_B + λ Σ_{k=1..N} Σ_i φ(d_{i,k})`,
/// with `d_{i,k}` = |p_k − c_i(k·dt)| − r_i − `robot_radius`.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Step (s).
    pub dt: f64,
    /// The state the horizon starts from.
    pub x0: State,
    pub x_ref: Vec<State>,
    pub u_ref: Vec<Control>,
    pub obstacles: Vec<Obstacle>,
    pub bounds: Bounds,
    pub weights: Weights,
    pub potential: Potential,
    /// Least allowed distance from the robot to an obstacle's surface (m).
    pub d_safe: f64,
    pub robot_radius: f64,
    pub constraint: ConstraintMode,
    /// When the robot already is within `d_safe` of an obstacle (it was pushed, or the
    /// obstacle came to it, or its estimate moved), require only that it get no closer
    /// (`d_{i,k} ≥ d_{i,0}`), so that moving out is feasible: with `d ≥ d_safe` as written
    /// the problem is infeasible from there and the robot would halt inside for good. Off
    /// for the paper's formulation as written.
    pub escape: bool,
}

impl Problem {
    /// A problem with the paper's weights, bounds, `d_safe = 0.5`, `dt = 0.1`, the literal
    /// potential and hard constraints; the reference is `x0` held still.
    pub fn paper(x0: State, horizon: usize) -> Self {
        Self {
            dt: 0.1,
            x0,
            x_ref: vec![x0; horizon + 1],
            u_ref: vec![Control::ZERO; horizon],
            obstacles: Vec::new(),
            bounds: Bounds::default(),
            weights: Weights::default(),
            potential: Potential::Literal,
            d_safe: 0.5,
            robot_radius: 0.0,
            constraint: ConstraintMode::Hard,
            escape: false,
        }
    }

    /// The horizon N.
    pub fn horizon(&self) -> usize {
        self.u_ref.len()
    }

    /// Checks sizes and finiteness; the error names the field.
    pub fn check(&self) -> Result<(), String> {
        let n = self.horizon();
        if n == 0 || n > crate::MAX_HORIZON {
            return Err(format!("horizon N = {n} must be in 1..={}", crate::MAX_HORIZON));
        }
        if self.x_ref.len() != n + 1 {
            return Err(format!("x_ref has {} rows, needs N + 1 = {}", self.x_ref.len(), n + 1));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(format!("dt = {} must be > 0", self.dt));
        }
        if !self.x0.is_finite() {
            return Err("x0 is not finite".into());
        }
        if let Some(k) = self.x_ref.iter().position(|s| !s.is_finite()) {
            return Err(format!("x_ref[{k}] is not finite"));
        }
        if let Some(k) = self.u_ref.iter().position(|u| !u.is_finite()) {
            return Err(format!("u_ref[{k}] is not finite"));
        }
        if let Some(i) = self.obstacles.iter().position(|o| !o.is_valid()) {
            return Err(format!("obstacle {i} is not finite or has a negative radius"));
        }
        let b = &self.bounds;
        if !(b.v_max.is_finite() && b.v_max > 0.0 && b.omega_max.is_finite() && b.omega_max > 0.0) {
            return Err("v_max and omega_max must be finite and > 0".into());
        }
        if b.x_min.is_nan() || b.x_max.is_nan() || b.y_min.is_nan() || b.y_max.is_nan() {
            return Err("position bounds must not be NaN".into());
        }
        if b.x_min >= b.x_max || b.y_min >= b.y_max {
            return Err("position bounds must have min < max".into());
        }
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !non_negative(self.d_safe) || !non_negative(self.robot_radius) {
            return Err("d_safe and robot_radius must be finite and ≥ 0".into());
        }
        let w = &self.weights;
        if w.state.iter().chain(&w.control).any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err("weights A and B must be positive (the QP needs them definite)".into());
        }
        if !(w.lambda.is_finite() && w.lambda >= 0.0) {
            return Err("lambda must be finite and ≥ 0".into());
        }
        if let Potential::Cutoff { distance_m } = self.potential
            && !(distance_m.is_finite() && distance_m > -0.1)
        {
            return Err("the potential cutoff must be finite and > −0.1 m".into());
        }
        Ok(())
    }
}

/// Settings of the SQP and of the QP solver inside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SqpSettings {
    /// Most SQP iterations (QPs) per solve.
    pub max_iterations: u32,
    /// Real-time iteration: stop after the first iteration whose step was full (no
    /// backtracking) and whose iterate is feasible; iterate further only when it is not.
    /// Warm-started from the previous solution, the iterates converge over the steps.
    pub real_time: bool,
    /// Wall-clock cap of one solve; the QP solver gets what is left.
    pub time_limit: Duration,
    /// Converged when the largest control step `‖Δu‖∞` is below this and the step was full.
    pub step_tolerance: f64,
    /// L1 weight of a slack (per metre of violation per stage); large, so that slack is used
    /// only when nothing else is feasible (an exact penalty).
    pub slack_weight: f64,
    /// Quadratic weight of a slack (keeps the QP strictly convex).
    pub slack_weight_quadratic: f64,
    /// A solution whose constraint violation exceeds this (m) is infeasible.
    pub infeasibility_tolerance: f64,
    /// Interior-point iterations per QP.
    pub qp_max_iterations: u32,
    /// Gap and feasibility tolerance of each QP.
    pub qp_tolerance: f64,
}

impl Default for SqpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            real_time: false,
            time_limit: Duration::from_millis(50),
            step_tolerance: 1e-6,
            slack_weight: 1e4,
            slack_weight_quadratic: 1e2,
            infeasibility_tolerance: 1e-3,
            qp_max_iterations: 50,
            qp_tolerance: 1e-8,
        }
    }
}

/// Outcome of one SQP solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SqpStatus {
    /// Converged: the last step was full and below the step tolerance.
    Solved,
    /// The iteration or time cap stopped it at a feasible iterate reached by at least one QP
    /// step (never the unimproved initial guess).
    Acceptable,
    /// The constraints cannot be met: the violation (slack) needed exceeds the tolerance.
    Infeasible,
    /// No QP step succeeded (solver error, time out, non-finite data): do not use.
    Failed,
}

impl SqpStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            SqpStatus::Solved => "solved",
            SqpStatus::Acceptable => "acceptable",
            SqpStatus::Infeasible => "infeasible",
            SqpStatus::Failed => "failed",
        }
    }

    /// The trajectory may be applied.
    pub fn is_usable(self) -> bool {
        matches!(self, SqpStatus::Solved | SqpStatus::Acceptable)
    }
}

/// Lagrange multipliers of the last QP (the NLP's at a converged solve), in the convention
/// `∇J + Σ μ_h ∇h + Σ μ_g ∇g = 0`, `μ_g ≥ 0`, for `h = x_{k+1} − f(x_k, u_k) = 0` and
/// constraints written `g ≤ 0`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Multipliers {
    /// `[N]`: of `x_{k+1} − f(x_k, u_k) = 0`, k = 0..N−1.
    pub dynamics: Vec<[f64; 3]>,
    /// `[N]`: of `v − v_max`, `−v − v_max`, `ω − ω_max`, `−ω − ω_max` ≤ 0 at u_k.
    pub control_bounds: Vec<[f64; 4]>,
    /// `[N]`: of `x − x_max`, `x_min − x`, `y − y_max`, `y_min − y` ≤ 0 at x_{k+1} (0 when absent).
    pub position_bounds: Vec<[f64; 4]>,
    /// `[N × obstacles]`, k-major: of `d_safe − d_{i,k+1}` ≤ 0 (0 for obstacles left out).
    pub obstacles: Vec<f64>,
}

/// What a solve returns. `x[k]`, k = 0..=N, is the roll-out of `u` through the model from
/// `x0`, so the dynamics hold exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub status: SqpStatus,
    pub x: Vec<State>,
    pub u: Vec<Control>,
    /// The paper's objective as written (literal φ, every obstacle) at this (x, u).
    pub literal_objective: f64,
    /// The objective that was minimised (the problem's potential).
    pub objective: f64,
    /// SQP iterations (QPs solved).
    pub iterations: u32,
    /// Interior-point iterations over all QPs.
    pub qp_iterations: u32,
    pub solve_time: Duration,
    /// Largest violation of a position bound or of `d ≥ d_safe` (m); 0 when feasible.
    pub max_violation: f64,
    /// Least `d_{i,k}` − the margin to `d_safe` is `min_clearance − d_safe` (m); +∞ without
    /// obstacles.
    pub min_clearance: f64,
    /// Why the status is what it is, for logs (empty when solved).
    pub message: String,
    pub multipliers: Multipliers,
}

impl Solution {
    /// An empty solution with room for horizon `n` (allocate once, reuse).
    pub fn with_horizon(n: usize) -> Self {
        Self {
            status: SqpStatus::Failed,
            x: Vec::with_capacity(n + 1),
            u: Vec::with_capacity(n),
            literal_objective: f64::NAN,
            objective: f64::NAN,
            iterations: 0,
            qp_iterations: 0,
            solve_time: Duration::ZERO,
            max_violation: f64::NAN,
            min_clearance: f64::NAN,
            message: String::new(),
            multipliers: Multipliers::default(),
        }
    }
}
