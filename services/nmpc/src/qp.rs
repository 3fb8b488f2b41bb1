//! The QP of one SQP iteration, in clarabel's form `min ½zᵀPz + qᵀz  s.t.  Az + s = b,
//! s ∈ K`, with a fixed sparsity pattern per [`Layout`] so that clarabel's solver object is
//! built once and only its numbers are updated afterwards (no allocation per iteration).
//!
//! Variables `z = [δx_1 … δx_N, δu_0 … δu_{N−1}, s_1 … s_N]` (deviations from the current
//! iterate; one slack per stage, shared by that stage's obstacle and position-bound rows).
//! Rows, in order: the linearised dynamics (zero cone, 3N), control bounds (4N), position
//! bounds (≤ 4N: only those finite and reachable within the horizon), obstacle distances
//! (N × M, M the obstacles that can come within reach), slacks ≥ 0 (N).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};

/// Dimensions and index maps of one QP shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Horizon N.
    pub n: usize,
    /// Obstacle slots per stage.
    pub m_obs: usize,
    /// Which position bounds exist: `[x ≤ x_max, x ≥ x_min, y ≤ y_max, y ≥ y_min]`.
    pub pos_rows: [bool; 4],
}

impl Layout {
    pub fn nb(&self) -> usize {
        self.pos_rows.iter().filter(|b| **b).count()
    }

    pub fn has_slack(&self) -> bool {
        self.m_obs > 0 || self.nb() > 0
    }

    /// Variable of state component `j` at stage `k` (1..=N).
    pub fn ix(&self, k: usize, j: usize) -> usize {
        (k - 1) * 3 + j
    }

    /// Variable of control component `j` at stage `k` (0..N).
    pub fn iu(&self, k: usize, j: usize) -> usize {
        3 * self.n + 2 * k + j
    }

    /// Slack of stage `k` (1..=N).
    pub fn is(&self, k: usize) -> usize {
        5 * self.n + k - 1
    }

    pub fn n_var(&self) -> usize {
        5 * self.n + if self.has_slack() { self.n } else { 0 }
    }

    pub fn n_eq(&self) -> usize {
        3 * self.n
    }

    pub fn row_ubound(&self, k: usize, j: usize) -> usize {
        self.n_eq() + 4 * k + j
    }

    pub fn row_pbound(&self, k: usize, slot: usize) -> usize {
        self.n_eq() + 4 * self.n + (k - 1) * self.nb() + slot
    }

    pub fn row_obs(&self, k: usize, j: usize) -> usize {
        self.n_eq() + 4 * self.n + self.n * self.nb() + (k - 1) * self.m_obs + j
    }

    pub fn row_slack(&self, k: usize) -> usize {
        self.n_eq() + 4 * self.n + self.n * (self.nb() + self.m_obs) + k - 1
    }

    pub fn n_rows(&self) -> usize {
        self.n_eq() + 4 * self.n + self.n * (self.nb() + self.m_obs) + if self.has_slack() { self.n } else { 0 }
    }
}

/// A sparse matrix assembled from triplets in a fixed order: the first assembly records the
/// pattern, later ones only write values (`vals[t]` for the t-th triplet) and scatter them.
#[derive(Debug, Clone, Default)]
pub struct Pattern {
    rows: Vec<usize>,
    cols: Vec<usize>,
    /// Triplet → index into the CSC value array.
    map: Vec<usize>,
    pub vals: Vec<f64>,
    cursor: usize,
    recording: bool,
    nnz: usize,
}

impl Pattern {
    fn begin(&mut self) {
        self.cursor = 0;
    }

    #[inline]
    pub fn push(&mut self, row: usize, col: usize, v: f64) {
        if self.recording {
            self.rows.push(row);
            self.cols.push(col);
            self.vals.push(v);
        } else {
            debug_assert!(self.rows[self.cursor] == row && self.cols[self.cursor] == col, "pattern changed");
            self.vals[self.cursor] = v;
        }
        self.cursor += 1;
    }

