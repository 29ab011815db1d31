//! The position QP for a fixed `t_f` and fixed separating planes (variables q3..q7, 15
//! numbers; q0..q2 pinned from the start state, q8 = q9 = q7), and the sequential convex
//! programme that refreshes the planes from the last solution until they stop changing.
//!
//! Objective: `α_j Σ_s h ‖J_s‖² + α_gp ‖q7 − g‖² + ε ‖q‖²` (the jerk control points `J_s` are
//! linear in q and the jerk is constant per segment). Constraints: every velocity,
//! acceleration and jerk control point within the (slightly tightened) per-axis limits, and
//! the 4 Bézier control points of every segment (linear in q; their hull encloses the segment
//! and is tighter than that of the 4 B-spline control points) beyond that segment's separating
//! plane, one plane per obstacle per segment. Solved on the rows that can bind (`whitened`:
//! screening on the QP written as a projection, clarabel on the QP as written over those rows,
//! every other row checked at the answer); clarabel on every row where the Hessian has no
//! Cholesky factor.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use cgd_scenario::Scenario;
use cgd_trajectory::{ConstraintShape, DynamicConstraints, InitialState, FREE_POSITION_POINTS};
use nalgebra::Vector3;

use crate::qp::{DenseRowsQp, QpOutcome, SparseQp};
use crate::view::ViewRows;
use crate::whitened::{compressed_columns, Whitening};
use crate::{ExpertConfig, SolveStats};
use cgd_qp::Projection;
use cgd_safety::hull::{
    bezier_matrix, free_coefficients, full_control_points, pinned_part, segment_hull_pinned,
    segment_hulls,
};
use cgd_safety::planes::{best_pattern, directions, AxisBox, ObstacleSweep, SEGMENTS};

/// Number of QP variables (q3..q7, point-major).
pub const POSITION_VARIABLES: usize = 3 * FREE_POSITION_POINTS;

/// The jerk integral `∫‖jerk‖² dt` as `½ xᵀ P x + qᵀ x + c` over the 15 free numbers, for
/// one start state and `t_f` (P dense, row-major 15 × 15).
pub fn jerk_integral_quadratic(
    start: &InitialState,
    shape: &ConstraintShape,
    t_final_s: f64,
) -> (Vec<f64>, [f64; POSITION_VARIABLES], f64) {
    let constraints: DynamicConstraints<3> = shape.at(t_final_s);
    let pinned = start.pinned_position(t_final_s);
    let h = t_final_s / SEGMENTS as f64;
    let n = POSITION_VARIABLES;
    let mut p = vec![0.0; n * n];
    let mut q = [0.0; POSITION_VARIABLES];
    let mut c = 0.0;
    for (r, kind) in constraints.rows().iter().enumerate() {
        if kind.order != 3 {
            continue;
        }
        let row = constraints.operator_row(r);
        let f = free_coefficients(row);
        let k0 = pinned_part(row, &pinned);
        for axis in 0..3 {
            for k in 0..FREE_POSITION_POINTS {
                for l in 0..FREE_POSITION_POINTS {
                    p[(3 * k + axis) * n + 3 * l + axis] += 2.0 * h * f[k] * f[l];
                }
                q[3 * k + axis] += 2.0 * h * f[k] * k0[axis];
            }
            c += h * k0[axis] * k0[axis];
        }
    }
    (p, q, c)
}

/// One solved position QP.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionSolution {
    pub t_final_s: f64,
    /// q3..q7
    pub free: [Vector3<f64>; FREE_POSITION_POINTS],
    /// Plane normal index of each segment (into [`directions`]), per obstacle.
    pub pattern: Vec<[usize; SEGMENTS]>,
    /// α_j ∫‖jerk‖²
    pub jerk_cost: f64,
    /// α_gp ‖q7 − g‖²
    pub goal_cost: f64,
    /// jerk + goal + α_T t_f
    pub cost: f64,
}

/// Outcome of one position QP (or one SCP run).
#[allow(clippy::large_enum_variant)] // returned by value once per solve; boxing buys nothing
#[derive(Clone, Debug, PartialEq)]
pub enum PositionOutcome {
    Solved(PositionSolution),
    Infeasible,
    Failed,
}

