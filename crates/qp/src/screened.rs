//! A weighted projection `min ½ Σ_j w_j (x_j − t_j)²  s.t.  A x ≤ b` solved on the rows that
//! matter: clarabel sees only a working set of rows (those the target violates or nearly
//! reaches) and the variables they touch; every other row is then checked exactly at the
//! answer, and the rows it breaks join the working set for another solve. The answer is the
//! full problem's minimiser, not an approximation of it: a minimiser of the relaxed problem
//! (fewer rows, so a larger feasible set) that satisfies every row is optimal for the full one,
//! and a relaxed problem with no solution means the full one has none. A variable that no
//! working row touches keeps its target value (its own optimum: Q is diagonal). After
//! `MAX_ROUNDS` solves without every row holding, or when a relaxed solve ends short of
//! `Solved` (reduced accuracy, a stop), the whole problem is solved at once.
//!
//! `solve_with` runs the same screening with the working-set solves done by the caller (the
//! expert's position QP is such a projection after a change of variables, and clarabel solves
//! it as the expert wrote it).
//!
//! Why: an interior-point iteration costs about the same per row whether or not the row can
//! ever be active, and of the sampler's ~170 rows (the expert's ~150) a handful are.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus};

use crate::{check_size, solution_of, QpError, Solution};

/// The projection's data, `A` column-wise (compressed sparse columns).
#[derive(Clone, Copy, Debug)]
pub struct Projection<'a> {
    /// Q's diagonal, one positive weight per variable.
    pub weights: &'a [f64],
    /// The point projected.
    pub target: &'a [f64],
    pub colptr: &'a [usize],
    pub rowval: &'a [usize],
    pub nzval: &'a [f64],
    pub b: &'a [f64],
}

impl Projection<'_> {
    fn n_variables(&self) -> usize {
        self.weights.len()
    }

    fn n_rows(&self) -> usize {
        self.b.len()
    }

    fn check(&self) -> Result<(), QpError> {
        let n = self.n_variables();
        check_size("target", self.target.len(), n)?;
        check_size("colptr", self.colptr.len(), n + 1)?;
        let nnz = self.colptr.last().copied().unwrap_or(0);
        check_size("rowval", self.rowval.len(), nnz)?;
        check_size("nzval", self.nzval.len(), nnz)?;
        if self.rowval.iter().any(|&r| r >= self.n_rows()) {
            return Err(QpError::Setup("a row index beyond b".into()));
        }
        if self.weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(QpError::Setup("a weight that is not positive".into()));
        }
        Ok(())
    }

    /// `b − A x`, row by row.
    fn slack_into(&self, x: &[f64], slack: &mut Vec<f64>) {
        slack.clear();
        slack.extend_from_slice(self.b);
        for (col, &value) in x.iter().enumerate() {
            for k in self.colptr[col]..self.colptr[col + 1] {
                slack[self.rowval[k]] -= self.nzval[k] * value;
            }
        }
    }
}

/// What the last solve did, for benchmarks and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ScreeningStats {
    /// Clarabel solves (relaxed ones, plus the whole problem where it came to that).
    pub solves: usize,
    /// Interior-point iterations over those solves.
    pub iterations: usize,
    /// Rows in the last working set.
    pub working_rows: usize,
    /// Whether the whole problem had to be solved at once.
    pub whole_problem: bool,
}

/// Sweeps of Hildreth's method that guess the first working set, at most (by default; see
/// [`ScreenedProjection::with_prediction_sweeps`]).
const PREDICTION_SWEEPS: usize = 30;

/// Relaxed solves before the whole problem is solved at once.
const MAX_ROUNDS: usize = 8;

/// The screened projection's settings and scratch space.
pub struct ScreenedProjection {
    settings: DefaultSettings<f64>,
    stats: ScreeningStats,
    slack: Vec<f64>,
    in_working_set: Vec<bool>,
    prediction_sweeps: usize,
    hildreth: HildrethScratch,
}

