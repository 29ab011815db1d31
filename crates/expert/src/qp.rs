//! A small sparse QP `min ½ xᵀPx + qᵀx  s.t.  A x ≤ b` on clarabel with a fixed sparsity
//! pattern: the first solve builds the solver, later ones overwrite the data in place
//! (`update_P/q/A/b`), so the symbolic factorisation is reused.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};

use crate::SolveStats;

/// The outcome of one QP solve.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum QpOutcome {
    Solved(Vec<f64>),
    Infeasible,
    /// The solver stopped without a solution or a certificate (counted, never used).
    Failed,
}

/// A compressed-column pattern built from `(row, col)` entries given in any order; `perm[k]` is
/// the position in the CSC value array of entry `k`.
#[derive(Clone, Debug)]
struct Pattern {
    rows: usize,
    cols: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    perm: Vec<usize>,
}

impl Pattern {
    fn new(rows: usize, cols: usize, entries: &[(usize, usize)]) -> Self {
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_by_key(|&k| (entries[k].1, entries[k].0));
        let mut colptr = vec![0usize; cols + 1];
        for &(_, c) in entries {
            colptr[c + 1] += 1;
        }
        for c in 0..cols {
            colptr[c + 1] += colptr[c];
        }
        let mut rowval = vec![0usize; entries.len()];
        let mut perm = vec![0usize; entries.len()];
        for (position, &k) in order.iter().enumerate() {
            rowval[position] = entries[k].0;
            perm[k] = position;
        }
        Self {
            rows,
            cols,
            colptr,
            rowval,
            perm,
        }
    }

    fn values(&self, values: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; values.len()];
        for (k, &v) in values.iter().enumerate() {
            out[self.perm[k]] = v;
        }
        out
    }

    fn matrix(&self, values: &[f64]) -> CscMatrix<f64> {
        CscMatrix::new(
            self.rows,
            self.cols,
            self.colptr.clone(),
            self.rowval.clone(),
            self.values(values),
        )
    }
}

/// One QP shape (dimensions and sparsity) with its reusable solver.
pub(crate) struct SparseQp {
    n_variables: usize,
    n_rows: usize,
    p_pattern: Pattern,
    a_pattern: Pattern,
    solver: Option<DefaultSolver<f64>>,
    reuse_solver: bool,
}

impl SparseQp {
    /// `p_entries` must be upper-triangular `(row, col)` pairs; `a_entries` the rows of `A x ≤ b`.
    pub(crate) fn new(
        n_variables: usize,
        n_rows: usize,
        p_entries: &[(usize, usize)],
        a_entries: &[(usize, usize)],
        reuse_solver: bool,
    ) -> Self {
        Self {
            n_variables,
            n_rows,
            p_pattern: Pattern::new(n_variables, n_variables, p_entries),
            a_pattern: Pattern::new(n_rows, n_variables, a_entries),
            solver: None,
            reuse_solver,
        }
    }

    fn settings() -> DefaultSettings<f64> {
        DefaultSettings {
            verbose: false,
            presolve_enable: false,
            iterative_refinement_enable: false,
            input_sparse_dropzeros: false,
            max_iter: 100,
            // The margins on the limits and planes absorb far more than these tolerances.
            tol_gap_abs: 1e-7,
            tol_gap_rel: 1e-7,
            tol_feas: 1e-7,
            ..DefaultSettings::default()
        }
    }

    /// Solves with values given in the order of the entries passed to [`SparseQp::new`].
    pub(crate) fn solve(
        &mut self,
        p_values: &[f64],
        q: &[f64],
        a_values: &[f64],
        b: &[f64],
        stats: &mut SolveStats,
    ) -> QpOutcome {
        stats.qp_solves += 1;
        let clock = std::time::Instant::now();
        let outcome = self.solve_inner(p_values, q, a_values, b, stats);
        stats.qp_time_ms += clock.elapsed().as_secs_f64() * 1e3;
        outcome
    }

    fn solve_inner(
        &mut self,
        p_values: &[f64],
        q: &[f64],
        a_values: &[f64],
        b: &[f64],
        stats: &mut SolveStats,
    ) -> QpOutcome {
        if q.len() != self.n_variables || b.len() != self.n_rows {
            stats.solver_failures += 1;
            return QpOutcome::Failed;
        }
        let updated = match (&mut self.solver, self.reuse_solver) {
            (Some(solver), true) => {
                let p = self.p_pattern.values(p_values);
                let a = self.a_pattern.values(a_values);
                solver.update_P(&p).is_ok()
                    && solver.update_A(&a).is_ok()
                    && solver.update_q(&q.to_vec()).is_ok()
                    && solver.update_b(&b.to_vec()).is_ok()
            }
            _ => false,
        };
        if !updated {
            let p = self.p_pattern.matrix(p_values);
            let a = self.a_pattern.matrix(a_values);
            let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(self.n_rows)];
            match DefaultSolver::new(&p, q, &a, b, &cones, Self::settings()) {
                Ok(solver) => self.solver = Some(solver),
                Err(_) => {
                    self.solver = None;
                    stats.solver_failures += 1;
                    return QpOutcome::Failed;
                }
            }
        }
        let Some(solver) = self.solver.as_mut() else {
            stats.solver_failures += 1;
            return QpOutcome::Failed;
        };
        solver.solve();
        stats.qp_iterations += solver.solution.iterations as usize;
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = solver.solution.x.clone();
                if x.iter().all(|v| v.is_finite()) {
                    QpOutcome::Solved(x)
                } else {
                    stats.solver_failures += 1;
                    QpOutcome::Failed
                }
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                stats.infeasible_qps += 1;
                QpOutcome::Infeasible
            }
            _ => {
                stats.solver_failures += 1;
                QpOutcome::Failed
            }
        }
    }
}