#[derive(Clone, Debug)]
struct OperatorRow {
    /// Shape row index.
    shape_row: usize,
    order: usize,
    /// Which free points the row touches (structurally).
    mask: [bool; FREE_POSITION_POINTS],
    /// True when it touches no free point: a constant to check.
    constant: bool,
}

/// The position QP of one scenario, with its reusable clarabel solver.
pub struct PositionProblem {
    start: InitialState,
    goal: Vector3<f64>,
    /// Limits tightened by the margin.
    shape: ConstraintShape,
    /// True limits by order (index 1..=3).
    true_limits: [f64; 4],
    rows: Vec<OperatorRow>,
    /// (segment, Bézier point, free-point mask) of the plane rows.
    plane_rows: Vec<(usize, usize, [bool; FREE_POSITION_POINTS])>,
    /// (segment, Bézier point) pairs fixed by the start state, to check.
    pinned_plane_checks: Vec<(usize, usize)>,
    hull_pinned: [[bool; 4]; SEGMENTS],
    /// One sweep per obstacle; the first is the observed one (the homotopy classes' reference).
    sweeps: Vec<ObstacleSweep>,
    qp: SparseQp,
    a_entries: Vec<(usize, usize)>,
    p_entries: Vec<(usize, usize)>,
    /// Solve on the rows that can bind (screening, see `whitened`); `false` hands clarabel
    /// every row (the tests' reference).
    pub(crate) screen_rows: bool,
    n_rows: usize,
    jerk_weight: f64,
    goal_weight: f64,
    time_weight: f64,
    regularization: f64,
    plane_margin_m: f64,
    /// The view search's elevation rows (`None` outside it).
    view_rows: Option<ViewRows>,
    max_scp_iterations: usize,
    scp_tolerance: f64,
}

impl PositionProblem {
    pub fn new(scenario: &Scenario, config: &ExpertConfig) -> Self {
        let limits = scenario.limits;
        let tight = 1.0 - config.limit_margin;
        let shape = limits.scaled(tight).position_shape();
        let unit: DynamicConstraints<3> = shape.at(1.0);
        let rows: Vec<OperatorRow> = unit
            .rows()
            .iter()
            .enumerate()
            .map(|(r, kind)| {
                let f = free_coefficients(unit.operator_row(r));
                let mask = f.map(|c| c.abs() > 1e-12);
                OperatorRow {
                    shape_row: r,
                    order: kind.order,
                    mask,
                    constant: !mask.iter().any(|&m| m),
                }
            })
            .collect();
        let mut plane_rows = Vec::new();
        let mut pinned_plane_checks = Vec::new();
        let bezier = bezier_matrix();
        for (s, segment) in bezier.iter().enumerate() {
            for (i, weights) in segment.iter().enumerate() {
                let mask = free_coefficients(weights).map(|c| c.abs() > 1e-12);
                if mask.iter().any(|&m| m) {
                    plane_rows.push((s, i, mask));
                } else {
                    pinned_plane_checks.push((s, i));
                }
            }
        }
        let n_dynamic = rows.iter().filter(|r| !r.constant).count() * 6;
        let observed = scenario.observed_obstacle_index();
        let sweeps: Vec<ObstacleSweep> = std::iter::once(observed)
            .chain((0..scenario.obstacles.len()).filter(|&i| i != observed))
            .map(|i| ObstacleSweep::new(&scenario.obstacles[i], config.sweep_samples_per_segment))
            .collect();
        let n_rows = n_dynamic + plane_rows.len() * sweeps.len();
        let n = POSITION_VARIABLES;
        let mut p_entries = Vec::new();
        for axis in 0..3 {
            for l in 0..FREE_POSITION_POINTS {
                for k in 0..=l {
                    p_entries.push((3 * k + axis, 3 * l + axis));
                }
            }
        }
        let mut problem = Self {
            start: scenario.start,
            goal: scenario.goal,
            shape,
            true_limits: [0.0, limits.velocity, limits.acceleration, limits.jerk],
            rows,
            plane_rows,
            pinned_plane_checks,
            hull_pinned: segment_hull_pinned(),
            sweeps,
            qp: SparseQp::new(n, n_rows, &p_entries, &[], config.reuse_solver),
            a_entries: Vec::new(),
            p_entries: p_entries.clone(),
            screen_rows: true,
            n_rows,
            jerk_weight: config.cost.jerk_weight,
            goal_weight: config.cost.goal_weight,
            time_weight: config.cost.time_weight,
            regularization: config.regularization,
            plane_margin_m: config.plane_margin_m,
            view_rows: None,
            max_scp_iterations: config.max_scp_iterations,
            scp_tolerance: config.scp_relative_tolerance,
        };
        let a_entries = problem.a_entries();
        problem.qp = SparseQp::new(n, n_rows, &p_entries, &a_entries, config.reuse_solver);
        problem.a_entries = a_entries;
        problem
    }