/// The buffers of [`ScreenedProjection::predict_active_rows`], kept between calls.
#[derive(Default)]
struct HildrethScratch {
    /// Each row's `a Q⁻¹ aᵀ`.
    row_scale: Vec<f64>,
    /// A's rows (compressed sparse rows): row `r` is `row_start[r]..row_start[r + 1]`.
    row_start: Vec<usize>,
    fill: Vec<usize>,
    row_col: Vec<usize>,
    row_val: Vec<f64>,
    x: Vec<f64>,
    multiplier: Vec<f64>,
    moving: Vec<usize>,
    moved: Vec<usize>,
}

/// What one Hildreth step reads: the rows (CSR), their bounds and scales, Q's diagonal.
struct HildrethRows<'a> {
    b: &'a [f64],
    weights: &'a [f64],
    row_scale: &'a [f64],
    row_start: &'a [usize],
    row_col: &'a [usize],
    row_val: &'a [f64],
}

impl HildrethRows<'_> {
    /// Row `r`'s own projection: its multiplier's step (kept ≥ 0 in total), applied to `x`;
    /// `largest_step` keeps the largest move in Q's norm.
    #[inline(always)]
    fn step(&self, r: usize, x: &mut [f64], multiplier: &mut [f64], largest_step: &mut f64) -> f64 {
        let scale = self.row_scale[r];
        if scale <= 0.0 {
            return 0.0;
        }
        let entries = self.row_start[r]..self.row_start[r + 1];
        let ax: f64 = entries
            .clone()
            .map(|k| self.row_val[k] * x[self.row_col[k]])
            .sum();
        let step = ((ax - self.b[r]) / scale).max(-multiplier[r]);
        if step != 0.0 {
            *largest_step = largest_step.max(step.abs() * scale.sqrt());
            multiplier[r] += step;
            for k in entries {
                let j = self.row_col[k];
                x[j] -= step * self.row_val[k] / self.weights[j];
            }
        }
        step
    }
}

impl ScreenedProjection {
    pub fn new(settings: DefaultSettings<f64>) -> Self {
        Self {
            settings,
            stats: ScreeningStats::default(),
            slack: Vec::new(),
            in_working_set: Vec::new(),
            prediction_sweeps: PREDICTION_SWEEPS,
            hildreth: HildrethScratch::default(),
        }
    }

    /// At most `sweeps` Hildreth sweeps guess the first working set (30 by default). The
    /// answer does not depend on it (every row is checked at the end); fewer sweeps cost less
    /// but may guess fewer of the binding rows, and each row missed costs another solve.
    pub fn with_prediction_sweeps(mut self, sweeps: usize) -> Self {
        self.prediction_sweeps = sweeps;
        self
    }

    /// The last solve's counts.
    pub fn stats(&self) -> ScreeningStats {
        self.stats
    }

    /// The minimiser of `problem` (see the module documentation).
    pub fn solve(&mut self, problem: &Projection) -> Result<Solution, QpError> {
        let settings = self.settings.clone();
        self.solve_with(problem, |working| {
            project_on_working_set(problem, working, &settings)
        })
    }