    /// Builds the CSC matrix (recording the triplet → value map).
    fn build_csc(&mut self, m: usize, n: usize) -> CscMatrix<f64> {
        let t = self.rows.len();
        let mut order: Vec<usize> = (0..t).collect();
        order.sort_by_key(|&i| (self.cols[i], self.rows[i]));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(t);
        let mut nzval = Vec::with_capacity(t);
        self.map = vec![0; t];
        let mut last: Option<(usize, usize)> = None;
        for &i in &order {
            let key = (self.cols[i], self.rows[i]);
            if last != Some(key) {
                rowval.push(key.1);
                nzval.push(0.0);
                colptr[key.0 + 1] += 1;
                last = Some(key);
            }
            let idx = nzval.len() - 1;
            self.map[i] = idx;
            nzval[idx] += self.vals[i];
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        self.nnz = nzval.len();
        self.recording = false;
        CscMatrix::new(m, n, colptr, rowval, nzval)
    }

    /// Scatters the current values into `nz` (the CSC value array).
    fn scatter(&self, nz: &mut Vec<f64>) {
        nz.clear();
        nz.resize(self.nnz, 0.0);
        for (t, &idx) in self.map.iter().enumerate() {
            nz[idx] += self.vals[t];
        }
    }
}

/// One QP shape with its clarabel solver and value buffers.
pub struct QpWorkspace {
    pub layout: Layout,
    pub p: Pattern,
    pub a: Pattern,
    pub q: Vec<f64>,
    pub b: Vec<f64>,
    p_nz: Vec<f64>,
    a_nz: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
    settings: DefaultSettings<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

/// What one QP solve returned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpOutcome {
    pub ok: bool,
    pub status: clarabel::solver::SolverStatus,
    pub iterations: u32,
}

impl std::fmt::Debug for QpWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QpWorkspace").field("layout", &self.layout).finish_non_exhaustive()
    }
}

impl QpWorkspace {
    pub fn new(layout: Layout, max_iter: u32, tol: f64, time_limit_s: f64) -> Result<Self, String> {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(max_iter)
            .time_limit(time_limit_s)
            .tol_gap_abs(tol)
            .tol_gap_rel(tol)
            .tol_feas(tol)
            .tol_ktratio(tol.max(1e-10) * 100.0)
            .max_threads(1)
            // Iterative refinement costs a third of the time per interior-point iteration; the
            // QPs here are well scaled, so it is only worth it for tight tolerances.
            .iterative_refinement_enable(tol < 1e-7)
            .build()
            .map_err(|e| format!("QP settings: {e}"))?;
        let n_ineq = layout.n_rows() - layout.n_eq();
        let cones = vec![SupportedConeT::ZeroConeT(layout.n_eq()), SupportedConeT::NonnegativeConeT(n_ineq)];
        Ok(Self {
            layout,
            p: Pattern { recording: true, ..Pattern::default() },
            a: Pattern { recording: true, ..Pattern::default() },
            q: vec![0.0; layout.n_var()],
            b: vec![0.0; layout.n_rows()],
            p_nz: Vec::new(),
            a_nz: Vec::new(),
            solver: None,
            settings,
            cones,
        })
    }