    /// Adds `rows` to every later solve (`None`: none).
    pub fn set_view_rows(&mut self, rows: Option<ViewRows>) {
        self.view_rows = rows;
    }

    /// The obstacles' sweeps, the observed obstacle first.
    pub fn sweeps(&self) -> &[ObstacleSweep] {
        &self.sweeps
    }
    pub fn start(&self) -> &InitialState {
        &self.start
    }
    pub fn shape(&self) -> &ConstraintShape {
        &self.shape
    }

    /// The (row, column) entries of A, in the order [`PositionProblem::assemble`] fills them.
    fn a_entries(&self) -> Vec<(usize, usize)> {
        let mut entries = Vec::new();
        let mut row = 0;
        for op in self.rows.iter().filter(|r| !r.constant) {
            for axis in 0..3 {
                for sign in 0..2 {
                    for k in 0..FREE_POSITION_POINTS {
                        if op.mask[k] {
                            entries.push((row + sign, 3 * k + axis));
                        }
                    }
                }
                row += 2;
            }
        }
        for _ in &self.sweeps {
            for (_, _, mask) in &self.plane_rows {
                for k in 0..FREE_POSITION_POINTS {
                    if mask[k] {
                        for axis in 0..3 {
                            entries.push((row, 3 * k + axis));
                        }
                    }
                }
                row += 1;
            }
        }
        entries
    }

