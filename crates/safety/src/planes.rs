//! Separating planes MADER-style: an obstacle's inflated box swept over each of the 7
//! segments' time intervals (bounded conservatively by an axis-aligned box), and planes
//! `n·x ≥ support(n) + margin` for the 4 points whose hull encloses each segment, picked from a
//! fixed set of normals (the 26 faces, edges and corners of a cube plus a Fibonacci sphere) as
//! the one that best separates a segment's 4 control points: a discretised maximum-margin
//! separating plane. Used by the expert's SCP and the sampler's safe QP.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use cgd_scenario::Obstacle;
use nalgebra::Vector3;

/// Number of position segments (docs/problem.md#trajectory).
pub const SEGMENTS: usize = 7;

/// Number of Fibonacci-sphere normals added to the 26 cube normals.
const FIBONACCI_DIRECTIONS: usize = 400;

/// How many candidate normals [`directions`] holds.
pub const DIRECTIONS: usize = 26 + FIBONACCI_DIRECTIONS;

/// [`directions`] as one array per coordinate.
struct DirectionTable {
    x: [f64; DIRECTIONS],
    y: [f64; DIRECTIONS],
    z: [f64; DIRECTIONS],
}

fn direction_table() -> &'static DirectionTable {
    static TABLE: std::sync::OnceLock<DirectionTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let normals = directions();
        DirectionTable {
            x: std::array::from_fn(|k| normals[k].x),
            y: std::array::from_fn(|k| normals[k].y),
            z: std::array::from_fn(|k| normals[k].z),
        }
    })
}

/// The candidate plane normals: every non-zero vector in {−1, 0, 1}³, normalised, then a
/// Fibonacci sphere (about 6° apart).
pub fn directions() -> &'static [Vector3<f64>] {
    static NORMALS: std::sync::OnceLock<Vec<Vector3<f64>>> = std::sync::OnceLock::new();
    NORMALS.get_or_init(|| {
        let mut out = Vec::with_capacity(DIRECTIONS);
        for x in -1i32..=1 {
            for y in -1i32..=1 {
                for z in -1i32..=1 {
                    if x == 0 && y == 0 && z == 0 {
                        continue;
                    }
                    out.push(Vector3::new(x as f64, y as f64, z as f64).normalize());
                }
            }
        }
        let golden_angle = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for k in 0..FIBONACCI_DIRECTIONS {
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / FIBONACCI_DIRECTIONS as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden_angle * k as f64;
            out.push(Vector3::new(r * phi.cos(), r * phi.sin(), z));
        }
        out
    })
}

/// An axis-aligned box (centre and half sides, m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisBox {
    pub center: Vector3<f64>,
    pub half_size: Vector3<f64>,
}

impl AxisBox {
    /// `max over the box of n·x`.
    pub fn support(&self, normal: &Vector3<f64>) -> f64 {
        normal.dot(&self.center) + normal.abs().dot(&self.half_size)
    }
}

/// Bounds the obstacle's sweep over time intervals.
#[derive(Clone, Debug)]
pub struct ObstacleSweep {
    obstacle: Obstacle,
    /// Per-axis bound on the centre's speed (m/s), from the path's velocity control points.
    speed_bound_m_s: Vector3<f64>,
    samples_per_segment: usize,
}

impl ObstacleSweep {
    pub fn new(obstacle: &Obstacle, samples_per_segment: usize) -> Self {
        let velocity = obstacle.path.derivative();
        let speed_bound_m_s = velocity
            .control_points()
            .iter()
            .fold(Vector3::zeros(), |acc: Vector3<f64>, v| acc.sup(&v.abs()));
        Self {
            obstacle: obstacle.clone(),
            speed_bound_m_s,
            samples_per_segment: samples_per_segment.max(1),
        }
    }

    /// A box that contains the inflated obstacle at every instant of `[t0_s, t1_s]`.
    pub fn swept_box(&self, t0_s: f64, t1_s: f64) -> AxisBox {
        let n = self.samples_per_segment;
        let dt = (t1_s - t0_s) / n as f64;
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for k in 0..=n {
            let c = self.obstacle.center_at(t0_s + dt * k as f64);
            lo = lo.inf(&c);
            hi = hi.sup(&c);
        }
        // Between samples the centre moves at most speed · dt / 2 from the nearest sample; a
        // growing box is at its largest at the interval's end.
        let half =
            self.obstacle.half_size_at(t0_s.max(t1_s)) + self.speed_bound_m_s * (0.5 * dt.abs());
        AxisBox {
            center: (lo + hi) * 0.5,
            half_size: (hi - lo) * 0.5 + half,
        }
    }

