//! The UAV trajectory (docs/problem.md#trajectory): a cubic position spline (10 control points, 7 segments) and a
//! quadratic yaw spline (9 control points, 7 segments) over one `t_final_s`, built from the
//! start state and the free variables (the students' action), plus the dynamic limits.

use nalgebra::{SVector, Vector1, Vector3};
use serde::{Deserialize, Serialize};

use crate::bspline::{pinned_start, BSpline};
use crate::constraints::{ConstraintShape, DerivativeBound};
use crate::TrajectoryError;

pub const POSITION_DEGREE: usize = 3;
pub const POSITION_CONTROL_POINTS: usize = 10;
pub const YAW_DEGREE: usize = 2;
pub const YAW_CONTROL_POINTS: usize = 9;
/// Free position control points q3..q7 (q7 is the final position; q8 = q9 = q7).
pub const FREE_POSITION_POINTS: usize = 5;
pub const FIRST_FREE_POSITION: usize = 3;
/// Free yaw control points y2..y7 (y8 = y7).
pub const FREE_YAW_POINTS: usize = 6;
pub const FIRST_FREE_YAW: usize = 2;
/// Length of the flat action vector: free position (15, point-major), free yaw (6), t_final_s.
pub const ACTION_DIM: usize = 3 * FREE_POSITION_POINTS + FREE_YAW_POINTS + 1;

/// The coefficients of an operator row (one per control point) on the free points that start
/// at `first_free`: the points the stop repeats (q8 = q9 = q7, y8 = y7) are gathered into the
/// last free one, in control-point order. The one definition the expert, the safety
/// certificate and the sampler's QP share.
pub fn free_coefficients<const N: usize>(row: &[f64], first_free: usize) -> [f64; N] {
    let mut out = [0.0; N];
    for (j, &c) in row.iter().enumerate().skip(first_free) {
        out[(j - first_free).min(N - 1)] += c;
    }
    out
}

/// [`free_coefficients`] of a position row (q3..q7).
pub fn free_position_coefficients(row: &[f64]) -> [f64; FREE_POSITION_POINTS] {
    free_coefficients(row, FIRST_FREE_POSITION)
}

/// [`free_coefficients`] of a yaw row (y2..y7).
pub fn free_yaw_coefficients(row: &[f64]) -> [f64; FREE_YAW_POINTS] {
    free_coefficients(row, FIRST_FREE_YAW)
}

/// Per-axis dynamic limits (absolute values), SI units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// m/s, per axis
    pub velocity: f64,
    /// m/s², per axis
    pub acceleration: f64,
    /// m/s³, per axis
    pub jerk: f64,
    /// rad/s
    pub yaw_rate: f64,
}

impl Limits {
    /// The limits of the training data (docs/problem.md#limits).
    pub const TRAINING: Limits = Limits {
        velocity: 2.5,
        acceleration: 5.5,
        jerk: 30.0,
        yaw_rate: 5.0,
    };

    pub fn scaled(&self, factor: f64) -> Limits {
        Limits {
            velocity: self.velocity * factor,
            acceleration: self.acceleration * factor,
            jerk: self.jerk * factor,
            yaw_rate: self.yaw_rate * factor,
        }
    }

    /// Constraint shape of the position spline (velocity, acceleration, jerk bounds).
    pub fn position_shape(&self) -> ConstraintShape {
        ConstraintShape::new(
            POSITION_DEGREE,
            POSITION_CONTROL_POINTS,
            &[
                DerivativeBound {
                    order: 1,
                    limit: self.velocity,
                },
                DerivativeBound {
                    order: 2,
                    limit: self.acceleration,
                },
                DerivativeBound {
                    order: 3,
                    limit: self.jerk,
                },
            ],
        )
    }

    /// Constraint shape of the yaw spline (yaw-rate bound).
    pub fn yaw_shape(&self) -> ConstraintShape {
        ConstraintShape::new(
            YAW_DEGREE,
            YAW_CONTROL_POINTS,
            &[DerivativeBound {
                order: 1,
                limit: self.yaw_rate,
            }],
        )
    }
}

/// The UAV's state at planning time, in the agent frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub acceleration: Vector3<f64>,
    /// rad
    pub yaw: f64,
    /// rad/s
    pub yaw_rate: f64,
}

impl InitialState {
    pub fn at_rest() -> Self {
        Self {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        }
    }