    /// Solves the QP at `t_final_s` with the plane normals `pattern` (one per obstacle, in
    /// the order of [`PositionProblem::sweeps`], each with its swept `boxes`).
    pub fn solve(
        &mut self,
        t_final_s: f64,
        pattern: &[[usize; SEGMENTS]],
        boxes: &[[AxisBox; SEGMENTS]],
        stats: &mut SolveStats,
    ) -> PositionOutcome {
        let pinned = self.start.pinned_position(t_final_s);
        let constraints: DynamicConstraints<3> = self.shape.at(t_final_s);
        let normals = directions();
        let bezier = bezier_matrix();
        // Hull points fixed by the start state must be on the free side of their plane.
        let margin = self.plane_margin_m;
        for (pattern, boxes) in pattern.iter().zip(boxes) {
            for &(s, i) in &self.pinned_plane_checks {
                let n = normals[pattern[s]];
                let point = pinned_part(&bezier[s][i], &pinned);
                if n.dot(&point) < boxes[s].support(&n) + margin {
                    stats.infeasible_qps += 1;
                    return PositionOutcome::Infeasible;
                }
            }
        }
        // The rows of `A x ≤ b`, dense (15 numbers each, q3..q7 point-major).
        let n = POSITION_VARIABLES;
        let mut a = Vec::with_capacity(n * self.n_rows);
        let mut b = Vec::with_capacity(self.n_rows);
        for op in &self.rows {
            let row = constraints.operator_row(op.shape_row);
            let constant = pinned_part(row, &pinned);
            let limit = constraints.row_limit(op.shape_row);
            if op.constant {
                let true_limit = self.true_limits[op.order.min(3)] * (1.0 + 1e-9);
                if constant.iter().any(|v| v.abs() > true_limit) {
                    stats.infeasible_qps += 1;
                    return PositionOutcome::Infeasible;
                }
                continue;
            }
            let f = free_coefficients(row);
            for axis in 0..3 {
                for sign in [1.0, -1.0] {
                    let start = a.len();
                    a.resize(start + n, 0.0);
                    for k in 0..FREE_POSITION_POINTS {
                        if op.mask[k] {
                            a[start + 3 * k + axis] = sign * f[k];
                        }
                    }
                    b.push(limit - sign * constant[axis]);
                }
            }
        }
        for (pattern, boxes) in pattern.iter().zip(boxes) {
            for (s, i, mask) in &self.plane_rows {
                let normal = normals[pattern[*s]];
                let weights = &bezier[*s][*i];
                let f = free_coefficients(weights);
                let start = a.len();
                a.resize(start + n, 0.0);
                for k in 0..FREE_POSITION_POINTS {
                    if mask[k] {
                        for axis in 0..3 {
                            a[start + 3 * k + axis] = -normal[axis] * f[k];
                        }
                    }
                }
                let constant = pinned_part(weights, &pinned);
                b.push(-(boxes[*s].support(&normal) + margin) + normal.dot(&constant));
            }
        }
        if let Some(view) = &self.view_rows {
            view.append(t_final_s, &pinned, &mut a, &mut b);
        }
        // Objective.
        let h = t_final_s / SEGMENTS as f64;
        let mut hessian = [[0.0; FREE_POSITION_POINTS]; FREE_POSITION_POINTS];
        let mut q = [0.0; POSITION_VARIABLES];
        let jw = self.jerk_weight;
        let mut jerk_rows = Vec::with_capacity(SEGMENTS);
        for op in self.rows.iter().filter(|r| r.order == 3) {
            let row = constraints.operator_row(op.shape_row);
            let f = free_coefficients(row);
            let c = pinned_part(row, &pinned);
            for k in 0..FREE_POSITION_POINTS {
                for l in 0..FREE_POSITION_POINTS {
                    hessian[k][l] += 2.0 * jw * h * f[k] * f[l];
                }
                for axis in 0..3 {
                    q[3 * k + axis] += 2.0 * jw * h * f[k] * c[axis];
                }
            }
            jerk_rows.push((f, c));
        }
        let last = FREE_POSITION_POINTS - 1;
        hessian[last][last] += 2.0 * self.goal_weight;
        for axis in 0..3 {
            q[3 * last + axis] -= 2.0 * self.goal_weight * self.goal[axis];
        }
        let mut block = hessian;
        for (k, row) in block.iter_mut().enumerate() {
            row[k] += self.regularization;
        }
        // P's upper triangle, in the order of `p_entries` (per axis, column by column)
        let mut p_values = Vec::with_capacity(45);
        for _axis in 0..3 {
            for l in 0..FREE_POSITION_POINTS {
                for k in 0..=l {
                    p_values.push(block[k][l]);
                }
            }
        }
        let outcome = match Whitening::new(&block).filter(|_| self.screen_rows) {
            Some(whitening) => {
                // Screening on the whitened projection; clarabel solves the QP as written,
                // on the working rows.
                let target = whitening.target(&q);
                let mut whitened = a.clone();
                whitening.rows(&mut whitened);
                let (colptr, rowval, nzval) = compressed_columns(&whitened);
                let projection = Projection {
                    weights: &[1.0; POSITION_VARIABLES],
                    target: &target,
                    colptr: &colptr,
                    rowval: &rowval,
                    nzval: &nzval,
                    b: &b,
                };
                let qp = DenseRowsQp {
                    p_entries: &self.p_entries,
                    p_values: &p_values,
                    q: &q,
                    a: &a,
                    b: &b,
                };
                match self
                    .qp
                    .solve_screened(&projection, &qp, |x| whitening.whiten(x), stats)
                {
                    QpOutcome::Solved(y) => QpOutcome::Solved(whitening.unwhiten(&y).to_vec()),
                    other => other,
                }
            }
            None if self.view_rows.is_some() => {
                // rows beyond the reusable solver's pattern: a solver for this solve
                let entries: Vec<(usize, usize)> = (0..b.len())
                    .flat_map(|r| (0..n).map(move |c| (r, c)))
                    .filter(|&(r, c)| a[r * n + c] != 0.0)
                    .collect();
                let a_values: Vec<f64> = entries.iter().map(|&(r, c)| a[r * n + c]).collect();
                SparseQp::new(n, b.len(), &self.p_entries, &entries, false)
                    .solve(&p_values, &q, &a_values, &b, stats)
            }
            None => {
                // P only positive semi-definite (or no screening asked for): clarabel on
                // every row
                let a_values: Vec<f64> =
                    self.a_entries.iter().map(|&(r, c)| a[r * n + c]).collect();
                self.qp.solve(&p_values, &q, &a_values, &b, stats)
            }
        };
        match outcome {
            QpOutcome::Solved(x) => {
                let free: [Vector3<f64>; FREE_POSITION_POINTS] =
                    std::array::from_fn(|k| Vector3::new(x[3 * k], x[3 * k + 1], x[3 * k + 2]));
                let jerk_integral: f64 = jerk_rows
                    .iter()
                    .map(|(f, c)| {
                        let jerk = f.iter().zip(&free).fold(*c, |acc, (fk, pk)| acc + pk * *fk);
                        h * jerk.norm_squared()
                    })
                    .sum();
                let jerk_cost = jw * jerk_integral;
                let goal_cost = self.goal_weight * (free[last] - self.goal).norm_squared();
                PositionOutcome::Solved(PositionSolution {
                    t_final_s,
                    free,
                    pattern: pattern.to_vec(),
                    jerk_cost,
                    goal_cost,
                    cost: jerk_cost + goal_cost + self.time_weight * t_final_s,
                })
            }
            QpOutcome::Infeasible => PositionOutcome::Infeasible,
            QpOutcome::Failed => PositionOutcome::Failed,
        }
    }

