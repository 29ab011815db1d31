//! The exact continuous-time collision test of a trajectory's position spline against one moving
//! obstacle box ([`exact_collision`]), the [`CollisionReport`] it returns, and how reports of
//! several obstacles combine ([`CollisionReport::merge`]). The polynomial helper it runs on
//! lives in [`poly`], the property tests against sampled checks in `collision/tests.rs`.
//!
//! # Method
//!
//! `[0, t_final]` is split at the union of the trajectory's knots, the obstacle path's knots
//! before `t_final`, and the obstacle's horizon (after which its centre is held at the path's
//! end, as [`cgd_scenario::Obstacle::center_at`] does). On each such interval the relative
//! position `r(τ) = p − c` is one polynomial per axis in the local time `τ = t − t_start`
//! (Taylor coefficients of each spline segment at its start knot, shifted to the interval's
//! start: no polynomial is ever evaluated at a large global time, so plans of 1e3 s are as well
//! conditioned as plans of 1 s). Per axis, every root of `r_i − h_i`, `r_i + h_i` and `r_i` in
//! the interval is found ([`poly`]: the roots of `r_i'` split it into monotone pieces, then one
//! bracketed Newton solve per crossing, to [`ROOT_TOLERANCE_S`]). Between consecutive roots every
//! axis's in/out state and every sign is constant, so the midpoint decides whether a
//! sub-interval lies inside (`|r_i| < h_i` on all three axes, strict, as
//! [`cgd_scenario::Obstacle::contains`]; touching the boundary is not a collision). On inside
//! sub-intervals the penetration `min_i (h_i − |r_i|)` peaks at an end, at a root of some `r_i'`,
//! or where two axes' terms are equal (roots of `(h_i − σ_i r_i) − (h_j − σ_j r_j)`, signs `σ`
//! fixed there); on outside ones the squared distance `Σ_{outside i} (σ_i r_i − h_i)²` is one
//! polynomial, smallest at an end or at a root of its derivative (for a single outside axis,
//! at a root of that `r_i'`). Every candidate is evaluated, so each reported number is exact up
//! to the root tolerance and floating-point rounding, not up to a sampling period.
//!
//! A box that grows with the prediction's age ([`cgd_scenario::Growth`]) has half sides
//! `h_i(τ) = h0_i + g_i(τ)`, `g_i` a quadratic in the obstacle's time: the same method runs on
//! the face functions `r_i − g_i` (crossing `+h0_i`) and `r_i + g_i` (crossing `−h0_i`), and each
//! `σ_i r_i` above becomes `σ_i r_i − g_i` — still polynomials, so the test stays exact. With no
//! growth the face functions are `r_i` itself and the arithmetic is the same as without it.
//!
//! Intervals whose Bernstein enclosure of `r` keeps them farther from the box than the best
//! clearance already known (the distances at all interval ends are computed first) cannot hold
//! a collision or the minimum and are skipped: on a typical plan only the intervals near the
//! obstacle are solved.
//!
//! # Invalid input
//!
//! A non-finite control point or size, a negative size, a spline degree above
//! [`MAX_SPLINE_DEGREE`], or arithmetic that overflows is refused by [`try_exact_collision`]
//! with an [`ExactCollisionError`] naming the cause; [`exact_collision`] then returns
//! [`CollisionReport::undecided`] — a collision over the whole span (first inside at 0, time
//! inside `t_final`, infinite penetration, zero clearance) — so a NaN plan is never ranked as
//! feasible. Every loop is bounded (the root finder caps its iterations), so no input can hang.

mod intervals;
pub mod poly;

use cgd_scenario::Obstacle;
use cgd_trajectory::BSpline;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use intervals::{relative_intervals, FacePieces, Faces, Interval};
use poly::{Poly, MAX_COEFFICIENTS};

/// Root tolerance of the test (s): every boundary crossing is bracketed to within this width in
/// local interval time (or to adjacent floating-point numbers, which for intervals shorter than
/// ~4e3 s are closer than this). Well below the 1e-9 s the reports promise.
pub const ROOT_TOLERANCE_S: f64 = poly::ROOT_TOLERANCE;

/// Highest spline degree the test handles (its squared distance, of degree `2 × degree`, must
/// fit a [`Poly`]); the trajectory and the obstacle path are cubic.
pub const MAX_SPLINE_DEGREE: usize = (MAX_COEFFICIENTS - 1) / 2;

