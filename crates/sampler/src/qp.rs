//! The minimum-deviation QP (the paper's eq. 3), on clarabel: its row layout and assembly here,
//! the t_f attempts (`project*`) in `qp/attempts.rs`:
//! `min ½‖x − x_nn‖²_Q  s.t.  A_dyn(t_f) q(x) <= b_dyn` (Q diagonal: one weight for the
//! position points, a larger one for the final point q7, one for yaw) over the free position
//! control points q3..q7 and the free yaw control points y2..y7, with the start state pinned
//! (q0..q2, y0, y1 follow from it) and the stop kept (q8 = q9 = q7, y8 = y7). Rows whose free
//! coefficients are all zero are constants: checked, not sent to the solver. The solver sees
//! only the rows that can be active ([`ScreenedProjection`]: the rows the target violates or
//! nearly reaches, more if its answer breaks any other row), with the same exact minimiser.
//!
//! The safe QP ([`MinimumDeviationQp::project_safe`]) adds, for every obstacle and every
//! position segment, the rows `n·b ≥ d + margin` on the segment's 4 Bézier control points
//! (linear in the free points; `n`, `d` from [`PlaneFinder`], refreshed at every t_f tried).
//! Its solution is collision-free at every instant by construction, relative to the
//! obstacles' predicted paths, and the planes are its [`Certificate`].

use cgd_qp::{Projection, ScreenedProjection, Settings, Solution, Status as SolverStatus};
use cgd_safety::hull::{bezier_matrix, pinned_part};
use cgd_safety::{Certificate, ChosenPlane, PlaneFinder, SEGMENTS};
use cgd_trajectory::{
    free_position_coefficients, free_yaw_coefficients, Action, InitialState, Limits,
    FIRST_FREE_POSITION, FREE_POSITION_POINTS, FREE_YAW_POINTS,
};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::SamplerError;

/// Settings of the QP module.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QpConfig {
    /// Weight of position deviations in Q (1/m²), for q3..q6.
    pub position_weight: f64,
    /// Weight of the final position q7's deviations in Q (1/m²). The cost charges moving the
    /// end point through α_gp = 1e3 per m² while the interior points only reach it through
    /// the jerk (α_j = 1e-6), so a feasible correction should bend the path rather than move
    /// its end.
    pub final_position_weight: f64,
    /// Weight of yaw deviations in Q (1/rad²).
    pub yaw_weight: f64,
    /// Limits are tightened by this fraction inside the QP, so solver tolerance never shows
    /// up as a violation.
    pub limit_margin: f64,
    /// When infeasible at t_f, t_f is multiplied by this factor and the QP solved again ...
    pub t_final_raise_factor: f64,
    /// ... at most this many times.
    pub max_t_final_raises: usize,
    /// The safe QP only: when no raise worked, t_f is divided by the raise factor and tried
    /// again, at most this many times.
    pub safe_t_final_lowerings: usize,
    /// After choosing the best rollout, the sampler projects its QP input at the chosen t_f
    /// divided by the raise factor, again and again, at most this many times, keeping each
    /// shorter plan that is feasible, collision-free (certified, when the chosen one was) and
    /// cheaper (0: the paper's QP, which keeps the first t_f that works).
    pub t_final_shortenings: usize,
}

impl Default for QpConfig {
    fn default() -> Self {
        Self {
            position_weight: 1.0,
            final_position_weight: 100.0,
            yaw_weight: 0.1,
            limit_margin: 1e-4,
            t_final_raise_factor: 1.15,
            max_t_final_raises: 12,
            safe_t_final_lowerings: 6,
            t_final_shortenings: 0,
        }
    }
}

/// One structural nonzero of A, in CSC order: a dynamic row's `unit_value · t_f^−order`, or
/// a plane row's `−n_axis · weight` (the Bézier weight of a free point).
#[derive(Clone, Copy, Debug)]
enum Entry {
    Dynamic {
        unit_value: f64,
        order: i32,
    },
    Plane {
        plane_row: usize,
        axis: usize,
        weight: f64,
    },
}

/// One safe-QP row: Bézier point `point` of `segment` beyond obstacle `obstacle`'s plane.
#[derive(Clone, Copy, Debug)]
struct PlaneRow {
    obstacle: usize,
    segment: usize,
    point: usize,
}

/// One constraint row: `sign · (coef · x_axis) <= limit − sign · constant(t_f)`.
#[derive(Clone, Copy, Debug)]
struct Row {
    /// index into the shape's operator rows
    operator_row: usize,
    /// 0..3 for position axes, 3 for yaw
    axis: usize,
    sign: f64,
    order: i32,
}

