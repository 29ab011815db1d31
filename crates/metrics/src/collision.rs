//! The exact continuous-time collision test of a trajectory's position spline against one moving
//! obstacle box ([`exact_collision`]), the [`CollisionReport`] it returns, and how reports of
//! several obstacles combine ([`CollisionReport::merge`]). The polynomial helper it runs on
//! lives in [`poly`]. One file, though over 600 lines: about half is its property tests
//! against sampled checks, which need the private interval and candidate helpers; the method
//! itself is one algorithm.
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

pub mod poly;

use cgd_scenario::Obstacle;
use cgd_trajectory::BSpline;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use poly::{MonotonePieces, Poly, MAX_COEFFICIENTS};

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

/// A piece of `[0, t_final]` on which neither spline has a knot: `r(τ) = p − c` per axis, in
/// the local time `τ ∈ [0, length_s]` from `start_s`, and the box's growth `g(τ)` there.
struct Interval {
    start_s: f64,
    length_s: f64,
    relative_m: [Poly; 3],
    /// What each half side has grown by, in local time; None when the box keeps its size.
    growth_m: Option<[Poly; 3]>,
}

impl Interval {
    fn relative_at(&self, tau_s: f64) -> [f64; 3] {
        std::array::from_fn(|axis| self.relative_m[axis].eval(tau_s))
    }

    /// The half sides at local time `tau_s` (m).
    fn half_at(&self, half_size_m: &[f64; 3], tau_s: f64) -> [f64; 3] {
        match &self.growth_m {
            None => *half_size_m,
            Some(g) => std::array::from_fn(|axis| half_size_m[axis] + g[axis].eval(tau_s)),
        }
    }
}

/// The face functions of one interval: `upper = r − g` (inside while below `+h0`) and
/// `lower = r + g` (inside while above `−h0`) per axis; with no growth both are `r`.
struct Faces {
    upper_m: [Poly; 3],
    lower_m: [Poly; 3],
}