    /// q0, q1, q2 for a given `t_final_s`.
    pub fn pinned_position(&self, t_final_s: f64) -> [Vector3<f64>; 3] {
        let p = pinned_start(
            POSITION_DEGREE,
            POSITION_CONTROL_POINTS,
            t_final_s,
            &[self.position, self.velocity, self.acceleration],
        );
        [p[0], p[1], p[2]]
    }

    /// y0, y1 for a given `t_final_s`.
    pub fn pinned_yaw(&self, t_final_s: f64) -> [f64; 2] {
        let y = pinned_start(
            YAW_DEGREE,
            YAW_CONTROL_POINTS,
            t_final_s,
            &[Vector1::new(self.yaw), Vector1::new(self.yaw_rate)],
        );
        [y[0][0], y[1][0]]
    }
}

/// The free variables of one trajectory (the students' action), in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    /// q3..q7 (q7 = the final position)
    pub free_position: [Vector3<f64>; FREE_POSITION_POINTS],
    /// y2..y7 (rad)
    pub free_yaw: [f64; FREE_YAW_POINTS],
    pub t_final_s: f64,
}

impl Action {
    /// Index of the final position's x in the flat action vector (goal conditioning writes
    /// `[i, i + 1, i + 2]`).
    pub const FINAL_POSITION_INDEX: usize = 3 * (FREE_POSITION_POINTS - 1);
    pub const FIRST_YAW_INDEX: usize = 3 * FREE_POSITION_POINTS;
    /// Index of t_final_s, the last value.
    pub const T_FINAL_INDEX: usize = ACTION_DIM - 1;

    /// Flat layout shared with the students: position point-major, yaw, t_final_s.
    pub fn to_flat(&self) -> [f64; ACTION_DIM] {
        let mut out = [0.0; ACTION_DIM];
        for (i, p) in self.free_position.iter().enumerate() {
            out[3 * i..3 * i + 3].copy_from_slice(p.as_slice());
        }
        out[Self::FIRST_YAW_INDEX..Self::T_FINAL_INDEX].copy_from_slice(&self.free_yaw);
        out[Self::T_FINAL_INDEX] = self.t_final_s;
        out
    }

    pub fn from_flat(flat: &[f64]) -> Result<Self, TrajectoryError> {
        if flat.len() != ACTION_DIM {
            return Err(TrajectoryError::ActionLength(flat.len()));
        }
        let mut free_position = [Vector3::zeros(); FREE_POSITION_POINTS];
        for (i, p) in free_position.iter_mut().enumerate() {
            *p = Vector3::new(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]);
        }
        let mut free_yaw = [0.0; FREE_YAW_POINTS];
        free_yaw.copy_from_slice(&flat[Self::FIRST_YAW_INDEX..Self::T_FINAL_INDEX]);
        Ok(Self {
            free_position,
            free_yaw,
            t_final_s: flat[Self::T_FINAL_INDEX],
        })
    }
}

/// A whole trajectory: position and yaw splines over `[0, t_final_s]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    pub position: BSpline<3>,
    pub yaw: BSpline<1>,
}

impl Trajectory {
    pub fn t_final_s(&self) -> f64 {
        self.position.t_final_s()
    }

    /// Builds the trajectory whose first control points reproduce `start` and whose last ones
    /// stop at the final position (docs/problem.md#trajectory).
    pub fn from_action(start: &InitialState, action: &Action) -> Result<Self, TrajectoryError> {
        let t = action.t_final_s;
        if !(t.is_finite() && t > 0.0) {
            return Err(TrajectoryError::NonPositiveDuration(t));
        }
        let mut position: Vec<Vector3<f64>> = start.pinned_position(t).to_vec();
        position.extend_from_slice(&action.free_position);
        let last = action.free_position[FREE_POSITION_POINTS - 1];
        position.push(last);
        position.push(last);
        let mut yaw: Vec<SVector<f64, 1>> = start
            .pinned_yaw(t)
            .iter()
            .map(|&y| Vector1::new(y))
            .collect();
        yaw.extend(action.free_yaw.iter().map(|&y| Vector1::new(y)));
        yaw.push(Vector1::new(action.free_yaw[FREE_YAW_POINTS - 1]));
        if position.iter().any(|p| !p.iter().all(|v| v.is_finite()))
            || yaw.iter().any(|y| !y[0].is_finite())
        {
            return Err(TrajectoryError::NonFinite);
        }
        Ok(Self {
            position: BSpline::new(POSITION_DEGREE, t, position)?,
            yaw: BSpline::new(YAW_DEGREE, t, yaw)?,
        })
    }

