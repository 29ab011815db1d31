//! What every table measures: the cost J with its terms, collision against every moving
//! obstacle's box at any instant (the exact test of [`collision`]), dynamic violation, the
//! goal miss, best-of-N selection (docs/cost.md), the plan file (docs/formats.md#plan) and
//! checking a plan from it (`check`). Every verdict uses the fixed definitions of
//! [`verdict`]; the [`CostConfig`] only weighs the cost.

pub mod check;
pub mod collision;
pub mod cost_config;
pub mod plan;
pub mod scene;
pub mod verdict;

use cgd_scenario::Scenario;
use cgd_trajectory::{sample_times, PiecewisePolynomial, Trajectory};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use check::{check_plan, describe_failure, CheckReport};
pub use collision::{exact_collision, exact_collision_window, CollisionReport, CollisionWindow};
pub use cost_config::{CostConfig, CostConfigError};
pub use plan::{load_plan, parse_plan, save_plan, MetricsJson, PlanJson, TrajectoryJson};
pub use scene::{scene_clear_window, scene_collision_from, scene_collision_window};
pub use verdict::{
    CONTROL_POINT_TOLERANCE, DENSE_SAMPLE_PERIOD_S, DENSE_TOLERANCE, GOAL_TOLERANCE_M,
    START_STATE_TOLERANCE,
};

/// The cost J and its weighted terms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CostTerms {
    /// α_j ∫‖jerk‖² dt
    pub jerk: f64,
    /// α_ψ ∫ψ̈² dt
    pub yaw: f64,
    /// α_T t_f
    pub time: f64,
    /// α_gp ‖p(t_f) − g‖²
    pub goal: f64,
    /// α_FOV × fraction of time the obstacle centre is outside the camera cone
    pub fov: f64,
    pub total: f64,
}

/// Worst ratio |value| / limit seen for each constrained quantity, on control points and on
/// dense samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LimitUsage {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
    pub yaw_rate: f64,
}

/// Everything the tables need about one trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub cost: CostTerms,
    /// Inside some obstacle's inflated box at some instant of [0, t_f] (the exact test).
    pub collision: bool,
    pub dynamic_violation: bool,
    /// Earliest instant inside a box, if any (s).
    pub first_collision_s: Option<f64>,
    /// The exact test's findings over every obstacle: time inside, deepest penetration,
    /// smallest clearance.
    pub safety: CollisionReport,
    pub control_point_usage: LimitUsage,
    pub dense_usage: LimitUsage,
    /// Distance from the end point `p(t_f)` to the goal (m).
    #[serde(default)]
    pub goal_miss_m: f64,
}

impl Evaluation {
    /// Ends within [`GOAL_TOLERANCE_M`] of the goal (false for NaN).
    pub fn reaches_goal(&self) -> bool {
        self.goal_miss_m <= GOAL_TOLERANCE_M
    }

    /// Neither collision nor violation, and the goal reached (docs/cost.md#feasible-and-best-of-n).
    pub fn is_feasible(&self) -> bool {
        !self.collision && !self.dynamic_violation && self.reaches_goal()
    }
}

/// The exact test against every obstacle of the scene, merged (with the broad phase of
/// [`scene`]: the same report).
pub fn scene_collision(
    position: &cgd_trajectory::BSpline<3>,
    scenario: &Scenario,
) -> CollisionReport {
    scene_collision_window(
        position,
        &scenario.obstacles,
        &CollisionWindow::whole(position.t_final_s()),
    )
}

impl Evaluation {
    /// The same evaluation with `obstacles` added to the scene it was made against: the exact
    /// test's report merged with theirs (the broad phase skips those the plan cannot reach),
    /// and the collision verdict from it. The cost does not depend on them.
    pub fn with_obstacles(
        mut self,
        position: &cgd_trajectory::BSpline<3>,
        obstacles: &[&cgd_scenario::Obstacle],
    ) -> Self {
        let window = CollisionWindow::whole(position.t_final_s());
        self.safety = scene_collision_from(self.safety, position, obstacles, &window);
        self.collision = self.safety.collision;
        self.first_collision_s = self.safety.first_inside_s;
        self
    }
}