impl Faces {
    fn of(interval: &Interval) -> Self {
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
    fn signed(&self, axis: usize, sign: f64) -> Poly {
        if sign > 0.0 {
            self.upper_m[axis]
        } else {
            self.lower_m[axis].scale(-1.0)
        }
    }

    /// A lower bound on the squared distance to the box over the interval, from the Bernstein
    /// enclosure of each face function; 0 when the interval may be inside.
    fn clearance_lower_bound_sq_m2(&self, length_s: f64, half_size_m: &[f64; 3]) -> f64 {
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
struct FacePieces {
    upper: [MonotonePieces; 3],
    lower: [MonotonePieces; 3],
    /// Pieces of `r` itself (its sign changes split the sub-intervals).
    relative: [MonotonePieces; 3],
}

impl FacePieces {
    fn of(interval: &Interval, faces: &Faces) -> Self {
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
    fn signed(&self, axis: usize, sign: f64) -> &MonotonePieces {
        if sign > 0.0 {
            &self.upper[axis]
        } else {
            &self.lower[axis]
        }
    }
}

/// Time of knot `k` of a clamped uniform spline with `segments` segments over `[0, t_final_s]`,
/// computed as [`cgd_trajectory::clamped_uniform_knots`] does.
fn knot_time_s(t_final_s: f64, k: usize, segments: usize) -> f64 {
    t_final_s * k as f64 / segments as f64
}

/// One polynomial per axis for each segment of `spline`, in the local time from the segment's
/// start knot: Taylor coefficients `f^(k)(t_s) / k!` from the derivative splines, each taken on
/// its own segment (so a knot's jerk jump never leaks into the neighbour).
fn segment_polynomials(spline: &BSpline<3>) -> Result<Vec<[Poly; 3]>, ExactCollisionError> {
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
fn relative_intervals(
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
mod tests {
    use super::*;
    use cgd_scenario::distribution::fit_path;
    use cgd_trajectory::{Action, InitialState, PiecewisePolynomial, Trajectory};
    use proptest::prelude::*;
    use proptest::test_runner::TestCaseError;

    #[test]
    fn window_matches_a_shifted_obstacle_and_holds_the_end_point() {
        // A line crossing x = 2 at 3 m/s²-free speed; the obstacle sweeps along y.
        let position = BSpline::new(
            3,
            4.0,
            (0..10)
                .map(|k| Vector3::new(k as f64 * 0.4, 0.0, 0.0))
                .collect(),
        )
        .unwrap();
        let moving = |shift_s: f64| Obstacle {
            inflated_size: Vector3::repeat(1.0),
            path: fit_path(move |t| Vector3::new(2.0, 3.0 - (t + shift_s), 0.0)).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        };
        // the whole window with offset 0 is the plain test
        let plain = exact_collision(&position, &moving(0.0));
        let whole = exact_collision_window(
            &position,
            &moving(0.0),
            &CollisionWindow::whole(position.t_final_s()),
        );
        assert_eq!(plain, whole);
        // an offset of 1.5 s on the obstacle's clock equals an obstacle fitted 1.5 s later
        // (lines are fitted exactly)
        let window = CollisionWindow {
            obstacle_time_offset_s: 1.5,
            from_s: 0.0,
            until_s: 4.0,
        };
        let shifted = exact_collision_window(&position, &moving(0.0), &window);
        let refit = exact_collision(&position, &moving(1.5));
        assert_eq!(shifted.collision, refit.collision);
        let (a, b) = (
            shifted.first_inside_s.unwrap(),
            refit.first_inside_s.unwrap(),
        );
        assert!((a - b).abs() < 1e-9, "{a} {b}");
        assert!((shifted.time_inside_s - refit.time_inside_s).abs() < 1e-9);
        // a window that stops before the crossing sees none; one that starts inside sees it
        // from its start
        let early = CollisionWindow {
            until_s: a - 0.01,
            ..window
        };
        assert!(!exact_collision_window(&position, &moving(0.0), &early).collision);
        let late = CollisionWindow {
            from_s: a + 0.01,
            until_s: a + 0.02,
            ..window
        };
        let r = exact_collision_window(&position, &moving(0.0), &late);
        assert!(r.collision && (r.first_inside_s.unwrap() - (a + 0.01)).abs() < 1e-12);
        // beyond t_final the end point (3.6, 0, 0) is held: a static box there collides only
        // in the held stretch
        let parked = Obstacle::fixed(Vector3::new(3.6, 0.0, 0.0), Vector3::repeat(0.2));
        let hold = CollisionWindow {
            obstacle_time_offset_s: 0.0,
            from_s: 0.0,
            until_s: 6.0,
        };
        let r = exact_collision_window(&position, &parked, &hold);
        assert!(r.collision);
        assert!(r.time_inside_s > 2.0 - 1e-9, "{r:?}");
        // refused windows are collisions (undecided)
        let bad = CollisionWindow {
            from_s: 1.0,
            until_s: 1.0,
            ..hold
        };
        assert!(try_exact_collision_window(&position, &parked, &bad).is_err());
    }

    /// What a dense sampled check sees, on the grid `k dt` (and `t_final`).
    struct Sampled {
        first_inside_s: Option<f64>,
        inside_samples: usize,
        transitions: usize,
        min_distance_m: f64,
        /// max over inside samples of min_i (h_i − |r_i|); −∞ if none
        max_depth_m: f64,
    }

    fn sample(position: &BSpline<3>, obstacle: &Obstacle, dt_s: f64) -> Sampled {
        let trajectory_poly = PiecewisePolynomial::from_spline(position);
        let obstacle_poly = PiecewisePolynomial::from_spline(&obstacle.path);
        let horizon_s = obstacle.path.t_final_s();
        let mut out = Sampled {
            first_inside_s: None,
            inside_samples: 0,
            transitions: 0,
            min_distance_m: f64::INFINITY,
            max_depth_m: f64::NEG_INFINITY,
        };
        let mut was_inside = false;
        for t_s in cgd_trajectory::sample_times(position.t_final_s(), dt_s) {
            let d = trajectory_poly.value(t_s) - obstacle_poly.value(t_s.min(horizon_s));
            let relative_m = [d.x, d.y, d.z];
            let half = obstacle.half_size_at(t_s);
            let half_size_m = [half.x, half.y, half.z];
            let inside = (0..3).all(|i| relative_m[i].abs() < half_size_m[i]);
            if inside {
                out.inside_samples += 1;
                out.first_inside_s.get_or_insert(t_s);
                out.max_depth_m = out.max_depth_m.max(depth_m(&relative_m, &half_size_m));
            }
            if inside != was_inside && t_s > 0.0 {
                out.transitions += 1;
            }
            was_inside = inside;
            out.min_distance_m = out
                .min_distance_m
                .min(distance_sq_m2(&relative_m, &half_size_m).sqrt());
        }
        out
    }

    /// A bound on how fast the distance to the box can change: the largest velocity control
    /// point of each spline (convex hull) plus the box's fastest growth over the span.
    fn relative_speed_bound(position: &BSpline<3>, obstacle: &Obstacle) -> f64 {
        let speed = |spline: &BSpline<3>| {
            spline
                .derivative()
                .control_points()
                .iter()
                .map(|v| v.norm())
                .fold(0.0, f64::max)
        };
        let g = &obstacle.growth;
        let growth_rate = (g.speed_m_s + g.acceleration_m_s2 * position.t_final_s()).norm();
        speed(position) + speed(&obstacle.path) + growth_rate
    }

    /// Every property the sampled check can confirm or refute.
    fn check_against_samples(
        position: &BSpline<3>,
        obstacle: &Obstacle,
        dt_s: f64,
    ) -> Result<CollisionReport, TestCaseError> {
        let report = try_exact_collision(position, obstacle)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let sampled = sample(position, obstacle, dt_s);
        let lipschitz_m = relative_speed_bound(position, obstacle) * 0.5 * dt_s;
        let context = format!("{report:?} dt {dt_s}");
        prop_assert_eq!(
            report.collision,
            report.first_inside_s.is_some(),
            "{}",
            context
        );
        if let Some(sampled_first_s) = sampled.first_inside_s {
            prop_assert!(
                report.collision,
                "sampler found a point inside at {sampled_first_s}: {context}"
            );
            let first_s = report.first_inside_s.unwrap_or(f64::NAN);
            prop_assert!(
                sampled_first_s >= first_s - 1e-9,
                "sampled first {sampled_first_s}: {context}"
            );
        } else {
            // nothing sampled inside: any inside window is shorter than dt
            prop_assert!(
                report.time_inside_s <= 2.0 * dt_s,
                "sampler saw nothing: {context}"
            );
            prop_assert!(report.max_penetration_m <= lipschitz_m + 1e-12, "{context}");
        }
        if !report.collision {
            prop_assert_eq!(report.time_inside_s, 0.0);
            prop_assert_eq!(report.max_penetration_m, 0.0);
            prop_assert!(report.min_clearance_m > 0.0 || sampled.min_distance_m <= lipschitz_m);
        } else {
            prop_assert_eq!(report.min_clearance_m, 0.0);
            prop_assert!(report.time_inside_s > 0.0);
        }
        if let Some(first_s) = report.first_inside_s.filter(|&t| t > 0.0) {
            // the first instant inside lies within 1e-9 s of a face crossing
            let relative = position.value(first_s) - obstacle.center_at(first_s);
            let half = obstacle.half_size_at(first_s);
            let residual_m = (0..3)
                .map(|i| (relative[i].abs() - half[i]).abs())
                .fold(f64::INFINITY, f64::min);
            let speed_bound = relative_speed_bound(position, obstacle);
            prop_assert!(
                residual_m <= speed_bound * 1e-9 + 1e-12,
                "first_inside {first_s} is {residual_m} m from every face: {context}"
            );
        }
        if let (Some(first_s), true) = (report.first_inside_s, report.time_inside_s > 1e-6) {
            let later_s = first_s + 1e-7;
            prop_assert!(
                obstacle.contains(&position.value(later_s), later_s),
                "not inside at first_inside + 1e-7: {context}"
            );
            let earlier_s = first_s - 1e-7;
            if earlier_s > 0.0 {
                prop_assert!(
                    !obstacle.contains(&position.value(earlier_s), earlier_s),
                    "inside at first_inside − 1e-7: {context}"
                );
            }
        }
        // clearance: below every sample, above the sampled minimum less what can hide between
        prop_assert!(
            report.min_clearance_m <= sampled.min_distance_m + 1e-12,
            "sampled distance {}: {context}",
            sampled.min_distance_m
        );
        prop_assert!(
            report.min_clearance_m >= sampled.min_distance_m - lipschitz_m - 1e-12,
            "sampled distance {}: {context}",
            sampled.min_distance_m
        );
        // penetration: above every sampled depth, below it plus what can hide between samples
        if sampled.inside_samples > 0 {
            prop_assert!(
                report.max_penetration_m >= sampled.max_depth_m - 1e-12,
                "sampled depth {}: {context}",
                sampled.max_depth_m
            );
            prop_assert!(
                report.max_penetration_m <= sampled.max_depth_m + lipschitz_m + 1e-12,
                "sampled depth {}: {context}",
                sampled.max_depth_m
            );
        }
        // time inside: each boundary crossing costs the sampler at most one period
        let sampled_time_s = sampled.inside_samples as f64 * dt_s;
        prop_assert!(
            (report.time_inside_s - sampled_time_s).abs()
                <= dt_s * (sampled.transitions as f64 + 2.0) + 1e-9,
            "sampled time {sampled_time_s} ({} transitions): {context}",
            sampled.transitions
        );
        Ok(report)
    }

    fn vec3(range: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn duration_s() -> impl Strategy<Value = f64> {
        prop_oneof![9 => 0.5..6.0f64, 1 => 9.0..14.0f64]
    }

    /// Random 10-point cubic splines, or trajectories from a random start state and action.
    fn trajectory() -> impl Strategy<Value = BSpline<3>> {
        let free = (proptest::collection::vec(vec3(3.0), 10), duration_s())
            .prop_map(|(points, t_final_s)| BSpline::new(3, t_final_s, points).unwrap());
        let planned = (
            vec3(2.0),
            vec3(4.0),
            proptest::collection::vec(vec3(3.0), 5),
            duration_s(),
        )
            .prop_map(|(velocity, acceleration, points, t_final_s)| {
                let start = InitialState {
                    velocity,
                    acceleration,
                    ..InitialState::at_rest()
                };
                let action = Action {
                    free_position: [points[0], points[1], points[2], points[3], points[4]],
                    free_yaw: [0.0; 6],
                    t_final_s,
                };
                Trajectory::from_action(&start, &action).unwrap().position
            });
        prop_oneof![free, planned]
    }

    #[derive(Clone, Debug)]
    enum Motion {
        Static,
        /// constant velocity (m/s), fitted with `fit_path`
        Linear(Vector3<f64>),
        /// random control points around the anchor
        Wild(Vec<Vector3<f64>>),
    }

    fn motion() -> impl Strategy<Value = Motion> {
        prop_oneof![
            Just(Motion::Static),
            vec3(1.0).prop_map(Motion::Linear),
            proptest::collection::vec(vec3(1.5), 10).prop_map(Motion::Wild),
        ]
    }

    /// A box near the trajectory: anchored at the position at `anchor_fraction` of the span plus
    /// `offset`, moving as `motion`, sides in 0.2..3 m.
    fn obstacle_near(
        position: &BSpline<3>,
        anchor_fraction: f64,
        offset: Vector3<f64>,
        size: Vector3<f64>,
        motion: &Motion,
    ) -> Obstacle {
        let anchor_s = anchor_fraction * position.t_final_s();
        let anchor = position.value(anchor_s) + offset;
        match motion {
            Motion::Static => Obstacle::fixed(anchor, size),
            Motion::Linear(velocity) => Obstacle {
                inflated_size: size,
                path: fit_path(|t| anchor + velocity * (t - anchor_s)).unwrap(),
                growth: cgd_scenario::Growth::NONE,
            },
            Motion::Wild(jitter) => Obstacle {
                inflated_size: size,
                path: BSpline::new(3, 10.0, jitter.iter().map(|j| anchor + j).collect()).unwrap(),
                growth: cgd_scenario::Growth::NONE,
            },
        }
    }

    fn size() -> impl Strategy<Value = Vector3<f64>> {
        (0.2..3.0f64, 0.2..3.0f64, 0.2..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(3000))]

        #[test]
        fn agrees_with_a_1_ms_sampler(
            position in trajectory(),
            anchor_fraction in 0.0..1.0f64,
            offset in vec3(1.5),
            size in size(),
            motion in motion(),
        ) {
            let obstacle = obstacle_near(&position, anchor_fraction, offset, size, &motion);
            check_against_samples(&position, &obstacle, 1e-3)?;
        }

        /// A box that grows with the prediction's age is decided as exactly as a fixed one.
        #[test]
        fn growing_boxes_agree_with_a_1_ms_sampler(
            position in trajectory(),
            anchor_fraction in 0.0..1.0f64,
            offset in vec3(2.5),
            size in size(),
            motion in motion(),
            speed in (0.0..0.6f64, 0.0..0.6f64, 0.0..0.6f64),
            acceleration in (0.0..0.4f64, 0.0..0.4f64, 0.0..0.4f64),
        ) {
            let growth = cgd_scenario::Growth {
                speed_m_s: Vector3::new(speed.0, speed.1, speed.2),
                acceleration_m_s2: Vector3::new(acceleration.0, acceleration.1, acceleration.2),
            };
            let obstacle = obstacle_near(&position, anchor_fraction, offset, size, &motion)
                .with_growth(growth);
            let grown = check_against_samples(&position, &obstacle, 1e-3)?;
            // growth only ever adds: a collision of the fixed box is one of the grown box
            let fixed = obstacle_near(&position, anchor_fraction, offset, size, &motion);
            let plain = exact_collision(&position, &fixed);
            prop_assert!(!plain.collision || grown.collision);
            prop_assert!(grown.min_clearance_m <= plain.min_clearance_m + 1e-12);
        }
    }

    #[test]
    fn a_box_grown_to_the_trajectory_is_hit_when_it_reaches_it() {
        // hovering 2 m from a static box of half side 0.5: a growth of 0.5 m/s reaches it at
        // 3 s, of 0.5 m/s² (½ a τ²) at √6 s
        let position = BSpline::new(3, 1.0, vec![Vector3::new(2.0, 0.0, 0.0); 10]).unwrap();
        let fixed = Obstacle::fixed(Vector3::zeros(), Vector3::repeat(1.0));
        let window = CollisionWindow {
            obstacle_time_offset_s: 0.0,
            from_s: 0.0,
            until_s: 5.0,
        };
        assert!(!exact_collision_window(&position, &fixed, &window).collision);
        for (growth, expected_s) in [
            (cgd_scenario::Growth::uniform(0.5, 0.0), 3.0),
            (cgd_scenario::Growth::uniform(0.0, 0.5), 6.0f64.sqrt()),
        ] {
            let grown = fixed.clone().with_growth(growth);
            let r = exact_collision_window(&position, &grown, &window);
            let first_s = r.first_inside_s.unwrap();
            assert!(
                (first_s - expected_s).abs() < 1e-9,
                "{first_s} vs {expected_s}"
            );
            // an offset clock sees the box already grown
            let late = CollisionWindow {
                obstacle_time_offset_s: 1.0,
                ..window
            };
            let r = exact_collision_window(&position, &grown, &late);
            assert!((r.first_inside_s.unwrap() - (expected_s - 1.0)).abs() < 1e-9);
        }
        let bad = fixed.with_growth(cgd_scenario::Growth::uniform(-0.1, 0.0));
        assert!(matches!(
            try_exact_collision(&position, &bad),
            Err(ExactCollisionError::InvalidGrowth("speed_m_s"))
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1500))]

        /// A face placed ±1e-4 m from the trajectory's extreme along one axis (relative to the
        /// obstacle, from a dense 0.1 ms max), the other axes centred there: a collision that
        /// only grazes, or a near miss by exactly 1e-4 m.
        #[test]
        fn grazing_boxes_agree_with_a_0_1_ms_sampler(
            position in trajectory(),
            anchor_fraction in 0.0..1.0f64,
            size in size(),
            motion in motion(),
            axis in 0..3usize,
            from_above in any::<bool>(),
            enters in any::<bool>(),
        ) {
            let dt_s = 1e-4;
            let mut obstacle = obstacle_near(&position, anchor_fraction, Vector3::zeros(), size, &motion);
            let trajectory_poly = PiecewisePolynomial::from_spline(&position);
            let obstacle_poly = PiecewisePolynomial::from_spline(&obstacle.path);
            let relative = |t_s: f64| trajectory_poly.value(t_s) - obstacle_poly.value(t_s.min(10.0));
            // the extreme of r_axis: its max when the box sits above (r ≤ −h there), else its min
            let orientation = if from_above { 1.0 } else { -1.0 };
            let (extreme_s, _) = cgd_trajectory::sample_times(position.t_final_s(), dt_s)
                .map(|t| (t, orientation * relative(t)[axis]))
                .fold((0.0, f64::NEG_INFINITY), |best, x| if x.1 > best.1 { x } else { best });
            let margin_m = if enters { 1e-4 } else { -1e-4 };
            let half_m = 0.5 * size[axis];
            // translate the path by shift: r → r − shift; wanted r_axis(t*) = ∓(h − margin)
            let r_star = relative(extreme_s);
            let mut shift = r_star;
            shift[axis] = r_star[axis] + orientation * (half_m - margin_m);
            for point in obstacle.path.control_points_mut() {
                *point += shift;
            }
            let report = check_against_samples(&position, &obstacle, dt_s)?;
            // how far the sampled extreme can lie from the true one: |r''| dt² / 8
            let acceleration_bound = |spline: &BSpline<3>| spline.nth_derivative(2).control_points()
                .iter().map(|a| a.norm()).fold(0.0, f64::max);
            let slack_m = (acceleration_bound(&position) + acceleration_bound(&obstacle.path))
                * dt_s * dt_s / 8.0 + 1e-11;
            if enters {
                prop_assert!(report.collision, "{report:?}");
                prop_assert!(report.max_penetration_m >= 1e-4 - 1e-11, "{report:?}");
            } else {
                prop_assert!(!report.collision, "{report:?}");
                prop_assert!(report.min_clearance_m <= 1e-4 + 1e-11, "{report:?}");
                prop_assert!(report.min_clearance_m >= 1e-4 - slack_m, "{report:?}");
            }
        }
    }

    fn straight(t_final_s: f64, goal: Vector3<f64>) -> BSpline<3> {
        Trajectory::from_action(
            &InitialState::at_rest(),
            &Action {
                free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| goal * f),
                free_yaw: [0.0; 6],
                t_final_s,
            },
        )
        .unwrap()
        .position
    }

    /// When the straight line's x crosses `x_m` (x is increasing), by bisection on de Boor.
    fn time_at_x(position: &BSpline<3>, x_m: f64) -> f64 {
        let (mut low, mut high) = (0.0, position.t_final_s());
        for _ in 0..200 {
            let middle = 0.5 * (low + high);
            if position.value(middle).x < x_m {
                low = middle;
            } else {
                high = middle;
            }
        }
        0.5 * (low + high)
    }

    #[test]
    fn straight_line_on_both_sides_of_the_box_boundary() {
        let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
        let size = Vector3::new(1.0, 1.0, 1.0);
        // face at y = −0.01: inside by 0.01 m while x is in (1, 2)
        let hit = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.49, 0.0), size));
        assert!(hit.collision);
        let (enter_s, leave_s) = (time_at_x(&line, 1.0), time_at_x(&line, 2.0));
        assert!(
            (hit.first_inside_s.unwrap() - enter_s).abs() < 1e-9,
            "{hit:?} vs {enter_s}"
        );
        assert!(
            (hit.time_inside_s - (leave_s - enter_s)).abs() < 2e-9,
            "{hit:?}"
        );
        assert!((hit.max_penetration_m - 0.01).abs() < 1e-12, "{hit:?}");
        assert_eq!(hit.min_clearance_m, 0.0);
        // face at y = +0.01: a miss by 0.01 m
        let miss = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.51, 0.0), size));
        assert!(!miss.collision);
        assert_eq!(miss.first_inside_s, None);
        assert_eq!(miss.time_inside_s, 0.0);
        assert_eq!(miss.max_penetration_m, 0.0);
        assert!((miss.min_clearance_m - 0.01).abs() < 1e-12, "{miss:?}");
        // face exactly on the line: touching is not a collision, clearance 0
        let touch = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.5, 0.0), size));
        assert!(!touch.collision, "{touch:?}");
        assert!(touch.min_clearance_m.abs() < 1e-15, "{touch:?}");
        // a box beyond the end of the line: clearance to its near face
        let ahead = exact_collision(&line, &Obstacle::fixed(Vector3::new(4.0, 0.0, 0.0), size));
        assert!(
            !ahead.collision && (ahead.min_clearance_m - 0.5).abs() < 1e-12,
            "{ahead:?}"
        );
    }

    #[test]
    fn moving_obstacle_crossing_only_after_the_uav_passed() {
        let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
        let size = Vector3::new(1.0, 1.0, 1.0);
        // sweeps down onto the path, reaching it at t = 9 s, long after the UAV has gone
        let late = Obstacle {
            inflated_size: size,
            path: fit_path(|t| Vector3::new(1.5, 5.0 - 0.5 * t, 0.0)).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        };
        let report = exact_collision(&line, &late);
        assert!(!report.collision, "{report:?}");
        // at t = 3 the UAV is at (3, 0, 0), the box spans x ≤ 2, y ≥ 3: distance √(1 + 9)
        let sampled = sample(&line, &late, 1e-5);
        assert!(report.min_clearance_m <= sampled.min_distance_m + 1e-12);
        assert!(
            report.min_clearance_m >= sampled.min_distance_m - 1e-4,
            "{report:?}"
        );
        assert!(report.min_clearance_m > 3.0);
        // the same path, flown slowly enough that the UAV is still over the box at 9 s
        let slow = straight(20.0, Vector3::new(3.0, 0.0, 0.0));
        let (enter_s, leave_s) = (time_at_x(&slow, 1.0), time_at_x(&slow, 2.0));
        assert!(enter_s < 9.0 && leave_s > 9.0, "{enter_s} {leave_s}");
        let crossing = check_against_samples(&slow, &late, 1e-3).unwrap();
        assert!(crossing.collision);
        let first_s = crossing.first_inside_s.unwrap();
        assert!((first_s - 9.0).abs() < 1e-9, "{crossing:?}");
        assert!(
            (crossing.time_inside_s - (leave_s - 9.0)).abs() < 1e-8,
            "{crossing:?}"
        );
        // sitting on the path at planning time, drifting off slowly: enters where x = 1
        let early = Obstacle {
            inflated_size: size,
            path: fit_path(|t| Vector3::new(1.5, 0.2 * t, 0.0)).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        };
        let report = check_against_samples(&line, &early, 1e-3).unwrap();
        assert!((report.first_inside_s.unwrap() - time_at_x(&line, 1.0)).abs() < 1e-9);
    }

    #[test]
    fn beyond_the_obstacle_horizon_the_centre_is_held() {
        // the box arrives on the path at 10 s and stays; the UAV passes it at 12–14 s
        let line = straight(20.0, Vector3::new(6.0, 0.0, 0.0));
        let arriving = Obstacle {
            inflated_size: Vector3::new(1.0, 1.0, 1.0),
            path: fit_path(|t| Vector3::new(4.0, 10.0 - t, 0.0)).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        };
        let report = check_against_samples(&line, &arriving, 1e-3).unwrap();
        assert!(report.collision);
        let enter_s = time_at_x(&line, 3.5).max(9.5);
        assert!(
            (report.first_inside_s.unwrap() - enter_s).abs() < 1e-8,
            "{report:?} {enter_s}"
        );
    }

    #[test]
    fn a_thousand_second_plan_stays_exact() {
        let points: Vec<Vector3<f64>> = (0..10)
            .map(|i| {
                let f = i as f64;
                Vector3::new(100.0 * f, 30.0 * (0.7 * f).sin(), 5.0 * (0.3 * f).cos())
            })
            .collect();
        let position = BSpline::new(3, 1000.0, points).unwrap();
        for t_s in [3.0, 250.0, 777.7] {
            let center = position.value(t_s) + Vector3::new(0.0, 0.3, -0.2);
            let obstacle = Obstacle::fixed(center, Vector3::new(2.0, 1.0, 1.5));
            let report = check_against_samples(&position, &obstacle, 1e-3).unwrap();
            assert!(
                report.collision && report.first_inside_s.unwrap() < t_s,
                "{report:?}"
            );
        }
    }

    #[test]
    fn non_finite_input_is_a_collision_and_never_hangs() {
        let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
        let size = Vector3::new(1.0, 1.0, 1.0);
        let far = Obstacle::fixed(Vector3::new(1.5, 30.0, 0.0), size);
        assert!(!exact_collision(&line, &far).collision);
        let mut broken = line.clone();
        broken.control_points_mut()[4].y = f64::NAN;
        assert_eq!(
            try_exact_collision(&broken, &far),
            Err(ExactCollisionError::NonFinite("trajectory control point"))
        );
        assert_eq!(
            exact_collision(&broken, &far),
            CollisionReport::undecided(3.0)
        );
        assert!(exact_collision(&broken, &far).collision);
        let mut moving = far.clone();
        moving.path.control_points_mut()[9].x = f64::INFINITY;
        assert!(matches!(
            try_exact_collision(&line, &moving),
            Err(ExactCollisionError::NonFinite(_))
        ));
        let mut sized = far.clone();
        sized.inflated_size.z = f64::NAN;
        assert!(exact_collision(&line, &sized).collision);
        sized.inflated_size.z = -1.0;
        assert!(matches!(
            try_exact_collision(&line, &sized),
            Err(ExactCollisionError::NegativeSize(_))
        ));
        // overflowing but finite input is refused too
        let mut huge = line.clone();
        huge.control_points_mut()[5].x = 1e308;
        huge.control_points_mut()[6].x = -1e308;
        assert!(exact_collision(&huge, &far).collision);
        // a quartic is beyond the polynomial capacity: refused, reported as a collision
        let quartic = BSpline::new(4, 3.0, line.control_points().to_vec()).unwrap();
        assert_eq!(
            try_exact_collision(&quartic, &far),
            Err(ExactCollisionError::DegreeTooHigh {
                which: "trajectory",
                degree: 4
            })
        );
        assert!(exact_collision(&quartic, &far).collision);
        // a zero-size box can never be entered, only touched
        let flat = Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::new(0.0, 1.0, 1.0));
        let report = try_exact_collision(&line, &flat).unwrap();
        assert!(
            !report.collision && report.min_clearance_m < 1e-12,
            "{report:?}"
        );
    }

    #[test]
    fn lower_degree_splines_work_too() {
        let points = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.4, 0.0),
            Vector3::new(2.0, -0.3, 0.2),
            Vector3::new(3.0, 0.0, 0.0),
        ];
        let obstacle = Obstacle::fixed(Vector3::new(1.2, 0.0, 0.0), Vector3::new(0.6, 0.6, 0.6));
        for degree in [1, 2] {
            let spline = BSpline::new(degree, 2.0, points.clone()).unwrap();
            let report = check_against_samples(&spline, &obstacle, 1e-4).unwrap();
            assert!(report.collision, "degree {degree}: {report:?}");
        }
    }

    #[test]
    fn merge_combines_obstacles() {
        let line = straight(3.0, Vector3::new(3.0, 0.0, 0.0));
        let size = Vector3::new(1.0, 1.0, 1.0);
        let first = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.0, 0.0, 0.0), size));
        let second = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.2, 0.0), size));
        let miss = exact_collision(&line, &Obstacle::fixed(Vector3::new(1.5, 0.7, 0.0), size));
        assert_eq!(CollisionReport::CLEAR.merge(miss), miss);
        assert_eq!(miss.merge(CollisionReport::none()), miss);
        let all = [first, second, miss]
            .into_iter()
            .fold(CollisionReport::CLEAR, CollisionReport::merge);
        assert!(all.collision);
        assert_eq!(all.first_inside_s, first.first_inside_s);
        // overlapping boxes: their times add
        assert_eq!(
            all.time_inside_s,
            first.time_inside_s + second.time_inside_s
        );
        assert_eq!(
            all.max_penetration_m,
            first.max_penetration_m.max(second.max_penetration_m)
        );
        assert_eq!(all.min_clearance_m, 0.0);
        assert!((miss.min_clearance_m - 0.2).abs() < 1e-12);
        let json = serde_json::to_string(&first).unwrap();
        assert_eq!(
            serde_json::from_str::<CollisionReport>(&json).unwrap(),
            first
        );
    }
}