    /// The swept box of each segment for a total time `t_final_s`.
    pub fn segment_boxes(&self, t_final_s: f64) -> [AxisBox; SEGMENTS] {
        let h = t_final_s / SEGMENTS as f64;
        std::array::from_fn(|s| self.swept_box(s as f64 * h, (s + 1) as f64 * h))
    }
}

/// How far the points are beyond the plane of `normal` tangent to `obstacle` (negative when
/// some point is on the obstacle's side).
pub fn separation(points: &[Vector3<f64>], obstacle: &AxisBox, normal: &Vector3<f64>) -> f64 {
    let support = obstacle.support(normal);
    points
        .iter()
        .map(|p| normal.dot(p) - support)
        .fold(f64::INFINITY, f64::min)
}

/// Index (into [`directions`]) of the normal that best separates `points` from `obstacle`,
/// among those that keep the first `pinned` points (fixed by the start state) at least
/// `margin_m` beyond the plane; when none does, the one that comes closest for them.
/// `allowed[k]` (when given) restricts the choice to the normals of one homotopy class.
pub fn best_direction(
    points: &[Vector3<f64>],
    pinned: usize,
    obstacle: &AxisBox,
    margin_m: f64,
    allowed: Option<&[bool]>,
) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports the feature the function was compiled for (checked
            // above). Only wider vectors: Rust never fuses a multiply and an add on its own,
            // so every value rounds as in the plain build.
            return unsafe { best_direction_avx2(points, pinned, obstacle, margin_m, allowed) };
        }
    }
    best_direction_body(points, pinned, obstacle, margin_m, allowed)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn best_direction_avx2(
    points: &[Vector3<f64>],
    pinned: usize,
    obstacle: &AxisBox,
    margin_m: f64,
    allowed: Option<&[bool]>,
) -> usize {
    best_direction_body(points, pinned, obstacle, margin_m, allowed)
}

#[inline(always)]
fn best_direction_body(
    points: &[Vector3<f64>],
    pinned: usize,
    obstacle: &AxisBox,
    margin_m: f64,
    allowed: Option<&[bool]>,
) -> usize {
    let pinned = pinned.min(points.len());
    let mut score = [0.0f64; DIRECTIONS];
    // a segment's hull has 4 points: that count known, the pass over the normals vectorises
    match <&[Vector3<f64>; 4]>::try_from(points) {
        Ok(four) => scores(four, pinned, obstacle, margin_m, &mut score),
        Err(_) => scores(points, pinned, obstacle, margin_m, &mut score),
    }
    match allowed {
        // the first normal of the highest score (as a running "greater than" picks it)
        None => {
            let highest = score.iter().fold(f64::NEG_INFINITY, |m, &s| m.max(s));
            if highest == f64::NEG_INFINITY {
                // no score above −∞ (the running "greater than" keeps its start, normal 0)
                return 0;
            }
            score.iter().position(|&s| s == highest).unwrap_or(0)
        }
        Some(allowed) => {
            let mut best = (0usize, f64::NEG_INFINITY);
            for (k, &score) in score.iter().enumerate() {
                if allowed.get(k).copied().unwrap_or(true) && score > best.1 {
                    best = (k, score);
                }
            }
            best.0
        }
    }
}

/// Each normal's score: the points' least separation from `obstacle` when the first
/// `pinned` clear it by `margin_m`, else `−1e6 +` theirs. One pass over the normals (stored
/// one array per coordinate); each value is computed in the order `Vector3::dot` uses and
/// the minima taken in the points' order, so the choice is the same as a plain loop's to the
/// last bit.
#[inline(always)]
fn scores<P: AsRef<[Vector3<f64>]> + ?Sized>(
    points: &P,
    pinned: usize,
    obstacle: &AxisBox,
    margin_m: f64,
    score: &mut [f64; DIRECTIONS],
) {
    let points = points.as_ref();
    let table = direction_table();
    let (c, h) = (&obstacle.center, &obstacle.half_size);
    for k in 0..DIRECTIONS {
        let (x, y, z) = (table.x[k], table.y[k], table.z[k]);
        let support =
            (x * c.x + y * c.y + z * c.z) + (x.abs() * h.x + y.abs() * h.y + z.abs() * h.z);
        let mut pinned_separation = f64::INFINITY;
        let mut all_separation = f64::INFINITY;
        for (i, p) in points.iter().enumerate() {
            let s = (x * p.x + y * p.y + z * p.z) - support;
            all_separation = all_separation.min(s);
            if i < pinned {
                pinned_separation = pinned_separation.min(s);
            }
        }
        score[k] = if pinned_separation >= margin_m {
            all_separation
        } else {
            -1e6 + pinned_separation
        };
    }
}

