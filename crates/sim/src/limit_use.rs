//! The limit use of a flown stretch in WORLD axes ([`world_limit_use`]): the largest
//! |component| / limit of the velocity, acceleration and jerk on each world axis, and of the
//! yaw rate, over a trajectory's first `flown_s` seconds. Exact, not sampled: on each segment of
//! the cubic position spline a velocity component is a quadratic (largest at an end of the
//! flown part of the segment or where the acceleration component, linear there, crosses 0),
//! an acceleration component and the yaw rate are linear (largest at an end), and the jerk is
//! constant. Beyond `t_final` the UAV hovers (every derivative 0).
//!
//! A flight whose use exceeds 1 by more than [`LIMIT_USE_ROUNDING`] (relative) broke one of
//! the world's limits ([`exceeds_limits`]).

use cgd_metrics::LimitUsage;
use cgd_trajectory::{Limits, Trajectory};
use nalgebra::Vector3;

/// Relative allowance for rounding before a limit use above 1 counts as a violation.
pub const LIMIT_USE_ROUNDING: f64 = 1e-9;

/// Whether `usage` breaks a limit (beyond [`LIMIT_USE_ROUNDING`]).
pub fn exceeds_limits(usage: &LimitUsage) -> bool {
    let worst = usage
        .velocity
        .max(usage.acceleration)
        .max(usage.jerk)
        .max(usage.yaw_rate);
    worst > 1.0 + LIMIT_USE_ROUNDING || worst.is_nan()
}

fn axis_max(x: &Vector3<f64>) -> f64 {
    x.iter().fold(0.0f64, |m, c| m.max(c.abs()))
}

