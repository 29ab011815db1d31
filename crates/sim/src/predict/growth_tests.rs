//! The growing boxes' guarantee, flown against adversaries: an obstacle whose acceleration
//! keeps the configured bound (any cubic path whose acceleration control points stay within it)
//! is predicted at constant velocity from what is observed at the replanning instant, and its
//! box grows by `[loop.growth] acceleration_m_s2`. Then every plan the certificate proves clear
//! of the grown prediction, and every hover the exact test finds clear of it, is clear of the
//! true obstacle — decided by the exact test against the true path. A growth too small for
//! the adversary is caught by the same test (so the property can fail).

use cgd_metrics::{exact_collision_window, CollisionWindow};
use cgd_scenario::{Growth, Obstacle};
use cgd_trajectory::BSpline;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ConstantVelocityPredictor, Grown, Predictor};

/// Horizon of the adversary's whole-episode path (s): beyond every window tested.
const TRUTH_HORIZON_S: f64 = 40.0;

/// A cubic path through `points` (over [0, TRUTH_HORIZON_S]) and the largest acceleration it
/// can reach on any axis: its acceleration is a linear spline in the hull of its acceleration
/// control points.
fn adversary(points: &[Vector3<f64>]) -> (Obstacle, f64) {
    let path = BSpline::new(3, TRUTH_HORIZON_S, points.to_vec()).unwrap();
    let bound = path
        .derivative()
        .derivative()
        .control_points()
        .iter()
        .map(|a| a.amax())
        .fold(0.0, f64::max);
    (Obstacle::new(Vector3::new(0.8, 0.6, 0.7), path), bound)
}

/// The plan: a straight flight at constant speed from `from` to `to` in `t_final_s`, as a
/// 10-point cubic (its control points on the line).
fn line(from: Vector3<f64>, to: Vector3<f64>, t_final_s: f64) -> BSpline<3> {
    let points = (0..10)
        .map(|k| from + (to - from) * (k as f64 / 9.0))
        .collect();
    BSpline::new(3, t_final_s, points).unwrap()
}

#[test]
fn an_obstacle_within_its_bounds_never_meets_a_plan_clear_of_its_grown_box() {
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    let mut point = |xy: f64, z: f64| {
        Vector3::new(
            rng.random_range(-xy..xy),
            rng.random_range(-xy..xy),
            rng.random_range(-z..z),
        )
    };
    let (mut clear, mut certified) = (0, 0);
    let cases = 600;
    for case in 0..cases {
        let points: Vec<Vector3<f64>> = (0..12).map(|_| point(4.0, 1.0)).collect();
        let (truth, acceleration_bound) = adversary(&points);
        let timing = point(10.0, 1.0);
        let t_observe_s = 10.0 + timing.x;
        let t_switch_s = t_observe_s + 0.15 * (1.0 + timing.z);
        let t_final_s = 2.75 + 0.225 * timing.y;
        let hover_s = 1.0 + timing.z;
        let mut predictor = Grown {
            inner: Box::new(ConstantVelocityPredictor),
            bounds: Growth::uniform(0.0, acceleration_bound),
        };
        let predicted = predictor
            .predict(&truth, t_observe_s, t_switch_s)
            .unwrap()
            .obstacle;
        // a plan passing near the obstacle's predicted position
        let near = predicted.center_at(0.5 * t_final_s);
        let plan = line(near + point(5.0, 1.0), near + point(5.0, 1.0), t_final_s);
        let against_prediction = CollisionWindow {
            obstacle_time_offset_s: 0.0,
            from_s: 0.0,
            until_s: t_final_s + hover_s,
        };
        let against_truth = CollisionWindow {
            obstacle_time_offset_s: t_switch_s,
            ..against_prediction
        };
        // the exact test over the plan and its hover
        if !exact_collision_window(&plan, &predicted, &against_prediction).collision {
            clear += 1;
            let truly = exact_collision_window(&plan, &truth, &against_truth);
            assert!(
                !truly.collision,
                "case {case}: clear of the grown box, yet {truly:?}"
            );
        }
        // the certificate over the plan
        let obstacles = std::slice::from_ref(&predicted);
        if let Some(certificate) = cgd_safety::certify(&plan, obstacles, 8) {
            certified += 1;
            assert!(certificate.growth.len() == 1);
            assert!(cgd_safety::verify(&certificate, &plan, obstacles).is_ok());
            let whole = CollisionWindow {
                until_s: t_final_s,
                ..against_truth
            };
            let truly = exact_collision_window(&plan, &truth, &whole);
            assert!(!truly.collision, "case {case}: certified, yet {truly:?}");
        }
    }
    // neither branch may be vacuous
    assert!(
        clear >= cases / 20 && certified >= cases / 10,
        "{clear} clear, {certified} certified of {cases}"
    );
}

#[test]
fn a_growth_below_the_adversarys_bound_is_caught() {
    // the obstacle turns hard after the observation (3 m/s² across its line): at constant
    // velocity it would pass 1.5 m from the hovering UAV, but it swerves into it a second
    // later; the growth of its true bound covers the swerve, a tenth of it does not
    let truth_at = |t: f64| {
        let swerve = if t > 5.0 {
            1.5 * (t - 5.0).powi(2)
        } else {
            0.0
        };
        Vector3::new(-4.0 + t, 1.5 - swerve.min(1.5), 0.0)
    };
    let truth = Obstacle::new(
        Vector3::repeat(0.5),
        crate::world::fit_long_path(truth_at, TRUTH_HORIZON_S, 0.05).unwrap(),
    );
    let plan = line(
        Vector3::new(2.0, 0.0, 0.0),
        Vector3::new(2.0, 0.0, 0.0),
        1.0,
    );
    let window = CollisionWindow {
        obstacle_time_offset_s: 0.0,
        from_s: 0.0,
        until_s: 2.0,
    };
    let hit = exact_collision_window(
        &plan,
        &truth,
        &CollisionWindow {
            obstacle_time_offset_s: 5.0,
            ..window
        },
    );
    assert!(hit.collision, "the adversary must reach the UAV: {hit:?}");
    let predicted = |acceleration: f64| {
        let mut p = Grown {
            inner: Box::new(ConstantVelocityPredictor),
            bounds: Growth::uniform(0.0, acceleration),
        };
        p.predict(&truth, 5.0, 5.0).unwrap().obstacle
    };
    assert!(exact_collision_window(&plan, &predicted(3.0), &window).collision);
    assert!(!exact_collision_window(&plan, &predicted(0.3), &window).collision);
}