/// What the exact test found for one trajectory against one obstacle over [0, t_final].
///
/// The inside set is open, so `first_inside_s` is where the first inside stretch begins: the
/// position is on a face at that instant and strictly inside just after. A tangent touch gives a
/// clearance of a rounding error (~1e-16 m) rather than an exact 0. [`CollisionReport::CLEAR`]
/// and [`CollisionReport::undecided`] hold infinities, which `serde_json` writes as `null` and
/// cannot read back; reports of valid inputs are finite and round-trip.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollisionReport {
    pub collision: bool,
    /// first instant strictly inside the inflated box (s), None if never
    pub first_inside_s: Option<f64>,
    /// total time strictly inside (s)
    pub time_inside_s: f64,
    /// deepest penetration: the largest, over time, distance the position would have to move to
    /// leave the box, i.e. max_t min_i (h_i - |r_i(t)|), 0 if never inside (m)
    pub max_penetration_m: f64,
    /// smallest Euclidean distance from the position to the box over [0, t_final]; 0 if it ever
    /// enters or touches (m)
    pub min_clearance_m: f64,
}

impl CollisionReport {
    /// The identity of [`CollisionReport::merge`]: no obstacle at all (no collision, infinite
    /// clearance).
    pub const CLEAR: CollisionReport = CollisionReport {
        collision: false,
        first_inside_s: None,
        time_inside_s: 0.0,
        max_penetration_m: 0.0,
        min_clearance_m: f64::INFINITY,
    };

    /// The same as [`CollisionReport::CLEAR`].
    pub fn none() -> Self {
        Self::CLEAR
    }

    /// What [`exact_collision`] reports when the input cannot be tested (non-finite, negative
    /// size, …): the worst case, a collision over the whole span.
    pub fn undecided(t_final_s: f64) -> Self {
        Self {
            collision: true,
            first_inside_s: Some(0.0),
            time_inside_s: t_final_s,
            max_penetration_m: f64::INFINITY,
            min_clearance_m: 0.0,
        }
    }

    /// Combines the reports of one trajectory against several obstacles: collision if any, the
    /// earliest first-inside instant, the deepest penetration, the smallest clearance, and the
    /// *sum* of the times inside — where obstacles overlap, a moment inside two of them counts
    /// twice, so the sum can exceed the time inside their union (and even `t_final`).
    /// `CLEAR` is the identity: `reports.fold(CollisionReport::CLEAR, CollisionReport::merge)`.
    pub fn merge(self, other: Self) -> Self {
        let first_inside_s = match (self.first_inside_s, other.first_inside_s) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        Self {
            collision: self.collision || other.collision,
            first_inside_s,
            time_inside_s: self.time_inside_s + other.time_inside_s,
            max_penetration_m: self.max_penetration_m.max(other.max_penetration_m),
            min_clearance_m: self.min_clearance_m.min(other.min_clearance_m),
        }
    }
}

/// Why [`try_exact_collision`] refused an input.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExactCollisionError {
    #[error("exact collision test: non-finite {0}")]
    NonFinite(&'static str),
    #[error("exact collision test: obstacle.inflated_size has a negative side {0:?}")]
    NegativeSize([f64; 3]),
    #[error("exact collision test: obstacle.growth.{0} has a negative or non-finite coefficient")]
    InvalidGrowth(&'static str),
    #[error(
        "exact collision test: the {which} spline has degree {degree}, above {MAX_SPLINE_DEGREE}"
    )]
    DegreeTooHigh { which: &'static str, degree: usize },
}

/// The exact continuous-time collision test of `position` against `obstacle` over
/// `[0, position.t_final_s()]` (see the module doc). An input [`try_exact_collision`] refuses
/// gives [`CollisionReport::undecided`]: a collision.
pub fn exact_collision(position: &BSpline<3>, obstacle: &Obstacle) -> CollisionReport {
    try_exact_collision(position, obstacle)
        .unwrap_or_else(|_| CollisionReport::undecided(position.t_final_s()))
}

/// [`exact_collision`], but an input it cannot test is an error naming why.
pub fn try_exact_collision(
    position: &BSpline<3>,
    obstacle: &Obstacle,
) -> Result<CollisionReport, ExactCollisionError> {
    try_exact_collision_window(
        position,
        obstacle,
        &CollisionWindow::whole(position.t_final_s()),
    )
}

