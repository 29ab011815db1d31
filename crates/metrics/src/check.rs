//! Checking a plan from its own scenario and trajectory, whatever made it: the trajectory's
//! start state held against the scenario's, the metrics recomputed (collision decided
//! exactly, the goal miss measured), the certificate it carries verified, and what its file
//! claims compared, never trusted. Every tolerance is a fixed constant of [`crate::verdict`]. `cgd check` prints this report, and the Python
//! package returns it as a dict.

use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use serde_json::json;

use crate::verdict::start_mismatch;
use crate::{evaluate, CostConfig, Evaluation, MetricsJson, PlanJson, GOAL_TOLERANCE_M};

/// What checking a plan found.
#[derive(Clone, Debug)]
pub struct CheckReport {
    /// The metrics recomputed from the scenario and the trajectory.
    pub evaluation: Evaluation,
    /// `None` without a certificate; `Some(Err(reason))` for one that does not hold.
    pub certificate: Option<Result<(), String>>,
    /// Why the plan fails (a start other than its scenario's, a collision, a violation, an end
    /// too far from the goal, a certificate that does not hold, a claim the recomputation
    /// contradicts); empty when it passes.
    pub failures: Vec<String>,
    /// What differs without failing it (a claimed cost other than the recomputed one).
    pub warnings: Vec<String>,
}

impl CheckReport {
    /// Whether the plan passes: it starts in its scenario's start state, is collision-free,
    /// within every limit and ends at its goal, its certificate (if any) is valid and its
    /// claims (if any) are confirmed.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }

    /// `absent`, `valid` or `invalid`.
    pub fn certificate_status(&self) -> &'static str {
        match &self.certificate {
            None => "absent",
            Some(Ok(())) => "valid",
            Some(Err(_)) => "invalid",
        }
    }

    /// The object `cgd check --json` prints: the metrics plus `min_clearance_m`,
    /// `max_penetration_m`, `first_collision_s`, `certificate` and, for a certificate that does
    /// not hold, `certificate_error`.
    pub fn json(&self) -> serde_json::Value {
        let e = &self.evaluation;
        let mut metrics = serde_json::to_value(MetricsJson::from_evaluation(e, None))
            .unwrap_or_else(|_| json!({}));
        metrics["min_clearance_m"] = json!(e.safety.min_clearance_m);
        metrics["max_penetration_m"] = json!(e.safety.max_penetration_m);
        metrics["first_collision_s"] = json!(e.first_collision_s);
        metrics["certificate"] = json!(self.certificate_status());
        if let Some(Err(reason)) = &self.certificate {
            metrics["certificate_error"] = json!(reason);
        }
        metrics
    }
}

/// Checks `plan`, whose scenario and trajectory were parsed into `scenario` and `trajectory`
/// (`parse_plan`).
pub fn check_plan(plan: &PlanJson, scenario: &Scenario, trajectory: &Trajectory) -> CheckReport {
    let e = evaluate(trajectory, scenario, &CostConfig::default());
    let certificate = plan.certificate.as_ref().map(|c| {
        cgd_safety::verify(c, &trajectory.position, &scenario.obstacles).map_err(|e| e.to_string())
    });
    let mut failures = Vec::new();
    let mut warnings = Vec::new();
    if let Some(mismatch) = start_mismatch(trajectory, scenario) {
        failures.push(mismatch);
    }
    if !e.is_feasible() {
        failures.push(describe_failure(&e));
    }
    if let Some(Err(reason)) = &certificate {
        failures.push(reason.clone());
    }
    // A claim of safety or feasibility the recomputation contradicts fails the check; a
    // different cost is a warning.
    if let Some(claimed) = &plan.metrics {
        if claimed.collision != e.collision {
            failures.push(format!(
                "its metrics claim collision = {}, the exact test finds {}",
                claimed.collision, e.collision
            ));
        }
        if claimed.dynamic_violation != e.dynamic_violation {
            failures.push(format!(
                "its metrics claim dynamic_violation = {}, the recomputation finds {}",
                claimed.dynamic_violation, e.dynamic_violation
            ));
        }
        let scale = e.cost.total.abs().max(1.0);
        if (claimed.cost - e.cost.total).abs() > 1e-6 * scale {
            warnings.push(format!(
                "its metrics claim cost {:.6}, recomputed {:.6}",
                claimed.cost, e.cost.total
            ));
        }
    }
    CheckReport {
        evaluation: e,
        certificate,
        failures,
        warnings,
    }
}

