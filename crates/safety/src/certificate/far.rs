//! Far planes: one plane for a whole plan against an obstacle it cannot reach (the broad
//! phase of [`cgd_scenario::reach`]). Every Bézier point of every segment lies on the far
//! side, and the obstacle's box on the near side at every instant of `[0, t_f]`. Such an
//! obstacle costs a certificate one entry instead of seven, and its check is a bound of the
//! box over the whole plan (the path's control points plus the box at `t_f`), falling back to
//! the exact support when that bound does not prove it.

// `!(x >= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cgd_scenario::{Aabb, Growth, Obstacle};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::{scaled_plane, CertificateError, ObstacleTrack, SegmentPlane, ROUNDING_RELATIVE};
use crate::planes::SEGMENTS;

/// The smallest gap (m) a far plane is written for: far above what rounding could hide for
/// coordinates within 1e6 m (a scenario file's are within 1e4 m), so that [`verify_far`]
/// finds it; beyond that a far plane may fail the check, which then refuses it (never the
/// other way round).
pub const FAR_GAP_M: f64 = 1e-6;

/// One plane of a certificate that holds for every segment of the plan.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FarPlane {
    /// Index into the scenario's obstacles.
    pub obstacle: usize,
    /// The plane's normal (any length), pointing from the obstacle to the trajectory.
    pub normal: [f64; 3],
    /// `d` in `n·x = d` (m × |n|).
    pub offset: f64,
}

/// The axis plane halfway across the widest gap between the plan's control-point box and
/// `bound`, a box holding the obstacle over `[0, t_f]` (such as
/// [`Obstacle::bound_until`]), when that gap exceeds [`FAR_GAP_M`].
pub fn far_plane(obstacle_index: usize, plan: &Aabb, bound: &Aabb) -> Option<FarPlane> {
    let mut best: Option<(f64, FarPlane)> = None;
    for axis in 0..3 {
        // plan above the obstacle (+axis) or below it (−axis)
        for (gap, sign, offset) in [
            (
                plan.lo[axis] - bound.hi[axis],
                1.0,
                0.5 * (plan.lo[axis] + bound.hi[axis]),
            ),
            (
                bound.lo[axis] - plan.hi[axis],
                -1.0,
                -0.5 * (bound.lo[axis] + plan.hi[axis]),
            ),
        ] {
            if gap > FAR_GAP_M && gap.is_finite() && best.is_none_or(|(g, _)| gap > g) {
                let mut normal = [0.0; 3];
                normal[axis] = sign;
                best = Some((
                    gap,
                    FarPlane {
                        obstacle: obstacle_index,
                        normal,
                        offset,
                    },
                ));
            }
        }
    }
    best.map(|(_, plane)| plane)
}

/// Checks one far plane: the obstacle (with the growth the certificate assumed) on the near
/// side over `[0, t_final_s]` and every Bézier point in `hulls` on the far side, with the
/// rounding allowance of [`super::verify`].
pub(super) fn verify_far(
    plane: &FarPlane,
    obstacle: &Obstacle,
    assumed_growth: Growth,
    hulls: &[[Vector3<f64>; 4]; SEGMENTS],
    trajectory_bound: f64,
    t_final_s: f64,
) -> Result<(), CertificateError> {
    let o = plane.obstacle;
    // the error variants name a segment: a far plane is reported as all of them
    let segment = SEGMENTS;
    let as_segment_plane = SegmentPlane {
        obstacle: o,
        segment,
        normal: plane.normal,
        offset: plane.offset,
    };
    let (normal, offset) = scaled_plane(&as_segment_plane).ok_or(CertificateError::Degenerate {
        obstacle: o,
        segment,
    })?;
    let length = normal.norm();
    let mut nearest = f64::INFINITY;
    for (point, b) in hulls.iter().flatten().enumerate() {
        let value = normal.dot(b);
        if !value.is_finite() {
            return Err(CertificateError::NotFinite {
                obstacle: o,
                segment,
                what: "trajectory's Bézier points along the normal",
            });
        }
        if !(value >= offset) {
            return Err(CertificateError::TrajectoryCrosses {
                obstacle: o,
                segment,
                point,
                depth: (offset - value) / length,
            });
        }
        nearest = nearest.min(value);
    }
    // the obstacle's bound with the assumed growth (its path's control points plus the box
    // at t_f), without copying the obstacle
    let half_m = obstacle.inflated_size * 0.5 + assumed_growth.extra_half_m(t_final_s);
    let bound = Aabb::of_points(obstacle.path.control_points()).expanded(&half_m);
    let coordinate_bound = bound.lo.amax().max(bound.hi.amax());
    let scale = normal.lp_norm(1) * trajectory_bound.max(coordinate_bound);
    let allowance = ROUNDING_RELATIVE * (1.0 + scale);
    if !allowance.is_finite() {
        return Err(CertificateError::NotFinite {
            obstacle: o,
            segment,
            what: "rounding allowance",
        });
    }
    // the bound holds the box at every instant: its support is at least the box's
    let centre = (bound.lo + bound.hi) * 0.5;
    let half = (bound.hi - bound.lo) * 0.5;
    let bound_reach = normal.dot(&centre) + normal.abs().dot(&half);
    let reach = if bound_reach <= offset && nearest - bound_reach >= allowance {
        bound_reach
    } else {
        let assumed = obstacle.clone().with_growth(assumed_growth);
        ObstacleTrack::new(&assumed).support(&normal, 0.0, t_final_s)
    };
    if !reach.is_finite() {
        return Err(CertificateError::NotFinite {
            obstacle: o,
            segment,
            what: "obstacle's reach along the normal",
        });
    }
    if !(reach <= offset) {
        return Err(CertificateError::ObstacleCrosses {
            obstacle: o,
            segment,
            reach: reach / length,
            offset: offset / length,
        });
    }
    if !(nearest - reach >= allowance) {
        return Err(CertificateError::TooClose {
            obstacle: o,
            segment,
            gap_m: (nearest - reach) / length,
            allowance_m: allowance / length,
        });
    }
    Ok(())
}
