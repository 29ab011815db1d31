//! Tests of the sampler's QP: outputs within the limits, certified and collision-free when
//! safe, the end-point weights, t_f lowering, screening and exact returns of feasible inputs.

use super::*;
use cgd_metrics::{evaluate, CostConfig};
use cgd_scenario::{Distribution, DistributionConfig, Scenario};
use cgd_trajectory::Trajectory;
use proptest::prelude::*;

/// The straight line from the start to the goal, yaw 0, at `t_final_s`.
fn line_target(s: &Scenario, t_final_s: f64) -> Action {
    Action {
        free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| s.goal * f),
        free_yaw: [0.0; 6],
        t_final_s,
    }
}

/// `target` moved by `noise` (21 values in [-1, 1]): the positions by up to
/// `position_scale_m`, the yaw points by up to 1 rad.
fn perturbed(mut target: Action, noise: &[f64], position_scale_m: f64) -> Action {
    for k in 0..5 {
        for a in 0..3 {
            target.free_position[k][a] += position_scale_m * noise[3 * k + a];
        }
    }
    for k in 0..6 {
        target.free_yaw[k] += noise[15 + k];
    }
    target
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn safe_qp_output_is_certified_and_collision_free(
        seed in 0u64..400,
        noise in proptest::collection::vec(-1.0..1.0f64, 21),
        t_final in 1.0..4.0f64,
        multi in 0usize..3,
    ) {
        let dist = [Distribution::Id, Distribution::IdMulti3, Distribution::IdMulti5][multi];
        let s = DistributionConfig::default().sample(dist, seed).unwrap();
        // a straight line through the scene, bent at random: it often hits a box
        let target = perturbed(line_target(&s, t_final), &noise, 0.4);
        let finder = PlaneFinder::new(&s.obstacles, 4, 0.005);
        let mut qp = MinimumDeviationQp::with_planes(QpConfig::default(), &s.limits, s.obstacles.len());
        let out = qp.project_safe(&s.start, &target, &finder).unwrap();
        if out.feasible {
            let certificate = out.certificate.clone().expect("a solved safe QP is certified");
            let t = Trajectory::from_action(&s.start, &out.action).unwrap();
            prop_assert!(cgd_safety::verify(&certificate, &t.position, &s.obstacles).is_ok());
            for o in &s.obstacles {
                let report = cgd_metrics::exact_collision(&t.position, o);
                prop_assert!(!report.collision, "{report:?}");
            }
            let e = evaluate(&t, &s, &CostConfig::default());
            prop_assert!(!e.dynamic_violation && !e.collision);
        } else {
            prop_assert!(out.certificate.is_none());
        }
    }

    #[test]
    fn qp_output_is_within_limits(
        seed in 0u64..1000,
        t_final in 0.6..4.0f64,
        noise in proptest::collection::vec(-1.0..1.0f64, 21),
        tight in proptest::bool::ANY,
    ) {
        let dist = if tight { Distribution::OodTight } else { Distribution::Id };
        let s = DistributionConfig::default().sample(dist, seed).unwrap();
        let target = perturbed(line_target(&s, t_final), &noise, 0.5);
        let mut qp = MinimumDeviationQp::new(QpConfig::default(), &s.limits);
        let out = qp.project(&s.start, &target).unwrap();
        prop_assert!(out.feasible, "{}", out.solver_status);
        prop_assert!(out.action.t_final_s >= t_final);
        let traj = Trajectory::from_action(&s.start, &out.action).unwrap();
        let e = evaluate(&traj, &s, &CostConfig::default());
        prop_assert!(!e.dynamic_violation, "{:?}", e.control_point_usage);
        // the start state is kept
        prop_assert!((traj.position.derivative().value(0.0) - s.start.velocity).norm() < 1e-9);
        // a feasible input at a generous t_f is returned (almost) unchanged: where a limit
        // is active the solver's tolerance lets a point settle by ~1e-4 m (seed 891 moved
        // 1.04e-4), so the bound is 5e-4 m
        if out.t_final_raises == 0 {
            let again = qp.project(&s.start, &out.action).unwrap();
            for k in 0..5 {
                let moved = (again.action.free_position[k] - out.action.free_position[k]).norm();
                prop_assert!(moved < 5e-4, "point {} moved {:e} ({})", k, moved, again.solver_status);
            }
        }
    }
}