/// Which stretch of a trajectory [`try_exact_collision_window`] tests, and where on the
/// obstacle's clock the trajectory's time 0 falls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionWindow {
    /// The obstacle's time at the trajectory's time 0 (s): the trajectory at `τ` meets the
    /// obstacle at `obstacle_time_offset_s + τ`. It may be negative as long as the window
    /// starts at or after the obstacle's time 0 (`from_s + obstacle_time_offset_s >= 0`).
    pub obstacle_time_offset_s: f64,
    /// Start of the tested stretch, in trajectory time (s, >= 0).
    pub from_s: f64,
    /// End of the tested stretch, in trajectory time (s, > from_s). Beyond `t_final` the
    /// position is held at the trajectory's end (a hover), exactly as
    /// [`BSpline::value`] clamps.
    pub until_s: f64,
}

impl CollisionWindow {
    /// The whole trajectory against the obstacle's own clock: what [`exact_collision`] tests.
    pub fn whole(t_final_s: f64) -> Self {
        Self {
            obstacle_time_offset_s: 0.0,
            from_s: 0.0,
            until_s: t_final_s,
        }
    }
}

/// [`exact_collision`] on a window: the trajectory over `[from_s, until_s]` of its own time
/// (held at its end point beyond `t_final`) against the obstacle whose clock reads
/// `obstacle_time_offset_s` at the trajectory's time 0. The same exact method (the window's
/// ends and the shifted obstacle knots become interval ends); `first_inside_s` is in
/// trajectory time. A window that starts before the obstacle's time 0 or before the
/// trajectory's, or an empty span, is refused.
pub fn exact_collision_window(
    position: &BSpline<3>,
    obstacle: &Obstacle,
    window: &CollisionWindow,
) -> CollisionReport {
    try_exact_collision_window(position, obstacle, window)
        .unwrap_or_else(|_| CollisionReport::undecided((window.until_s - window.from_s).max(0.0)))
}

/// [`exact_collision_window`], but an input it cannot test is an error naming why.
pub fn try_exact_collision_window(
    position: &BSpline<3>,
    obstacle: &Obstacle,
    window: &CollisionWindow,
) -> Result<CollisionReport, ExactCollisionError> {
    validate_window(position, obstacle, window)?;
    let half_size_m: [f64; 3] = std::array::from_fn(|axis| 0.5 * obstacle.inflated_size[axis]);
    let intervals = relative_intervals(position, obstacle, window)?;
    let faces: Vec<Faces> = intervals.iter().map(Faces::of).collect();
    let mut found = Accumulator {
        first_inside_s: None,
        time_inside_s: 0.0,
        max_penetration_m: 0.0,
        min_clearance_sq_m2: f64::INFINITY,
    };
    // Clearance at every interval end: an upper bound on the minimum, for pruning.
    for interval in &intervals {
        for tau_s in [0.0, interval.length_s] {
            found.observe_clearance(distance_sq_m2(
                &interval.relative_at(tau_s),
                &interval.half_at(&half_size_m, tau_s),
            ));
        }
    }
    // Solve the intervals nearest the box first, skip those that cannot matter.
    let mut by_bound: Vec<(f64, usize)> = intervals
        .iter()
        .enumerate()
        .map(|(index, interval)| {
            (
                faces[index].clearance_lower_bound_sq_m2(interval.length_s, &half_size_m),
                index,
            )
        })
        .collect();
    by_bound.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut breakpoints = Vec::with_capacity(4 * MAX_COEFFICIENTS);
    for (lower_bound_sq_m2, index) in by_bound {
        // a positive bound excludes a collision; one above the best clearance excludes the
        // minimum too (a NaN bound compares false and is solved)
        if lower_bound_sq_m2 > 0.0 && lower_bound_sq_m2 >= found.min_clearance_sq_m2 {
            continue;
        }
        solve_interval(
            &intervals[index],
            &faces[index],
            &half_size_m,
            &mut found,
            &mut breakpoints,
        )?;
    }
    let report = found.report();
    let numbers = [
        report.time_inside_s,
        report.max_penetration_m,
        report.min_clearance_m,
        report.first_inside_s.unwrap_or(0.0),
    ];
    if numbers.iter().any(|x| x.is_nan()) || report.min_clearance_m.is_infinite() {
        return Err(ExactCollisionError::NonFinite(
            "result (arithmetic overflow)",
        ));
    }
    Ok(report)
}