/// Evaluates one trajectory against its scenario.
pub fn evaluate(trajectory: &Trajectory, scenario: &Scenario, config: &CostConfig) -> Evaluation {
    let t_final = trajectory.t_final_s();
    let limits = &scenario.limits;
    let position = &trajectory.position;
    let yaw = &trajectory.yaw;
    let h = position.segment_duration_s();

    // Control-point usage (convex hull: bounding these bounds the curve).
    let velocity_cp = position.derivative();
    let acceleration_cp = velocity_cp.derivative();
    let jerk_cp = acceleration_cp.derivative();
    let yaw_rate_cp = yaw.derivative();
    let yaw_acceleration_cp = yaw_rate_cp.derivative();
    let max_abs3 = |pts: &[Vector3<f64>]| {
        pts.iter()
            .flat_map(|p| p.iter().map(|v| v.abs()))
            .fold(0.0f64, f64::max)
    };
    let control_point_usage = LimitUsage {
        velocity: max_abs3(velocity_cp.control_points()) / limits.velocity,
        acceleration: max_abs3(acceleration_cp.control_points()) / limits.acceleration,
        jerk: max_abs3(jerk_cp.control_points()) / limits.jerk,
        yaw_rate: yaw_rate_cp
            .control_points()
            .iter()
            .map(|p| p[0].abs())
            .fold(0.0, f64::max)
            / limits.yaw_rate,
    };

    // Exact integrals: jerk (cubic) and yaw acceleration (quadratic) are constant per segment.
    let jerk_integral: f64 = jerk_cp
        .control_points()
        .iter()
        .map(|j| j.norm_squared() * h)
        .sum();
    let yaw_integral: f64 = yaw_acceleration_cp
        .control_points()
        .iter()
        .map(|a| a[0] * a[0] * yaw.segment_duration_s())
        .sum();

    // Dense pass (the polynomials from the derivative curves above).
    let position_poly =
        PiecewisePolynomial::with_derivatives(position, &[velocity_cp, acceleration_cp, jerk_cp]);
    let yaw_poly = PiecewisePolynomial::with_derivatives(yaw, &[yaw_rate_cp, yaw_acceleration_cp]);
    // The FOV term watches the obstacle the students observe.
    let watched = scenario.observed_obstacle();
    let obstacle_poly = PiecewisePolynomial::from_spline(&watched.path);
    let obstacle_horizon = watched.path.t_final_s();
    let cos_half_angle = config.fov_half_angle_deg.to_radians().cos();
    let amax = |x: Vector3<f64>| x.iter().map(|c| c.abs()).fold(0.0f64, f64::max);
    // the peaks themselves, divided by the limits after the loop: for a positive limit the
    // largest quotient is the largest peak's (division rounds monotonically)
    let mut dense_peak = LimitUsage::default();
    let mut outside_fov = 0usize;
    let mut samples = 0usize;
    // the camera cone at `t`, located on the position and yaw segments
    let out_of_view =
        |t: f64, (segment, tau_s): (usize, f64), (yaw_segment, yaw_tau_s): (usize, f64)| {
            let p = position_poly.derivative_on(segment, tau_s, 0);
            let center = obstacle_poly.value(t.min(obstacle_horizon));
            let psi = yaw_poly.derivative_on(yaw_segment, yaw_tau_s, 0)[0];
            let to_obstacle = center - p;
            let distance = to_obstacle.norm();
            let cos_angle = if distance > 1e-9 {
                let (sin_psi, cos_psi) = psi.sin_cos();
                (to_obstacle.x * cos_psi + to_obstacle.y * sin_psi) / distance
            } else {
                1.0
            };
            cos_angle < cos_half_angle
        };
    // The violation check samples at the fixed period; the FOV term at the config's, in the
    // same pass when the two agree (the default), in a pass of its own otherwise.
    let fov_in_violation_pass = config.sample_period_s == DENSE_SAMPLE_PERIOD_S;
    // a cubic's jerk is constant on a segment: read once on each segment a sample falls in
    let jerk_is_piecewise_constant = position.degree() <= 3;
    let mut jerk_segment = None;
    for t in sample_times(t_final, DENSE_SAMPLE_PERIOD_S) {
        let (segment, tau_s) = position_poly.locate(t);
        let (yaw_segment, yaw_tau_s) = yaw_poly.locate(t);
        if fov_in_violation_pass {
            samples += 1;
            if out_of_view(t, (segment, tau_s), (yaw_segment, yaw_tau_s)) {
                outside_fov += 1;
            }
        }
        let v = position_poly.derivative_on(segment, tau_s, 1);
        let a = position_poly.derivative_on(segment, tau_s, 2);
        dense_peak.velocity = dense_peak.velocity.max(amax(v));
        dense_peak.acceleration = dense_peak.acceleration.max(amax(a));
        if !jerk_is_piecewise_constant || jerk_segment != Some(segment) {
            jerk_segment = Some(segment);
            let j = position_poly.derivative_on(segment, tau_s, 3);
            dense_peak.jerk = dense_peak.jerk.max(amax(j));
        }
        let yaw_rate = yaw_poly.derivative_on(yaw_segment, yaw_tau_s, 1)[0];
        dense_peak.yaw_rate = dense_peak.yaw_rate.max(yaw_rate.abs());
    }
    if !fov_in_violation_pass {
        for t in sample_times(t_final, config.sample_period_s) {
            samples += 1;
            if out_of_view(t, position_poly.locate(t), yaw_poly.locate(t)) {
                outside_fov += 1;
            }
        }
    }
    let dense_usage = LimitUsage {
        velocity: dense_peak.velocity / limits.velocity,
        acceleration: dense_peak.acceleration / limits.acceleration,
        jerk: dense_peak.jerk / limits.jerk,
        yaw_rate: dense_peak.yaw_rate / limits.yaw_rate,
    };
    let fov_fraction = outside_fov as f64 / samples.max(1) as f64;
    let goal_error = position.value(t_final) - scenario.goal;
    let mut cost = CostTerms {
        jerk: config.jerk_weight * jerk_integral,
        yaw: config.yaw_acceleration_weight * yaw_integral,
        time: config.time_weight * t_final,
        goal: config.goal_weight * goal_error.norm_squared(),
        fov: config.fov_weight * fov_fraction,
        total: 0.0,
    };
    cost.total = cost.jerk + cost.yaw + cost.time + cost.goal + cost.fov;
    let over = |u: &LimitUsage, tolerance: f64| {
        let bound = 1.0 + tolerance;
        !(u.velocity <= bound && u.acceleration <= bound && u.jerk <= bound && u.yaw_rate <= bound)
    };
    let dynamic_violation =
        over(&control_point_usage, CONTROL_POINT_TOLERANCE) || over(&dense_usage, DENSE_TOLERANCE);
    let safety = scene_collision(position, scenario);
    Evaluation {
        cost,
        collision: safety.collision,
        dynamic_violation,
        first_collision_s: safety.first_inside_s,
        safety,
        control_point_usage,
        dense_usage,
        goal_miss_m: goal_error.norm(),
    }
}

