//! Tests of the commit rule's hover ("safe after t_f"): a plan whose end point a predicted
//! obstacle reaches after `t_f` (but not before) is refused, one whose hover stays clear until
//! the prediction horizon is committed, and each fallback records whether the kept plan is
//! still clear.

use cgd_scenario::{Obstacle, Scenario};
use cgd_trajectory::{BSpline, InitialState, Limits, Trajectory};
use nalgebra::{Vector1, Vector3};

use crate::config::{Family, LoopConfig, Prediction};
use crate::episode::{judged_clear, run_episode, JudgedStretch, LocalPlanner, Proposal};
use crate::world::{fit_long_path, World, PREDICTION_HORIZON_S};

/// The end point of every plan (agent frame; the UAV starts at the world's origin, yaw 0).
const END_M: [f64; 3] = [2.0, 0.0, 0.0];
/// Every plan's duration (s).
const T_FINAL_S: f64 = 2.0;

/// Answers every query with the same rest-to-rest straight line to [`END_M`] in `T_FINAL_S`.
struct StraightToEnd {
    calls: usize,
}

impl LocalPlanner for StraightToEnd {
    fn propose(
        &mut self,
        scenario: &Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        self.calls += 1;
        let trajectory = straight_to_end(scenario.start.yaw).map_err(|e| e.to_string())?;
        Ok((Proposal::Feasible(trajectory), Vec::new()))
    }
}

/// The rest-to-rest straight line from the origin to [`END_M`] in [`T_FINAL_S`], at `yaw_rad`.
fn straight_to_end(yaw_rad: f64) -> Result<Trajectory, cgd_trajectory::TrajectoryError> {
    let end = Vector3::from(END_M);
    let points = (0..10)
        .map(|k| end * ((k as f64 - 2.0) / 5.0).clamp(0.0, 1.0))
        .collect();
    Ok(Trajectory {
        position: BSpline::new(3, T_FINAL_S, points)?,
        yaw: BSpline::new(2, T_FINAL_S, vec![Vector1::new(yaw_rad); 9])?,
    })
}

/// A world whose one box (0.6 m) comes down the y axis at 1 m/s along the line `x = x_m`,
/// reaching `y = 0` at 6 s: at `x_m = 2` it reaches the plans' end point 3.9 s after the plan
/// (flown from 0.1 s to 2.1 s) has ended, and is 3.9 m away while the plan flies.
fn world_with_a_box_along(x_m: f64, timeout_s: f64) -> World {
    let path = fit_long_path(|t| Vector3::new(x_m, 6.0 - t, 0.0), timeout_s + 11.0, 0.25).unwrap();
    World {
        start: InitialState {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        },
        goal: Vector3::new(10.0, 0.0, 0.0),
        limits: Limits::TRAINING,
        obstacles: vec![Obstacle::new(Vector3::repeat(0.6), path)],
        families: vec![Family::Static],
    }
}

/// Three replanning instants, no detours (each instant asks for the straight local goal only).
fn three_instants(prediction: Prediction) -> LoopConfig {
    LoopConfig {
        period_s: 0.1,
        timeout_s: 0.3,
        prediction,
        detour_angles_deg: Vec::new(),
        ..LoopConfig::default()
    }
}