/// What [`try_exact_collision_window`] refuses: the inputs and the window.
pub(crate) fn validate_window(
    position: &BSpline<3>,
    obstacle: &Obstacle,
    window: &CollisionWindow,
) -> Result<(), ExactCollisionError> {
    validate(position, obstacle)?;
    let CollisionWindow {
        obstacle_time_offset_s,
        from_s,
        until_s,
    } = *window;
    if !(obstacle_time_offset_s.is_finite() && from_s + obstacle_time_offset_s >= -1e-9) {
        return Err(ExactCollisionError::NonFinite(
            "window obstacle_time_offset_s (must be finite, with from_s + offset >= 0)",
        ));
    }
    if !(from_s.is_finite() && until_s.is_finite() && from_s >= 0.0 && until_s > from_s) {
        return Err(ExactCollisionError::NonFinite(
            "window span (need 0 <= from_s < until_s, finite)",
        ));
    }
    Ok(())
}

fn validate(position: &BSpline<3>, obstacle: &Obstacle) -> Result<(), ExactCollisionError> {
    let finite = |points: &[Vector3<f64>]| points.iter().all(|p| p.iter().all(|x| x.is_finite()));
    if !finite(position.control_points()) {
        return Err(ExactCollisionError::NonFinite("trajectory control point"));
    }
    if !finite(obstacle.path.control_points()) {
        return Err(ExactCollisionError::NonFinite(
            "obstacle path control point",
        ));
    }
    if !obstacle.inflated_size.iter().all(|x| x.is_finite()) {
        return Err(ExactCollisionError::NonFinite("obstacle.inflated_size"));
    }
    if obstacle.inflated_size.iter().any(|&x| x < 0.0) {
        return Err(ExactCollisionError::NegativeSize(
            obstacle.inflated_size.into(),
        ));
    }
    if let Some(field) = obstacle.growth.invalid_field() {
        return Err(ExactCollisionError::InvalidGrowth(field));
    }
    for (t_final_s, what) in [
        (position.t_final_s(), "trajectory t_final"),
        (obstacle.path.t_final_s(), "obstacle path horizon"),
    ] {
        if !(t_final_s.is_finite() && t_final_s > 0.0) {
            return Err(ExactCollisionError::NonFinite(what));
        }
    }
    for (spline, which) in [(position, "trajectory"), (&obstacle.path, "obstacle path")] {
        if spline.degree() > MAX_SPLINE_DEGREE {
            return Err(ExactCollisionError::DegreeTooHigh {
                which,
                degree: spline.degree(),
            });
        }
    }
    Ok(())
}

/// The running totals of one test.
struct Accumulator {
    first_inside_s: Option<f64>,
    time_inside_s: f64,
    max_penetration_m: f64,
    min_clearance_sq_m2: f64,
}

impl Accumulator {
    fn observe_clearance(&mut self, distance_sq_m2: f64) {
        self.min_clearance_sq_m2 = self.min_clearance_sq_m2.min(distance_sq_m2);
    }

    fn observe_inside(&mut self, start_s: f64, duration_s: f64, penetration_m: f64) {
        self.first_inside_s = Some(self.first_inside_s.map_or(start_s, |t| t.min(start_s)));
        self.time_inside_s += duration_s;
        self.max_penetration_m = self.max_penetration_m.max(penetration_m);
        self.min_clearance_sq_m2 = 0.0;
    }

    fn report(&self) -> CollisionReport {
        CollisionReport {
            collision: self.first_inside_s.is_some(),
            first_inside_s: self.first_inside_s,
            time_inside_s: self.time_inside_s,
            max_penetration_m: self.max_penetration_m,
            min_clearance_m: self.min_clearance_sq_m2.sqrt(),
        }
    }
}

/// Squared Euclidean distance from the point at relative position `r` to the box (0 inside).
fn distance_sq_m2(relative_m: &[f64; 3], half_size_m: &[f64; 3]) -> f64 {
    (0..3)
        .map(|axis| {
            let gap_m = (relative_m[axis].abs() - half_size_m[axis]).max(0.0);
            gap_m * gap_m
        })
        .sum()
}

/// `min_i (h_i − |r_i|)`: how far the point would have to move to leave the box (negative
/// outside).
fn depth_m(relative_m: &[f64; 3], half_size_m: &[f64; 3]) -> f64 {
    (0..3)
        .map(|axis| half_size_m[axis] - relative_m[axis].abs())
        .fold(f64::INFINITY, f64::min)
}