/// What makes an evaluation infeasible, in words: where it collides, which limit it uses past
/// 100 %, how far from the goal it ends.
pub fn describe_failure(e: &Evaluation) -> String {
    let mut what = Vec::new();
    if let Some(t) = e.first_collision_s {
        what.push(format!(
            "collides with an obstacle at t = {t:.4} s ({:.4} s inside, {:.4} m deep)",
            e.safety.time_inside_s, e.safety.max_penetration_m
        ));
    }
    if e.dynamic_violation {
        let u = e.control_point_usage.velocity.max(e.dense_usage.velocity);
        let a = e
            .control_point_usage
            .acceleration
            .max(e.dense_usage.acceleration);
        let j = e.control_point_usage.jerk.max(e.dense_usage.jerk);
        let y = e.control_point_usage.yaw_rate.max(e.dense_usage.yaw_rate);
        what.push(format!(
            "violates a dynamic limit (peak use: velocity {:.0} %, acceleration {:.0} %, jerk {:.0} %, yaw rate {:.0} %)",
            100.0 * u,
            100.0 * a,
            100.0 * j,
            100.0 * y
        ));
    }
    if !e.reaches_goal() {
        what.push(format!(
            "ends {:.3} m from its goal (more than the {GOAL_TOLERANCE_M} m a plan may miss it by)",
            e.goal_miss_m
        ));
    }
    what.join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::Obstacle;
    use cgd_trajectory::{Action, InitialState, Limits};
    use nalgebra::Vector3;

    /// A straight line through a box collides and fails the check; a claim that it does not
    /// is named among the failures, and a claimed cost off the recomputed one is a warning.
    #[test]
    fn a_colliding_plan_fails_and_a_false_claim_is_named() {
        let goal = Vector3::new(3.0, 0.0, 0.0);
        let trajectory = Trajectory::from_action(
            &InitialState::at_rest(),
            &Action {
                free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| goal * f),
                free_yaw: [0.0; 6],
                t_final_s: 3.0,
            },
        )
        .unwrap();
        let scenario = Scenario::single(
            InitialState::at_rest(),
            goal,
            Obstacle::fixed(Vector3::new(1.5, 0.0, 0.0), Vector3::new(1.0, 1.0, 1.0)),
            Limits::TRAINING,
        );
        let e = evaluate(&trajectory, &scenario, &CostConfig::default());
        assert!(e.collision);
        let mut plan = PlanJson::new(&scenario, &trajectory, &e, None, None, Default::default());
        let report = check_plan(&plan, &scenario, &trajectory);
        assert!(!report.passed());
        assert_eq!(report.failures.len(), 1, "{:?}", report.failures);
        assert!(report.failures[0].starts_with("collides with an obstacle at t = "));
        assert!(report.warnings.is_empty());
        assert_eq!(report.json()["certificate"], "absent");
        if let Some(m) = plan.metrics.as_mut() {
            m.collision = false;
            m.cost += 1.0;
        }
        let report = check_plan(&plan, &scenario, &trajectory);
        assert!(
            report.failures[1].contains("claim collision = false"),
            "{:?}",
            report.failures
        );
        assert_eq!(report.warnings.len(), 1);
        assert_eq!(report.json()["collision"], true);
    }

    /// A straight rest-to-rest line to a goal `length_m` ahead, its box well off the line.
    fn clean_plan(length_m: f64) -> (Scenario, Trajectory) {
        let goal = Vector3::new(length_m, 0.0, 0.0);
        let scenario = Scenario::single(
            InitialState::at_rest(),
            goal,
            Obstacle::fixed(Vector3::new(0.5 * length_m, 3.0, 0.0), Vector3::repeat(1.0)),
            Limits::TRAINING,
        );
        let trajectory = Trajectory::from_action(
            &scenario.start,
            &Action {
                free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| goal * f),
                free_yaw: [0.0; 6],
                t_final_s: 1.5 * length_m,
            },
        )
        .unwrap();
        (scenario, trajectory)
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(64))]
        /// A clean plan passes; the same plan file with its trajectory's start moved (every
        /// control point shifted, or only the first one, or the scenario's start velocity
        /// or acceleration changed) fails the check, naming the start state, whatever
        /// the rest of the plan does.
        #[test]
        fn a_plan_with_a_moved_start_fails(
            length_m in 2.0f64..6.0,
            which in 0usize..4,
            shift in proptest::array::uniform3(-30.0f64..30.0),
            scale in proptest::prop_oneof![1e-5f64..1e-3, 1e-3f64..1.0],
        ) {
            let (scenario, trajectory) = clean_plan(length_m);
            let e = evaluate(&trajectory, &scenario, &CostConfig::default());
            let plan = PlanJson::new(&scenario, &trajectory, &e, None, None, Default::default());
            let report = check_plan(&plan, &scenario, &trajectory);
            proptest::prop_assert!(report.passed(), "{:?}", report.failures);
            let d = Vector3::from(shift);
            proptest::prop_assume!(d.norm() > 1e-3);
            let d = d * scale;
            let mut value = serde_json::to_value(&plan).unwrap();
            match which {
                0 | 1 => {
                    let points = value["trajectory"]["position"]["control_points"].as_array_mut().unwrap();
                    let count = if which == 0 { points.len() } else { 1 };
                    for p in points.iter_mut().take(count) {
                        for (axis, shift) in d.iter().enumerate() {
                            p[axis] = serde_json::json!(p[axis].as_f64().unwrap() + shift);
                        }
                    }
                }
                // within the limits, so that the scenario stays valid
                _ => {
                    let v = d.normalize() * scale;
                    let field = if which == 2 { "velocity" } else { "acceleration" };
                    value["scenario"]["start"][field] = serde_json::json!([v.x, v.y, v.z]);
                }
            }
            let (plan, scenario, trajectory) = crate::parse_plan(&value.to_string(), "m.json").unwrap();
            let report = check_plan(&plan, &scenario, &trajectory);
            proptest::prop_assert!(!report.passed());
            proptest::prop_assert!(
                report.failures.iter().any(|f| f.contains("does not start in its scenario's start state")),
                "{:?}", report.failures
            );
        }

        /// A plan whose end lies farther than the goal tolerance from its goal is infeasible
        /// and fails the check, naming the miss; within it, the plan passes.
        #[test]
        fn a_plan_that_misses_its_goal_fails(
            length_m in 2.0f64..6.0,
            direction in proptest::array::uniform3(-1.0f64..1.0),
            miss_m in proptest::prop_oneof![0.0f64..0.099, 0.101f64..965.0],
        ) {
            let (mut scenario, trajectory) = clean_plan(length_m);
            let d = Vector3::from(direction);
            proptest::prop_assume!(d.norm() > 0.1);
            scenario.goal += d.normalize() * miss_m;
            let e = evaluate(&trajectory, &scenario, &CostConfig::default());
            proptest::prop_assert!((e.goal_miss_m - miss_m).abs() < 1e-9);
            let plan = PlanJson::new(&scenario, &trajectory, &e, None, None, Default::default());
            let report = check_plan(&plan, &scenario, &trajectory);
            if miss_m <= GOAL_TOLERANCE_M {
                proptest::prop_assert!(e.is_feasible() && report.passed(), "{:?}", report.failures);
            } else {
                proptest::prop_assert!(!e.is_feasible());
                proptest::prop_assert!(crate::select_best(&[e]).is_some());
                proptest::prop_assert!(
                    report.failures.iter().any(|f| f.contains("from its goal")),
                    "{:?}", report.failures
                );
            }
        }
    }
}
