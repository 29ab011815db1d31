//! The expert's use of the workspace's one QP wrapper ([`cgd_qp::FixedPatternQp`]): its
//! solver settings, and the solve statistics it keeps (solves, failures, infeasible answers,
//! iterations, time inside clarabel).

use cgd_qp::{FixedPatternQp, Settings, Solution};

use crate::SolveStats;

/// The outcome of one QP solve.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum QpOutcome {
    Solved(Vec<f64>),
    Infeasible,
    /// The solver stopped without a solution or a certificate (counted, never used).
    Failed,
}

/// One QP shape (dimensions and sparsity) with its reusable solver.
pub(crate) struct SparseQp {
    qp: FixedPatternQp,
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
            qp: FixedPatternQp::new(
                n_variables,
                n_rows,
                p_entries,
                a_entries,
                Self::settings(),
                reuse_solver,
            ),
        }
    }

    fn settings() -> Settings<f64> {
        Settings {
            verbose: false,
            presolve_enable: false,
            iterative_refinement_enable: false,
            input_sparse_dropzeros: false,
            max_iter: 100,
            // The margins on the limits and planes absorb far more than these tolerances.
            tol_gap_abs: 1e-7,
            tol_gap_rel: 1e-7,
            tol_feas: 1e-7,
            ..Settings::default()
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
        let solution = self.qp.solve(Some(p_values), q, a_values, b);
        stats.qp_time_ms += clock.elapsed().as_secs_f64() * 1e3;
        if solution.is_ok() {
            stats.qp_iterations += self.qp.last_iterations();
        }
        match solution {
            Ok(Solution::Solved { x, .. }) => QpOutcome::Solved(x),
            Ok(Solution::Infeasible { .. }) => {
                stats.infeasible_qps += 1;
                QpOutcome::Infeasible
            }
            Ok(Solution::Failed { .. }) | Err(_) => {
                stats.solver_failures += 1;
                QpOutcome::Failed
            }
        }
    }
}