    /// The same screening, with each working-set solve done by `solve_rows`: given which rows
    /// are in the working set, the minimiser (in `problem`'s variables) of the problem cut
    /// down to them, and the solver's iterations. For a caller whose QP is `problem` after a
    /// change of variables (the expert's whitened position QP), so that clarabel can see the
    /// QP as the caller wrote it.
    pub fn solve_with(
        &mut self,
        problem: &Projection,
        mut solve_rows: impl FnMut(&[bool]) -> Result<(Solution, usize), QpError>,
    ) -> Result<Solution, QpError> {
        problem.check()?;
        self.stats = ScreeningStats::default();
        let n_rows = problem.n_rows();
        problem.slack_into(problem.target, &mut self.slack);
        self.in_working_set.clear();
        self.in_working_set.resize(n_rows, false);
        if self.slack.iter().all(|s| *s >= 0.0) {
            // every row holds at the target: it is the minimiser (objective zero)
            return Ok(Solution::Solved {
                x: problem.target.to_vec(),
                status: SolverStatus::Solved,
            });
        }
        self.predict_active_rows(problem);
        let mut solve = |working: &[bool], stats: &mut ScreeningStats| {
            let (solution, iterations) = solve_rows(working)?;
            stats.solves += 1;
            stats.iterations += iterations;
            stats.working_rows = working.iter().filter(|w| **w).count();
            Ok::<Solution, QpError>(solution)
        };
        for _ in 0..MAX_ROUNDS {
            let solution = solve(&self.in_working_set, &mut self.stats)?;
            let (x, status) = match solution {
                Solution::Solved {
                    x,
                    status: SolverStatus::Solved,
                } => (x, SolverStatus::Solved),
                // a relaxed problem without a solution: the full one has none either
                Solution::Infeasible { .. } => return Ok(solution),
                // solved only to reduced accuracy, or stopped: the whole problem decides
                _ => break,
            };
            problem.slack_into(&x, &mut self.slack);
            let mut complete = true;
            for (i, slack) in self.slack.iter().enumerate() {
                if !self.in_working_set[i] && *slack < 0.0 {
                    self.in_working_set[i] = true;
                    complete = false;
                }
            }
            if complete {
                return Ok(Solution::Solved { x, status });
            }
        }
        self.in_working_set.iter_mut().for_each(|w| *w = true);
        self.stats.whole_problem = true;
        solve(&self.in_working_set, &mut self.stats)
    }

    /// Guesses the active rows with a few sweeps of Hildreth's method (coordinate ascent on
    /// the dual of the projection, each step a row's own closed-form projection): the rows
    /// with a positive multiplier, and those still violated, form the first working set.
    fn predict_active_rows(&mut self, problem: &Projection) {
        let n_rows = problem.n_rows();
        let HildrethScratch {
            row_scale,
            row_start,
            fill,
            row_col,
            row_val,
            x,
            multiplier,
            moving,
            moved,
        } = &mut self.hildreth;
        // Each row's `a Q⁻¹ aᵀ = Σ_j a_j² / w_j`: how far one unit of its multiplier moves it.
        row_scale.clear();
        row_scale.resize(n_rows, 0.0);
        for col in 0..problem.n_variables() {
            for k in problem.colptr[col]..problem.colptr[col + 1] {
                row_scale[problem.rowval[k]] += problem.nzval[k].powi(2) / problem.weights[col];
            }
        }
        // rows of A (CSR) from its columns
        row_start.clear();
        row_start.resize(n_rows + 1, 0);
        for &r in problem.rowval {
            row_start[r + 1] += 1;
        }
        for r in 0..n_rows {
            row_start[r + 1] += row_start[r];
        }
        fill.clear();
        fill.extend_from_slice(row_start);
        let nnz = problem.rowval.len();
        row_col.clear();
        row_col.resize(nnz, 0);
        row_val.clear();
        row_val.resize(nnz, 0.0);
        for col in 0..problem.n_variables() {
            for k in problem.colptr[col]..problem.colptr[col + 1] {
                let r = problem.rowval[k];
                row_col[fill[r]] = col;
                row_val[fill[r]] = problem.nzval[k];
                fill[r] += 1;
            }
        }
        x.clear();
        x.extend_from_slice(problem.target);
        multiplier.clear();
        multiplier.resize(n_rows, 0.0);
        moving.clear();
        // Every `FULL_SWEEP_EVERY`-th sweep visits every row; the sweeps between visit only the
        // rows that moved in the last full one (the others were inactive and satisfied).
        const FULL_SWEEP_EVERY: usize = 4;
        let rows = HildrethRows {
            b: problem.b,
            weights: problem.weights,
            row_scale,
            row_start,
            row_col,
            row_val,
        };
        for sweep in 0..self.prediction_sweeps {
            let mut largest_step = 0.0f64;
            if sweep % FULL_SWEEP_EVERY == 0 {
                moved.clear();
                for r in 0..n_rows {
                    let step = rows.step(r, x, multiplier, &mut largest_step);
                    if step != 0.0 || multiplier[r] > 0.0 {
                        moved.push(r);
                    }
                }
                // converged: a whole sweep moved x by under a nanometre in Q's norm
                if largest_step < 1e-9 {
                    break;
                }
                std::mem::swap(moving, moved);
            } else {
                for &r in moving.iter() {
                    rows.step(r, x, multiplier, &mut largest_step);
                }
            }
        }
        problem.slack_into(x, &mut self.slack);
        for ((working, m), s) in self
            .in_working_set
            .iter_mut()
            .zip(multiplier.iter())
            .zip(&self.slack)
        {
            *working = *m > 0.0 || *s < 0.0;
        }
    }
}