/// Best of N (docs/cost.md#feasible-and-best-of-n): the lowest cost among feasible rollouts
/// (no collision, no violation, the goal reached), else the lowest cost overall. `None` only for an empty slice. NaN costs rank last.
pub fn select_best(evaluations: &[Evaluation]) -> Option<usize> {
    let by_cost = |a: &(usize, &Evaluation), b: &(usize, &Evaluation)| {
        let key = |e: &Evaluation| {
            if e.cost.total.is_nan() {
                f64::INFINITY
            } else {
                e.cost.total
            }
        };
        key(a.1).total_cmp(&key(b.1))
    };
    evaluations
        .iter()
        .enumerate()
        .filter(|(_, e)| e.is_feasible())
        .min_by(by_cost)
        .or_else(|| evaluations.iter().enumerate().min_by(by_cost))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::Obstacle;
    use cgd_trajectory::{Action, InitialState, Limits};

    fn straight(t_final: f64, goal: Vector3<f64>, lateral: f64) -> Trajectory {
        let free_position = [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| {
            let bump = if f < 1.0 { lateral } else { 0.0 };
            goal * f + Vector3::new(0.0, bump, 0.0)
        });
        Trajectory::from_action(
            &InitialState::at_rest(),
            &Action {
                free_position,
                free_yaw: [0.0; 6],
                t_final_s: t_final,
            },
        )
        .unwrap()
    }

    fn scenario(obstacle_center: Vector3<f64>, limits: Limits) -> Scenario {
        Scenario::single(
            InitialState::at_rest(),
            Vector3::new(3.0, 0.0, 0.0),
            Obstacle::fixed(obstacle_center, Vector3::new(1.0, 1.0, 1.0)),
            limits,
        )
    }

    #[test]
    fn collision_on_both_sides_of_the_box_boundary() {
        let traj = straight(3.0, Vector3::new(3.0, 0.0, 0.0), 0.0);
        let config = CostConfig::default();
        // the straight line runs along y = 0: a box whose face sits just above/below y = 0
        let hit = evaluate(
            &traj,
            &scenario(Vector3::new(1.5, 0.49, 0.0), Limits::TRAINING),
            &config,
        );
        assert!(hit.collision);
        let miss = evaluate(
            &traj,
            &scenario(Vector3::new(1.5, 0.51, 0.0), Limits::TRAINING),
            &config,
        );
        assert!(!miss.collision);
        assert!(miss.first_collision_s.is_none());
    }

    #[test]
    fn moving_obstacle_collides_only_at_the_same_instant() {
        let traj = straight(3.0, Vector3::new(3.0, 0.0, 0.0), 0.0);
        let config = CostConfig::default();
        let mut s = scenario(Vector3::new(1.5, 0.0, 0.0), Limits::TRAINING);
        // obstacle sweeps across the path long after the UAV has passed
        s.obstacles[0].path =
            cgd_scenario::distribution::fit_path(|t| Vector3::new(1.5, 5.0 - t * 0.5, 0.0))
                .unwrap();
        assert!(!evaluate(&traj, &s, &config).collision);
        // the same obstacle, now sitting on the path at planning time
        s.obstacles[0].path =
            cgd_scenario::distribution::fit_path(|t| Vector3::new(1.5, 0.2 * t, 0.0)).unwrap();
        assert!(evaluate(&traj, &s, &config).collision);
    }

    #[test]
    fn violation_on_both_sides_of_each_limit() {
        let traj = straight(3.0, Vector3::new(3.0, 0.0, 0.0), 0.0);
        let config = CostConfig::default();
        let e = evaluate(
            &traj,
            &scenario(Vector3::new(1.5, 3.0, 0.0), Limits::TRAINING),
            &config,
        );
        let u = e.control_point_usage;
        assert!(!e.dynamic_violation);
        for which in 0..3 {
            let mut just_ok = Limits::TRAINING;
            let mut just_over = Limits::TRAINING;
            match which {
                0 => {
                    just_ok.velocity = u.velocity * 2.5 * (1.0 + 1e-7);
                    just_over.velocity = u.velocity * 2.5 * (1.0 - 1e-5);
                }
                1 => {
                    just_ok.acceleration = u.acceleration * 5.5 * (1.0 + 1e-7);
                    just_over.acceleration = u.acceleration * 5.5 * (1.0 - 1e-5);
                }
                _ => {
                    just_ok.jerk = u.jerk * 30.0 * (1.0 + 1e-7);
                    just_over.jerk = u.jerk * 30.0 * (1.0 - 1e-5);
                }
            }
            let far = Vector3::new(1.5, 3.0, 0.0);
            assert!(
                !evaluate(&traj, &scenario(far, just_ok), &config).dynamic_violation,
                "{which}"
            );
            assert!(
                evaluate(&traj, &scenario(far, just_over), &config).dynamic_violation,
                "{which}"
            );
        }
        // yaw rate
        let mut yaw_traj = traj.clone();
        for (i, y) in yaw_traj
            .yaw
            .control_points_mut()
            .iter_mut()
            .enumerate()
            .skip(2)
        {
            y[0] = 0.1 * i as f64;
        }
        let e = evaluate(
            &yaw_traj,
            &scenario(Vector3::new(1.5, 3.0, 0.0), Limits::TRAINING),
            &config,
        );
        let mut lim = Limits::TRAINING;
        lim.yaw_rate = e.control_point_usage.yaw_rate * 5.0 * (1.0 - 1e-5);
        assert!(
            evaluate(
                &yaw_traj,
                &scenario(Vector3::new(1.5, 3.0, 0.0), lim),
                &config
            )
            .dynamic_violation
        );
    }

    #[test]
    fn cost_terms_by_hand() {
        // A straight line at rest-to-rest: jerk integral is exact; goal error is zero; the
        // obstacle is straight ahead, so the camera (yaw 0) always sees it.
        let traj = straight(2.5, Vector3::new(3.0, 0.0, 0.0), 0.0);
        let config = CostConfig::default();
        let e = evaluate(
            &traj,
            &scenario(Vector3::new(6.0, 0.0, 0.0), Limits::TRAINING),
            &config,
        );
        assert!((e.cost.time - 20.0).abs() < 1e-12);
        assert!(e.cost.goal.abs() < 1e-18);
        assert_eq!(e.cost.fov, 0.0);
        assert_eq!(e.cost.yaw, 0.0);
        // jerk integral by numerical quadrature of the dense jerk
        let poly = PiecewisePolynomial::from_spline(&traj.position);
        let n = 70_000;
        let dt = 2.5 / n as f64;
        let numeric: f64 = (0..n)
            .map(|k| poly.derivative((k as f64 + 0.5) * dt, 3).norm_squared() * dt)
            .sum();
        assert!((e.cost.jerk - 1e-6 * numeric).abs() < 1e-9 * (1.0 + numeric));
        // obstacle behind the UAV: out of view all the time
        let e = evaluate(
            &traj,
            &scenario(Vector3::new(-6.0, 0.0, 0.0), Limits::TRAINING),
            &config,
        );
        assert!((e.cost.fov - 100.0).abs() < 1e-9);
        // a goal miss of 0.1 m costs 1e3 × 0.01
        let mut s = scenario(Vector3::new(6.0, 0.0, 0.0), Limits::TRAINING);
        s.goal = Vector3::new(3.0, 0.1, 0.0);
        let e = evaluate(&traj, &s, &config);
        assert!((e.cost.goal - 10.0).abs() < 1e-9);
        assert!((e.cost.total - (e.cost.jerk + e.cost.time + e.cost.goal)).abs() < 1e-9);
    }

    #[test]
    fn best_of_n_prefers_feasible_then_cost() {
        let base = Evaluation {
            cost: CostTerms {
                total: 10.0,
                ..Default::default()
            },
            collision: false,
            dynamic_violation: false,
            first_collision_s: None,
            safety: CollisionReport::none(),
            control_point_usage: LimitUsage::default(),
            dense_usage: LimitUsage::default(),
            goal_miss_m: 0.0,
        };
        let mut cheap_collides = base;
        cheap_collides.cost.total = 1.0;
        cheap_collides.collision = true;
        let mut pricey = base;
        pricey.cost.total = 30.0;
        assert_eq!(select_best(&[cheap_collides, pricey, base]), Some(2));
        let mut all_bad = [cheap_collides, cheap_collides];
        all_bad[1].cost.total = 0.5;
        assert_eq!(select_best(&all_bad), Some(1));
        let mut nan = base;
        nan.cost.total = f64::NAN;
        nan.dynamic_violation = true;
        assert_eq!(select_best(&[nan, cheap_collides]), Some(1));
        assert_eq!(select_best(&[]), None);
    }
}
