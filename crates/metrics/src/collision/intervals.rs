//! The exact test's pieces of time: the window split at both splines' knots into intervals on
//! which the relative position `r(τ)` is one polynomial per axis ([`Interval`]), the box's
//! growth there, and the face functions `r ∓ g` with their monotone pieces ([`Faces`],
//! [`FacePieces`]).

use cgd_scenario::Obstacle;
use cgd_trajectory::BSpline;

use super::poly::{MonotonePieces, Poly, MAX_COEFFICIENTS};
use super::{CollisionWindow, ExactCollisionError};

/// A piece of `[0, t_final]` on which neither spline has a knot: `r(τ) = p − c` per axis, in
/// the local time `τ ∈ [0, length_s]` from `start_s`, and the box's growth `g(τ)` there.
pub(super) struct Interval {
    pub(super) start_s: f64,
    pub(super) length_s: f64,
    pub(super) relative_m: [Poly; 3],
    /// What each half side has grown by, in local time; None when the box keeps its size.
    pub(super) growth_m: Option<[Poly; 3]>,
}

impl Interval {
    pub(super) fn relative_at(&self, tau_s: f64) -> [f64; 3] {
        std::array::from_fn(|axis| self.relative_m[axis].eval(tau_s))
    }

    /// The half sides at local time `tau_s` (m).
    pub(super) fn half_at(&self, half_size_m: &[f64; 3], tau_s: f64) -> [f64; 3] {
        match &self.growth_m {
            None => *half_size_m,
            Some(g) => std::array::from_fn(|axis| half_size_m[axis] + g[axis].eval(tau_s)),
        }
    }
}

/// The face functions of one interval: `upper = r − g` (inside while below `+h0`) and
/// `lower = r + g` (inside while above `−h0`) per axis; with no growth both are `r`.
pub(super) struct Faces {
    pub(super) upper_m: [Poly; 3],
    pub(super) lower_m: [Poly; 3],
}

impl Faces {
    pub(super) fn of(interval: &Interval) -> Self {
        let r = &interval.relative_m;
        match &interval.growth_m {
            None => Self {
                upper_m: *r,
                lower_m: *r,
            },
            Some(g) => Self {
                upper_m: std::array::from_fn(|axis| r[axis] - g[axis]),
                lower_m: std::array::from_fn(|axis| r[axis] + g[axis]),
            },
        }
    }

    /// `σ r − g` on `axis` for the sign `σ` (±1): the term whose distance to `h0` is the
    /// depth (inside) or the gap (outside).
    pub(super) fn signed(&self, axis: usize, sign: f64) -> Poly {
        if sign > 0.0 {
            self.upper_m[axis]
        } else {
            self.lower_m[axis].scale(-1.0)
        }
    }

    /// A lower bound on the squared distance to the box over the interval, from the Bernstein
    /// enclosure of each face function; 0 when the interval may be inside.
    pub(super) fn clearance_lower_bound_sq_m2(&self, length_s: f64, half_size_m: &[f64; 3]) -> f64 {
        (0..3)
            .map(|axis| {
                let (low_m, _) = self.upper_m[axis].range_on(length_s);
                let (_, high_m) = self.lower_m[axis].range_on(length_s);
                let gap_m = (low_m - half_size_m[axis])
                    .max(-half_size_m[axis] - high_m)
                    .max(0.0);
                gap_m * gap_m
            })
            .sum()
    }
}

/// The monotone pieces of an interval's face functions, found only for the intervals solved;
/// with no growth all three are the pieces of `r`.
pub(super) struct FacePieces {
    pub(super) upper: [MonotonePieces; 3],
    pub(super) lower: [MonotonePieces; 3],
    /// Pieces of `r` itself (its sign changes split the sub-intervals).
    pub(super) relative: [MonotonePieces; 3],
}

