//! The yaw QP (variables y2..y7; y0, y1 pinned from yaw and yaw rate, y8 = y7): weighted least
//! squares tracking of the (unwrapped) bearing to the obstacle's centre at sample times, plus
//! `α_ψ ∫ψ̈²`, subject to every yaw-rate control point within the (tightened) limit.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use cgd_scenario::Obstacle;
use cgd_trajectory::{
    free_yaw_coefficients, BSpline, ConstraintShape, DerivativeBound, DynamicConstraints,
    InitialState, FREE_YAW_POINTS, YAW_CONTROL_POINTS, YAW_DEGREE,
};
use nalgebra::Vector3;

use crate::qp::{QpOutcome, SparseQp};
use crate::SolveStats;

fn pinned_part(row: &[f64], pinned: &[f64; 2]) -> f64 {
    row.iter().zip(pinned).map(|(c, y)| c * y).sum()
}

/// Inputs of one yaw fit.
pub struct YawProblem<'a> {
    pub start: &'a InitialState,
    pub position: &'a BSpline<3>,
    pub obstacle: &'a Obstacle,
    /// Tightened yaw-rate limit (rad/s).
    pub yaw_rate_limit: f64,
    pub yaw_acceleration_weight: f64,
    pub samples: usize,
}

/// The free yaw control points y2..y7 (rad). Falls back to holding y1 (which stays within the
/// limit) when the QP does not solve.
pub fn fit_yaw(problem: &YawProblem<'_>, stats: &mut SolveStats) -> [f64; FREE_YAW_POINTS] {
    let t_final = problem.position.t_final_s();
    let pinned = problem.start.pinned_yaw(t_final);
    let fallback = [pinned[1]; FREE_YAW_POINTS];
    let shape = ConstraintShape::new(
        YAW_DEGREE,
        YAW_CONTROL_POINTS,
        &[
            DerivativeBound {
                order: 1,
                limit: problem.yaw_rate_limit,
            },
            DerivativeBound {
                order: 2,
                limit: f64::INFINITY,
            },
        ],
    );
    let constraints: DynamicConstraints<1> = shape.at(t_final);
    let n = FREE_YAW_POINTS;
    let mut hessian = [[0.0; FREE_YAW_POINTS]; FREE_YAW_POINTS];
    let mut q = [0.0; FREE_YAW_POINTS];

    // Bearing samples and the basis rows at their times.
    let Ok(basis) = BSpline::basis(YAW_DEGREE, YAW_CONTROL_POINTS, t_final) else {
        return fallback;
    };
    let samples = problem.samples.max(2);
    let mut previous_bearing = problem.start.yaw;
    for k in 0..samples {
        let t = t_final * k as f64 / (samples - 1) as f64;
        let to_obstacle: Vector3<f64> = problem.obstacle.center_at(t) - problem.position.value(t);
        let horizontal = to_obstacle.xy().norm();
        let distance = to_obstacle.norm();
        if horizontal < 1e-6 || distance < 1e-6 {
            continue;
        }
        let raw = to_obstacle.y.atan2(to_obstacle.x);
        let tau = std::f64::consts::TAU;
        let bearing = raw + tau * ((previous_bearing - raw) / tau).round();
        previous_bearing = bearing;
        // Samples where the obstacle is far above or below count less: no yaw sees them.
        let weight = (horizontal / distance).powi(2) / samples as f64;
        let row: Vec<f64> = basis.iter().map(|b| b.value(t)[0]).collect();
        let a = free_yaw_coefficients(&row);
        let c = pinned_part(&row, &pinned) - bearing;
        for i in 0..n {
            for j in 0..n {
                hessian[i][j] += 2.0 * weight * a[i] * a[j];
            }
            q[i] += 2.0 * weight * a[i] * c;
        }
    }
    // α_ψ ∫ψ̈²: the second derivative is constant per segment.
    let h = t_final / (YAW_CONTROL_POINTS - YAW_DEGREE) as f64;
    let mut rate_rows = Vec::new();
    for (r, kind) in constraints.rows().iter().enumerate() {
        let row = constraints.operator_row(r);
        let f = free_yaw_coefficients(row);
        let c = pinned_part(row, &pinned);
        if kind.order == 2 {
            let w = problem.yaw_acceleration_weight;
            for i in 0..n {
                for j in 0..n {
                    hessian[i][j] += 2.0 * w * h * f[i] * f[j];
                }
                q[i] += 2.0 * w * h * f[i] * c;
            }
        } else if f.iter().any(|v| v.abs() > 1e-12) {
            rate_rows.push((f, c, constraints.row_limit(r)));
        }
    }
    let mut p_entries = Vec::new();
    let mut p_values = Vec::new();
    for j in 0..n {
        for i in 0..=j {
            p_entries.push((i, j));
            p_values.push(hessian[i][j] + if i == j { 1e-9 } else { 0.0 });
        }
    }
    let mut a_entries = Vec::new();
    let mut a_values = Vec::new();
    let mut b = Vec::new();
    for (row, (f, c, limit)) in rate_rows.iter().enumerate() {
        for (sign_index, sign) in [1.0, -1.0].into_iter().enumerate() {
            for (i, &v) in f.iter().enumerate() {
                a_entries.push((2 * row + sign_index, i));
                a_values.push(sign * v);
            }
            b.push(limit - sign * c);
        }
    }
    let mut qp = SparseQp::new(n, b.len(), &p_entries, &a_entries, false);
    match qp.solve(&p_values, &q, &a_values, &b, stats) {
        QpOutcome::Solved(x) if x.len() == n => std::array::from_fn(|i| x[i]),
        _ => fallback,
    }
}
