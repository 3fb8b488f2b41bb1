//! Sequential quadratic programming with a generalised Gauss–Newton Hessian, each QP solved
//! by clarabel.
//!
//! Every iterate is a roll-out: the controls `u` are the free variables, the states follow
//! from the model, so the dynamics always hold exactly. The QP is posed in the full space of
//! state and control deviations (sparse, banded: clarabel's sparse LDLᵀ keeps it cheap) around
//! that roll-out:
//! - dynamics linearised (`δx_{k+1} = A_k δx_k + B_k δu_k`);
//! - the tracking terms exactly (they are quadratic), the potential by its Gauss–Newton model
//!   `λ(φ + φ′ nᵀδp + ½ φ″ (nᵀδp)²)` (φ is convex in d; the negative curvature of `d(p)`
//!   is left out, so P is positive definite);
//! - obstacle distances linearised, `d̄ + n̄ᵀδp ≥ d_safe − s_k` (d is convex in p, so the
//!   half-plane is inside the true feasible set), position bounds `≤ bound + s_k`, control
//!   bounds hard; one slack `s_k ≥ 0` per stage with an L1 + small quadratic penalty, so every
//!   QP is feasible and a needed violation shows as slack instead of a solver failure.
//!
//! A backtracking line search on the merit `J + ρ Σ_k viol_k + ½ρ₂ Σ_k viol_k²` (the same
//! penalty as the QP's slack) accepts the step. It stops when the step is full and below the
//! tolerance (Solved), at the iteration or time cap (Acceptable if it is feasible), or when a
//! QP fails. A final violation beyond the tolerance under hard constraints is Infeasible.

use crate::cost::{self, distance, potential};
use crate::model::{jacobians, rollout};
use crate::problem::{
    ConstraintMode, Control, Multipliers, Potential, Problem, Solution, SqpSettings, SqpStatus, State,
};
use crate::qp::{Layout, QpWorkspace};
use std::time::Instant;

/// The solver: settings plus the QP workspaces (one per problem shape, built on first use)
/// and the iterate buffers. Reuse one `Sqp` for a sequence of problems.
#[derive(Debug)]
pub struct Sqp {
    settings: SqpSettings,
    workspaces: Vec<QpWorkspace>,
    u: Vec<Control>,
    x: Vec<State>,
    u_trial: Vec<Control>,
    x_trial: Vec<State>,
    du: Vec<Control>,
    /// Obstacles (indices into the problem's) that get rows in the QP.
    slots: Vec<usize>,
    /// Per slot: the distance its obstacle must be kept at.
    required: Vec<f64>,
    /// Per stage and slot: distance and its gradient at the iterate.
    lin: Vec<(f64, [f64; 2])>,
}

impl Sqp {
    pub fn new(settings: SqpSettings) -> Self {
        Self {
            settings,
            workspaces: Vec::new(),
            u: Vec::new(),
            x: Vec::new(),
            u_trial: Vec::new(),
            x_trial: Vec::new(),
            du: Vec::new(),
            slots: Vec::new(),
            required: Vec::new(),
            lin: Vec::new(),
        }
    }

    pub fn settings(&self) -> &SqpSettings {
        &self.settings
    }

    /// Changes take effect at the next solve (the QP tolerances only for new shapes).
    pub fn settings_mut(&mut self) -> &mut SqpSettings {
        &mut self.settings
    }

    /// Solves `p` from the control guess (`u_ref` when `None`; clamped to the bounds) into
    /// `out`. Never panics on bad data: a problem that fails [`Problem::check`] is `Failed`.
    pub fn solve(&mut self, p: &Problem, guess: Option<&[Control]>, out: &mut Solution) {
        let start = Instant::now();
        self.solve_until(p, guess, out, after(start, self.settings.time_limit));
    }