/// The world-axis limit use of `trajectory` (world coordinates) over `[0, flown_s]` of its own
/// time (see the module doc).
pub fn world_limit_use(trajectory: &Trajectory, flown_s: f64, limits: &Limits) -> LimitUsage {
    let mut usage = LimitUsage::default();
    let end_s = flown_s.min(trajectory.t_final_s());
    // also refuses a NaN stretch
    if end_s.is_nan() || end_s <= 0.0 {
        return usage;
    }
    let v = trajectory.position.derivative();
    let a = v.derivative();
    let j = a.derivative();
    let h = v.segment_duration_s();
    for k in 0..v.segments() {
        let from = k as f64 * h;
        if from >= end_s {
            break;
        }
        let to = ((k + 1) as f64 * h).min(end_s);
        let (a0, a1) = (a.value_on_segment(k, from), a.value_on_segment(k, to));
        let mut speed =
            axis_max(&v.value_on_segment(k, from)).max(axis_max(&v.value_on_segment(k, to)));
        for i in 0..3 {
            // the vertex of this velocity component's quadratic, if inside the stretch
            if (a0[i] < 0.0) != (a1[i] < 0.0) && a0[i] != a1[i] {
                let t = from + (to - from) * a0[i] / (a0[i] - a1[i]);
                speed = speed.max(v.value_on_segment(k, t)[i].abs());
            }
        }
        usage.velocity = usage.velocity.max(speed / limits.velocity);
        usage.acceleration = usage
            .acceleration
            .max(axis_max(&a0).max(axis_max(&a1)) / limits.acceleration);
        if let Some(jk) = j.control_points().get(k) {
            usage.jerk = usage.jerk.max(axis_max(jk) / limits.jerk);
        }
    }
    let yaw_rate = trajectory.yaw.derivative();
    let hy = yaw_rate.segment_duration_s();
    for k in 0..yaw_rate.segments() {
        let from = k as f64 * hy;
        if from >= end_s {
            break;
        }
        let to = ((k + 1) as f64 * hy).min(end_s);
        let rate = yaw_rate.value_on_segment(k, from)[0]
            .abs()
            .max(yaw_rate.value_on_segment(k, to)[0].abs());
        usage.yaw_rate = usage.yaw_rate.max(rate / limits.yaw_rate);
    }
    usage
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_trajectory::BSpline;
    use nalgebra::Vector1;
    use proptest::prelude::*;

    fn limits() -> Limits {
        Limits {
            velocity: 2.0,
            acceleration: 3.0,
            jerk: 7.0,
            yaw_rate: 1.5,
        }
    }

    proptest! {
        /// The exact use is never below a dense sampled one, and exceeds it by no more than
        /// what a 1 ms grid can miss.
        #[test]
        fn exact_use_bounds_a_dense_sampled_one(
            points in proptest::collection::vec(proptest::array::uniform3(-3.0f64..3.0), 10),
            yaws in proptest::collection::vec(-2.0f64..2.0, 9),
            t_final in 0.5f64..4.0,
            flown_fraction in 0.1f64..1.5,
        ) {
            let points = points.iter().map(|p| Vector3::from(*p)).collect();
            let position = BSpline::new(3, t_final, points).unwrap();
            let yaws = yaws.iter().map(|&y| Vector1::new(y)).collect();
            let yaw = BSpline::new(2, t_final, yaws).unwrap();
            let trajectory = Trajectory { position, yaw };
            let flown = t_final * flown_fraction;
            let exact = world_limit_use(&trajectory, flown, &limits());
            let v = trajectory.position.derivative();
            let a = v.derivative();
            let j = a.derivative();
            let r = trajectory.yaw.derivative();
            let end = flown.min(t_final);
            let n = (end / 1e-3).ceil() as usize;
            let mut sampled = LimitUsage::default();
            for s in 0..=n {
                let t = (s as f64 * 1e-3).min(end);
                sampled.velocity = sampled.velocity.max(axis_max(&v.value(t)) / 2.0);
                sampled.acceleration = sampled.acceleration.max(axis_max(&a.value(t)) / 3.0);
                sampled.jerk = sampled.jerk.max(axis_max(&j.value(t)) / 7.0);
                sampled.yaw_rate = sampled.yaw_rate.max(r.value(t)[0].abs() / 1.5);
            }
            let tol = 1e-9;
            prop_assert!(exact.velocity >= sampled.velocity - tol);
            prop_assert!(exact.acceleration >= sampled.acceleration - tol);
            prop_assert!(exact.jerk >= sampled.jerk - tol);
            prop_assert!(exact.yaw_rate >= sampled.yaw_rate - tol);
            // a 1 ms grid misses at most max|a| dt / 2 on a velocity component (and max|j|
            // dt / 2 on an acceleration component); here divided by the limits
            let (a_max, j_max) = (exact.acceleration * 3.0, exact.jerk * 7.0);
            prop_assert!(exact.velocity <= sampled.velocity + a_max * 0.5e-3 / 2.0 + tol);
            prop_assert!(exact.acceleration <= sampled.acceleration + j_max * 0.5e-3 / 3.0 + tol);
        }
    }

    #[test]
    fn a_hover_uses_nothing_and_a_fast_line_is_a_violation() {
        let hover = Trajectory {
            position: BSpline::new(3, 1.0, vec![Vector3::new(1.0, 2.0, 3.0); 10]).unwrap(),
            yaw: BSpline::new(2, 1.0, vec![Vector1::new(0.3); 9]).unwrap(),
        };
        let u = world_limit_use(&hover, 5.0, &limits());
        assert_eq!(u, LimitUsage::default());
        assert!(!exceeds_limits(&u));
        // a straight line at constant speed 3 m/s on x (control points evenly spaced)
        let line = Trajectory {
            position: BSpline::new(
                3,
                1.0,
                (0..10)
                    .map(|k| Vector3::new(3.0 * (k as f64 - 1.0) / 7.0, 0.0, 0.0))
                    .collect(),
            )
            .unwrap(),
            yaw: BSpline::new(2, 1.0, vec![Vector1::new(0.0); 9]).unwrap(),
        };
        let u = world_limit_use(&line, 1.0, &limits());
        assert!(u.velocity > 1.0 && exceeds_limits(&u), "{u:?}");
        assert!(!exceeds_limits(&LimitUsage {
            velocity: 1.0 + 1e-12,
            ..LimitUsage::default()
        }));
    }
}