/// Solves one interval exactly: breakpoints, then each sub-interval's state, penetration or
/// clearance. `breakpoints` is scratch space reused across intervals.
fn solve_interval(
    interval: &Interval,
    faces: &Faces,
    half_size_m: &[f64; 3],
    found: &mut Accumulator,
    breakpoints: &mut Vec<f64>,
) -> Result<(), ExactCollisionError> {
    let length_s = interval.length_s;
    let r = &interval.relative_m;
    let pieces = FacePieces::of(interval, faces);
    breakpoints.clear();
    breakpoints.extend([0.0, length_s]);
    for axis in 0..3 {
        let h = half_size_m[axis];
        for (pieces, poly, level) in [
            (&pieces.upper[axis], &faces.upper_m[axis], h),
            (&pieces.lower[axis], &faces.lower_m[axis], -h),
            (&pieces.relative[axis], &r[axis], 0.0),
        ] {
            let crossings = pieces.level_crossings(poly, level);
            breakpoints.extend_from_slice(crossings.as_slice());
        }
    }
    breakpoints.sort_by(f64::total_cmp);
    breakpoints.dedup();
    // critical points of σ_i r_i − g_i strictly inside the interval
    let critical = |axis: usize, sign: f64| {
        let points = pieces.signed(axis, sign).points();
        points[1..points.len().saturating_sub(1)].iter().copied()
    };
    for window in breakpoints.windows(2) {
        let (from_s, to_s) = (window[0], window[1]);
        if to_s.partial_cmp(&from_s) != Some(std::cmp::Ordering::Greater) {
            continue;
        }
        let middle_s = 0.5 * (from_s + to_s);
        let middle = interval.relative_at(middle_s);
        let middle_half = interval.half_at(half_size_m, middle_s);
        let sign: [f64; 3] = middle.map(|v| if v < 0.0 { -1.0 } else { 1.0 });
        let inside: [bool; 3] = std::array::from_fn(|axis| middle[axis].abs() < middle_half[axis]);
        let within = |tau_s: f64| tau_s > from_s && tau_s < to_s;
        if inside.iter().all(|&x| x) {
            let depth_at = |tau_s: f64| {
                depth_m(
                    &interval.relative_at(tau_s),
                    &interval.half_at(half_size_m, tau_s),
                )
            };
            let mut deepest_m = depth_at(from_s).max(depth_at(to_s));
            for (axis, &axis_sign) in sign.iter().enumerate() {
                for tau_s in critical(axis, axis_sign).filter(|&t| within(t)) {
                    deepest_m = deepest_m.max(depth_at(tau_s));
                }
            }
            for (i, j) in [(0, 1), (0, 2), (1, 2)] {
                // (h_i − σ_i r_i) − (h_j − σ_j r_j) = 0, each h = h0 + g
                let difference = (faces.signed(j, sign[j]) - faces.signed(i, sign[i]))
                    .add_constant(half_size_m[i] - half_size_m[j]);
                for &tau_s in difference.real_roots_in(from_s, to_s).as_slice() {
                    deepest_m = deepest_m.max(depth_at(tau_s));
                }
            }
            found.observe_inside(interval.start_s + from_s, to_s - from_s, deepest_m.max(0.0));
        } else {
            let clearance_at = |tau_s: f64| {
                distance_sq_m2(
                    &interval.relative_at(tau_s),
                    &interval.half_at(half_size_m, tau_s),
                )
            };
            let mut nearest_sq_m2 = clearance_at(from_s).min(clearance_at(to_s));
            let mut outside = [0usize; 3];
            let mut outside_count = 0;
            for axis in (0..3).filter(|&axis| !inside[axis]) {
                outside[outside_count] = axis;
                outside_count += 1;
            }
            if let [axis] = outside[..outside_count] {
                for tau_s in critical(axis, sign[axis]).filter(|&t| within(t)) {
                    nearest_sq_m2 = nearest_sq_m2.min(clearance_at(tau_s));
                }
            } else {
                // d/dτ Σ q_i² / 2 = Σ q_i q_i', q_i = σ_i r_i − h_i
                let mut half_slope = Poly::ZERO;
                for &axis in &outside[..outside_count] {
                    let gap = faces
                        .signed(axis, sign[axis])
                        .add_constant(-half_size_m[axis]);
                    let term =
                        gap.mul(&gap.derivative())
                            .ok_or(ExactCollisionError::DegreeTooHigh {
                                which: "relative position",
                                degree: gap.degree(),
                            })?;
                    half_slope = half_slope + term;
                }
                for &tau_s in half_slope.real_roots_in(from_s, to_s).as_slice() {
                    nearest_sq_m2 = nearest_sq_m2.min(clearance_at(tau_s));
                }
            }
            found.observe_clearance(nearest_sq_m2);
        }
    }
    Ok(())
}

#[cfg(test)]
mod example_tests;
#[cfg(test)]
mod tests;