    /// [`solve`](Self::solve) with its own deadline (at most `time_limit` from now).
    pub fn solve_until(&mut self, p: &Problem, guess: Option<&[Control]>, out: &mut Solution, deadline: Instant) {
        let start = Instant::now();
        let deadline = deadline.min(after(start, self.settings.time_limit));
        out.x.clear();
        out.u.clear();
        out.message.clear();
        out.iterations = 0;
        out.qp_iterations = 0;
        if let Err(e) = p.check() {
            self.fail(p, out, start, format!("bad problem: {e}"));
            return;
        }
        let n = p.horizon();
        if let Some(g) = guess
            && (g.len() != n || g.iter().any(|u| !u.is_finite()))
        {
            self.fail(p, out, start, format!("bad initial guess: {} controls for N = {n}, or not finite", g.len()));
            return;
        }
        self.select_slots(p);
        let layout = Layout { n, m_obs: self.slots.len(), pos_rows: reachable_bounds(p) };
        let w = match self.workspace(layout) {
            Ok(w) => w,
            Err(e) => {
                self.fail(p, out, start, e);
                return;
            }
        };

        self.u.clear();
        self.u.extend((0..n).map(|k| p.bounds.clamp_control(guess.map_or(p.u_ref[k], |g| g[k]))));
        rollout(p.x0, &self.u, p.dt, &mut self.x);
        let mut merit = merit_of(p, &self.x, &self.u, &self.settings);
        let mut steps = 0u32;
        let mut converged = false;
        let mut qp_failed = None;
        let mut have_duals = false;
        let mut last_slack = 0.0;

        while out.iterations < self.settings.max_iterations {
            if Instant::now() >= deadline {
                say(&mut out.message, format_args!("time cap after {} iterations", out.iterations));
                break;
            }
            self.linearise(p);
            let ws = &mut self.workspaces[w];
            assemble(ws, p, &self.x, &self.u, &self.lin, &self.required, &self.settings);
            let outcome = match ws.solve() {
                Ok(o) => o,
                Err(e) => {
                    qp_failed = Some(e);
                    break;
                }
            };
            out.iterations += 1;
            out.qp_iterations += outcome.iterations;
            if !outcome.ok {
                qp_failed = Some(format!("QP {:?} at SQP iteration {}", outcome.status, out.iterations));
                break;
            }
            have_duals = true;
            let z = ws.solution();
            self.du.clear();
            self.du.extend((0..n).map(|k| Control::new(z[layout.iu(k, 0)], z[layout.iu(k, 1)])));
            last_slack = if layout.has_slack() { (1..=n).map(|k| z[layout.is(k)]).fold(0.0, f64::max) } else { 0.0 };
            let step = self.du.iter().map(|d| d.v.abs().max(d.omega.abs())).fold(0.0, f64::max);
            let predicted = merit - (cost::objective(p, &self.x, &self.u) + ws.model_value(z));
            // Backtracking line search (Armijo on the merit).
            let mut alpha = 1.0;
            let mut accepted = false;
            for _ in 0..12 {
                self.u_trial.clear();
                self.u_trial.extend(
                    self.u.iter().zip(&self.du).map(|(u, d)| {
                        p.bounds.clamp_control(Control::new(u.v + alpha * d.v, u.omega + alpha * d.omega))
                    }),
                );
                rollout(p.x0, &self.u_trial, p.dt, &mut self.x_trial);
                let m = merit_of(p, &self.x_trial, &self.u_trial, &self.settings);
                if m.is_finite() && m <= merit - 1e-4 * alpha * predicted.max(0.0) + 1e-12 * merit.abs() {
                    std::mem::swap(&mut self.u, &mut self.u_trial);
                    std::mem::swap(&mut self.x, &mut self.x_trial);
                    merit = m;
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            if accepted {
                steps += 1;
            }
            // Converged: the step is negligible, or the QP model cannot improve the merit
            // any more (a scale-free first-order test: it is zero exactly at a KKT point).
            if step <= self.settings.step_tolerance || predicted.abs() <= 1e-11 * (1.0 + merit.abs()) {
                converged = true;
                break;
            }
            if !accepted && predicted.abs() <= 1e-8 * (1.0 + merit.abs()) {
                // No decrease left to find at this precision: a stationary point.
                converged = true;
                break;
            }
            if !accepted {
                let it = out.iterations;
                say(&mut out.message, format_args!("line search failed at SQP iteration {it} (step {step:.2e})"));
                break;
            }
            if self.settings.real_time
                && alpha == 1.0
                && cost::violation(p, &self.x).0 <= self.settings.infeasibility_tolerance
            {
                say(&mut out.message, format_args!("real-time iteration"));
                break;
            }
        }

        if have_duals {
            self.store_multipliers(p, layout, w, &mut out.multipliers);
        } else {
            out.multipliers = Multipliers::default();
        }
        out.u.extend_from_slice(&self.u);
        out.x.extend_from_slice(&self.x);
        out.objective = cost::objective(p, &out.x, &out.u);
        out.literal_objective = cost::literal_objective(p, &out.x, &out.u);
        (out.max_violation, out.min_clearance) = cost::violation(p, &out.x);
        out.solve_time = start.elapsed();

        let feasible = out.max_violation <= self.settings.infeasibility_tolerance;
        out.status = if !have_duals || !out.objective.is_finite() {
            SqpStatus::Failed
        } else if !feasible && p.constraint == ConstraintMode::Hard {
            // Infeasible only when the QP itself needed the slack; a violation that the
            // linearisation did not predict means the iteration is not done yet.
            if last_slack > self.settings.infeasibility_tolerance { SqpStatus::Infeasible } else { SqpStatus::Failed }
        } else if converged {
            SqpStatus::Solved
        } else if steps > 0 || qp_failed.is_none() {
            SqpStatus::Acceptable
        } else {
            SqpStatus::Failed
        };
        let (v, it, cap) = (out.max_violation, out.iterations, self.settings.max_iterations);
        match (&qp_failed, out.status) {
            (Some(e), _) => say(&mut out.message, format_args!("{e}")),
            (None, SqpStatus::Infeasible) => say(
                &mut out.message,
                format_args!("constraints cannot be met: violation {v:.3} m (QP slack {last_slack:.3} m)"),
            ),
            (None, SqpStatus::Failed) if out.message.is_empty() || !feasible => {
                say(&mut out.message, format_args!("not feasible after {it} iterations: violation {v:.4} m"))
            }
            (None, SqpStatus::Acceptable) if out.message.is_empty() => {
                say(&mut out.message, format_args!("iteration cap ({cap})"))
            }
            _ => {}
        }
        if !have_duals && qp_failed.is_none() && out.message.is_empty() {
            say(&mut out.message, format_args!("no QP was solved"));
        }
    }

    fn fail(&self, p: &Problem, out: &mut Solution, start: Instant, message: String) {
        out.status = SqpStatus::Failed;
        out.message = message;
        out.x.clear();
        out.u.clear();
        let n = p.u_ref.len().min(crate::MAX_HORIZON);
        out.u.extend(std::iter::repeat_n(Control::ZERO, n));
        out.x.extend(std::iter::repeat_n(p.x0, n + 1));
        out.objective = f64::NAN;
        out.literal_objective = f64::NAN;
        out.max_violation = f64::NAN;
        out.min_clearance = f64::NAN;
        out.multipliers = Multipliers::default();
        out.solve_time = start.elapsed();
    }

    /// Obstacles that can matter: all for the literal potential (it acts at every distance),
    /// else those the robot can come within `max(d_safe, cutoff)` of during the horizon
    /// (reach `v_max · k · dt` from `x0`). The rest can neither be active nor cost anything.
    fn select_slots(&mut self, p: &Problem) {
        self.slots.clear();
        self.required.clear();
        let range = match p.potential {
            Potential::Literal => {
                self.slots.extend(0..p.obstacles.len());
                self.required.extend((0..p.obstacles.len()).map(|i| cost::required(p, i)));
                return;
            }
            Potential::Cutoff { distance_m } => distance_m.max(p.d_safe),
            Potential::None => p.d_safe,
        } + 0.05;
        let n = p.horizon();
        for (i, o) in p.obstacles.iter().enumerate() {
            let near = (0..=n).any(|k| {
                let c = o.at_time(k as f64 * p.dt);
                let reach = p.bounds.v_max * k as f64 * p.dt;
                (p.x0.x - c[0]).hypot(p.x0.y - c[1]) - o.radius - p.robot_radius - reach < range
            });
            if near {
                self.slots.push(i);
                self.required.push(cost::required(p, i));
            }
        }
    }

    fn workspace(&mut self, layout: Layout) -> Result<usize, String> {
        if let Some(i) = self.workspaces.iter().position(|w| w.layout == layout) {
            return Ok(i);
        }
        let s = &self.settings;
        let ws = QpWorkspace::new(layout, s.qp_max_iterations, s.qp_tolerance, s.time_limit.as_secs_f64())?;
        self.workspaces.push(ws);
        Ok(self.workspaces.len() - 1)
    }

    fn linearise(&mut self, p: &Problem) {
        self.lin.clear();
        for k in 1..=p.horizon() {
            let s = self.x[k];
            for &i in &self.slots {
                self.lin.push(distance(p, i, k, s.x, s.y));
            }
        }
    }

    fn store_multipliers(&self, p: &Problem, l: Layout, w: usize, m: &mut Multipliers) {
        let z = self.workspaces[w].duals();
        let n = l.n;
        m.dynamics.clear();
        m.dynamics.extend((0..n).map(|k| [z[3 * k], z[3 * k + 1], z[3 * k + 2]]));
        m.control_bounds.clear();
        m.control_bounds.extend((0..n).map(|k| std::array::from_fn(|j| z[l.row_ubound(k, j)])));
        m.position_bounds.clear();
        for k in 1..=n {
            let mut row = [0.0; 4];
            let mut slot = 0;
            for (j, present) in l.pos_rows.iter().enumerate() {
                if *present {
                    row[j] = z[l.row_pbound(k, slot)];
                    slot += 1;
                }
            }
            m.position_bounds.push(row);
        }
        m.obstacles.clear();
        m.obstacles.resize(n * p.obstacles.len(), 0.0);
        for k in 1..=n {
            for (j, &i) in self.slots.iter().enumerate() {
                m.obstacles[(k - 1) * p.obstacles.len() + i] = z[l.row_obs(k, j)];
            }
        }
    }
}

/// `start + d`, saturating (a huge time limit must not overflow the clock).
pub fn after(start: Instant, d: std::time::Duration) -> Instant {
    start.checked_add(d).unwrap_or_else(|| start + std::time::Duration::from_secs(365 * 86_400))
}

/// Replaces `msg` in place (its buffer is reused: no allocation once it is large enough).
fn say(msg: &mut String, args: std::fmt::Arguments<'_>) {
    use std::fmt::Write;
    msg.clear();
    let _ = msg.write_fmt(args);
}

/// The position bounds the robot can reach within the horizon (`|v| ≤ v_max` from `x0`);
/// the others can be neither active nor violated and get no rows.
fn reachable_bounds(p: &Problem) -> [bool; 4] {
    let reach = p.bounds.v_max * p.dt * p.horizon() as f64 + 1e-9;
    let b = &p.bounds;
    let present = b.position_rows();
    [
        present[0] && p.x0.x + reach >= b.x_max,
        present[1] && p.x0.x - reach <= b.x_min,
        present[2] && p.x0.y + reach >= b.y_max,
        present[3] && p.x0.y - reach <= b.y_min,
    ]
}

/// `J + ρ Σ_k v_k + ½ ρ₂ Σ_k v_k²` with `v_k` the stage's largest violation.
fn merit_of(p: &Problem, x: &[State], u: &[Control], s: &SqpSettings) -> f64 {
    let mut pen = 0.0;
    let mut pen2 = 0.0;
    for (k, st) in x.iter().enumerate().skip(1) {
        let mut v = p.bounds.position_violation(st.x, st.y);
        for i in 0..p.obstacles.len() {
            v = v.max(cost::required(p, i) - distance(p, i, k, st.x, st.y).0);
        }
        let v = v.max(0.0);
        pen += v;
        pen2 += v * v;
    }
    cost::objective(p, x, u) + s.slack_weight * pen + 0.5 * s.slack_weight_quadratic * pen2
}

/// Fills P, q, A, b of the QP around the roll-out `(x, u)`.
/// `required[j]`: the distance slot `j`'s obstacle must be kept at ([`cost::required`]).
#[allow(clippy::too_many_arguments)]
fn assemble(
    ws: &mut QpWorkspace,
    p: &Problem,
    x: &[State],
    u: &[Control],
    lin: &[(f64, [f64; 2])],
    required: &[f64],
    s: &SqpSettings,
) {
    let l = ws.layout;
    let n = l.n;
    let m = l.m_obs;
    let a = p.weights.state;
    let bw = p.weights.control;
    let lambda = p.weights.lambda;
    ws.begin();

    // Cost: P (upper triangle) and q.
    for k in 1..=n {
        let (st, r) = (x[k], p.x_ref[k]);
        let mut h = [2.0 * a[0], 0.0, 2.0 * a[1]];
        let mut g = [2.0 * a[0] * (st.x - r.x), 2.0 * a[1] * (st.y - r.y)];
        for j in 0..m {
            let (d, nv) = lin[(k - 1) * m + j];
            let (_, d1, d2) = potential(p.potential, d);
            if d1 != 0.0 || d2 != 0.0 {
                g[0] += lambda * d1 * nv[0];
                g[1] += lambda * d1 * nv[1];
                h[0] += lambda * d2 * nv[0] * nv[0];
                h[1] += lambda * d2 * nv[0] * nv[1];
                h[2] += lambda * d2 * nv[1] * nv[1];
            }
        }
        let (i0, i1, i2) = (l.ix(k, 0), l.ix(k, 1), l.ix(k, 2));
        ws.p.push(i0, i0, h[0]);
        ws.p.push(i0, i1, h[1]);
        ws.p.push(i1, i1, h[2]);
        ws.p.push(i2, i2, 2.0 * a[2]);
        ws.q[i0] = g[0];
        ws.q[i1] = g[1];
        ws.q[i2] = 2.0 * a[2] * (st.theta - r.theta);
    }
    for k in 0..n {
        let (i0, i1) = (l.iu(k, 0), l.iu(k, 1));
        ws.p.push(i0, i0, 2.0 * bw[0]);
        ws.p.push(i1, i1, 2.0 * bw[1]);
        ws.q[i0] = 2.0 * bw[0] * (u[k].v - p.u_ref[k].v);
        ws.q[i1] = 2.0 * bw[1] * (u[k].omega - p.u_ref[k].omega);
    }
    if l.has_slack() {
        for k in 1..=n {
            let i = l.is(k);
            ws.p.push(i, i, s.slack_weight_quadratic);
            ws.q[i] = s.slack_weight;
        }
    }

    // Dynamics: δx_{k+1} − A_k δx_k − B_k δu_k = 0 (the roll-out has no defects).
    for k in 0..n {
        let (am, bm) = jacobians(x[k], u[k], p.dt);
        let r = 3 * k;
        for j in 0..3 {
            ws.a.push(r + j, l.ix(k + 1, j), 1.0);
        }
        if k >= 1 {
            ws.a.push(r, l.ix(k, 0), -1.0);
            ws.a.push(r, l.ix(k, 2), -am[0][2]);
            ws.a.push(r + 1, l.ix(k, 1), -1.0);
            ws.a.push(r + 1, l.ix(k, 2), -am[1][2]);
            ws.a.push(r + 2, l.ix(k, 2), -1.0);
        }
        ws.a.push(r, l.iu(k, 0), -bm[0][0]);
        ws.a.push(r + 1, l.iu(k, 0), -bm[1][0]);
        ws.a.push(r + 2, l.iu(k, 1), -bm[2][1]);
    }
    // Control bounds.
    let bd = p.bounds;
    for k in 0..n {
        let (iv, iw) = (l.iu(k, 0), l.iu(k, 1));
        let rows = [l.row_ubound(k, 0), l.row_ubound(k, 1), l.row_ubound(k, 2), l.row_ubound(k, 3)];
        ws.a.push(rows[0], iv, 1.0);
        ws.b[rows[0]] = bd.v_max - u[k].v;
        ws.a.push(rows[1], iv, -1.0);
        ws.b[rows[1]] = bd.v_max + u[k].v;
        ws.a.push(rows[2], iw, 1.0);
        ws.b[rows[2]] = bd.omega_max - u[k].omega;
        ws.a.push(rows[3], iw, -1.0);
        ws.b[rows[3]] = bd.omega_max + u[k].omega;
    }
    // Position bounds (soft through the stage slack).
    for k in 1..=n {
        let st = x[k];
        let mut slot = 0;
        let spec = [
            (l.ix(k, 0), 1.0, bd.x_max - st.x),
            (l.ix(k, 0), -1.0, st.x - bd.x_min),
            (l.ix(k, 1), 1.0, bd.y_max - st.y),
            (l.ix(k, 1), -1.0, st.y - bd.y_min),
        ];
        for (j, &(col, sign, rhs)) in spec.iter().enumerate() {
            if l.pos_rows[j] {
                let row = l.row_pbound(k, slot);
                ws.a.push(row, col, sign);
                ws.a.push(row, l.is(k), -1.0);
                ws.b[row] = rhs;
                slot += 1;
            }
        }
    }
    // Obstacles: −n̄ᵀδp − s_k ≤ d̄ − d_safe.
    for k in 1..=n {
        for j in 0..m {
            let (d, nv) = lin[(k - 1) * m + j];
            let row = l.row_obs(k, j);
            ws.a.push(row, l.ix(k, 0), -nv[0]);
            ws.a.push(row, l.ix(k, 1), -nv[1]);
            ws.a.push(row, l.is(k), -1.0);
            ws.b[row] = d - required[j];
        }
    }
    if l.has_slack() {
        for k in 1..=n {
            ws.a.push(l.row_slack(k), l.is(k), -1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::objective;
    use crate::model::step;
    use crate::problem::Obstacle;
    use std::time::Duration;

    /// A straight reference along +x at `speed` from `x0`.
    fn straight(x0: State, n: usize, speed: f64) -> Problem {
        let mut p = Problem::paper(x0, n);
        for k in 0..=n {
            p.x_ref[k] = State::new(x0.x + speed * p.dt * k as f64, 0.0, 0.0);
        }
        p.u_ref = vec![Control::new(speed, 0.0); n];
        p
    }

    fn tight() -> SqpSettings {
        SqpSettings {
            max_iterations: 300,
            time_limit: Duration::from_secs(60),
            step_tolerance: 1e-8,
            qp_tolerance: 1e-9,
            qp_max_iterations: 100,
            ..SqpSettings::default()
        }
    }

    fn solve(p: &Problem, guess: Option<&[Control]>) -> Solution {
        let mut s = Solution::with_horizon(p.horizon());
        Sqp::new(tight()).solve(p, guess, &mut s);
        s
    }

    /// The Lagrangian `J + Σ μ_h h + Σ μ_g g` at (x, u) with the solution's multipliers.
    fn lagrangian(p: &Problem, m: &Multipliers, x: &[State], u: &[Control]) -> f64 {
        let n = p.horizon();
        let mut l = objective(p, x, u);
        for k in 0..n {
            let f = step(x[k], u[k], p.dt);
            let h = [x[k + 1].x - f.x, x[k + 1].y - f.y, x[k + 1].theta - f.theta];
            l += (0..3).map(|j| m.dynamics[k][j] * h[j]).sum::<f64>();
            let b = p.bounds;
            let g = [u[k].v - b.v_max, -u[k].v - b.v_max, u[k].omega - b.omega_max, -u[k].omega - b.omega_max];
            l += (0..4).map(|j| m.control_bounds[k][j] * g[j]).sum::<f64>();
            let s = x[k + 1];
            let g = [s.x - b.x_max, b.x_min - s.x, s.y - b.y_max, b.y_min - s.y];
            l +=
                (0..4).filter(|&j| m.position_bounds[k][j] != 0.0).map(|j| m.position_bounds[k][j] * g[j]).sum::<f64>();
            for i in 0..p.obstacles.len() {
                let mu = m.obstacles[k * p.obstacles.len() + i];
                l += mu * (cost::required(p, i) - cost::distance(p, i, k + 1, s.x, s.y).0);
            }
        }
        l
    }

    /// KKT residuals of a solution: ‖∇L‖∞ (finite differences over every state and control),
    /// ‖∇J‖∞, the most negative inequality multiplier, the largest |μ g|.
    fn kkt(p: &Problem, s: &Solution) -> (f64, f64, f64, f64) {
        let (x, u, m) = (s.x.clone(), s.u.clone(), &s.multipliers);
        let h = 1e-6;
        let (mut grad_l, mut grad_j) = (0.0f64, 0.0f64);
        type Nudge<'a> = &'a dyn Fn(&mut Vec<State>, &mut Vec<Control>, f64);
        let mut probe = |f: Nudge| {
            let (mut xp, mut up, mut xm, mut um) = (x.clone(), u.clone(), x.clone(), u.clone());
            f(&mut xp, &mut up, h);
            f(&mut xm, &mut um, -h);
            let gl = (lagrangian(p, m, &xp, &up) - lagrangian(p, m, &xm, &um)) / (2.0 * h);
            let gj = (objective(p, &xp, &up) - objective(p, &xm, &um)) / (2.0 * h);
            grad_l = grad_l.max(gl.abs());
            grad_j = grad_j.max(gj.abs());
        };
        for k in 1..=p.horizon() {
            probe(&|x, _, d| x[k].x += d);
            probe(&|x, _, d| x[k].y += d);
            probe(&|x, _, d| x[k].theta += d);
        }
        for k in 0..p.horizon() {
            probe(&|_, u, d| u[k].v += d);
            probe(&|_, u, d| u[k].omega += d);
        }
        let ineq: Vec<f64> = m
            .control_bounds
            .iter()
            .flatten()
            .chain(m.position_bounds.iter().flatten())
            .chain(&m.obstacles)
            .copied()
            .collect();
        let min_mult = ineq.iter().copied().fold(0.0, f64::min);
        let mut compl = 0.0f64;
        for k in 0..p.horizon() {
            for i in 0..p.obstacles.len() {
                let mu = m.obstacles[k * p.obstacles.len() + i];
                let s = s.x[k + 1];
                compl = compl.max((mu * (cost::required(p, i) - cost::distance(p, i, k + 1, s.x, s.y).0)).abs());
            }
            let b = p.bounds;
            let g = [u[k].v - b.v_max, -u[k].v - b.v_max, u[k].omega - b.omega_max, -u[k].omega - b.omega_max];
            for j in 0..4 {
                compl = compl.max((m.control_bounds[k][j] * g[j]).abs());
            }
        }
        (grad_l, grad_j, min_mult, compl)
    }

    fn check_feasible(p: &Problem, s: &Solution) {
        let n = p.horizon();
        assert_eq!((s.x.len(), s.u.len()), (n + 1, n));
        assert_eq!(s.x[0], p.x0);
        for k in 0..n {
            assert_eq!(s.x[k + 1], step(s.x[k], s.u[k], p.dt), "dynamics at {k}");
            assert!(s.u[k].v.abs() <= p.bounds.v_max + 1e-9 && s.u[k].omega.abs() <= p.bounds.omega_max + 1e-9);
        }
        for (k, st) in s.x.iter().enumerate().skip(1) {
            assert!(p.bounds.position_violation(st.x, st.y) <= 1e-6, "bounds at {k}: {st:?}");
            for i in 0..p.obstacles.len() {
                let d = cost::distance(p, i, k, st.x, st.y).0;
                assert!(d >= p.d_safe - 1e-6, "d = {d} < d_safe at step {k}, obstacle {i}");
            }
        }
        assert!(s.max_violation <= 1e-6 && s.min_clearance >= p.d_safe - 1e-6);
    }

    /// A robot beside the obstacle's margin, its reference running past: the constraint is
    /// active along the horizon.
    fn against_an_obstacle(potential: Potential) -> Problem {
        let mut p = straight(State::new(0.2, 0.15, 0.5), 20, 0.15);
        p.obstacles.push(Obstacle::fixed(0.8, 0.0, 0.1));
        p.obstacles.push(Obstacle { center: [0.6, 1.2], velocity: [0.05, -0.1], radius: 0.1 });
        p.potential = potential;
        p
    }

    #[test]
    fn converged_solve_satisfies_kkt_conditions() {
        for potential in [Potential::None, Potential::Cutoff { distance_m: 0.6 }, Potential::Literal] {
            let p = against_an_obstacle(potential);
            let s = solve(&p, None);
            assert_eq!(s.status, SqpStatus::Solved, "{potential:?}: {}", s.message);
            check_feasible(&p, &s);
            let (gl, gj, min_mult, compl) = kkt(&p, &s);
            let scale = gj.max(1.0);
            assert!(gl <= 1e-4 * scale, "{potential:?}: stationarity {gl:.3e} (‖∇J‖ {gj:.3e})");
            assert!(min_mult >= -1e-6 * scale, "{potential:?}: negative multiplier {min_mult}");
            assert!(compl <= 1e-5 * scale, "{potential:?}: complementarity {compl:.3e}");
            if potential == Potential::None {
                // The obstacle stops it: the constraint is active and carries a multiplier.
                let active = s.multipliers.obstacles.iter().copied().fold(0.0, f64::max);
                assert!(active > 1e-3, "expected an active obstacle constraint");
                assert!((s.min_clearance - p.d_safe).abs() < 1e-6, "{}", s.min_clearance);
            }
        }
    }

    #[test]
    fn converged_solve_is_no_worse_than_feasible_perturbations() {
        let p = against_an_obstacle(Potential::Cutoff { distance_m: 0.6 });
        let s = solve(&p, None);
        assert_eq!(s.status, SqpStatus::Solved);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let mut tried = 0;
        for scale in [1e-4, 1e-3, 1e-2] {
            for _ in 0..50 {
                let u: Vec<Control> =
                    s.u.iter()
                        .map(|c| p.bounds.clamp_control(Control::new(c.v + scale * rnd(), c.omega + scale * rnd())))
                        .collect();
                let mut x = Vec::new();
                rollout(p.x0, &u, p.dt, &mut x);
                if cost::violation(&p, &x).0 > 0.0 {
                    continue;
                }
                tried += 1;
                let j = objective(&p, &x, &u);
                assert!(j >= s.objective - 1e-9 * s.objective.abs(), "perturbation {scale}: {j} < {}", s.objective);
            }
        }
        assert!(tried > 20, "too few feasible perturbations: {tried}");
    }

    #[test]
    fn free_space_tracking_converges_to_the_reference() {
        let p = straight(State::new(0.5, 0.3, 0.4), 20, 0.1);
        let s = solve(&p, None);
        assert_eq!(s.status, SqpStatus::Solved);
        check_feasible(&p, &s);
        // It turns towards the line (the control weight on ω makes that gradual).
        assert!(s.x[20].theta < p.x0.theta - 0.1 && s.x[20].x > 0.6, "{:?}", s.x[20]);
        let (gl, gj, ..) = kkt(&p, &s);
        assert!(gl <= 1e-4 * gj.max(1.0));
    }

    #[test]
    fn moving_obstacle_is_avoided_where_it_will_be() {
        let mut p = straight(State::new(0.5, 0.0, 0.0), 20, 0.15);
        // Crossing the robot's way from above, 0.2 m/s downwards.
        p.obstacles.push(Obstacle { center: [1.3, 0.9], velocity: [0.0, -0.2], radius: 0.1 });
        p.potential = Potential::Cutoff { distance_m: 0.55 };
        let s = solve(&p, None);
        assert!(s.status.is_usable(), "{:?} {}", s.status, s.message);
        check_feasible(&p, &s);
        // Against the obstacle's present position it would have been free to go further.
        let present = cost::distance(&p, 0, 0, s.x[20].x, s.x[20].y).0;
        assert!(present > p.d_safe, "{present}");
    }

    #[test]
    fn infeasible_start_is_reported_not_hidden() {
        // 0.2 m from the obstacle's surface: no control reaches d ≥ 0.5 in one step.
        let mut p = straight(State::new(0.5, 0.0, 0.0), 10, 0.15);
        p.obstacles.push(Obstacle::fixed(0.8, 0.0, 0.1));
        p.potential = Potential::Cutoff { distance_m: 0.6 };
        let s = solve(&p, None);
        assert_eq!(s.status, SqpStatus::Infeasible, "{}", s.message);
        assert!(s.max_violation > 0.1 && s.message.contains("cannot be met"), "{}", s.message);
        // Soft: the same problem returns its least-violation answer, moving away.
        p.constraint = ConstraintMode::Soft;
        let s = solve(&p, None);
        assert!(s.status.is_usable(), "{:?}", s.status);
        assert!(s.max_violation > 0.1);
        assert!(s.x[10].x < 0.5, "backs away: {:?}", s.x[10]);
    }

    #[test]
    fn bad_input_fails_with_a_message() {
        let mut p = straight(State::new(f64::NAN, 0.0, 0.0), 5, 0.1);
        let s = solve(&p, None);
        assert_eq!(s.status, SqpStatus::Failed);
        assert!(s.message.contains("not finite"), "{}", s.message);
        assert!(s.u.iter().all(|u| *u == Control::ZERO));
        p = straight(State::default(), 5, 0.1);
        let s = solve(&p, Some(&[Control::ZERO; 3]));
        assert_eq!(s.status, SqpStatus::Failed);
        assert!(s.message.contains("guess"), "{}", s.message);
        p.obstacles.push(Obstacle { center: [1.0, f64::INFINITY], velocity: [0.0; 2], radius: 0.1 });
        assert_eq!(solve(&p, None).status, SqpStatus::Failed);
    }

    #[test]
    fn an_exhausted_time_budget_is_a_failure_not_a_guess() {
        let p = against_an_obstacle(Potential::Cutoff { distance_m: 0.6 });
        let mut sqp = Sqp::new(SqpSettings { time_limit: Duration::ZERO, ..tight() });
        let mut s = Solution::with_horizon(20);
        sqp.solve(&p, None, &mut s);
        assert_eq!(s.status, SqpStatus::Failed);
        assert_eq!(s.iterations, 0);
    }
}