impl FacePieces {
    pub(super) fn of(interval: &Interval, faces: &Faces) -> Self {
        let length_s = interval.length_s;
        let r = &interval.relative_m;
        let relative: [MonotonePieces; 3] =
            std::array::from_fn(|axis| r[axis].monotone_pieces(0.0, length_s));
        if interval.growth_m.is_none() {
            return Self {
                upper: relative,
                lower: relative,
                relative,
            };
        }
        Self {
            upper: std::array::from_fn(|axis| faces.upper_m[axis].monotone_pieces(0.0, length_s)),
            lower: std::array::from_fn(|axis| faces.lower_m[axis].monotone_pieces(0.0, length_s)),
            relative,
        }
    }

    /// The monotone pieces of [`Faces::signed`] (the same critical points).
    pub(super) fn signed(&self, axis: usize, sign: f64) -> &MonotonePieces {
        if sign > 0.0 {
            &self.upper[axis]
        } else {
            &self.lower[axis]
        }
    }
}

/// Time of knot `k` of a clamped uniform spline with `segments` segments over `[0, t_final_s]`,
/// computed as [`cgd_trajectory::clamped_uniform_knots`] does.
pub(super) fn knot_time_s(t_final_s: f64, k: usize, segments: usize) -> f64 {
    t_final_s * k as f64 / segments as f64
}

/// One polynomial per axis for each segment of `spline`, in the local time from the segment's
/// start knot: Taylor coefficients `f^(k)(t_s) / k!` from the derivative splines, each taken on
/// its own segment (so a knot's jerk jump never leaks into the neighbour).
pub(super) fn segment_polynomials(
    spline: &BSpline<3>,
) -> Result<Vec<[Poly; 3]>, ExactCollisionError> {
    let degree = spline.degree();
    let segments = spline.segments();
    let t_final_s = spline.t_final_s();
    let mut taylor = vec![[[0.0; MAX_COEFFICIENTS]; 3]; segments];
    let mut derivative = spline.clone();
    let mut factorial = 1.0;
    for order in 0..=degree {
        if order > 0 {
            derivative = derivative.derivative();
            factorial *= order as f64;
        }
        let last_piece = derivative.segments() - 1;
        for (segment, coefficients) in taylor.iter_mut().enumerate() {
            let start_s = knot_time_s(t_final_s, segment, segments);
            let value = derivative.value_on_segment(segment.min(last_piece), start_s) / factorial;
            for axis in 0..3 {
                coefficients[axis][order] = value[axis];
            }
        }
    }
    let mut polys = vec![[Poly::ZERO; 3]; segments];
    for (segment, coefficients) in polys.iter_mut().zip(&taylor) {
        for (poly, axis_coefficients) in segment.iter_mut().zip(coefficients) {
            let Some(built) = Poly::from_coefficients(&axis_coefficients[..=degree]) else {
                return Err(ExactCollisionError::DegreeTooHigh {
                    which: "trajectory or obstacle path",
                    degree,
                });
            };
            *poly = built;
        }
    }
    Ok(polys)
}

