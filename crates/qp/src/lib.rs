//! The one clarabel wrapper of the workspace: a sparse QP `min ½ xᵀPx + qᵀx  s.t.  A x ≤ b`
//! whose sparsity pattern is fixed when it is made. The first solve sets the solver up; later
//! solves overwrite its data in place (`update_P/q/A/b`), so the symbolic factorisation is
//! reused. The expert's position and yaw QPs and the sampler's minimum-deviation QP all solve
//! through it; each keeps its own solver settings. `screened` solves a diagonal-weighted
//! projection on the rows that can be active only, with the same exact answer.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};

pub use clarabel::solver::{DefaultSettings as Settings, SolverStatus as Status};

mod screened;
pub use screened::{Projection, ScreenedProjection, ScreeningStats};

/// Why a solve could not even start.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum QpError {
    #[error("QP data of the wrong size: {what} has {got} values, the pattern {expected}")]
    Size {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("QP set-up failed: {0}")]
    Setup(String),
}

/// `Ok` when `what` has the `expected` number of values, else the error naming it.
fn check_size(what: &'static str, got: usize, expected: usize) -> Result<(), QpError> {
    if got == expected {
        Ok(())
    } else {
        Err(QpError::Size {
            what,
            got,
            expected,
        })
    }
}

/// The outcome of one solve.
#[derive(Clone, Debug, PartialEq)]
pub enum Solution {
    /// Solved (or almost): the minimiser, every value finite.
    Solved { x: Vec<f64>, status: SolverStatus },
    /// Primal infeasible (or almost): no `x` satisfies `A x ≤ b`.
    Infeasible { status: SolverStatus },
    /// Any other stop (iteration limit, numerical trouble, a non-finite minimiser).
    Failed { status: SolverStatus },
}

impl Solution {
    /// The solver's own status, for messages.
    pub fn status(&self) -> SolverStatus {
        match self {
            Solution::Solved { status, .. }
            | Solution::Infeasible { status }
            | Solution::Failed { status } => *status,
        }
    }
}

/// A compressed-column pattern built from `(row, col)` entries given in any order; `perm[k]`
/// is the position in the CSC value array of entry `k`.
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

    /// `values` (in entry order) permuted into CSC order, written into `out`.
    fn permute_into(&self, values: &[f64], out: &mut Vec<f64>) -> Result<(), QpError> {
        if values.len() != self.perm.len() {
            return Err(QpError::Size {
                what: "a matrix",
                got: values.len(),
                expected: self.perm.len(),
            });
        }
        out.clear();
        out.resize(values.len(), 0.0);
        for (k, &v) in values.iter().enumerate() {
            out[self.perm[k]] = v;
        }
        Ok(())
    }

    fn matrix(&self, csc_values: &[f64]) -> CscMatrix<f64> {
        CscMatrix::new(
            self.rows,
            self.cols,
            self.colptr.clone(),
            self.rowval.clone(),
            csc_values.to_vec(),
        )
    }
}

/// One QP shape (dimensions and sparsity) with its reusable solver.
pub struct FixedPatternQp {
    n_variables: usize,
    n_rows: usize,
    p_pattern: Pattern,
    a_pattern: Pattern,
    settings: DefaultSettings<f64>,
    reuse_solver: bool,
    solver: Option<DefaultSolver<f64>>,
    setups: usize,
    iterations: usize,
    p_csc: Vec<f64>,
    a_csc: Vec<f64>,
}

impl FixedPatternQp {
    /// `p_entries` are the upper-triangular `(row, col)` nonzeros of P, `a_entries` those of
    /// A (`n_rows` rows of `A x ≤ b`), each in any order: later solves give their values in
    /// the same order. Without `reuse_solver` every solve sets a fresh solver up.
    pub fn new(
        n_variables: usize,
        n_rows: usize,
        p_entries: &[(usize, usize)],
        a_entries: &[(usize, usize)],
        settings: DefaultSettings<f64>,
        reuse_solver: bool,
    ) -> Self {
        Self {
            n_variables,
            n_rows,
            p_pattern: Pattern::new(n_variables, n_variables, p_entries),
            a_pattern: Pattern::new(n_rows, n_variables, a_entries),
            settings,
            reuse_solver,
            solver: None,
            setups: 0,
            iterations: 0,
            p_csc: Vec::new(),
            a_csc: Vec::new(),
        }
    }

    pub fn n_variables(&self) -> usize {
        self.n_variables
    }

    pub fn n_rows(&self) -> usize {
        self.n_rows
    }

    /// How many times a solver was set up (once per pattern while the reuse works).
    pub fn setups(&self) -> usize {
        self.setups
    }

    /// Interior-point iterations of the last solve.
    pub fn last_iterations(&self) -> usize {
        self.iterations
    }

