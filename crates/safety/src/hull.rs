//! The linear maps from a trajectory's 10 position control points to the 4 Bézier (Bernstein)
//! control points of each of its 7 cubic segments: the hull of those 4 points encloses the
//! segment, and they are tighter than the segment's 4 B-spline control points. Also the split
//! of an operator row into its pinned (start-state) and free parts.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

pub use cgd_trajectory::free_position_coefficients as free_coefficients;
use cgd_trajectory::{BSpline, FIRST_FREE_POSITION, FREE_POSITION_POINTS, POSITION_CONTROL_POINTS};
use nalgebra::Vector3;

use crate::planes::SEGMENTS;

/// The part of an operator row's value contributed by the pinned points q0..q2.
pub fn pinned_part(row: &[f64], pinned: &[Vector3<f64>; 3]) -> Vector3<f64> {
    row.iter()
        .take(FIRST_FREE_POSITION)
        .zip(pinned)
        .fold(Vector3::zeros(), |acc, (c, p)| acc + p * *c)
}

/// `BEZIER[s][i][j]`: weight of B-spline control point `j` in Bézier point `i` of segment `s`
/// (independent of `t_f`).
pub type BezierMatrix = [[[f64; POSITION_CONTROL_POINTS]; 4]; SEGMENTS];

pub fn bezier_matrix() -> &'static BezierMatrix {
    static MATRIX: std::sync::OnceLock<BezierMatrix> = std::sync::OnceLock::new();
    MATRIX.get_or_init(|| {
        let mut m = [[[0.0; POSITION_CONTROL_POINTS]; 4]; SEGMENTS];
        let h = 1.0 / SEGMENTS as f64;
        let basis = BSpline::basis(3, POSITION_CONTROL_POINTS, 1.0).unwrap_or_default();
        for (j, spline) in basis.iter().enumerate() {
            let derivative = spline.derivative();
            for (s, segment) in m.iter_mut().enumerate() {
                let t0 = s as f64 * h;
                let t1 = t0 + h;
                let p0 = spline.value_on_segment(s, t0)[0];
                let p1 = spline.value_on_segment(s, t1)[0];
                let d0 = derivative.value_on_segment(s, t0)[0];
                let d1 = derivative.value_on_segment(s, t1)[0];
                segment[0][j] = p0;
                segment[1][j] = p0 + d0 * h / 3.0;
                segment[2][j] = p1 - d1 * h / 3.0;
                segment[3][j] = p1;
            }
        }
        m
    })
}

/// The 4 Bézier control points of every segment of the curve with control points `q`.
pub fn segment_hulls(q: &[Vector3<f64>; POSITION_CONTROL_POINTS]) -> [[Vector3<f64>; 4]; SEGMENTS] {
    let m = bezier_matrix();
    std::array::from_fn(|s| {
        std::array::from_fn(|i| {
            m[s][i]
                .iter()
                .zip(q)
                .fold(Vector3::zeros(), |acc, (c, p)| acc + p * *c)
        })
    })
}

/// Which Bézier points depend on the pinned control points only.
pub fn segment_hull_pinned() -> [[bool; 4]; SEGMENTS] {
    let m = bezier_matrix();
    std::array::from_fn(|s| {
        std::array::from_fn(|i| free_coefficients(&m[s][i]).iter().all(|c| c.abs() <= 1e-12))
    })
}

/// All 10 control points from the pinned and the free ones.
pub fn full_control_points(
    pinned: &[Vector3<f64>; 3],
    free: &[Vector3<f64>; FREE_POSITION_POINTS],
) -> [Vector3<f64>; POSITION_CONTROL_POINTS] {
    std::array::from_fn(|j| {
        if j < FIRST_FREE_POSITION {
            pinned[j]
        } else {
            free[(j - FIRST_FREE_POSITION).min(FREE_POSITION_POINTS - 1)]
        }
    })
}
