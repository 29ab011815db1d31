//! The safety certificate of a plan: for every obstacle and every one of the trajectory's 7
//! position segments, a plane `n·x = d` with the segment's 4 Bézier control points on the far
//! side (`n·b ≥ d`) and the obstacle's inflated box on the near side (`n·x ≤ d`) at every
//! instant of the segment's time interval. The segment lies in the hull of its Bézier points,
//! so a valid certificate proves the plan collision-free in continuous time, relative to the
//! obstacles' paths it was checked against (for a planner: their predicted paths).
//!
//! [`verify`] checks a certificate independently of how it was made: the obstacle side is
//! the exact maximum of `n·c(t) + Σ|n_i| h_i` over the interval (a cubic per path piece: its
//! end points and the roots of its derivative), the trajectory side the Bézier points
//! recomputed from the position spline. No tolerance is granted on either side.

// `!(x >= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cgd_scenario::Obstacle;
use cgd_trajectory::{BSpline, POSITION_CONTROL_POINTS, POSITION_DEGREE};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::hull::segment_hulls;
use crate::planes::SEGMENTS;

/// The hull a certificate's planes bound (the only one written today).
pub const BEZIER_HULL: &str = "bezier";

/// One plane of a certificate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentPlane {
    /// Index into the scenario's obstacles.
    pub obstacle: usize,
    /// Position segment 0..7, flown over `[segment, segment + 1] · t_f / 7`.
    pub segment: usize,
    /// The plane's normal (any length), pointing from the obstacle to the trajectory.
    pub normal: [f64; 3],
    /// `d` in `n·x = d` (m × |n|).
    pub offset: f64,
}

/// Separating planes for every (obstacle, segment) pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Certificate {
    /// Which control points of each segment the planes bound: `bezier`.
    pub hull: String,
    pub planes: Vec<SegmentPlane>,
}

/// Why a certificate does not prove the plan safe; each names the plane at fault.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CertificateError {
    #[error("certificate: hull `{0}` is not known (expected `bezier`)")]
    UnknownHull(String),
    #[error("certificate: the trajectory is not a cubic spline with 10 control points")]
    Trajectory,
    #[error(
        "certificate: {found} planes, but {obstacles} obstacle(s) × 7 segments need {expected}"
    )]
    WrongCount {
        found: usize,
        obstacles: usize,
        expected: usize,
    },
    #[error("certificate: plane {index} names obstacle {obstacle}, segment {segment}, which does not exist")]
    OutOfRange {
        index: usize,
        obstacle: usize,
        segment: usize,
    },
    #[error("certificate: obstacle {obstacle}, segment {segment} has two planes")]
    Duplicate { obstacle: usize, segment: usize },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the plane's normal or offset is not finite and non-zero")]
    Degenerate { obstacle: usize, segment: usize },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the obstacle's box reaches {reach:.6} along the normal, beyond the plane's offset {offset:.6}")]
    ObstacleCrosses {
        obstacle: usize,
        segment: usize,
        reach: f64,
        offset: f64,
    },
    #[error("certificate: obstacle {obstacle}, segment {segment}: Bézier point {point} lies {depth:.3e} on the obstacle's side of the plane")]
    TrajectoryCrosses {
        obstacle: usize,
        segment: usize,
        point: usize,
        depth: f64,
    },
}

/// An obstacle's path and its derivatives at each piece's start, for exact extrema along a
/// direction.
#[derive(Clone, Debug)]
pub struct ObstacleTrack {
    path: BSpline<3>,
    /// Velocity, acceleration and jerk at each path piece's start (what `support` expands
    /// about), evaluated once.
    piece_start_derivatives: Vec<[Vector3<f64>; 3]>,
    half_size: Vector3<f64>,
}

impl ObstacleTrack {
    pub fn new(obstacle: &Obstacle) -> Self {
        let velocity = obstacle.path.derivative();
        let acceleration = velocity.derivative();
        let jerk = acceleration.derivative();
        let h = obstacle.path.segment_duration_s();
        let piece_start_derivatives = (0..obstacle.path.segments())
            .map(|j| {
                let t0 = j as f64 * h;
                [
                    velocity.value_on_segment(j, t0),
                    acceleration.value_on_segment(j, t0),
                    jerk.value_on_segment(j, t0),
                ]
            })
            .collect();
        Self {
            path: obstacle.path.clone(),
            piece_start_derivatives,
            half_size: obstacle.inflated_size * 0.5,
        }
    }