/// The best normal of every segment, given each segment's 4 enclosing points and which of
/// them are fixed by the start state (those must clear the plane).
pub fn best_pattern(
    hulls: &[[Vector3<f64>; 4]; SEGMENTS],
    pinned: &[[bool; 4]; SEGMENTS],
    boxes: &[AxisBox; SEGMENTS],
    margin_m: f64,
    allowed: Option<&[bool]>,
) -> [usize; SEGMENTS] {
    std::array::from_fn(|s| {
        // best_direction treats the first `count` points as pinned: order them so.
        let mut points = [Vector3::zeros(); 4];
        let mut count = 0;
        for i in 0..4 {
            if pinned[s][i] {
                points[count] = hulls[s][i];
                count += 1;
            }
        }
        let mut next = count;
        for i in 0..4 {
            if !pinned[s][i] {
                points[next] = hulls[s][i];
                next += 1;
            }
        }
        best_direction(&points, count, &boxes[s], margin_m, allowed)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::distribution::fit_path;

    #[test]
    fn swept_box_contains_the_moving_obstacle() {
        let path = fit_path(|t| Vector3::new(2.0 + 0.3 * (t * 0.9).sin(), 0.2 * t, 0.0)).unwrap();
        let obstacle = Obstacle {
            inflated_size: Vector3::new(1.0, 1.0, 1.0),
            path,
            growth: cgd_scenario::Growth::NONE,
        };
        let sweep = ObstacleSweep::new(&obstacle, 3);
        let swept = sweep.swept_box(0.4, 1.3);
        for k in 0..=200 {
            let t = 0.4 + 0.9 * k as f64 / 200.0;
            let c = obstacle.center_at(t);
            for corner in 0..8 {
                let sign = Vector3::new(
                    if corner & 1 == 0 { -0.5 } else { 0.5 },
                    if corner & 2 == 0 { -0.5 } else { 0.5 },
                    if corner & 4 == 0 { -0.5 } else { 0.5 },
                );
                let p = c + sign.component_mul(&obstacle.inflated_size);
                let d = (p - swept.center).abs() - swept.half_size;
                assert!(d.max() <= 1e-12, "t {t}: {d:?}");
            }
        }
    }

    /// The choice as a plain loop over the normals makes it (`Vector3` arithmetic).
    fn best_direction_reference(
        points: &[Vector3<f64>],
        pinned: usize,
        obstacle: &AxisBox,
        margin_m: f64,
        allowed: Option<&[bool]>,
    ) -> usize {
        let mut best = (0usize, f64::NEG_INFINITY);
        for (k, n) in directions().iter().enumerate() {
            if allowed.is_some_and(|a| !a[k]) {
                continue;
            }
            let support = obstacle.support(n);
            let separations: Vec<f64> = points.iter().map(|p| n.dot(p) - support).collect();
            let pinned_separation = separations[..pinned]
                .iter()
                .fold(f64::INFINITY, |a, &b| a.min(b));
            let all_separation = separations.iter().fold(f64::INFINITY, |a, &b| a.min(b));
            let score = if pinned_separation >= margin_m {
                all_separation
            } else {
                -1e6 + pinned_separation
            };
            if score > best.1 {
                best = (k, score);
            }
        }
        best.0
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        #[test]
        fn best_direction_matches_the_plain_loop(
            values in proptest::collection::vec(-3.0f64..3.0, 18),
            pinned in 0usize..5,
            margin_m in 0.0f64..0.3,
            every_third_allowed in proptest::bool::ANY,
        ) {
            let v = |i: usize| Vector3::new(values[i], values[i + 1], values[i + 2]);
            let points = [v(0), v(3), v(6), v(9)];
            let obstacle = AxisBox { center: v(12), half_size: v(15).abs() * 0.5 };
            let allowed: Vec<bool> = (0..DIRECTIONS).map(|k| k % 3 == 0).collect();
            let allowed = every_third_allowed.then_some(allowed.as_slice());
            let pinned = pinned.min(4);
            proptest::prop_assert_eq!(
                best_direction(&points, pinned, &obstacle, margin_m, allowed),
                best_direction_reference(&points, pinned, &obstacle, margin_m, allowed)
            );
        }
    }

    #[test]
    fn best_direction_points_away_from_the_box() {
        let b = AxisBox {
            center: Vector3::zeros(),
            half_size: Vector3::new(0.5, 0.5, 0.5),
        };
        let pts = [Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.2, 1.2, 0.1)];
        let n = directions()[best_direction(&pts, 0, &b, 0.0, None)];
        assert!((n - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        assert!(separation(&pts, &b, &n) > 0.49);
    }
}