    /// Solves with values in the order of the entries given to [`FixedPatternQp::new`].
    /// `p_values: None` keeps P as it was set up (an error before the first set-up). An
    /// update the solver refuses sets a fresh solver up instead.
    pub fn solve(
        &mut self,
        p_values: Option<&[f64]>,
        q: &[f64],
        a_values: &[f64],
        b: &[f64],
    ) -> Result<Solution, QpError> {
        check_size("q", q.len(), self.n_variables)?;
        check_size("b", b.len(), self.n_rows)?;
        if let Some(p) = p_values {
            self.p_pattern.permute_into(p, &mut self.p_csc)?;
        }
        self.a_pattern.permute_into(a_values, &mut self.a_csc)?;
        let updated = match (&mut self.solver, self.reuse_solver) {
            (Some(solver), true) => {
                (p_values.is_none() || solver.update_P(&self.p_csc).is_ok())
                    && solver.update_A(&self.a_csc).is_ok()
                    && solver.update_q(&q.to_vec()).is_ok()
                    && solver.update_b(&b.to_vec()).is_ok()
            }
            _ => false,
        };
        if !updated {
            if p_values.is_none() && self.p_csc.len() != self.p_pattern.perm.len() {
                return Err(QpError::Setup("no P values for the first set-up".into()));
            }
            let p = self.p_pattern.matrix(&self.p_csc);
            let a = self.a_pattern.matrix(&self.a_csc);
            let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(self.n_rows)];
            self.solver = None;
            let solver = DefaultSolver::new(&p, q, &a, b, &cones, self.settings.clone())
                .map_err(|e| QpError::Setup(format!("{e:?}")))?;
            self.solver = Some(solver);
            self.setups += 1;
        }
        let Some(solver) = self.solver.as_mut() else {
            return Err(QpError::Setup("no solver".into()));
        };
        solver.solve();
        self.iterations = solver.solution.iterations as usize;
        Ok(solution_of(solver))
    }
}

/// A finished solver's outcome as a [`Solution`].
fn solution_of(solver: &DefaultSolver<f64>) -> Solution {
    let status = solver.solution.status;
    match status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = solver.solution.x.clone();
            if x.iter().all(|v| v.is_finite()) {
                Solution::Solved { x, status }
            } else {
                Solution::Failed { status }
            }
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            Solution::Infeasible { status }
        }
        _ => Solution::Failed { status },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Default settings without the solver's printout (the crate's tests share it).
    pub(crate) fn quiet() -> DefaultSettings<f64> {
        DefaultSettings {
            verbose: false,
            ..DefaultSettings::default()
        }
    }

    /// `min ½‖x − c‖²  s.t.  x ≤ u` (P = I, q = −c): the answer is `min(c, u)` per axis.
    fn clamp_qp(n: usize, reuse: bool) -> FixedPatternQp {
        let p: Vec<(usize, usize)> = (0..n).map(|i| (i, i)).collect();
        // entries given in reverse order, to exercise the permutation
        let a: Vec<(usize, usize)> = (0..n).rev().map(|i| (i, i)).collect();
        FixedPatternQp::new(n, n, &p, &a, quiet(), reuse)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn box_constrained_projection_matches_the_closed_form(
            c in proptest::collection::vec(-5.0f64..5.0, 1..6),
            u in proptest::collection::vec(-5.0f64..5.0, 6),
            reuse in any::<bool>(),
        ) {
            let n = c.len();
            let mut qp = clamp_qp(n, reuse);
            let q: Vec<f64> = c.iter().map(|v| -v).collect();
            let b = &u[..n];
            for round in 0..2 {
                let p = (round == 0 || !reuse).then(|| vec![1.0; n]);
                let solution = qp.solve(p.as_deref(), &q, &vec![1.0; n], b).unwrap();
                let Solution::Solved { x, .. } = solution else {
                    panic!("a box is always feasible: {solution:?}");
                };
                for i in 0..n {
                    // Where the bound is active with a zero multiplier (c = u, degenerate), an
                    // interior-point method's error is the square root of its gap tolerance
                    // (≈ 1e-4 at clarabel's 1e-8), not the gap itself: tolerance per case.
                    let degenerate = (c[i] - b[i]).abs() < 1e-2;
                    let tolerance = if degenerate { 1e-3 } else { 1e-5 };
                    prop_assert!(
                        (x[i] - c[i].min(b[i])).abs() < tolerance,
                        "{x:?} {c:?} {b:?}"
                    );
                    prop_assert!(x[i] <= b[i] + 1e-6, "bound violated: {x:?} {b:?}");
                }
            }
            prop_assert_eq!(qp.setups(), if reuse { 1 } else { 2 });
        }
    }

    #[test]
    fn contradictory_rows_are_infeasible_and_sizes_are_checked() {
        // x ≤ −1 and −x ≤ −1 (x ≥ 1)
        let mut qp = FixedPatternQp::new(1, 2, &[(0, 0)], &[(0, 0), (1, 0)], quiet(), true);
        let solution = qp
            .solve(Some(&[1.0]), &[0.0], &[1.0, -1.0], &[-1.0, -1.0])
            .unwrap();
        assert!(
            matches!(solution, Solution::Infeasible { .. }),
            "{solution:?}"
        );
        assert!(matches!(
            qp.solve(None, &[0.0, 1.0], &[1.0, -1.0], &[-1.0, -1.0]),
            Err(QpError::Size { what: "q", .. })
        ));
        let mut fresh = FixedPatternQp::new(1, 1, &[(0, 0)], &[(0, 0)], quiet(), true);
        assert!(matches!(
            fresh.solve(None, &[0.0], &[1.0], &[1.0]),
            Err(QpError::Setup(_))
        ));
    }
}