    /// The exact maximum over `t ∈ [t0_s, t1_s]` of `n·x` over the inflated box at time t:
    /// `n·c(t) + Σ|n_i| h_i` (the centre is held at the path's end beyond its horizon).
    pub fn support(&self, normal: &Vector3<f64>, t0_s: f64, t1_s: f64) -> f64 {
        let box_reach = normal.abs().dot(&self.half_size);
        let horizon = self.path.t_final_s();
        let (lo, hi) = (t0_s.min(t1_s).max(0.0), t1_s.max(t0_s).min(horizon));
        if !(lo <= hi) {
            // the whole interval lies beyond the horizon (or is NaN: reach everywhere)
            return if t0_s.is_nan() || t1_s.is_nan() {
                f64::INFINITY
            } else {
                normal.dot(&self.path.value(horizon)) + box_reach
            };
        }
        let pieces = self.path.segments();
        let h = self.path.segment_duration_s();
        let first = ((lo / h) as usize).min(pieces - 1);
        let last = ((hi / h) as usize).min(pieces - 1);
        let mut best = f64::NEG_INFINITY;
        for j in first..=last {
            let a = lo.max(j as f64 * h);
            let b = hi.min((j + 1) as f64 * h);
            if a > b {
                continue;
            }
            let along = |t: f64| normal.dot(&self.path.value_on_segment(j, t));
            best = best.max(along(a)).max(along(b));
            // f'(t0 + τ) = d1 + d2 τ + d3 τ² / 2 about the piece's start t0
            let t0 = j as f64 * h;
            let [velocity, acceleration, jerk] = &self.piece_start_derivatives[j];
            let (d1, d2, d3) = (
                normal.dot(velocity),
                normal.dot(acceleration),
                normal.dot(jerk),
            );
            for tau in quadratic_roots(0.5 * d3, d2, d1) {
                let t = t0 + tau;
                if t > a && t < b {
                    best = best.max(along(t));
                }
            }
        }
        best + box_reach
    }
}

/// Real roots of `a x² + b x + c` (any of a, b may be zero), computed stably.
fn quadratic_roots(a: f64, b: f64, c: f64) -> impl Iterator<Item = f64> {
    let roots = |first: Option<f64>, second: Option<f64>| [first, second].into_iter().flatten();
    let scale = a.abs().max(b.abs()).max(c.abs());
    if scale == 0.0 || !scale.is_finite() {
        return roots(None, None);
    }
    if a.abs() <= 1e-14 * scale {
        return roots((b.abs() > 0.0).then(|| -c / b), None);
    }
    let discriminant = b * b - 4.0 * a * c;
    if discriminant < 0.0 {
        return roots(None, None);
    }
    let q = -0.5 * (b + b.signum() * discriminant.sqrt());
    if q == 0.0 {
        return roots(Some(0.0), None);
    }
    roots(Some(q / a), Some(c / q))
}

/// The 10 position control points of a trajectory's spline, if it has the plan's shape.
pub fn position_points(position: &BSpline<3>) -> Option<[Vector3<f64>; POSITION_CONTROL_POINTS]> {
    if position.degree() != POSITION_DEGREE {
        return None;
    }
    position.control_points().try_into().ok()
}

