//! The expert's use of the workspace's one QP wrapper ([`cgd_qp::FixedPatternQp`]): its
//! solver settings, and the solve statistics it keeps (solves, failures, infeasible answers,
//! iterations, time inside clarabel).

use cgd_qp::{FixedPatternQp, Projection, ScreenedProjection, Settings, Solution};

use crate::SolveStats;

/// The outcome of one QP solve.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum QpOutcome {
    Solved(Vec<f64>),
    Infeasible,
    /// The solver stopped without a solution or a certificate (counted, never used).
    Failed,
}

/// A QP with dense rows: `min ½ xᵀPx + qᵀx  s.t.  A x ≤ b`, P's upper-triangular entries
/// and values, A row-major.
pub(crate) struct DenseRowsQp<'a> {
    pub p_entries: &'a [(usize, usize)],
    pub p_values: &'a [f64],
    pub q: &'a [f64],
    pub a: &'a [f64],
    pub b: &'a [f64],
}

/// One QP shape (dimensions and sparsity) with its reusable solver.
pub(crate) struct SparseQp {
    qp: FixedPatternQp,
    screened: ScreenedProjection,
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
            screened: ScreenedProjection::new(Self::settings()),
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
        Self::outcome(solution, stats)
    }

    /// Solves `qp` with the screening of `projection` (the same QP after a change of
    /// variables, `to_projection` mapping `qp`'s variables into it): clarabel solves `qp` on
    /// the working rows only. The answer is in the projection's variables.
    pub(crate) fn solve_screened(
        &mut self,
        projection: &Projection,
        qp: &DenseRowsQp,
        to_projection: impl Fn(&[f64]) -> Vec<f64>,
        stats: &mut SolveStats,
    ) -> QpOutcome {
        stats.qp_solves += 1;
        let clock = std::time::Instant::now();
        // Without Ruiz equilibration: on these small, well-scaled working sets it costs
        // iterations (200 scenarios of each distribution: 11.6 instead of 13.9 iterations per
        // QP in `id`, 12.3 instead of 19.1 in `ood-tight`; BENCHMARKS.md).
        let settings = Settings {
            equilibrate_enable: false,
            ..Self::settings()
        };
        let n = qp.q.len();
        let solution = self.screened.solve_with(projection, |working| {
            let mut a_entries = Vec::new();
            let mut a_values = Vec::new();
            let mut b = Vec::new();
            for (r, _) in working.iter().enumerate().filter(|(_, w)| **w) {
                for (c, &value) in qp.a[r * n..(r + 1) * n].iter().enumerate() {
                    if value != 0.0 {
                        a_entries.push((b.len(), c));
                        a_values.push(value);
                    }
                }
                b.push(qp.b[r]);
            }
            let mut cut = FixedPatternQp::new(
                n,
                b.len(),
                qp.p_entries,
                &a_entries,
                settings.clone(),
                false,
            );
            let solution = match cut.solve(Some(qp.p_values), qp.q, &a_values, &b)? {
                Solution::Solved { x, status } => Solution::Solved {
                    x: to_projection(&x),
                    status,
                },
                other => other,
            };
            Ok((solution, cut.last_iterations()))
        });
        stats.qp_time_ms += clock.elapsed().as_secs_f64() * 1e3;
        if solution.is_ok() {
            stats.qp_iterations += self.screened.stats().iterations;
        }
        Self::outcome(solution, stats)
    }

    fn outcome(solution: Result<Solution, cgd_qp::QpError>, stats: &mut SolveStats) -> QpOutcome {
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