/// ½‖x − x_target‖²_Q with the weights of `config`.
fn objective(config: &QpConfig, x: &Action, target: &Action) -> f64 {
    let (mut a, mut b) = ([0.0; N_VARIABLES], [0.0; N_VARIABLES]);
    pack(x, &mut a);
    pack(target, &mut b);
    (0..N_VARIABLES)
        .map(|i| 0.5 * weight_of(config, i) * (a[i] - b[i]).powi(2))
        .sum()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Each weighting's answer is the minimiser of its own objective (the other one's
    /// answer, feasible at the same t_f, costs no less), and the heavier end weight moves
    /// q7 no more than the unit one.
    #[test]
    fn final_point_weight_is_minimised_and_keeps_the_end(
        seed in 0u64..1000,
        noise in proptest::collection::vec(-1.0..1.0f64, 21),
    ) {
        let s = DistributionConfig::default().sample(Distribution::OodTight, seed).unwrap();
        let target = perturbed(line_target(&s, 3.5), &noise, 0.6);
        let unit = QpConfig { final_position_weight: 1.0, ..QpConfig::default() };
        let heavy = QpConfig { final_position_weight: 100.0, ..QpConfig::default() };
        let a = MinimumDeviationQp::new(unit.clone(), &s.limits).project(&s.start, &target).unwrap();
        let b = MinimumDeviationQp::new(heavy.clone(), &s.limits).project(&s.start, &target).unwrap();
        prop_assume!(a.feasible && b.feasible && a.action.t_final_s == b.action.t_final_s);
        let tol = 1e-4 * (1.0 + objective(&heavy, &a.action, &target));
        prop_assert!(objective(&heavy, &b.action, &target) <= objective(&heavy, &a.action, &target) + tol);
        prop_assert!(objective(&unit, &a.action, &target) <= objective(&unit, &b.action, &target) + tol);
        let moved = |o: &QpOutcome| (o.action.free_position[4] - target.free_position[4]).norm();
        prop_assert!(moved(&b) <= moved(&a) + 1e-3, "{} vs {}", moved(&b), moved(&a));
    }
}

#[test]
fn end_weight_moves_the_path_instead_of_its_end() {
    // a student-like path that zigzags sideways: too much acceleration and jerk at this
    // t_f, which bending the interior alone can remove
    let s = DistributionConfig::default()
        .sample(Distribution::Id, 3)
        .unwrap();
    let mut target = line_target(&s, 2.0);
    for (k, side) in [(1, 0.6), (2, -0.6), (3, 0.6)] {
        target.free_position[k].y += side;
    }
    let moved = |final_position_weight: f64| {
        let config = QpConfig {
            final_position_weight,
            max_t_final_raises: 0,
            ..QpConfig::default()
        };
        let out = MinimumDeviationQp::new(config, &s.limits)
            .project(&s.start, &target)
            .unwrap();
        assert!(out.feasible, "{}", out.solver_status);
        (out.action.free_position[4] - target.free_position[4]).norm()
    };
    let (unit, heavy) = (moved(1.0), moved(100.0));
    assert!(unit > 0.05, "the unit-weight QP moves q7 by {unit} m");
    assert!(
        heavy < 0.05 * unit,
        "q7 moved {heavy} m with the end weight, {unit} m without"
    );
}

#[test]
fn safe_qp_lowers_t_final_when_the_start_heads_for_a_box() {
    // id seed 35: the start is 0.16 m from the box's face, flying at it at 0.7 m/s; at the
    // straight line's t_f no plane clears the points the start state fixes.
    let s = DistributionConfig::default()
        .sample(Distribution::Id, 35)
        .unwrap();
    // the expert's path under the box (its q3..q7, rounded), flown 30 % slower than it
    // flies it (t_f 2.0 s)
    let target = Action {
        free_position: [
            Vector3::new(0.0258, -0.2244, -0.2857),
            Vector3::new(0.1761, -0.5496, -0.556),
            Vector3::new(0.7713, -0.8364, -0.5549),
            Vector3::new(1.4814, -0.9854, -0.2974),
            s.goal,
        ],
        free_yaw: [0.0; 6],
        t_final_s: 2.6,
    };
    let finder = PlaneFinder::new(&s.obstacles, 4, 0.005);
    let mut qp = MinimumDeviationQp::with_planes(QpConfig::default(), &s.limits, 1);
    let out = qp.project_safe(&s.start, &target, &finder).unwrap();
    assert!(out.feasible, "{}", out.solver_status);
    assert!(out.action.t_final_s < 2.6, "{}", out.action.t_final_s);
    let t = Trajectory::from_action(&s.start, &out.action).unwrap();
    let certificate = out.certificate.unwrap();
    assert!(cgd_safety::verify(&certificate, &t.position, &s.obstacles).is_ok());
    let no_lowering = QpConfig {
        safe_t_final_lowerings: 0,
        ..QpConfig::default()
    };
    let mut qp = MinimumDeviationQp::with_planes(no_lowering, &s.limits, 1);
    assert!(
        !qp.project_safe(&s.start, &target, &finder)
            .unwrap()
            .feasible
    );
}

#[test]
fn feasible_input_is_returned_exactly_and_matches_the_solver() {
    let s = DistributionConfig::default()
        .sample(Distribution::Id, 3)
        .unwrap();
    let target = line_target(&s, 6.0);
    let mut qp = MinimumDeviationQp::new(QpConfig::default(), &s.limits);
    let out = qp.project(&s.start, &target).unwrap();
    assert!(out.feasible);
    assert_eq!((out.t_final_raises, out.solves), (0, 0));
    assert_eq!(out.action, target);
    // clarabel, asked anyway on every row, lands on the same point
    assert!(qp.assemble(&s.start, &target));
    let Solution::Solved { x, status } = whole_problem_solution(&qp) else {
        panic!("solved");
    };
    assert_eq!(status, SolverStatus::Solved);
    for (a, b) in x.iter().zip(&qp.x_target) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
}

