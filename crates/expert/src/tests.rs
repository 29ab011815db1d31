//! Unit and property tests of the expert (fast in the dev profile).

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use cgd_metrics::{evaluate, CostConfig};
use cgd_scenario::{Distribution, DistributionConfig, Obstacle, Scenario};
use cgd_trajectory::{Action, InitialState, Limits, Trajectory};
use nalgebra::Vector3;
use proptest::prelude::*;

use crate::position::{
    jerk_integral_quadratic, PositionOutcome, PositionProblem, POSITION_VARIABLES,
};
use crate::{plan, ExpertConfig, ExpertError, SolveStats};
use cgd_safety::hull::{full_control_points, segment_hull_pinned, segment_hulls};
use cgd_safety::planes::{best_pattern, directions, ObstacleSweep};

fn vec3() -> impl Strategy<Value = Vector3<f64>> {
    (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn jerk_hessian_matches_the_metrics_jerk_term(
        free in proptest::collection::vec(vec3(), 5),
        v0 in vec3(), a0 in vec3(), t_final in 0.5..6.0f64,
    ) {
        let start = InitialState { velocity: v0 * 0.3, acceleration: a0, ..InitialState::at_rest() };
        let shape = Limits::TRAINING.position_shape();
        let (p, q, c) = jerk_integral_quadratic(&start, &shape, t_final);
        let x: Vec<f64> = free.iter().flat_map(|v| v.iter().copied()).collect();
        let n = POSITION_VARIABLES;
        let mut quadratic = c;
        for i in 0..n {
            quadratic += q[i] * x[i];
            for j in 0..n {
                quadratic += 0.5 * x[i] * p[i * n + j] * x[j];
            }
        }
        let action = Action {
            free_position: [free[0], free[1], free[2], free[3], free[4]],
            free_yaw: [0.0; 6],
            t_final_s: t_final,
        };
        let trajectory = Trajectory::from_action(&start, &action).unwrap();
        let scenario = Scenario {
            start,
            goal: free[4],
            obstacles: vec![Obstacle::fixed(Vector3::new(50.0, 0.0, 0.0), Vector3::repeat(1.0))],
            limits: Limits::TRAINING,
        };
        let config = CostConfig::default();
        let metrics = evaluate(&trajectory, &scenario, &config).cost.jerk / config.jerk_weight;
        prop_assert!((quadratic - metrics).abs() <= 1e-8 * (1.0 + metrics.abs()),
            "quadratic {quadratic} metrics {metrics}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn bezier_hull_points_reproduce_each_segment(
        q in proptest::collection::vec(vec3(), 10),
        t_final in 0.5..6.0f64,
        u in 0.0..1.0f64,
    ) {
        let points: [Vector3<f64>; 10] = std::array::from_fn(|j| q[j]);
        let spline = cgd_trajectory::BSpline::new(3, t_final, q.clone()).unwrap();
        let hulls = segment_hulls(&points);
        let h = t_final / 7.0;
        for (s, b) in hulls.iter().enumerate() {
            let bernstein = [(1.0 - u).powi(3), 3.0 * u * (1.0 - u).powi(2), 3.0 * u * u * (1.0 - u), u.powi(3)];
            let value = b.iter().zip(bernstein).fold(Vector3::zeros(), |acc, (p, w)| acc + p * w);
            let expected = spline.value_on_segment(s, (s as f64 + u) * h);
            prop_assert!((value - expected).norm() < 1e-9, "segment {s}: {value:?} vs {expected:?}");
        }
    }
}

fn blocked_scenario() -> Scenario {
    Scenario {
        start: InitialState {
            velocity: Vector3::new(0.8, 0.2, 0.0),
            acceleration: Vector3::new(0.5, 0.0, -0.3),
            ..InitialState::at_rest()
        },
        goal: Vector3::new(3.5, 0.2, 0.1),
        obstacles: vec![Obstacle::fixed(
            Vector3::new(1.7, 0.1, 0.0),
            Vector3::repeat(1.0),
        )],
        limits: Limits::TRAINING,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// The screened position QP (screening on the whitened projection, clarabel on the
    /// working rows) gives the minimiser that clarabel finds on every row: the same outcome,
    /// the same cost, along whole SCP runs of sampled scenarios (every distribution, several
    /// obstacles included) at several `t_f`, with and without the view search's elevation
    /// rows (which the unscreened path solves with a solver of their own).
    #[test]
    fn screened_position_qp_matches_clarabel_on_every_row(
        seed in 0u64..10_000,
        distribution in 0usize..3,
        t_scale in 0.5f64..1.6,
        with_view_rows in proptest::bool::ANY,
    ) {
        let dist = Distribution::ALL[distribution % Distribution::ALL.len()];
        let scenario = DistributionConfig::default().sample(dist, seed).unwrap();
        let config = ExpertConfig::default();
        let mut screened = PositionProblem::new(&scenario, &config);
        let mut whole = PositionProblem::new(&scenario, &config);
        whole.screen_rows = false;
        let distance = (scenario.goal - scenario.start.position).norm();
        let t_final = t_scale * (distance + 1.0) / (0.55 * scenario.limits.velocity);
        let guess: [Vector3<f64>; 5] = std::array::from_fn(|k| {
            let u = (k + 2) as f64 / 7.0;
            scenario.start.position + (scenario.goal - scenario.start.position) * u.min(1.0)
        });
        let boxes: Vec<_> = screened.sweeps().iter().map(|s| s.segment_boxes(t_final)).collect();
        let pinned = scenario.start.pinned_position(t_final);
        if with_view_rows {
            let path = cgd_trajectory::BSpline::new(
                3,
                t_final,
                full_control_points(&pinned, &guess).to_vec(),
            )
            .unwrap();
            let rows = crate::view::ViewRows::around(
                &path,
                scenario.observed_obstacle(),
                37f64.to_radians(),
            );
            prop_assert!(rows.is_some());
            screened.set_view_rows(rows.clone());
            whole.set_view_rows(rows);
        }
        let patterns: Vec<_> = boxes
            .iter()
            .map(|b| {
                best_pattern(
                    &segment_hulls(&full_control_points(&pinned, &guess)),
                    &segment_hull_pinned(),
                    b,
                    config.plane_margin_m,
                    None,
                )
            })
            .collect();
        let mut stats = SolveStats::default();
        let a = screened.solve(t_final, &patterns, &boxes, &mut stats);
        let b = whole.solve(t_final, &patterns, &boxes, &mut stats);
        match (&a, &b) {
            (PositionOutcome::Solved(x), PositionOutcome::Solved(y)) => {
                // clarabel's gap tolerance is relative to the QP's objective, whose size is
                // set by the goal term's dropped constant α_gp ‖g‖² (≈ 10⁴ here)
                let objective_size = 1.0 + config.cost.goal_weight * scenario.goal.norm_squared();
                prop_assert!(
                    (x.cost - y.cost).abs() <= 1e-6 * objective_size,
                    "screened {} every row {}", x.cost, y.cost
                );
                // (the minimiser itself need not be unique to the tolerance: the jerk weight
                // is tiny) and it holds every row: the limits, and every plane
                let q = full_control_points(&pinned, &x.free);
                let constraints = scenario.limits.position_shape().at::<3>(t_final);
                let worst = constraints.slack(&q).into_iter().fold(f64::INFINITY, f64::min);
                prop_assert!(worst >= -1e-9, "a limit is broken by {worst}");
                let hulls = segment_hulls(&q);
                for (pattern, boxes) in patterns.iter().zip(&boxes) {
                    for (s, b) in boxes.iter().enumerate() {
                        let n = directions()[pattern[s]];
                        for p in &hulls[s] {
                            let clearance = n.dot(p) - b.support(&n);
                            prop_assert!(clearance >= config.plane_margin_m - 1e-6, "segment {s}: {clearance}");
                        }
                    }
                }
            }
            (PositionOutcome::Infeasible, PositionOutcome::Infeasible) => {}
            (x, y) => prop_assert!(false, "screened {x:?}, every row {y:?}"),
        }
    }
}

#[test]
fn qp_solution_satisfies_every_dynamic_constraint_and_plane() {
    let scenario = blocked_scenario();
    let config = ExpertConfig::default();
    let mut problem = PositionProblem::new(&scenario, &config);
    let mut stats = SolveStats::default();
    let t_final = 2.6;
    let boxes = problem.sweeps()[0].segment_boxes(t_final);
    // Planes from a path that passes on the left (+y) of the obstacle.
    let guess = [
        Vector3::new(0.6, 0.6, 0.0),
        Vector3::new(1.2, 1.0, 0.0),
        Vector3::new(2.0, 1.0, 0.0),
        Vector3::new(2.8, 0.6, 0.0),
        scenario.goal,
    ];
    let pinned = scenario.start.pinned_position(t_final);
    let pattern = best_pattern(
        &segment_hulls(&full_control_points(&pinned, &guess)),
        &segment_hull_pinned(),
        &boxes,
        config.plane_margin_m,
        None,
    );
    let PositionOutcome::Solved(solution) =
        problem.solve(t_final, &[pattern], &[boxes], &mut stats)
    else {
        panic!("the QP should solve: {stats:?}");
    };
    assert_eq!(stats.qp_solves, 1);
    assert!(
        solution.free[2].y > 0.5,
        "passes on the left: {:?}",
        solution.free
    );
    let pinned = scenario.start.pinned_position(t_final);
    let q = full_control_points(&pinned, &solution.free);
    let constraints = scenario.limits.position_shape().at::<3>(t_final);
    let worst = constraints
        .slack(&q)
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    assert!(worst >= 0.0, "a dynamic constraint is violated by {worst}");
    let hulls = segment_hulls(&q);
    for (s, b) in boxes.iter().enumerate() {
        let n = directions()[pattern[s]];
        for p in &hulls[s] {
            let clearance = n.dot(p) - b.support(&n);
            assert!(
                clearance >= config.plane_margin_m - 1e-6,
                "segment {s}: {clearance}"
            );
        }
    }
    assert!(
        solution.goal_cost < 1.0,
        "goal reached: {}",
        solution.goal_cost
    );
    // the whole trajectory is then collision-free by the convex hull property
    let action = Action {
        free_position: solution.free,
        free_yaw: [0.0; 6],
        t_final_s: t_final,
    };
    let trajectory = Trajectory::from_action(&scenario.start, &action).unwrap();
    let e = evaluate(&trajectory, &scenario, &config.cost);
    assert!(!e.collision && !e.dynamic_violation, "{e:?}");
}

#[test]
fn fixed_seeds_give_several_verified_modes() {
    let scenarios = DistributionConfig::default();
    let config = ExpertConfig::default();
    for seed in [0u64, 3, 7] {
        let scenario = scenarios.sample(Distribution::Id, seed).unwrap();
        let outcome = plan(&scenario, &config).unwrap();
        let demos = &outcome.demonstrations;
        assert!(demos.len() >= 2, "seed {seed}: {} modes", demos.len());
        assert!(demos.len() <= config.max_modes);
        for pair in demos.windows(2) {
            assert!(pair[0].evaluation.cost.total <= pair[1].evaluation.cost.total);
        }
        for d in demos {
            let e = evaluate(&d.trajectory, &scenario, &config.cost);
            assert!(e.is_feasible(), "seed {seed} mode {}: {e:?}", d.mode);
            assert!(
                e.cost.goal < 5.0,
                "seed {seed} mode {} misses the goal",
                d.mode
            );
        }
    }
}

/// Flying at the velocity limit straight at a wall 0.15 m ahead, with tiny acceleration and
/// jerk limits: neither stopping nor swerving is possible.
fn impossible_stop() -> Scenario {
    let limits = Limits {
        velocity: 1.0,
        acceleration: 0.3,
        jerk: 1.0,
        yaw_rate: 1.0,
    };
    let scenario = Scenario {
        start: InitialState {
            velocity: Vector3::new(1.0, 0.0, 0.0),
            ..InitialState::at_rest()
        },
        goal: Vector3::new(3.0, 0.0, 0.0),
        obstacles: vec![Obstacle::fixed(
            Vector3::new(0.65, 0.0, 0.0),
            Vector3::new(1.0, 3.0, 3.0),
        )],
        limits,
    };
    scenario.validate("test").unwrap();
    scenario
}

#[test]
fn impossible_stop_is_infeasible_with_a_reason() {
    let scenario = impossible_stop();
    match plan(&scenario, &ExpertConfig::default()) {
        Err(ExpertError::Infeasible { reason, stats }) => {
            assert!(reason.contains("infeasible"), "{reason}");
            assert!(stats.infeasible_qps > 0, "{stats:?}");
        }
        Ok(outcome) => panic!("returned {} plans", outcome.demonstrations.len()),
        Err(e) => panic!("wrong error {e}"),
    }
}

#[test]
fn the_new_knobs_are_written_only_when_set() {
    let text = serde_json::to_string(&ExpertConfig::default()).unwrap();
    assert!(!text.contains("guess_directions"), "{text}");
    assert!(!text.contains("t_final_start_factor"), "{text}");
    let set: ExpertConfig =
        toml::from_str("guess_directions = 16\nt_final_start_factor = 1.5\n").unwrap();
    assert_eq!((set.guess_directions, set.t_final_start_factor), (16, 1.5));
    let back: ExpertConfig = serde_json::from_str(&serde_json::to_string(&set).unwrap()).unwrap();
    assert_eq!(back, set);
}

#[test]
fn the_best_effort_expert_on_an_impossible_scenario_is_infeasible_naming_each_start() {
    match crate::plan_best_effort(&impossible_stop(), &ExpertConfig::default()) {
        Err(ExpertError::Infeasible { reason, stats }) => {
            for (name, _) in crate::best_effort_starts(&ExpertConfig::default()) {
                assert!(reason.contains(&format!("{name}: ")), "{name}: {reason}");
            }
            assert!(
                stats.infeasible_qps > 0 && stats.wall_time_ms > 0.0,
                "{stats:?}"
            );
        }
        Ok(found) => panic!("found a plan from {}", found.start),
        Err(e) => panic!("wrong error {e}"),
    }
}

#[test]
fn invalid_configs_are_refused() {
    assert!(ExpertConfig::default().validate().is_ok());
    let scenario = blocked_scenario();
    let zero_modes = ExpertConfig {
        max_modes: 0,
        ..Default::default()
    };
    assert!(matches!(
        plan(&scenario, &zero_modes),
        Err(ExpertError::Config { ref field, .. }) if field == "max_modes"
    ));
    let mut negative = ExpertConfig::default();
    negative.cost.time_weight = -1.0;
    assert!(matches!(
        negative.validate(),
        Err(ExpertError::Config { ref field, .. }) if field == "cost.time_weight"
    ));
    let nan = ExpertConfig {
        plane_margin_m: f64::NAN,
        ..Default::default()
    };
    assert!(nan.validate().is_err());
    let factor = ExpertConfig {
        t_final_scan_factor: 1.0,
        ..Default::default()
    };
    assert!(factor.validate().is_err());
    let margin_past_the_cone = ExpertConfig {
        view_margin_deg: 38.0,
        ..Default::default()
    };
    assert!(matches!(
        margin_past_the_cone.validate(),
        Err(ExpertError::Config { ref field, .. }) if field == "view_margin_deg"
    ));
    // work-setting counts and times are bounded (issue #16)
    for (config, field) in [
        (
            ExpertConfig {
                max_scp_iterations: 1_000_000,
                ..Default::default()
            },
            "max_scp_iterations",
        ),
        (
            ExpertConfig {
                t_final_max_s: 1e308,
                ..Default::default()
            },
            "t_final_max_s",
        ),
        (
            ExpertConfig {
                max_modes: 7,
                ..Default::default()
            },
            "max_modes",
        ),
        (
            ExpertConfig {
                t_final_scan_factor: 0.999_999,
                ..Default::default()
            },
            "t_final_scan_factor",
        ),
        (
            ExpertConfig {
                guess_directions: 12,
                ..Default::default()
            },
            "guess_directions",
        ),
        (
            ExpertConfig {
                t_final_start_factor: 10.0,
                ..Default::default()
            },
            "t_final_start_factor",
        ),
        (
            ExpertConfig {
                t_final_start_factor: f64::NAN,
                ..Default::default()
            },
            "t_final_start_factor",
        ),
    ] {
        match config.validate() {
            Err(ExpertError::Config { field: f, reason }) => {
                assert_eq!(f, field);
                assert!(reason.len() < 100, "{reason}");
            }
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn expert_plans_around_every_obstacle_of_multi_obstacle_scenes() {
    let config = ExpertConfig::default();
    let distribution = DistributionConfig::default();
    for dist in Distribution::MULTI {
        for seed in 0..6 {
            let scenario = distribution.sample(dist, seed).unwrap();
            let outcome = plan(&scenario, &config).unwrap_or_else(|e| panic!("{dist} {seed}: {e}"));
            for d in &outcome.demonstrations {
                let e = evaluate(&d.trajectory, &scenario, &config.cost);
                assert!(e.is_feasible(), "{dist} {seed}: {e:?}");
                for obstacle in &scenario.obstacles {
                    assert!(
                        !cgd_metrics::exact_collision(&d.trajectory.position, obstacle).collision
                    );
                }
            }
        }
    }
}

#[test]
fn sweep_of_a_static_obstacle_is_its_box() {
    let obstacle = Obstacle::fixed(Vector3::new(1.0, 2.0, 3.0), Vector3::new(1.0, 0.8, 0.6));
    let b = ObstacleSweep::new(&obstacle, 4).swept_box(0.3, 0.9);
    assert!((b.center - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-9);
    assert!((b.half_size - Vector3::new(0.5, 0.4, 0.3)).norm() < 1e-9);
}