/// Outcome of one QP call.
#[derive(Clone, Debug)]
pub struct QpOutcome {
    pub action: Action,
    /// How many times t_f was raised before the QP became feasible.
    pub t_final_raises: usize,
    /// False when no t_f within the allowed raises made it feasible (the action is then the
    /// input, unchanged in shape, at the last t_f tried) or the solver failed.
    pub feasible: bool,
    pub solver_status: String,
    pub solves: usize,
    /// Interior-point iterations over all of its solves.
    pub iterations: usize,
    /// The safe QP only: the planes its solution keeps (present only when it solved).
    pub certificate: Option<Certificate>,
}

/// The reusable QP for one set of limits (and, for the safe QP, one obstacle count).
pub struct MinimumDeviationQp {
    config: QpConfig,
    limits: Limits,
    /// Per-axis unit operators, row-major over all control points.
    position_unit: Vec<Vec<f64>>,
    yaw_unit: Vec<Vec<f64>>,
    /// Position rows kept (with a free coefficient) / constant rows.
    rows: Vec<Row>,
    constant_rows: Vec<Row>,
    /// The safe QP's plane rows, after `rows` in the solver's row order.
    plane_rows: Vec<PlaneRow>,
    /// Bézier points fixed by the start state: (segment, point), checked, not sent.
    pinned_points: Vec<(usize, usize)>,
    obstacles: usize,
    /// The planes of the t_f being solved (obstacle-major, segment-minor).
    planes: Vec<ChosenPlane>,
    plane_margin_m: f64,
    entries: Vec<Entry>,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
    b: Vec<f64>,
    q: Vec<f64>,
    /// The target's free variables in solver order (for the feasibility shortcut).
    x_target: Vec<f64>,
    /// Scratch: A x_target.
    ax: Vec<f64>,
    /// Q's diagonal in solver order.
    weights: Vec<f64>,
    /// The solver of the rows that can be active.
    projection: ScreenedProjection,
    /// Interior-point iterations of the last solve.
    last_iterations: usize,
}

const N_VARIABLES: usize = 3 * FREE_POSITION_POINTS + FREE_YAW_POINTS;

/// Hildreth sweeps that guess the working set: 16 guess as well as 30 here (the same clarabel
/// solves per QP, pipeline bench) in half the sweeps; the expert keeps 30.
const PREDICTION_SWEEPS: usize = 16;

fn settings() -> Settings<f64> {
    Settings {
        verbose: false,
        presolve_enable: false,
        iterative_refinement_enable: false,
        // Ruiz equilibration was 7 % of an MLP query's instructions; without it (and with
        // `PREDICTION_SWEEPS`) the raw DDPM rollouts' QP takes 7.8 iterations instead of
        // 9.2, the safe QP 14.7 instead of 14.0, with the same solves (pipeline bench)
        equilibrate_enable: false,
        ..Settings::default()
    }
}

/// The free variables of `action` in solver order: `[q3x..q7x, q3y.., q3z.., y2..y7]`.
fn pack(action: &Action, x: &mut [f64]) {
    for axis in 0..3 {
        for k in 0..FREE_POSITION_POINTS {
            x[axis * FREE_POSITION_POINTS + k] = action.free_position[k][axis];
        }
    }
    for k in 0..FREE_YAW_POINTS {
        x[3 * FREE_POSITION_POINTS + k] = action.free_yaw[k];
    }
}

/// Q's diagonal entry for solver variable `i` (the order of [`pack`]).
fn weight_of(config: &QpConfig, i: usize) -> f64 {
    if i >= 3 * FREE_POSITION_POINTS {
        config.yaw_weight
    } else if i % FREE_POSITION_POINTS == FREE_POSITION_POINTS - 1 {
        config.final_position_weight
    } else {
        config.position_weight
    }
}

/// The inverse of [`pack`]: writes the solver's variables back into `action`.
fn unpack(x: &[f64], action: &mut Action) {
    for axis in 0..3 {
        for k in 0..FREE_POSITION_POINTS {
            action.free_position[k][axis] = x[axis * FREE_POSITION_POINTS + k];
        }
    }
    for k in 0..FREE_YAW_POINTS {
        action.free_yaw[k] = x[3 * FREE_POSITION_POINTS + k];
    }
}

impl MinimumDeviationQp {
    /// The QP of the dynamic limits only.
    pub fn new(config: QpConfig, limits: &Limits) -> Self {
        Self::with_planes(config, limits, 0)
    }