/// Checks that `certificate` proves `position` clear of every obstacle (see the module doc).
pub fn verify(
    certificate: &Certificate,
    position: &BSpline<3>,
    obstacles: &[Obstacle],
) -> Result<(), CertificateError> {
    if certificate.hull != BEZIER_HULL {
        return Err(CertificateError::UnknownHull(certificate.hull.clone()));
    }
    let q = position_points(position).ok_or(CertificateError::Trajectory)?;
    let expected = obstacles.len() * SEGMENTS;
    if certificate.planes.len() != expected {
        return Err(CertificateError::WrongCount {
            found: certificate.planes.len(),
            obstacles: obstacles.len(),
            expected,
        });
    }
    let mut seen = vec![false; expected];
    for (index, plane) in certificate.planes.iter().enumerate() {
        if plane.obstacle >= obstacles.len() || plane.segment >= SEGMENTS {
            return Err(CertificateError::OutOfRange {
                index,
                obstacle: plane.obstacle,
                segment: plane.segment,
            });
        }
        let slot = plane.obstacle * SEGMENTS + plane.segment;
        if seen[slot] {
            return Err(CertificateError::Duplicate {
                obstacle: plane.obstacle,
                segment: plane.segment,
            });
        }
        seen[slot] = true;
    }
    let hulls = segment_hulls(&q);
    let tracks: Vec<ObstacleTrack> = obstacles.iter().map(ObstacleTrack::new).collect();
    let h = position.segment_duration_s();
    for plane in &certificate.planes {
        let (o, s) = (plane.obstacle, plane.segment);
        let normal = Vector3::from(plane.normal);
        let finite = normal.iter().all(|v| v.is_finite()) && plane.offset.is_finite();
        if !finite || normal.norm() == 0.0 {
            return Err(CertificateError::Degenerate {
                obstacle: o,
                segment: s,
            });
        }
        let reach = tracks[o].support(&normal, s as f64 * h, (s + 1) as f64 * h);
        if !(reach <= plane.offset) {
            return Err(CertificateError::ObstacleCrosses {
                obstacle: o,
                segment: s,
                reach,
                offset: plane.offset,
            });
        }
        for (point, b) in hulls[s].iter().enumerate() {
            let value = normal.dot(b);
            if !(value >= plane.offset) {
                return Err(CertificateError::TrajectoryCrosses {
                    obstacle: o,
                    segment: s,
                    point,
                    depth: (plane.offset - value) / normal.norm(),
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::distribution::fit_path;
    use cgd_scenario::OBSTACLE_PATH_HORIZON_S;
    use proptest::prelude::*;

    fn line(t_final_s: f64, y_m: f64) -> BSpline<3> {
        let points = (0..10)
            .map(|i| Vector3::new(3.0 * (i as f64 / 9.0), y_m, 0.0))
            .collect();
        BSpline::new(3, t_final_s, points).unwrap()
    }

    fn planes_below(obstacle_top_y: f64) -> Certificate {
        Certificate {
            hull: BEZIER_HULL.into(),
            planes: (0..SEGMENTS)
                .map(|segment| SegmentPlane {
                    obstacle: 0,
                    segment,
                    normal: [0.0, 1.0, 0.0],
                    offset: obstacle_top_y,
                })
                .collect(),
        }
    }

    #[test]
    fn a_valid_certificate_passes_and_each_fault_is_named() {
        let obstacle = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::repeat(1.0));
        let path = line(3.0, 0.6);
        let good = planes_below(0.55);
        assert_eq!(
            verify(&good, &path, std::slice::from_ref(&obstacle)),
            Ok(())
        );
        // the plane cuts the box
        let cut = planes_below(0.45);
        assert!(matches!(
            verify(&cut, &path, std::slice::from_ref(&obstacle)),
            Err(CertificateError::ObstacleCrosses { segment: 0, .. })
        ));
        // the trajectory crosses the plane on segment 3 only
        let mut bent = path.clone();
        bent.control_points_mut()[5].y = 0.4;
        match verify(&good, &bent, std::slice::from_ref(&obstacle)) {
            Err(CertificateError::TrajectoryCrosses { segment, .. }) => {
                assert!((2..=5).contains(&segment))
            }
            other => panic!("{other:?}"),
        }
        let mut short = good.clone();
        short.planes.pop();
        assert!(matches!(
            verify(&short, &path, std::slice::from_ref(&obstacle)),
            Err(CertificateError::WrongCount { found: 6, .. })
        ));
        let mut twice = good.clone();
        twice.planes[6].segment = 5;
        assert!(matches!(
            verify(&twice, &path, std::slice::from_ref(&obstacle)),
            Err(CertificateError::Duplicate { segment: 5, .. })
        ));
        let mut nan = good.clone();
        nan.planes[2].normal = [f64::NAN, 1.0, 0.0];
        assert!(matches!(
            verify(&nan, &path, std::slice::from_ref(&obstacle)),
            Err(CertificateError::Degenerate { segment: 2, .. })
        ));
        let mut zero = good.clone();
        zero.planes[2].normal = [0.0; 3];
        zero.planes[2].offset = 0.0;
        assert!(verify(&zero, &path, std::slice::from_ref(&obstacle)).is_err());
        // two obstacles need 14 planes
        assert!(matches!(
            verify(&good, &path, &[obstacle.clone(), obstacle]),
            Err(CertificateError::WrongCount { expected: 14, .. })
        ));
    }

    proptest! {
        /// The exact support bounds the moving box at every sampled instant, and is attained
        /// (to sampling accuracy) by some instant.
        #[test]
        fn support_is_the_maximum_over_the_interval(
            ax in -1.0..1.0f64, ay in -1.0..1.0f64, w in 0.2..3.0f64, phase in 0.0..6.3f64,
            nx in -1.0..1.0f64, ny in -1.0..1.0f64, nz in -1.0..1.0f64,
            t0 in 0.0..11.0f64, length in 0.0..3.0f64,
        ) {
            let path = fit_path(|t| Vector3::new(
                2.0 + ax * (w * t + phase).sin(),
                ay * (0.5 * w * t).cos(),
                0.3 * t,
            )).unwrap();
            let obstacle = Obstacle { inflated_size: Vector3::new(1.0, 0.8, 0.6), path };
            let track = ObstacleTrack::new(&obstacle);
            let n = Vector3::new(nx, ny, nz);
            let t1 = t0 + length;
            let support = track.support(&n, t0, t1);
            let reach = n.abs().dot(&(obstacle.inflated_size * 0.5));
            let mut sampled = f64::NEG_INFINITY;
            for k in 0..=2000 {
                let t = t0 + length * k as f64 / 2000.0;
                let x = n.dot(&obstacle.center_at(t.min(OBSTACLE_PATH_HORIZON_S))) + reach;
                prop_assert!(x <= support + 1e-9, "t {t}: {x} > {support}");
                sampled = sampled.max(x);
            }
            let speed = 10.0 * n.norm();
            prop_assert!(support <= sampled + speed * length / 2000.0 + 1e-9);
        }
    }

    #[test]
    fn quadratic_roots_are_roots() {
        for (a, b, c) in [
            (1.0, -3.0, 2.0),
            (0.0, 2.0, -1.0),
            (1e-20, 2.0, -1.0),
            (2.0, 0.0, 1.0),
        ] {
            for r in quadratic_roots(a, b, c) {
                assert!((a * r * r + b * r + c).abs() < 1e-9, "{a} {b} {c}: {r}");
            }
        }
        assert_eq!(quadratic_roots(2.0, 0.0, 1.0).count(), 0);
        assert_eq!(quadratic_roots(1.0, -3.0, 2.0).count(), 2);
    }
}
