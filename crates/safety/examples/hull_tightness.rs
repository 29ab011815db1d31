//! Which control points bound a trajectory segment more tightly along a plane's normal: the
//! segment's 4 B-spline control points, its 4 Bézier (Bernstein) points, or its 4 MINVO points
//! (Tordesillas & How, "MINVO basis", 2020; the cubic basis matrix below is the one published
//! with that paper and used by MADER and PANTHER). For each segment of random plans and each of
//! the 426 candidate normals n, the slack is `min_t n·p(t) − min_i n·c_i` (how much room the
//! hull gives away along n; 0 is exact). Prints the mean and the 99th percentile.
//!
//! `cargo run --release -p cgd-safety --example hull_tightness -- 300`

// The published matrix, digit for digit.
#![allow(clippy::excessive_precision)]

use cgd_safety::{directions, segment_hulls, SEGMENTS};
use cgd_scenario::{Distribution, DistributionConfig};
use cgd_trajectory::{Action, Trajectory};
use nalgebra::{Matrix4, RowVector4, Vector3};
use rand::{Rng, SeedableRng};

/// Row i: the coefficients of MINVO basis polynomial λ_i(u) = [u³, u², u, 1] · row, u ∈ [0, 1].
fn minvo_basis() -> Matrix4<f64> {
    Matrix4::new(
        -3.4416308968564118,
        6.9895481477801393,
        -4.4622887507045297,
        0.91437149978080234,
        6.6792587327074839,
        -11.845989901556747,
        5.2523596690684613,
        0.0,
        -6.6792587327074839,
        8.1917862965657040,
        -1.5981560640774179,
        0.085628500219197656,
        3.4416308968564118,
        -3.3353445427890960,
        0.80808514571348655,
        0.0,
    )
}

fn main() {
    let plans: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(300);
    let Some(minvo_inverse) = minvo_basis().try_inverse() else {
        eprintln!("the MINVO basis matrix is singular");
        std::process::exit(1);
    };
    let config = DistributionConfig::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut slack: [Vec<f64>; 3] = Default::default();
    for seed in 0..plans as u64 {
        let Ok(s) = config.sample(Distribution::Id, seed) else {
            continue;
        };
        // a path to the goal bent by up to 1 m at random, flown in 1.5-4 s
        let free_position = [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| {
            let bend = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            s.goal * f + if f < 1.0 { bend } else { Vector3::zeros() }
        });
        let action = Action {
            free_position,
            free_yaw: [0.0; 6],
            t_final_s: rng.random_range(1.5..4.0),
        };
        let Ok(t) = Trajectory::from_action(&s.start, &action) else {
            continue;
        };
        let q: [Vector3<f64>; 10] = match t.position.control_points().try_into() {
            Ok(q) => q,
            Err(_) => continue,
        };
        let bezier = segment_hulls(&q);
        for seg in 0..SEGMENTS {
            let [b0, b1, b2, b3] = bezier[seg];
            // power basis on u ∈ [0, 1]: p(u) = a u³ + b u² + c u + d
            let coefficients = [
                -b0 + b1 * 3.0 - b2 * 3.0 + b3,
                b0 * 3.0 - b1 * 6.0 + b2 * 3.0,
                (b1 - b0) * 3.0,
                b0,
            ];
            let mut minvo = [Vector3::zeros(); 4];
            for axis in 0..3 {
                let row = RowVector4::new(
                    coefficients[0][axis],
                    coefficients[1][axis],
                    coefficients[2][axis],
                    coefficients[3][axis],
                );
                let v = row * minvo_inverse;
                for (i, point) in minvo.iter_mut().enumerate() {
                    point[axis] = v[i];
                }
            }
            // the segment's own B-spline control points (the clamped ends have other weights,
            // but the hull of q_seg..q_seg+3 encloses the segment all the same)
            let bspline = [q[seg], q[seg + 1], q[seg + 2], q[seg + 3]];
            let h = t.position.segment_duration_s();
            let curve: Vec<Vector3<f64>> = (0..=400)
                .map(|k| {
                    t.position
                        .value_on_segment(seg, h * (seg as f64 + k as f64 / 400.0))
                })
                .collect();
            for n in directions() {
                let exact = curve.iter().map(|p| n.dot(p)).fold(f64::INFINITY, f64::min);
                for (which, points) in [bspline, [b0, b1, b2, b3], minvo].iter().enumerate() {
                    let bound = points
                        .iter()
                        .map(|p| n.dot(p))
                        .fold(f64::INFINITY, f64::min);
                    slack[which].push(exact - bound);
                }
            }
        }
    }
    println!("slack along a plane normal, m (segments of {plans} random plans × 426 normals)");
    for (name, values) in ["B-spline control points", "Bezier points", "MINVO points"]
        .iter()
        .zip(slack.iter_mut())
    {
        values.sort_by(f64::total_cmp);
        let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
        let p99 = values[(values.len() * 99 / 100).min(values.len().saturating_sub(1))];
        let worst_negative = values.first().copied().unwrap_or(0.0);
        println!("{name:>24}: mean {mean:.4}, p99 {p99:.4}, min {worst_negative:.2e}");
    }
}