    /// The safe QP for scenes of `obstacles` obstacles (0: the dynamic limits only).
    pub fn with_planes(config: QpConfig, limits: &Limits, obstacles: usize) -> Self {
        let position_shape = limits.position_shape();
        let yaw_shape = limits.yaw_shape();
        let unit_p = position_shape.at::<3>(1.0);
        let unit_y = yaw_shape.at::<1>(1.0);
        let position_unit: Vec<Vec<f64>> = (0..unit_p.rows().len())
            .map(|r| unit_p.operator_row(r).to_vec())
            .collect();
        let yaw_unit: Vec<Vec<f64>> = (0..unit_y.rows().len())
            .map(|r| unit_y.operator_row(r).to_vec())
            .collect();
        let position_orders: Vec<usize> = unit_p.rows().iter().map(|r| r.order).collect();
        let tol = 1e-9;
        let mut rows = Vec::new();
        let mut constant_rows = Vec::new();
        for (r, op) in position_unit.iter().enumerate() {
            let free = free_position_coefficients(op);
            let structural = free.iter().any(|c| c.abs() > tol);
            for axis in 0..3 {
                for sign in [1.0, -1.0] {
                    let row = Row {
                        operator_row: r,
                        axis,
                        sign,
                        order: position_orders[r] as i32,
                    };
                    if structural {
                        rows.push(row);
                    } else {
                        constant_rows.push(row);
                    }
                }
            }
        }
        for (r, op) in yaw_unit.iter().enumerate() {
            let free = free_yaw_coefficients(op);
            let structural = free.iter().any(|c| c.abs() > tol);
            for sign in [1.0, -1.0] {
                let row = Row {
                    operator_row: r,
                    axis: 3,
                    sign,
                    order: 1,
                };
                if structural {
                    rows.push(row);
                } else {
                    constant_rows.push(row);
                }
            }
        }
        let bezier = bezier_matrix();
        let mut plane_rows = Vec::new();
        let mut pinned_points = Vec::new();
        for obstacle in 0..obstacles {
            for (segment, weights) in bezier.iter().enumerate() {
                for (point, w) in weights.iter().enumerate() {
                    if free_position_coefficients(w).iter().any(|c| c.abs() > tol) {
                        plane_rows.push(PlaneRow {
                            obstacle,
                            segment,
                            point,
                        });
                    } else if obstacle == 0 {
                        pinned_points.push((segment, point));
                    }
                }
            }
        }
        // CSC pattern: variables are axis-major: x = [q3x..q7x, q3y.., q3z.., y2..y7].
        let mut colptr = vec![0usize];
        let mut rowval = Vec::new();
        let mut entries = Vec::new();
        for col in 0..N_VARIABLES {
            let (axis, k) = if col < 3 * FREE_POSITION_POINTS {
                (col / FREE_POSITION_POINTS, col % FREE_POSITION_POINTS)
            } else {
                (3, col - 3 * FREE_POSITION_POINTS)
            };
            for (i, row) in rows.iter().enumerate() {
                if row.axis != axis {
                    continue;
                }
                let coefficient = if axis < 3 {
                    free_position_coefficients(&position_unit[row.operator_row])[k]
                } else {
                    free_yaw_coefficients(&yaw_unit[row.operator_row])[k]
                };
                if coefficient.abs() > tol {
                    rowval.push(i);
                    entries.push(Entry::Dynamic {
                        unit_value: row.sign * coefficient,
                        order: row.order,
                    });
                }
            }
            if axis < 3 {
                for (j, plane) in plane_rows.iter().enumerate() {
                    let weight = free_position_coefficients(&bezier[plane.segment][plane.point])[k];
                    if weight.abs() > tol {
                        rowval.push(rows.len() + j);
                        entries.push(Entry::Plane {
                            plane_row: j,
                            axis,
                            weight,
                        });
                    }
                }
            }
            colptr.push(rowval.len());
        }
        let n_rows = rows.len() + plane_rows.len();
        let weights = (0..N_VARIABLES).map(|i| weight_of(&config, i)).collect();
        Self {
            config,
            limits: *limits,
            position_unit,
            yaw_unit,
            rows,
            constant_rows,
            plane_rows,
            pinned_points,
            obstacles,
            planes: Vec::new(),
            plane_margin_m: 0.0,
            nzval: vec![0.0; entries.len()],
            entries,
            colptr,
            rowval,
            b: vec![0.0; n_rows],
            q: vec![0.0; N_VARIABLES],
            x_target: vec![0.0; N_VARIABLES],
            ax: Vec::with_capacity(n_rows),
            weights,
            projection: ScreenedProjection::new(settings())
                .with_prediction_sweeps(PREDICTION_SWEEPS),
            last_iterations: 0,
        }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Number of inequality rows sent to the solver.
    pub fn n_rows(&self) -> usize {
        self.rows.len() + self.plane_rows.len()
    }

    /// How many obstacles the safe QP's plane rows are laid out for.
    pub fn obstacles(&self) -> usize {
        self.obstacles
    }

    fn limit_of(&self, row: &Row) -> f64 {
        let base = if row.axis == 3 {
            self.limits.yaw_rate
        } else {
            match row.order {
                1 => self.limits.velocity,
                2 => self.limits.acceleration,
                _ => self.limits.jerk,
            }
        };
        base * (1.0 - self.config.limit_margin)
    }

    /// The constant part of a row (pinned control points) at this t_f, before the sign.
    fn constant_of(
        &self,
        row: &Row,
        t_final_s: f64,
        pinned_q: &[Vector3<f64>; 3],
        pinned_y: &[f64; 2],
    ) -> f64 {
        let scale = t_final_s.powi(-row.order);
        if row.axis == 3 {
            let op = &self.yaw_unit[row.operator_row];
            (op[0] * pinned_y[0] + op[1] * pinned_y[1]) * scale
        } else {
            let op = &self.position_unit[row.operator_row];
            (0..FIRST_FREE_POSITION)
                .map(|j| op[j] * pinned_q[j][row.axis])
                .sum::<f64>()
                * scale
        }
    }

    /// Fills A (values), b and q for this t_f and target; false when a constant row is
    /// violated (infeasible at this t_f whatever the free points).
    fn assemble(&mut self, start: &InitialState, target: &Action) -> bool {
        let t = target.t_final_s;
        let pinned_q = start.pinned_position(t);
        let pinned_y = start.pinned_yaw(t);
        for (value, entry) in self.nzval.iter_mut().zip(&self.entries) {
            *value = match *entry {
                Entry::Dynamic { unit_value, order } => unit_value * t.powi(-order),
                Entry::Plane {
                    plane_row,
                    axis,
                    weight,
                } => {
                    let row = self.plane_rows[plane_row];
                    let plane = &self.planes[row.obstacle * SEGMENTS + row.segment].plane;
                    -plane.normal[axis] * weight
                }
            };
        }
        for i in 0..self.rows.len() {
            let row = self.rows[i];
            let constant = self.constant_of(&row, t, &pinned_q, &pinned_y);
            self.b[i] = self.limit_of(&row) - row.sign * constant;
        }
        let bezier = bezier_matrix();
        // −n·(free part) ≤ −(d + margin) + n·(pinned part)
        for (j, row) in self.plane_rows.iter().enumerate() {
            let plane = &self.planes[row.obstacle * SEGMENTS + row.segment].plane;
            let normal = Vector3::from(plane.normal);
            let pinned = pinned_part(&bezier[row.segment][row.point], &pinned_q);
            self.b[self.rows.len() + j] =
                -(plane.offset + self.plane_margin_m) + normal.dot(&pinned);
        }
        let mut feasible_constants = self.constant_rows.iter().all(|row| {
            let constant = self.constant_of(row, t, &pinned_q, &pinned_y);
            // compare against the untightened limit: constants are not the solver's to fix
            row.sign * constant
                <= self.limit_of(row) / (1.0 - self.config.limit_margin) * (1.0 + 1e-9)
        });
        // Bézier points fixed by the start state must be beyond every plane (the certificate
        // needs them there; no margin is theirs to keep).
        for plane in &self.planes {
            let normal = Vector3::from(plane.plane.normal);
            for &(segment, point) in &self.pinned_points {
                if segment == plane.plane.segment {
                    let fixed = pinned_part(&bezier[segment][point], &pinned_q);
                    feasible_constants &= normal.dot(&fixed) >= plane.plane.offset;
                }
            }
        }
        pack(target, &mut self.x_target);
        // q = −Q x_target for the diagonal Q
        for (i, (q, x)) in self.q.iter_mut().zip(&self.x_target).enumerate() {
            *q = -weight_of(&self.config, i) * x;
        }
        feasible_constants
    }

    /// Whether the target already satisfies every (tightened) row: then it is the QP's
    /// minimiser itself (the objective is zero there and positive elsewhere), exactly.
    fn target_is_feasible(&mut self) -> bool {
        self.ax.clear();
        self.ax.resize(self.n_rows(), 0.0);
        for col in 0..N_VARIABLES {
            let x = self.x_target[col];
            for k in self.colptr[col]..self.colptr[col + 1] {
                self.ax[self.rowval[k]] += self.nzval[k] * x;
            }
        }
        self.ax.iter().zip(&self.b).all(|(a, b)| a <= b)
    }

    /// One solve of the assembled data.
    fn solve_once(&mut self) -> Result<Solution, SamplerError> {
        let solution = self
            .projection
            .solve(&Projection {
                weights: &self.weights,
                target: &self.x_target,
                colptr: &self.colptr,
                rowval: &self.rowval,
                nzval: &self.nzval,
                b: &self.b,
            })
            .map_err(|e| SamplerError::Qp(e.to_string()));
        self.last_iterations = self.projection.stats().iterations;
        solution
    }
}

mod attempts;

#[cfg(test)]
mod tests;
