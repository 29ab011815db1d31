//! The safety certificate of a plan: for every obstacle and every one of the trajectory's 7
//! position segments, a plane `n·x = d` with the segment's 4 Bézier control points on the far
//! side (`n·b ≥ d`) and the obstacle's inflated box on the near side (`n·x ≤ d`) at every
//! instant of the segment's time interval. The segment lies in the hull of its Bézier points,
//! so a valid certificate proves the plan collision-free in continuous time, relative to the
//! obstacles' paths it was checked against (for a planner: their predicted paths).
//!
//! An obstacle whose box grows with the prediction's age ([`cgd_scenario::Growth`]) is taken,
//! over each segment's interval, at its largest: the box at the interval's end. The certificate
//! states the growth it assumed for each such obstacle (`growth`), and [`verify`] refuses one
//! whose stated growth does not cover the obstacle's (a certificate made for a smaller box
//! proves nothing about a larger one); the planes are checked against the stated growth, which
//! then holds the obstacle's box at every instant.
//!
//! [`verify`] checks a certificate independently of how it was made: the obstacle side is
//! the exact maximum of `n·c(t) + Σ|n_i| h_i` over the interval (a cubic per path piece: its
//! end points and the roots of its derivative), the trajectory side the Bézier points
//! recomputed from the position spline. No tolerance is granted on either side, and the
//! arithmetic cannot overflow into a false proof: each plane is first scaled by a power of
//! two (exactly: the same plane) so that its largest normal component lies in [1, 2), every
//! intermediate value must be finite, and the gap the plane leaves between the box and the
//! Bézier points must exceed what rounding could hide ([`ROUNDING_RELATIVE`]). A plane that
//! fails any of these is refused, so a certificate that verifies proves the plan
//! collision-free.

// `!(x >= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cgd_scenario::{Growth, Obstacle};
use cgd_trajectory::{BSpline, POSITION_CONTROL_POINTS, POSITION_DEGREE};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::hull::segment_hulls;
use crate::planes::SEGMENTS;

pub mod far;
pub use far::{far_plane, FarPlane, FAR_GAP_M};

/// The hull a certificate's planes bound (the only one written today).
pub const BEZIER_HULL: &str = "bezier";

/// The rounding allowance of [`verify`], relative: a plane must leave a gap of at least
/// `1e-13 · (1 + ‖n‖₁ · X)` between the obstacle's box and the segment's Bézier points, `n`
/// the scaled normal and `X` the largest coordinate involved (trajectory control points, path
/// control points plus the box's half sides). The floating-point error of the dot products,
/// the Bézier points and the support is below 1e-14 of that scale, so a gap the check finds
/// is a real one. Planes cgd writes leave 1e-9 m beyond the exact support.
pub const ROUNDING_RELATIVE: f64 = 1e-13;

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
    /// One plane for the whole plan for each obstacle it cannot reach (the broad phase:
    /// [`far`]); such an obstacle has no segment planes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub far: Vec<FarPlane>,
    /// The growth the planes assumed for each obstacle whose box grows (absent: none grows).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub growth: Vec<AssumedGrowth>,
}

/// The growth a certificate assumed for one obstacle (per-axis coefficients of its half
/// sides, as a scenario's `growth`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AssumedGrowth {
    /// Index into the scenario's obstacles.
    pub obstacle: usize,
    /// m/s per axis.
    pub speed_m_s: [f64; 3],
    /// m/s² per axis.
    pub acceleration_m_s2: [f64; 3],
}

impl AssumedGrowth {
    fn growth(&self) -> Growth {
        Growth {
            speed_m_s: Vector3::from(self.speed_m_s),
            acceleration_m_s2: Vector3::from(self.acceleration_m_s2),
        }
    }
}

impl Certificate {
    /// A Bézier-hull certificate of `planes` that states the growth of every obstacle of
    /// `obstacles` whose box grows.
    pub fn new(planes: Vec<SegmentPlane>, obstacles: &[Obstacle]) -> Self {
        Self::with_far(planes, Vec::new(), obstacles)
    }

