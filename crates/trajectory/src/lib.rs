//! Clamped uniform B-splines, the UAV trajectory built on them, and their dynamic constraints
//! `A_dyn(t_f) q <= b_dyn` with the closed-form `dA_dyn/dt_f` (the paper's appendix).

pub mod bspline;
pub mod constraints;
pub mod layout;
pub mod trajectory;

pub use bspline::{
    clamped_uniform_knots, pinned_start, sample_times, BSpline, PiecewisePolynomial,
};
pub use constraints::{flatten, ConstraintShape, DerivativeBound, DynamicConstraints, RowKind};
pub use trajectory::*;

/// Errors of the trajectory crate.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrajectoryError {
    #[error("a degree-{degree} B-spline needs at least {} control points, got {got}", degree + 1)]
    TooFewControlPoints { degree: usize, got: usize },
    #[error("t_final must be positive and finite, got {0}")]
    NonPositiveDuration(f64),
    #[error("an action has {expected} numbers, got {0}", expected = ACTION_DIM)]
    ActionLength(usize),
    #[error("a trajectory needs {POSITION_CONTROL_POINTS} position and {YAW_CONTROL_POINTS} yaw control points, got {position} and {yaw}")]
    Shape { position: usize, yaw: usize },
    #[error("non-finite control point")]
    NonFinite,
}