    /// Sequential convex programming at one `t_f`: planes from `initial_free` (with the
    /// pinned points of this `t_f`), solve, refresh the planes from the solution, repeat until
    /// they stop changing. `allowed` keeps the observed obstacle's normals in one homotopy
    /// class; the other obstacles' normals are free. Each refresh keeps the previous solution feasible (the new normal
    /// separates it at least as well), so the cost does not increase.
    pub fn scp(
        &mut self,
        t_final_s: f64,
        initial_free: &[Vector3<f64>; FREE_POSITION_POINTS],
        allowed: Option<&[bool]>,
        stats: &mut SolveStats,
    ) -> PositionOutcome {
        let pinned = self.start.pinned_position(t_final_s);
        let boxes: Vec<[AxisBox; SEGMENTS]> = self
            .sweeps
            .iter()
            .map(|sweep| sweep.segment_boxes(t_final_s))
            .collect();
        let margin = self.plane_margin_m;
        let hull_pinned = self.hull_pinned;
        let patterns_of = |hulls: &[[Vector3<f64>; 4]; SEGMENTS],
                           hull_pinned: &[[bool; 4]; SEGMENTS]| {
            boxes
                .iter()
                .enumerate()
                .map(|(o, b)| {
                    best_pattern(hulls, hull_pinned, b, margin, allowed.filter(|_| o == 0))
                })
                .collect::<Vec<_>>()
        };
        let mut pattern = patterns_of(
            &segment_hulls(&full_control_points(&pinned, initial_free)),
            &hull_pinned,
        );
        let mut last: Option<PositionSolution> = None;
        for _ in 0..self.max_scp_iterations.max(1) {
            match self.solve(t_final_s, &pattern, &boxes, stats) {
                PositionOutcome::Solved(solution) => {
                    let refreshed = patterns_of(
                        &segment_hulls(&full_control_points(&pinned, &solution.free)),
                        &hull_pinned,
                    );
                    let converged = last.as_ref().is_some_and(|l| {
                        solution.cost > l.cost - self.scp_tolerance * l.cost.abs().max(1.0)
                    });
                    if last.as_ref().is_none_or(|l| solution.cost < l.cost) {
                        last = Some(solution);
                    }
                    if refreshed == pattern || converged {
                        break;
                    }
                    pattern = refreshed;
                }
                other => {
                    return match last {
                        Some(solution) => PositionOutcome::Solved(solution),
                        None => other,
                    }
                }
            }
        }
        match last {
            Some(solution) => PositionOutcome::Solved(solution),
            None => PositionOutcome::Failed,
        }
    }
}