    /// Call before assembling P and A (through `self.p.push` / `self.a.push`).
    pub fn begin(&mut self) {
        self.p.begin();
        self.a.begin();
        self.q.iter_mut().for_each(|v| *v = 0.0);
        self.b.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Solves the assembled QP; on success `solution()` and `duals()` hold the result.
    pub fn solve(&mut self) -> Result<QpOutcome, String> {
        let l = self.layout;
        if self.solver.is_none() {
            let p = self.p.build_csc(l.n_var(), l.n_var());
            let a = self.a.build_csc(l.n_rows(), l.n_var());
            let solver = DefaultSolver::new(&p, &self.q, &a, &self.b, &self.cones, self.settings.clone())
                .map_err(|e| format!("QP setup: {e}"))?;
            self.solver = Some(solver);
        } else {
            self.p.scatter(&mut self.p_nz);
            self.a.scatter(&mut self.a_nz);
            let Some(s) = self.solver.as_mut() else { return Err("no QP solver".into()) };
            s.update_data(&self.p_nz, &self.q, &self.a_nz, &self.b).map_err(|e| format!("QP update: {e}"))?;
        }
        let Some(s) = self.solver.as_mut() else { return Err("no QP solver".into()) };
        s.solve();
        use clarabel::solver::SolverStatus as S;
        let status = s.solution.status;
        let ok = matches!(status, S::Solved | S::AlmostSolved) && s.solution.x.iter().all(|v| v.is_finite());
        Ok(QpOutcome { ok, status, iterations: s.solution.iterations })
    }

    /// The primal solution of the last solve.
    pub fn solution(&self) -> &[f64] {
        self.solver.as_ref().map_or(&[], |s| &s.solution.x)
    }

    /// The duals of the last solve (`Pz + q + Aᵀy = 0`).
    pub fn duals(&self) -> &[f64] {
        self.solver.as_ref().map_or(&[], |s| &s.solution.z)
    }

    /// `½ zᵀPz + qᵀz` for the assembled data (P upper triangular).
    pub fn model_value(&self, z: &[f64]) -> f64 {
        let mut v = 0.0;
        for t in 0..self.p.vals.len() {
            let (r, c, x) = (self.p.rows[t], self.p.cols[t], self.p.vals[t]);
            v += if r == c { 0.5 * x * z[r] * z[r] } else { x * z[r] * z[c] };
        }
        v + self.q.iter().zip(z).map(|(a, b)| a * b).sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_indices_are_a_partition() {
        let l = Layout { n: 4, m_obs: 2, pos_rows: [true, true, false, true] };
        let mut vars: Vec<usize> = Vec::new();
        for k in 1..=4 {
            vars.extend((0..3).map(|j| l.ix(k, j)));
            vars.push(l.is(k));
        }
        for k in 0..4 {
            vars.extend((0..2).map(|j| l.iu(k, j)));
        }
        vars.sort();
        assert_eq!(vars, (0..l.n_var()).collect::<Vec<_>>());
        let mut rows: Vec<usize> = (0..l.n_eq()).collect();
        for k in 0..4 {
            rows.extend((0..4).map(|j| l.row_ubound(k, j)));
        }
        for k in 1..=4 {
            rows.extend((0..l.nb()).map(|s| l.row_pbound(k, s)));
            rows.extend((0..2).map(|j| l.row_obs(k, j)));
            rows.push(l.row_slack(k));
        }
        rows.sort();
        assert_eq!(rows, (0..l.n_rows()).collect::<Vec<_>>());
    }

    #[test]
    fn small_qp_through_the_pattern() {
        // min ½(2 z0² + 2 z1²) − 2 z0 − 4 z1 s.t. z0 + z1 = 1 (zero cone), z1 ≤ 0.8: z = (0, 1)
        // projected → with the equality, z1 = 1 − z0; unconstrained optimum z0 = 0, z1 = 1 is
        // cut by z1 ≤ 0.8 → z = (0.2, 0.8).
        let mut p = Pattern { recording: true, ..Pattern::default() };
        p.push(0, 0, 2.0);
        p.push(1, 1, 2.0);
        let mut a = Pattern { recording: true, ..Pattern::default() };
        a.push(0, 0, 1.0);
        a.push(0, 1, 1.0);
        a.push(1, 1, 1.0);
        let pm = p.build_csc(2, 2);
        let am = a.build_csc(2, 2);
        let settings = DefaultSettingsBuilder::default().verbose(false).presolve_enable(false).build().unwrap();
        let cones = [SupportedConeT::ZeroConeT(1), SupportedConeT::NonnegativeConeT(1)];
        let mut s = DefaultSolver::new(&pm, &[-2.0, -4.0], &am, &[1.0, 0.8], &cones, settings).unwrap();
        s.solve();
        assert!((s.solution.x[0] - 0.2).abs() < 1e-6 && (s.solution.x[1] - 0.8).abs() < 1e-6, "{:?}", s.solution.x);
        // Update values through the pattern: the bound moves to 0.5.
        p.begin();
        p.push(0, 0, 2.0);
        p.push(1, 1, 2.0);
        let mut nz = Vec::new();
        p.scatter(&mut nz);
        a.begin();
        a.push(0, 0, 1.0);
        a.push(0, 1, 1.0);
        a.push(1, 1, 1.0);
        let mut anz = Vec::new();
        a.scatter(&mut anz);
        s.update_data(&nz, &vec![-2.0, -4.0], &anz, &vec![1.0, 0.5]).unwrap();
        s.solve();
        assert!((s.solution.x[1] - 0.5).abs() < 1e-6, "{:?}", s.solution.x);
    }
}