/// One clarabel solve over the working rows and the variables they touch, and its iterations.
fn project_on_working_set(
    problem: &Projection,
    in_working_set: &[bool],
    settings: &DefaultSettings<f64>,
) -> Result<(Solution, usize), QpError> {
    let n_rows = problem.n_rows();
    let mut row_index = vec![usize::MAX; n_rows];
    let mut working_rows = 0;
    for (i, &w) in in_working_set.iter().enumerate() {
        if w {
            row_index[i] = working_rows;
            working_rows += 1;
        }
    }
    let mut variables = Vec::new();
    let mut colptr = vec![0usize];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for col in 0..problem.n_variables() {
        let start = rowval.len();
        for k in problem.colptr[col]..problem.colptr[col + 1] {
            let r = row_index[problem.rowval[k]];
            if r != usize::MAX {
                rowval.push(r);
                nzval.push(problem.nzval[k]);
            }
        }
        if rowval.len() > start {
            variables.push(col);
            colptr.push(rowval.len());
        }
    }
    // clarabel wants each column's rows in increasing order: the map keeps the order
    let n = variables.len();
    let b: Vec<f64> = (0..n_rows)
        .filter(|&i| in_working_set[i])
        .map(|i| problem.b[i])
        .collect();
    let weights: Vec<f64> = variables.iter().map(|&j| problem.weights[j]).collect();
    let q: Vec<f64> = variables
        .iter()
        .map(|&j| -problem.weights[j] * problem.target[j])
        .collect();
    let p = CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), weights);
    let a = CscMatrix::new(working_rows, n, colptr, rowval, nzval);
    let cones = [NonnegativeConeT(working_rows)];
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings.clone())
        .map_err(|e| QpError::Setup(format!("{e:?}")))?;
    solver.solve();
    let iterations = solver.solution.iterations as usize;
    let solution = match solution_of(&solver) {
        Solution::Solved { x: reduced, status } => {
            let mut x = problem.target.to_vec();
            for (value, &j) in reduced.iter().zip(&variables) {
                x[j] = *value;
            }
            Solution::Solved { x, status }
        }
        other => other,
    };
    Ok((solution, iterations))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::quiet;
    use crate::FixedPatternQp;
    use proptest::prelude::*;

    /// A dense `rows × n` matrix in compressed columns, zeros left out.
    fn csc(a: &[Vec<f64>], n: usize) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let mut colptr = vec![0];
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        for col in 0..n {
            for (r, row) in a.iter().enumerate() {
                if row[col] != 0.0 {
                    rowval.push(r);
                    nzval.push(row[col]);
                }
            }
            colptr.push(rowval.len());
        }
        (colptr, rowval, nzval)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]
        /// The screened answer equals the whole problem's (clarabel on every row), and both
        /// call the same problems infeasible.
        #[test]
        fn screening_finds_the_whole_problems_minimiser(
            n in 2usize..7,
            rows in 1usize..30,
            seed_values in proptest::collection::vec(-1.0f64..1.0, 400),
            weights in proptest::collection::vec(0.1f64..10.0, 7),
        ) {
            let mut values = seed_values.iter().copied().cycle();
            // sparse rows (about half the entries zero), offsets so that some rows bind
            let a: Vec<Vec<f64>> = (0..rows)
                .map(|_| {
                    (0..n)
                        .map(|_| {
                            let v = values.next().unwrap_or(0.0);
                            if v.abs() < 0.5 { 0.0 } else { v * 2.0 }
                        })
                        .collect()
                })
                .collect();
            let b: Vec<f64> = (0..rows).map(|_| values.next().unwrap_or(0.0) * 0.8).collect();
            let target: Vec<f64> = (0..n).map(|_| values.next().unwrap_or(0.0) * 3.0).collect();
            let weights = &weights[..n];
            let (colptr, rowval, nzval) = csc(&a, n);
            let problem = Projection {
                weights, target: &target, colptr: &colptr, rowval: &rowval, nzval: &nzval, b: &b,
            };
            let screened = ScreenedProjection::new(quiet()).solve(&problem).unwrap();
            let p_entries: Vec<(usize, usize)> = (0..n).map(|i| (i, i)).collect();
            let a_entries: Vec<(usize, usize)> = (0..n)
                .flat_map(|c| (colptr[c]..colptr[c + 1]).map(move |k| (k, c)))
                .map(|(k, c)| (rowval[k], c))
                .collect();
            let mut whole = FixedPatternQp::new(n, rows, &p_entries, &a_entries, quiet(), false);
            let q: Vec<f64> = (0..n).map(|j| -weights[j] * target[j]).collect();
            let reference = whole.solve(Some(weights), &q, &nzval, &b).unwrap();
            match (&screened, &reference) {
                (Solution::Solved { x, .. }, Solution::Solved { x: y, .. }) => {
                    for r in 0..rows {
                        let ax: f64 = (0..n).map(|j| a[r][j] * x[j]).sum();
                        prop_assert!(ax <= b[r] + 1e-7, "row {r}: {ax} > {}", b[r]);
                    }
                    let cost = |x: &[f64]| -> f64 {
                        (0..n).map(|j| weights[j] * (x[j] - target[j]).powi(2)).sum()
                    };
                    prop_assert!(
                        (cost(x) - cost(y)).abs() <= 1e-5 * (1.0 + cost(y)),
                        "screened {} whole {}", cost(x), cost(y)
                    );
                }
                (Solution::Infeasible { .. }, Solution::Infeasible { .. }) => {}
                // a degenerate draw can stop either solver; both must then say so
                (Solution::Failed { .. }, _) | (_, Solution::Failed { .. }) => {}
                (s, r) => prop_assert!(false, "screened {s:?} whole {r:?}"),
            }
        }
    }

    #[test]
    fn a_feasible_target_is_its_own_projection_without_a_solve() {
        let (colptr, rowval, nzval) = csc(&[vec![1.0, 0.0], vec![0.0, 1.0]], 2);
        let mut screened = ScreenedProjection::new(quiet());
        let solution = screened
            .solve(&Projection {
                weights: &[1.0, 2.0],
                target: &[0.5, -3.0],
                colptr: &colptr,
                rowval: &rowval,
                nzval: &nzval,
                b: &[1.0, 1.0],
            })
            .unwrap();
        assert_eq!(
            solution,
            Solution::Solved {
                x: vec![0.5, -3.0],
                status: SolverStatus::Solved
            }
        );
        assert_eq!(screened.stats().solves, 0);
    }

    #[test]
    fn untouched_variables_keep_their_target_and_bad_sizes_are_refused() {
        // x0 ≤ 1 only; x1 is in no row
        let (colptr, rowval, nzval) = csc(&[vec![1.0, 0.0]], 2);
        let mut screened = ScreenedProjection::new(quiet());
        let problem = Projection {
            weights: &[1.0, 1.0],
            target: &[3.0, 7.0],
            colptr: &colptr,
            rowval: &rowval,
            nzval: &nzval,
            b: &[1.0],
        };
        let Solution::Solved { x, .. } = screened.solve(&problem).unwrap() else {
            panic!("feasible");
        };
        assert!((x[0] - 1.0).abs() < 1e-6 && x[1] == 7.0, "{x:?}");
        assert!(matches!(
            screened.solve(&Projection {
                target: &[1.0],
                ..problem
            }),
            Err(QpError::Size { what: "target", .. })
        ));
        assert!(matches!(
            screened.solve(&Projection {
                weights: &[1.0, 0.0],
                ..problem
            }),
            Err(QpError::Setup(_))
        ));
    }
}
