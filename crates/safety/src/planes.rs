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

/// The candidate plane normals: every non-zero vector in {−1, 0, 1}³, normalised, then a
/// Fibonacci sphere (about 6° apart).
pub fn directions() -> &'static [Vector3<f64>] {
    static DIRECTIONS: std::sync::OnceLock<Vec<Vector3<f64>>> = std::sync::OnceLock::new();
    DIRECTIONS.get_or_init(|| {
        let mut out = Vec::with_capacity(26 + FIBONACCI_DIRECTIONS);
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
        // Between samples the centre moves at most speed · dt / 2 from the nearest sample.
        let half = self.obstacle.inflated_size * 0.5 + self.speed_bound_m_s * (0.5 * dt.abs());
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
    let pinned = pinned.min(points.len());
    let mut best = (0usize, f64::NEG_INFINITY);
    for (k, n) in directions().iter().enumerate() {
        if allowed.is_some_and(|a| !a.get(k).copied().unwrap_or(true)) {
            continue;
        }
        let support = obstacle.support(n);
        let mut pinned_separation = f64::INFINITY;
        let mut all_separation = f64::INFINITY;
        for (i, p) in points.iter().enumerate() {
            let s = n.dot(p) - support;
            if i < pinned {
                pinned_separation = pinned_separation.min(s);
            }
            all_separation = all_separation.min(s);
        }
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