    /// The free variables of this trajectory (inverse of [`Trajectory::from_action`] when its
    /// shape is the standard one).
    pub fn action(&self) -> Result<Action, TrajectoryError> {
        let q = self.position.control_points();
        let y = self.yaw.control_points();
        if q.len() != POSITION_CONTROL_POINTS || y.len() != YAW_CONTROL_POINTS {
            return Err(TrajectoryError::Shape {
                position: q.len(),
                yaw: y.len(),
            });
        }
        let mut free_position = [Vector3::zeros(); FREE_POSITION_POINTS];
        free_position
            .copy_from_slice(&q[FIRST_FREE_POSITION..FIRST_FREE_POSITION + FREE_POSITION_POINTS]);
        let mut free_yaw = [0.0; FREE_YAW_POINTS];
        for (i, v) in free_yaw.iter_mut().enumerate() {
            *v = y[FIRST_FREE_YAW + i][0];
        }
        Ok(Action {
            free_position,
            free_yaw,
            t_final_s: self.t_final_s(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// A row applied to the free points through [`free_coefficients`] equals the row
        /// applied to every control point once the stop repeats the last free one.
        #[test]
        fn free_coefficients_apply_the_row_to_the_stopped_spline(
            row in proptest::collection::vec(-10.0f64..10.0, POSITION_CONTROL_POINTS),
            free in proptest::collection::vec(-10.0f64..10.0, FREE_POSITION_POINTS),
        ) {
            let f = free_position_coefficients(&row);
            let on_free: f64 = f.iter().zip(&free).map(|(c, x)| c * x).sum();
            let last = free[FREE_POSITION_POINTS - 1];
            let on_all: f64 = row
                .iter()
                .enumerate()
                .skip(FIRST_FREE_POSITION)
                .map(|(j, c)| c * free.get(j - FIRST_FREE_POSITION).copied().unwrap_or(last))
                .sum();
            proptest::prop_assert!((on_free - on_all).abs() <= 1e-9 * (1.0 + on_all.abs()));
            let yaw = free_yaw_coefficients(&row[..YAW_CONTROL_POINTS]);
            let total: f64 = row[FIRST_FREE_YAW..YAW_CONTROL_POINTS].iter().sum();
            proptest::prop_assert!((yaw.iter().sum::<f64>() - total).abs() <= 1e-9 * (1.0 + total.abs()));
        }
    }

    #[test]
    fn action_round_trip_and_start_state() {
        let start = InitialState {
            position: Vector3::zeros(),
            velocity: Vector3::new(0.5, -0.2, 0.1),
            acceleration: Vector3::new(0.3, 0.0, -0.4),
            yaw: 0.1,
            yaw_rate: -0.5,
        };
        let action = Action {
            free_position: [
                Vector3::new(0.8, 0.1, 0.0),
                Vector3::new(1.4, 0.5, 0.1),
                Vector3::new(2.0, 0.6, 0.1),
                Vector3::new(2.6, 0.3, 0.0),
                Vector3::new(3.0, 0.0, 0.0),
            ],
            free_yaw: [0.1, 0.2, 0.3, 0.2, 0.1, 0.0],
            t_final_s: 2.2,
        };
        let flat = action.to_flat();
        assert_eq!(Action::from_flat(&flat).unwrap(), action);
        let traj = Trajectory::from_action(&start, &action).unwrap();
        assert_eq!(traj.action().unwrap(), action);
        assert!((traj.position.derivative().value(0.0) - start.velocity).norm() < 1e-12);
        assert!((traj.position.nth_derivative(2).value(0.0) - start.acceleration).norm() < 1e-9);
        assert!((traj.yaw.derivative().value(0.0)[0] - start.yaw_rate).abs() < 1e-12);
        assert!((traj.position.value(2.2) - action.free_position[4]).norm() < 1e-12);
        assert!(traj.position.derivative().value(2.2).norm() < 1e-9);
        assert!(traj.yaw.derivative().value(2.2)[0].abs() < 1e-9);
        assert!(matches!(
            Action::from_flat(&[0.0; 3]),
            Err(TrajectoryError::ActionLength(3))
        ));
        let mut bad = action;
        bad.t_final_s = -1.0;
        assert!(Trajectory::from_action(&start, &bad).is_err());
    }
}