#[test]
fn a_plan_whose_hover_a_box_reaches_after_t_f_is_refused() {
    for prediction in [Prediction::Exact, Prediction::ConstantVelocity] {
        let l = three_instants(prediction);
        let world = world_with_a_box_along(END_M[0], l.timeout_s);
        // the plan itself, over [0, t_f], is clear (what the rule tested before): only its
        // hover is reached, which the exact window test over the horizon finds
        let box_at = |t: f64| world.obstacles[0].center_at(t);
        assert!((box_at(0.1 + T_FINAL_S) - Vector3::from(END_M)).norm() > 3.0);
        assert!(world.obstacles[0].contains(&Vector3::from(END_M), 6.0));
        let plan = straight_to_end(0.0).unwrap();
        let judged = |until_s: f64| {
            judged_clear(
                &world,
                &[],
                Prediction::Exact,
                0.1,
                &JudgedStretch {
                    position: &plan.position,
                    start_s: 0.1,
                    from_s: 0.0,
                    until_s,
                },
            )
        };
        assert!(judged(T_FINAL_S) && !judged(PREDICTION_HORIZON_S));
        let mut planner = StraightToEnd { calls: 0 };
        let episode = run_episode(&world, &l, &mut planner, 0, 1);
        let r = &episode.record;
        assert_eq!(planner.calls, 3, "{r:?}");
        assert_eq!(
            r.fallback_reasons.get("collides_with_prediction"),
            Some(&3),
            "{prediction:?}: {r:?}"
        );
        assert_eq!(episode.pieces.len(), 1, "only the start's hover was flown");
        // the kept plan (the hover at the start, 2 m from the box's line) is clear
        assert_eq!(r.kept_plan_blocked, 0);
        assert_eq!(episode.fallbacks.len(), 3);
        assert!(episode.fallbacks.iter().all(|f| f.kept_plan_clear));
        assert!(!r.collision);
    }
}

#[test]
fn a_plan_whose_hover_stays_clear_until_the_horizon_is_committed() {
    for prediction in [Prediction::Exact, Prediction::ConstantVelocity] {
        let l = three_instants(prediction);
        // the same box 1 m beyond the end point (0.3 m half-size): never reaches the hover
        let world = world_with_a_box_along(END_M[0] + 1.0, l.timeout_s);
        let mut planner = StraightToEnd { calls: 0 };
        let episode = run_episode(&world, &l, &mut planner, 0, 1);
        let r = &episode.record;
        assert_eq!(r.fallbacks, 0, "{prediction:?}: {r:?}");
        assert!(episode.fallbacks.is_empty());
        assert!(episode.pieces.len() > 1, "{r:?}");
    }
}

/// Answers every query with a hover at the start, and records the goals it was asked for.
struct GoalRecorder {
    goals: Vec<Vector3<f64>>,
}

impl LocalPlanner for GoalRecorder {
    fn propose(
        &mut self,
        scenario: &Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        self.goals.push(scenario.goal);
        Ok((Proposal::Infeasible("recording".into()), Vec::new()))
    }
}

#[test]
fn a_local_goal_backs_off_from_a_growing_box_at_its_arrival() {
    // a static box 0.6 m a side centred 0.55 m beside the 3 m local goal: the goal is clear of
    // the box as known (half side 0.3), but not of the box grown by 0.3 m/s at the arrival
    // (2 · 3 m / 2.5 m/s = 2.4 s: half side 1.02 m), so the grown run asks for a nearer goal
    let path = fit_long_path(|_| Vector3::new(3.0, 0.55, 0.0), 11.3, 0.25).unwrap();
    let mut world = world_with_a_box_along(0.0, 0.3);
    world.obstacles = vec![Obstacle::new(Vector3::repeat(0.6), path)];
    let goals = |growth: Option<crate::config::GrowthConfig>| {
        let l = LoopConfig {
            growth,
            ..three_instants(Prediction::ConstantVelocity)
        };
        let mut planner = GoalRecorder { goals: Vec::new() };
        run_episode(&world, &l, &mut planner, 0, 1);
        planner.goals
    };
    let known = goals(None);
    assert!(!known.is_empty());
    assert!(
        known.iter().all(|g| (g.norm() - 3.0).abs() < 1e-9),
        "{known:?}"
    );
    let grown = goals(Some(crate::config::GrowthConfig {
        speed_m_s: 0.3,
        ..Default::default()
    }));
    assert!(!grown.is_empty());
    for g in &grown {
        assert!(g.norm() < 3.0 - 0.04, "{g:?}");
        // clear of the grown box at its own arrival time
        let arrival_s = (2.0 * g.norm() / 2.5).clamp(1.0, 10.0);
        let half = 0.3 + 0.3 * (arrival_s + 0.1);
        let d = g - Vector3::new(3.0, 0.55, 0.0);
        assert!(d.iter().any(|x| x.abs() >= half - 1e-9), "{g:?}");
    }
}