/// The assembled QP solved by clarabel on every row at once (no screening).
fn whole_problem_solution(qp: &MinimumDeviationQp) -> Solution {
    let p_entries: Vec<(usize, usize)> = (0..N_VARIABLES).map(|i| (i, i)).collect();
    let a_entries: Vec<(usize, usize)> = (0..N_VARIABLES)
        .flat_map(|c| (qp.colptr[c]..qp.colptr[c + 1]).map(move |k| (k, c)))
        .map(|(k, c)| (qp.rowval[k], c))
        .collect();
    let mut whole = cgd_qp::FixedPatternQp::new(
        N_VARIABLES,
        qp.n_rows(),
        &p_entries,
        &a_entries,
        settings(),
        false,
    );
    let q: Vec<f64> = (0..N_VARIABLES)
        .map(|i| -qp.weights[i] * qp.x_target[i])
        .collect();
    whole
        .solve(Some(&qp.weights), &q, &qp.nzval, &qp.b)
        .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// On the sampler's own problems (dynamic rows and every obstacle's plane rows), the
    /// screened solve finds the minimiser of the whole problem, or agrees it has none.
    #[test]
    fn screened_solve_equals_the_whole_problem(
        seed in 0u64..400,
        noise in proptest::collection::vec(-1.0..1.0f64, 21),
        t_final in 0.8..4.0f64,
        multi in 0usize..3,
    ) {
        let dist = [Distribution::Id, Distribution::IdMulti3, Distribution::OodTight][multi];
        let s = DistributionConfig::default().sample(dist, seed).unwrap();
        let target = perturbed(line_target(&s, t_final), &noise, 0.6);
        let finder = PlaneFinder::new(&s.obstacles, 4, 0.005);
        let mut qp = MinimumDeviationQp::with_planes(
            QpConfig::default(), &s.limits, s.obstacles.len(),
        );
        let q = Trajectory::from_action(&s.start, &target).unwrap();
        let points = cgd_safety::certificate::position_points(&q.position).unwrap();
        qp.planes = finder.planes(&points, target.t_final_s);
        qp.plane_margin_m = finder.margin_m();
        prop_assume!(qp.assemble(&s.start, &target));
        let screened = qp.solve_once().unwrap();
        let whole = whole_problem_solution(&qp);
        let cost = |x: &[f64]| -> f64 {
            (0..N_VARIABLES).map(|i| qp.weights[i] * (x[i] - qp.x_target[i]).powi(2)).sum()
        };
        match (&screened, &whole) {
            (Solution::Solved { x, .. }, Solution::Solved { x: y, .. }) => {
                // clarabel stops at a relative gap of 1e-8 on ½xᵀQx − x_targetᵀQx, whose
                // scale is ‖x_target‖²_Q (about 1e4 here), not the cost's
                let scale: f64 = (0..N_VARIABLES)
                    .map(|i| qp.weights[i] * qp.x_target[i].powi(2))
                    .sum();
                prop_assert!(
                    (cost(x) - cost(y)).abs() <= 1e-7 * (1.0 + scale) + 1e-6 * cost(y),
                    "screened {} whole {} (scale {scale}), {:?} / {:?}, {:?}",
                    cost(x), cost(y), screened.status(), whole.status(), qp.projection.stats()
                );
                // every row holds at the screened answer (the whole solve's tolerance)
                let mut slack = qp.b.clone();
                for (c, value) in x.iter().enumerate() {
                    for k in qp.colptr[c]..qp.colptr[c + 1] {
                        slack[qp.rowval[k]] -= qp.nzval[k] * value;
                    }
                }
                prop_assert!(slack.iter().all(|s| *s >= -1e-7), "{slack:?}");
            }
            (Solution::Infeasible { .. }, Solution::Infeasible { .. }) => {}
            (s, w) => prop_assert!(false, "screened {s:?} whole {w:?}"),
        }
    }
}

#[test]
fn far_too_fast_targets_are_projected_at_every_t_final() {
    let s = DistributionConfig::default()
        .sample(Distribution::OodTight, 5)
        .unwrap();
    let mut qp = MinimumDeviationQp::new(QpConfig::default(), &s.limits);
    for (i, t_final) in [1.0, 1.3, 0.9, 1.6].into_iter().enumerate() {
        // far too fast for the halved limits: every call needs the solver
        let target = Action {
            free_yaw: [0.0, 0.5, 1.0, 1.5, 2.0, 2.5],
            ..line_target(&s, t_final)
        };
        let out = qp.project(&s.start, &target).unwrap();
        assert!(out.feasible, "{}", out.solver_status);
        assert!(out.solves >= 1 && out.iterations >= 1, "call {i}");
        let q = Trajectory::from_action(&s.start, &out.action).unwrap();
        let e = evaluate(&q, &s, &CostConfig::default());
        assert!(
            !e.dynamic_violation,
            "call {i}: {:?}",
            e.control_point_usage
        );
    }
}