    /// [`Certificate::new`] with far planes for the obstacles `planes` leaves out.
    pub fn with_far(planes: Vec<SegmentPlane>, far: Vec<FarPlane>, obstacles: &[Obstacle]) -> Self {
        let v = |v: &Vector3<f64>| [v.x, v.y, v.z];
        Self {
            hull: BEZIER_HULL.into(),
            planes,
            far,
            growth: obstacles
                .iter()
                .enumerate()
                .filter(|(_, o)| !o.growth.is_none())
                .map(|(obstacle, o)| AssumedGrowth {
                    obstacle,
                    speed_m_s: v(&o.growth.speed_m_s),
                    acceleration_m_s2: v(&o.growth.acceleration_m_s2),
                })
                .collect(),
        }
    }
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
    #[error("certificate: growth entry {index} names obstacle {obstacle}, which does not exist or has another entry")]
    GrowthOutOfRange { index: usize, obstacle: usize },
    #[error("certificate: obstacle {obstacle}'s box grows by {required}, but the certificate assumed {assumed} (a growth entry must cover the scenario's, coefficient by coefficient, and be finite and non-negative)")]
    GrowthNotCovered {
        obstacle: usize,
        required: String,
        assumed: String,
    },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the plane's normal or offset is not finite and non-zero, or its offset is out of scale with its normal")]
    Degenerate { obstacle: usize, segment: usize },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the obstacle's box reaches {reach:.6} m along the unit normal, beyond the plane at {offset:.6} m")]
    ObstacleCrosses {
        obstacle: usize,
        segment: usize,
        /// m along the unit normal
        reach: f64,
        /// m along the unit normal
        offset: f64,
    },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the check's arithmetic leaves the finite numbers (the {what}), so the plane proves nothing")]
    NotFinite {
        obstacle: usize,
        segment: usize,
        what: &'static str,
    },
    #[error("certificate: obstacle {obstacle}, segment {segment}: the plane leaves {gap_m:.3e} m between the box and the Bézier points, less than the {allowance_m:.3e} m rounding could hide")]
    TooClose {
        obstacle: usize,
        segment: usize,
        gap_m: f64,
        allowance_m: f64,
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
    growth: Growth,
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
            growth: obstacle.growth,
        }
    }

    /// The half sides of the box at its largest over an interval ending at `t1_s` (m).
    fn half_size_until(&self, t1_s: f64) -> Vector3<f64> {
        self.half_size + self.growth.extra_half_m(t1_s)
    }

    /// An upper bound of the exact maximum over `t ∈ [t0_s, t1_s]` of `n·x` over the inflated
    /// box at time t: `max_t n·c(t) + Σ|n_i| h_i(t1)` (the centre is held at the path's end
    /// beyond its horizon; a growing box is taken at the interval's end, its largest; without
    /// growth the bound is the exact maximum).
    ///
    /// Any non-finite intermediate value (a NaN from `inf − inf`, say) makes it `+∞`: never a
    /// reach smaller than the true one.
    pub fn support(&self, normal: &Vector3<f64>, t0_s: f64, t1_s: f64) -> f64 {
        let box_reach = normal.abs().dot(&self.half_size_until(t0_s.max(t1_s)));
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
            // `f64::max` drops a NaN: one would otherwise vanish from the maximum
            let (at_a, at_b) = (along(a), along(b));
            if !(at_a.is_finite() && at_b.is_finite()) {
                return f64::INFINITY;
            }
            best = best.max(at_a).max(at_b);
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
                    let at_t = along(t);
                    if !at_t.is_finite() {
                        return f64::INFINITY;
                    }
                    best = best.max(at_t);
                }
            }
        }
        let reach = best + box_reach;
        if reach.is_nan() {
            f64::INFINITY
        } else {
            reach
        }
    }

    /// The largest coordinate the box can take until `t1_s`: the path's control points (the
    /// centre stays in their hull) plus the largest half side then.
    fn coordinate_bound(&self, t1_s: f64) -> f64 {
        let centre = self
            .path
            .control_points()
            .iter()
            .flat_map(|p| p.iter().map(|v| v.abs()))
            .fold(0.0f64, f64::max);
        centre + self.half_size_until(t1_s).amax()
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
    let found = certificate.planes.len() + certificate.far.len() * SEGMENTS;
    if found != expected {
        return Err(CertificateError::WrongCount {
            found,
            obstacles: obstacles.len(),
            expected,
        });
    }
    let mut seen = vec![false; expected];
    for plane in &certificate.far {
        if plane.obstacle >= obstacles.len() {
            return Err(CertificateError::OutOfRange {
                index: certificate.planes.len(),
                obstacle: plane.obstacle,
                segment: SEGMENTS,
            });
        }
        for segment in 0..SEGMENTS {
            let slot = plane.obstacle * SEGMENTS + segment;
            if seen[slot] {
                return Err(CertificateError::Duplicate {
                    obstacle: plane.obstacle,
                    segment,
                });
            }
            seen[slot] = true;
        }
    }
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
    let assumed = assumed_growth(certificate, obstacles)?;
    let hulls = segment_hulls(&q);
    let trajectory_bound = q
        .iter()
        .flat_map(|p| p.iter().map(|v| v.abs()))
        .fold(0.0f64, f64::max);
    for plane in &certificate.far {
        let o = plane.obstacle;
        far::verify_far(
            plane,
            &obstacles[o],
            assumed[o],
            &hulls,
            trajectory_bound,
            position.t_final_s(),
        )?;
    }
    // the exact tracks of the obstacles with segment planes only
    let mut tracks: Vec<Option<ObstacleTrack>> = vec![None; obstacles.len()];
    for plane in &certificate.planes {
        let o = plane.obstacle;
        if tracks[o].is_none() {
            tracks[o] = Some(ObstacleTrack::new(
                &obstacles[o].clone().with_growth(assumed[o]),
            ));
        }
    }
    let h = position.segment_duration_s();
    for plane in &certificate.planes {
        let (o, s) = (plane.obstacle, plane.segment);
        let not_finite = |what| CertificateError::NotFinite {
            obstacle: o,
            segment: s,
            what,
        };
        let (normal, offset) = scaled_plane(plane).ok_or(CertificateError::Degenerate {
            obstacle: o,
            segment: s,
        })?;
        // |n| is in [1, 2√3]: metres along the unit normal for the messages
        let length = normal.norm();
        let Some(track) = tracks[o].as_ref() else {
            return Err(CertificateError::OutOfRange {
                index: 0,
                obstacle: o,
                segment: s,
            });
        };
        let reach = track.support(&normal, s as f64 * h, (s + 1) as f64 * h);
        if !reach.is_finite() {
            return Err(not_finite("obstacle's reach along the normal"));
        }
        if !(reach <= offset) {
            return Err(CertificateError::ObstacleCrosses {
                obstacle: o,
                segment: s,
                reach: reach / length,
                offset: offset / length,
            });
        }
        let mut nearest = f64::INFINITY;
        for (point, b) in hulls[s].iter().enumerate() {
            let value = normal.dot(b);
            if !value.is_finite() {
                return Err(not_finite("trajectory's Bézier points along the normal"));
            }
            if !(value >= offset) {
                return Err(CertificateError::TrajectoryCrosses {
                    obstacle: o,
                    segment: s,
                    point,
                    depth: (offset - value) / length,
                });
            }
            nearest = nearest.min(value);
        }
        let scale =
            normal.lp_norm(1) * trajectory_bound.max(track.coordinate_bound((s + 1) as f64 * h));
        let allowance = ROUNDING_RELATIVE * (1.0 + scale);
        if !allowance.is_finite() {
            return Err(not_finite("rounding allowance"));
        }
        if !(nearest - reach >= allowance) {
            return Err(CertificateError::TooClose {
                obstacle: o,
                segment: s,
                gap_m: (nearest - reach) / length,
                allowance_m: allowance / length,
            });
        }
    }
    Ok(())
}