/// Plans a straight line to any local goal off the straight one (y or z away from 0), and
/// finds the straight one infeasible.
struct OnlyDetours {
    goals: Vec<Vector3<f64>>,
}

impl LocalPlanner for OnlyDetours {
    fn propose(
        &mut self,
        scenario: &Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        let goal = scenario.goal;
        self.goals.push(goal);
        if goal.y.abs() < 1e-9 && goal.z.abs() < 1e-9 {
            return Ok((Proposal::Infeasible("straight".into()), Vec::new()));
        }
        let points = (0..10)
            .map(|k| goal * ((k as f64 - 2.0) / 5.0).clamp(0.0, 1.0))
            .collect();
        let trajectory = Trajectory {
            position: BSpline::new(3, 4.0, points).map_err(|e| e.to_string())?,
            yaw: BSpline::new(2, 4.0, vec![Vector1::new(0.0); 9]).map_err(|e| e.to_string())?,
        };
        Ok((Proposal::Feasible(trajectory), Vec::new()))
    }
}

#[test]
fn a_blocked_straight_local_goal_routes_around_on_the_detour_cone() {
    // the box far off the path: only the planner's refusal blocks the straight goal
    let world = world_with_a_box_along(40.0, 0.3);
    let l = LoopConfig {
        detour_angles_deg: vec![35.0, 70.0],
        ..three_instants(Prediction::Exact)
    };
    let mut planner = OnlyDetours { goals: Vec::new() };
    let episode = run_episode(&world, &l, &mut planner, 0, 1);
    let r = &episode.record;
    assert!(r.detours >= 1, "{r:?}");
    assert_eq!(r.fallback_reasons.get("infeasible"), None, "{r:?}");
    // the first detour tried: 35° to the left of +x, 3 m away, level
    let first_detour = planner.goals[1];
    let expected = Vector3::new(35f64.to_radians().cos(), 35f64.to_radians().sin(), 0.0) * 3.0;
    assert!((first_detour - expected).norm() < 1e-9, "{first_detour:?}");
    // without detours every instant falls back
    let mut planner = OnlyDetours { goals: Vec::new() };
    let hovering = run_episode(
        &world,
        &three_instants(Prediction::Exact),
        &mut planner,
        0,
        1,
    );
    assert_eq!(hovering.record.detours, 0);
    assert_eq!(
        hovering.record.fallback_reasons.get("infeasible"),
        Some(&hovering.record.replans)
    );
}

#[test]
fn the_detour_directions_are_unit_and_turned_by_their_angles() {
    let world = world_with_a_box_along(40.0, 0.3);
    let l = LoopConfig {
        detour_angles_deg: vec![70.0, 35.0],
        ..LoopConfig::default()
    };
    let p = Vector3::new(1.0, 0.5, 0.0);
    let directions = crate::episode::detour_directions_for_tests(&world, &l, &p);
    assert_eq!(directions.len(), 8);
    let toward = (world.goal - p).normalize();
    for (k, d) in directions.iter().enumerate() {
        assert!((d.norm() - 1.0).abs() < 1e-12);
        let angle = toward.dot(d).clamp(-1.0, 1.0).acos().to_degrees();
        let expected = if k < 4 { 35.0 } else { 70.0 };
        assert!((angle - expected).abs() < 1e-9, "{k}: {angle}");
    }
    // left, right, up, down
    assert!(directions[0].y > 0.5 && directions[1].y < -0.3);
    assert!(directions[2].z > 0.5 && directions[3].z < -0.5);
}
