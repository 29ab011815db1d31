//! The fixed definitions every verdict uses (docs/cost.md, "Dynamic violation", "Goal" and
//! "Feasible"; docs/formats.md, "Plan"): the violation tolerances, the dense sample period of
//! the violation check, the goal tolerance and the start-state tolerance. They are constants,
//! never configuration: a `[cost]` table changes what a planner optimises, never what
//! "violation", "feasible" or "passes `cgd check`" means.

// `!(x <= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use nalgebra::Vector3;

/// Relative tolerance on control points: a velocity, acceleration, jerk or yaw-rate control
/// point violates its limit when |value| / limit > 1 + 1e-6.
pub const CONTROL_POINT_TOLERANCE: f64 = 1e-6;

/// Relative tolerance on densely sampled values: |value| / limit > 1 + 1 % violates.
pub const DENSE_TOLERANCE: f64 = 0.01;

/// Period of the dense violation check (s): every 10 ms, and `t_f`.
pub const DENSE_SAMPLE_PERIOD_S: f64 = 0.01;

/// Farthest a plan's end point `p(t_f)` may be from the goal for the plan to count as
/// reaching it (m). The goal is imposed through the final control point q7 (= p(t_f)): goal
/// conditioning sets it to the goal, the QP moves it only against a weight 100× that of
/// the other points, and the cost charges α_gp = 1e3 per m² of miss (10 at 0.1 m, half a
/// typical plan's whole cost). 0.1 m is also the closed-loop flights' success radius.
pub const GOAL_TOLERANCE_M: f64 = 0.1;

/// Tolerance of the start-state check (relative, with a floor of the same absolute value):
/// each axis of the trajectory's position, velocity and acceleration at t = 0, its yaw
/// (modulo 2π) and its yaw rate must lie within `1e-6 · max(1, |scenario value|)` of the
/// scenario's start state (m, m/s, m/s², rad, rad/s). A plan built from its scenario
/// (`Trajectory::from_action`) starts there to rounding, about 1e-12.
pub const START_STATE_TOLERANCE: f64 = 1e-6;

/// Whether `|got − want| ≤ START_STATE_TOLERANCE · max(1, |want|)` (false for NaN).
fn within_start_tolerance(got: f64, want: f64) -> bool {
    (got - want).abs() <= START_STATE_TOLERANCE * want.abs().max(1.0)
}

/// `a − b` for angles, in [−π, π].
fn angle_difference(a: f64, b: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let d = (a - b).rem_euclid(tau);
    if d > std::f64::consts::PI {
        d - tau
    } else {
        d
    }
}

/// Where `trajectory` does not start in `scenario`'s start state, in words (`None` when it
/// does, within [`START_STATE_TOLERANCE`]): the first quantity off, with both values.
pub fn start_mismatch(trajectory: &Trajectory, scenario: &Scenario) -> Option<String> {
    let start = &scenario.start;
    let velocity = trajectory.position.derivative();
    let acceleration = velocity.derivative();
    let vectors: [(&str, &str, Vector3<f64>, Vector3<f64>); 3] = [
        (
            "position",
            "m",
            trajectory.position.value(0.0),
            start.position,
        ),
        ("velocity", "m/s", velocity.value(0.0), start.velocity),
        (
            "acceleration",
            "m/s²",
            acceleration.value(0.0),
            start.acceleration,
        ),
    ];
    for (name, unit, got, want) in vectors {
        if !(0..3).all(|i| within_start_tolerance(got[i], want[i])) {
            return Some(format!(
                "does not start in its scenario's start state: {name} at t = 0 is \
                 [{:.6}, {:.6}, {:.6}] {unit}, the scenario's start is [{:.6}, {:.6}, {:.6}] \
                 {unit} ({:.3e} {unit} apart)",
                got.x,
                got.y,
                got.z,
                want.x,
                want.y,
                want.z,
                (got - want).norm()
            ));
        }
    }
    let yaw = trajectory.yaw.value(0.0)[0];
    let yaw_off = angle_difference(yaw, start.yaw);
    if !(yaw_off.abs() <= START_STATE_TOLERANCE * start.yaw.abs().max(1.0)) {
        return Some(format!(
            "does not start in its scenario's start state: yaw at t = 0 is {yaw:.6} rad, the \
             scenario's start is {:.6} rad",
            start.yaw
        ));
    }
    let yaw_rate = trajectory.yaw.derivative().value(0.0)[0];
    if !within_start_tolerance(yaw_rate, start.yaw_rate) {
        return Some(format!(
            "does not start in its scenario's start state: yaw rate at t = 0 is {yaw_rate:.6} \
             rad/s, the scenario's start is {:.6} rad/s",
            start.yaw_rate
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{Distribution, DistributionConfig};
    use cgd_trajectory::Action;
    use proptest::prelude::*;

    fn scenario(seed: u64) -> Scenario {
        let mut s = DistributionConfig::default()
            .sample(Distribution::Id, seed)
            .unwrap();
        s.start.velocity = Vector3::new(1.0, -0.5, 0.2);
        s.start.acceleration = Vector3::new(0.3, 0.1, -0.4);
        s.start.yaw = 0.2;
        s.start.yaw_rate = -0.3;
        s
    }

    fn plan(s: &Scenario, t_final_s: f64) -> Trajectory {
        let g = s.goal;
        Trajectory::from_action(
            &s.start,
            &Action {
                free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| g * f),
                free_yaw: [0.1; 6],
                t_final_s,
            },
        )
        .unwrap()
    }

    proptest! {
        /// A plan built from its scenario's start state passes the start check at any
        /// duration; the same plan checked against a start moved by more than the tolerance
        /// in any one quantity (position, velocity, acceleration, yaw, yaw rate) fails it,
        /// naming that quantity.
        #[test]
        fn a_moved_start_is_caught(
            seed in 0u64..20,
            t_final_s in 0.3f64..20.0,
            which in 0usize..5,
            axis in 0usize..3,
            shift in prop_oneof![1e-5f64..1e-3, 1e-3f64..30.0, -30.0f64..-1e-5],
        ) {
            let s = scenario(seed);
            let t = plan(&s, t_final_s);
            prop_assert_eq!(start_mismatch(&t, &s), None);
            let mut moved = s.clone();
            let name = match which {
                0 => { moved.start.position[axis] += shift; "position" }
                1 => { moved.start.velocity[axis] += shift; "velocity" }
                2 => { moved.start.acceleration[axis] += shift; "acceleration" }
                3 => { moved.start.yaw += shift.clamp(-3.0, 3.0); "yaw at" }
                _ => { moved.start.yaw_rate += shift; "yaw rate" }
            };
            let found = start_mismatch(&t, &moved);
            prop_assert!(found.as_deref().is_some_and(|m| m.contains(name)), "{:?}", found);
        }
    }

    #[test]
    fn yaw_is_compared_modulo_a_turn() {
        let s = scenario(1);
        let t = plan(&s, 2.0);
        let mut turned = s.clone();
        turned.start.yaw += std::f64::consts::TAU;
        assert_eq!(start_mismatch(&t, &turned), None);
        assert!(angle_difference(3.1, -3.1).abs() < 0.1);
    }
}