/// Splits the window `[from_s, until_s]` at both splines' knots (the obstacle's shifted by the
/// window's offset), the trajectory's end (after which it is held) and the obstacle's horizon,
/// and forms `r(τ)` on each piece.
pub(super) fn relative_intervals(
    position: &BSpline<3>,
    obstacle: &Obstacle,
    window: &CollisionWindow,
) -> Result<Vec<Interval>, ExactCollisionError> {
    let t_final_s = position.t_final_s();
    let horizon_s = obstacle.path.t_final_s();
    let offset_s = window.obstacle_time_offset_s;
    let trajectory_pieces = segment_polynomials(position)?;
    let obstacle_pieces = segment_polynomials(&obstacle.path)?;
    let trajectory_segments = trajectory_pieces.len();
    let obstacle_segments = obstacle_pieces.len();
    let held_center_m = obstacle.center_at(horizon_s);
    let held: [Poly; 3] = std::array::from_fn(|axis| Poly::constant(held_center_m[axis]));
    let end_point_m = position.value(t_final_s);
    let hover: [Poly; 3] = std::array::from_fn(|axis| Poly::constant(end_point_m[axis]));

    let mut intervals = Vec::with_capacity(trajectory_segments + obstacle_segments + 2);
    // segment == count: beyond the end (trajectory held at its end point, centre at the horizon)
    let mut trajectory_segment = 0;
    let mut obstacle_segment = 0;
    let mut start_s = window.from_s;
    // skip the pieces that end before the window starts
    while trajectory_segment < trajectory_segments
        && knot_time_s(t_final_s, trajectory_segment + 1, trajectory_segments) <= start_s
    {
        trajectory_segment += 1;
    }
    while obstacle_segment < obstacle_segments
        && knot_time_s(horizon_s, obstacle_segment + 1, obstacle_segments) - offset_s <= start_s
    {
        obstacle_segment += 1;
    }
    while start_s < window.until_s {
        let next_trajectory_knot_s = if trajectory_segment < trajectory_segments {
            knot_time_s(t_final_s, trajectory_segment + 1, trajectory_segments)
        } else {
            f64::INFINITY
        };
        let next_obstacle_knot_s = if obstacle_segment < obstacle_segments {
            knot_time_s(horizon_s, obstacle_segment + 1, obstacle_segments) - offset_s
        } else {
            f64::INFINITY
        };
        let end_s = next_trajectory_knot_s
            .min(next_obstacle_knot_s)
            .min(window.until_s);
        if end_s > start_s {
            let center: [Poly; 3] = if obstacle_segment < obstacle_segments {
                let obstacle_start_s = knot_time_s(horizon_s, obstacle_segment, obstacle_segments);
                obstacle_pieces[obstacle_segment]
                    .map(|p| p.shifted(start_s + offset_s - obstacle_start_s))
            } else {
                held
            };
            let trajectory: [Poly; 3] = if trajectory_segment < trajectory_segments {
                let trajectory_start_s =
                    knot_time_s(t_final_s, trajectory_segment, trajectory_segments);
                trajectory_pieces[trajectory_segment]
                    .map(|p| p.shifted(start_s - trajectory_start_s))
            } else {
                hover
            };
            let relative_m: [Poly; 3] = std::array::from_fn(|axis| trajectory[axis] - center[axis]);
            if !relative_m.iter().all(Poly::is_finite) {
                return Err(ExactCollisionError::NonFinite(
                    "relative polynomial (arithmetic overflow)",
                ));
            }
            let growth_m = (!obstacle.growth.is_none()).then(|| {
                let t0_s = (start_s + offset_s).max(0.0);
                let (v, a) = (obstacle.growth.speed_m_s, obstacle.growth.acceleration_m_s2);
                std::array::from_fn(|axis| {
                    Poly::from_coefficients(&[
                        v[axis] * t0_s + 0.5 * a[axis] * t0_s * t0_s,
                        v[axis] + a[axis] * t0_s,
                        0.5 * a[axis],
                    ])
                    .expect("3 coefficients fit a Poly")
                })
            });
            if growth_m
                .as_ref()
                .is_some_and(|g: &[Poly; 3]| !g.iter().all(Poly::is_finite))
            {
                return Err(ExactCollisionError::NonFinite(
                    "growth polynomial (arithmetic overflow)",
                ));
            }
            intervals.push(Interval {
                start_s,
                length_s: end_s - start_s,
                relative_m,
                growth_m,
            });
        }
        if next_trajectory_knot_s <= end_s {
            trajectory_segment += 1;
        }
        if next_obstacle_knot_s <= end_s {
            obstacle_segment += 1;
        }
        if end_s <= start_s && next_trajectory_knot_s > end_s && next_obstacle_knot_s > end_s {
            break;
        }
        start_s = end_s;
    }
    Ok(intervals)
}