/// The growth the certificate assumed for each obstacle: its entry's (none without an entry), after checking that every entry names a distinct obstacle and covers that
/// obstacle's own growth.
fn assumed_growth(
    certificate: &Certificate,
    obstacles: &[Obstacle],
) -> Result<Vec<Growth>, CertificateError> {
    let mut assumed: Vec<Growth> = vec![Growth::NONE; obstacles.len()];
    let mut stated = vec![false; obstacles.len()];
    for (index, entry) in certificate.growth.iter().enumerate() {
        let o = entry.obstacle;
        if o >= obstacles.len() || stated[o] {
            return Err(CertificateError::GrowthOutOfRange { index, obstacle: o });
        }
        stated[o] = true;
        assumed[o] = entry.growth();
    }
    let describe = |g: &Growth| {
        format!(
            "speed_m_s {:?}, acceleration_m_s2 {:?}",
            g.speed_m_s.as_slice(),
            g.acceleration_m_s2.as_slice()
        )
    };
    for (o, (original, taken)) in obstacles.iter().zip(&assumed).enumerate() {
        if taken.invalid_field().is_some() || !taken.covers(&original.growth) {
            return Err(CertificateError::GrowthNotCovered {
                obstacle: o,
                required: describe(&original.growth),
                assumed: describe(taken),
            });
        }
    }
    Ok(assumed)
}

/// `plane` scaled by a power of two so that its normal's largest component lies in [1, 2):
/// the same plane (but for a component so small it underflows: then the check judges the
/// scaled plane, which proves as much if it holds), and, the factor being a power of two,
/// every product and sum of the check rounds exactly as it would unscaled, so the planes cgd
/// writes (unit normals) are judged as before. `None` for a non-finite or zero normal, a non-finite offset, or an offset that
/// leaves the finite numbers when scaled (it lies beyond any box and any trajectory).
fn scaled_plane(plane: &SegmentPlane) -> Option<(Vector3<f64>, f64)> {
    let normal = Vector3::from(plane.normal);
    if !(normal.iter().all(|v| v.is_finite()) && plane.offset.is_finite()) {
        return None;
    }
    let largest = normal.amax();
    if largest == 0.0 {
        return None;
    }
    // largest = m · 2^e with m in [1, 2); log2 is exact enough to land within one of e
    let mut exponent = largest.log2().floor() as i32;
    while times_power_of_two(largest, -exponent) >= 2.0 {
        exponent += 1;
    }
    while times_power_of_two(largest, -exponent) < 1.0 {
        exponent -= 1;
    }
    let scaled = normal.map(|v| times_power_of_two(v, -exponent));
    let offset = times_power_of_two(plane.offset, -exponent);
    (scaled.iter().all(|v| v.is_finite()) && offset.is_finite()).then_some((scaled, offset))
}

/// `x · 2^k` (in steps that keep every factor a finite power of two).
fn times_power_of_two(mut x: f64, mut k: i32) -> f64 {
    while k != 0 {
        let step = k.clamp(-1000, 1000);
        x *= 2f64.powi(step);
        k -= step;
    }
    x
}

#[cfg(test)]
mod tests;
