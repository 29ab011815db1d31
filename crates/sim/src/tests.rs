//! Tests of the loop on tiny worlds with the expert: a static box is flown around without a
//! collision and the flown pieces join continuously; bad worlds and periods are refused by
//! field; a resumed run keeps its finished episodes; a diagonal flight keeps the world's
//! limits on world axes; a fallback whose kept hover a box sweeps through is recorded as
//! blocked.

use std::path::Path;

use cgd_expert::ExpertConfig;

use crate::config::{Family, LoopConfig, ObstacleConfig, SimConfig, WorldConfig};
use crate::episode::{run_episode, state_at, ExpertPlanner, Outcome};
use crate::run::{run_simulation, RunOptions};
use crate::world::draw_world;

fn static_world() -> WorldConfig {
    WorldConfig {
        goal: [5.0, 0.0, 0.0],
        obstacles: vec![ObstacleConfig {
            families: vec![Family::Static],
            crossing_fraction: [0.4, 0.4],
            ..ObstacleConfig::default()
        }],
        ..WorldConfig::default()
    }
}

fn fast_expert() -> ExpertConfig {
    ExpertConfig {
        max_modes: 2,
        ..ExpertConfig::default()
    }
}

fn quick_loop() -> LoopConfig {
    LoopConfig {
        period_s: 0.2,
        timeout_s: 20.0,
        ..LoopConfig::default()
    }
}

#[test]
fn expert_flies_around_a_static_box_continuously() {
    let l = quick_loop();
    let world = draw_world(&static_world(), 0, 7, 31.0, l.path_segment_s, "test").unwrap();
    let mut planner = ExpertPlanner::new(fast_expert());
    let episode = run_episode(&world, &l, &mut planner, 0, 7);
    let r = &episode.record;
    assert_eq!(r.outcome, Outcome::Success, "{r:?}");
    assert!(!r.collision && r.max_penetration_m == 0.0);
    assert!(r.min_clearance_m > 0.0 && r.min_clearance_m < 1.0, "{r:?}");
    assert!(r.path_length_m > 5.0 && r.flight_time_s > 2.0, "{r:?}");
    assert!(episode.pieces.len() > 3, "{}", episode.pieces.len());
    // the expert's time by stage: its QP solves and the rest, together at most the planning
    // time measured around each query
    let stages = &r.planning_stages_ms;
    assert!(stages.qp_ms > 0.0 && stages.other_ms > 0.0, "{stages:?}");
    assert_eq!(stages.network_ms, 0.0);
    let measured_ms: f64 = r.planning_ms.iter().sum();
    assert!(
        stages.qp_ms + stages.other_ms <= measured_ms * (1.0 + 1e-9),
        "{stages:?}"
    );
    // pieces tile the flight and join continuously (position and velocity, 1e-9)
    assert_eq!(episode.pieces[0].t_start_s, 0.0);
    for pair in episode.pieces.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!((a.t_end_s - b.t_start_s).abs() < 1e-12);
        let end = state_at(&a.trajectory, a.t_end_s - a.t_start_s);
        let start = state_at(&b.trajectory, 0.0);
        assert!(
            (end.position - start.position).norm() < 1e-9,
            "{end:?} {start:?}"
        );
        assert!(
            (end.velocity - start.velocity).norm() < 1e-9,
            "{end:?} {start:?}"
        );
        assert!((end.yaw - start.yaw).abs() < 1e-9);
    }
    let last = episode.pieces.last().unwrap();
    let at_end = state_at(&last.trajectory, last.t_end_s - last.t_start_s);
    assert!((at_end.position - world.goal).norm() <= 0.1);
}

#[test]
fn a_start_inside_a_box_is_refused_by_field() {
    let mut w = static_world();
    w.obstacles[0].crossing_fraction = [0.0, 0.0];
    let e = draw_world(&w, 0, 1, 31.0, 0.25, "single.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("single.toml") && e.contains("world.start"),
        "{e}"
    );
    let mut w = static_world();
    w.obstacles[0].crossing_fraction = [1.0, 1.0];
    let e = draw_world(&w, 0, 1, 31.0, 0.25, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("world.goal"), "{e}");
}

const TINY: &str = r#"
title = "tiny"
episodes = 1
output = "unused"
[loop]
period_s = 0.2
timeout_s = 20.0
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["static"]
crossing_fraction = [0.4, 0.4]
[expert]
max_modes = 2
[[rows]]
kind = "expert"
"#;

#[test]
fn bad_periods_and_unknown_keys_are_refused_by_field() {
    assert!(SimConfig::parse(TINY, Path::new("t.toml")).is_ok());
    for period in ["0.0", "-0.1"] {
        let text = TINY.replace("period_s = 0.2", &format!("period_s = {period}"));
        let e = SimConfig::parse(&text, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml") && e.contains("loop.period_s"), "{e}");
    }
    let text = TINY.replace("timeout_s = 20.0", "timeout_s = 20.0\nwarp = 1");
    let e = SimConfig::parse(&text, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("warp") && e.contains("t.toml"), "{e}");
    // a TOML error is one line naming the file and the field
    let text = TINY.replace("period_s = 0.2", "period_s = \"fast\"");
    let e = SimConfig::parse(&text, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        !e.contains('\n') && e.contains("t.toml") && e.contains("loop.period_s"),
        "{e}"
    );
}

/// Rewrites the JSON file at `path` through `edit`.
fn edit_json(path: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut value);
    std::fs::write(path, value.to_string()).unwrap();
}

#[test]
fn resume_keeps_finished_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = SimConfig::parse(TINY, Path::new("t.toml")).unwrap();
    let options = RunOptions::default();
    let first = run_simulation(&config, dir.path(), &options).unwrap();
    assert_eq!(first.rows[0].episodes, 1);
    assert_eq!(first.rows[0].success_pct, 100.0);
    // mark episode 0's record: a resumed run must keep it as it is
    edit_json(&dir.path().join("episodes/expert/records/000.json"), |v| {
        v["queries"] = serde_json::json!(123_456)
    });
    config.episodes = 2;
    let resume = |config: &SimConfig| {
        run_simulation(
            config,
            dir.path(),
            &RunOptions {
                resume: true,
                ..RunOptions::default()
            },
        )
    };
    let resumed = resume(&config).unwrap();
    assert_eq!(resumed.rows[0].episodes, 2);
    assert!(resumed.rows[0].queries > 123_456, "{:?}", resumed.rows[0]);
    assert!(dir.path().join("episodes/expert/001.json").exists());
    for name in ["summary.md", "summary.csv", "summary.json"] {
        assert!(dir.path().join(name).exists(), "{name}");
    }
    // a different config is refused on resume
    let local_goal_m = config.loop_.local_goal_m;
    config.loop_.local_goal_m = 2.5;
    let e = resume(&config).unwrap_err().to_string();
    assert!(e.contains("--resume"), "{e}");
    // and so is a stored config this version cannot read (a field an older version had)
    config.loop_.local_goal_m = local_goal_m;
    edit_json(&dir.path().join("config.json"), |v| {
        v["field_of_an_older_version"] = serde_json::json!(6)
    });
    let e = resume(&config).unwrap_err().to_string();
    assert!(
        e.contains("different config") && e.contains("--resume"),
        "{e}"
    );
}

/// Plans with the expert, then fails on its fourth call.
struct FailsOnFourth {
    inner: ExpertPlanner,
    calls: usize,
}

impl crate::episode::LocalPlanner for FailsOnFourth {
    fn propose(
        &mut self,
        scenario: &cgd_scenario::Scenario,
        seed: u64,
    ) -> Result<(crate::episode::Proposal, Vec<String>), String> {
        self.calls += 1;
        if self.calls == 4 {
            return Err("the network is on fire".into());
        }
        self.inner.propose(scenario, seed)
    }
}

#[test]
fn a_planner_error_ends_the_episode_as_a_failure_with_its_reason() {
    let l = quick_loop();
    let world = draw_world(&static_world(), 0, 7, 31.0, l.path_segment_s, "test").unwrap();
    let mut planner = FailsOnFourth {
        inner: ExpertPlanner::new(fast_expert()),
        calls: 0,
    };
    let episode = run_episode(&world, &l, &mut planner, 0, 7);
    assert_eq!(episode.record.outcome, Outcome::Failure);
    assert!(episode
        .record
        .reason
        .as_deref()
        .unwrap()
        .contains("on fire"));
    assert_eq!(episode.record.queries, 4);
}

#[test]
fn constant_velocity_prediction_and_the_wall_clock_fly_continuously() {
    let mut w = static_world();
    w.obstacles[0].families = vec![Family::FigureEight];
    w.obstacles[0].crossing_time_s = [1.5, 1.5];
    let l = LoopConfig {
        prediction: crate::config::Prediction::ConstantVelocity,
        clock: crate::config::Clock::Wall,
        ..quick_loop()
    };
    let world = draw_world(&w, 1, 3, 31.0, l.path_segment_s, "test").unwrap();
    let mut planner = ExpertPlanner::new(fast_expert());
    let episode = run_episode(&world, &l, &mut planner, 1, 3);
    assert!(episode.record.queries > 3, "{:?}", episode.record);
    for pair in episode.pieces.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!(b.t_start_s - a.t_start_s >= l.period_s - 1e-12);
        let end = state_at(&a.trajectory, a.t_end_s - a.t_start_s);
        let start = state_at(&b.trajectory, 0.0);
        assert!((end.position - start.position).norm() < 1e-9);
        assert!((end.velocity - start.velocity).norm() < 1e-9);
    }
}

#[test]
fn a_local_goal_beyond_the_trained_range_is_warned_about_by_field() {
    let mut config = SimConfig::parse(TINY, Path::new("t.toml")).unwrap();
    assert!(config.warnings().is_empty());
    config.rows.push(cgd_eval::RowConfig::Student {
        label: None,
        checkpoint: "checkpoints/mlp".into(),
        modules: "all".into(),
        start_step: None,
        rollouts: None,
        sampler: None,
    });
    assert!(config.warnings().is_empty());
    config.loop_.local_goal_m = 6.0;
    let w = config.warnings();
    assert!(w.len() == 1 && w[0].contains("loop.local_goal_m"), "{w:?}");
}

/// Never finds a plan: the UAV hovers where it is.
struct NeverFeasible;

impl crate::episode::LocalPlanner for NeverFeasible {
    fn propose(
        &mut self,
        _scenario: &cgd_scenario::Scenario,
        _seed: u64,
    ) -> Result<(crate::episode::Proposal, Vec<String>), String> {
        Ok((
            crate::episode::Proposal::Infeasible("never".into()),
            Vec::new(),
        ))
    }
}

#[test]
fn a_box_that_sweeps_through_the_hovering_uav_is_an_exact_collision() {
    let mut w = static_world();
    w.obstacles[0].families = vec![Family::FigureEight];
    w.obstacles[0].crossing_fraction = [0.0, 0.0];
    w.obstacles[0].crossing_time_s = [2.0, 2.0];
    w.obstacles[0].amplitude_m = [1.5, 1.5];
    let l = quick_loop();
    let world = draw_world(&w, 0, 5, 31.0, l.path_segment_s, "test").unwrap();
    let episode = run_episode(&world, &l, &mut NeverFeasible, 0, 5);
    let r = &episode.record;
    assert_eq!(r.outcome, Outcome::Collision, "{r:?}");
    assert!(r.collision && r.max_penetration_m > 0.0 && r.min_clearance_m == 0.0);
    // every plan was refused (the last instant's answer is moot: the collision ends it)
    assert!(r.replans > 3 && r.replans - r.fallbacks <= 1, "{r:?}");
    // the first instant inside agrees with a fine sampled check of the hovering start
    let first_sampled = (0..4000)
        .map(|k| k as f64 * 1e-3)
        .find(|&t| world.obstacles[0].contains(&world.start.position, t))
        .unwrap();
    assert!(
        (r.flight_time_s - first_sampled).abs() < 1.1e-3,
        "{} vs {first_sampled}",
        r.flight_time_s
    );
    // the flight stops at the end of the period in which the collision began
    let end = episode.pieces.last().unwrap().t_end_s;
    assert!(end >= r.flight_time_s && end - r.flight_time_s <= l.period_s + 1e-9);
    // every fallback kept the hover, which the box reaches within the horizon: each is
    // recorded as blocked, in the record and in the flight file
    assert_eq!(episode.fallbacks.len(), r.fallbacks);
    assert!(episode
        .fallbacks
        .iter()
        .all(|f| !f.kept_plan_clear && f.reason == "infeasible"));
    assert_eq!(r.kept_plan_blocked, r.fallbacks);
    let flight = crate::flight::FlightJson::from_episode(&episode);
    let text = serde_json::to_string(&flight).unwrap();
    assert!(text.contains("\"kept_plan_clear\":false"), "{text}");
    let back: crate::flight::FlightJson = serde_json::from_str(&text).unwrap();
    assert_eq!(back, flight);
}

#[test]
fn recorded_queries_are_valid_agent_frame_scenarios_and_resume_needs_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = SimConfig::parse(TINY, Path::new("t.toml")).unwrap();
    config.loop_.record_queries = true;
    let report = run_simulation(&config, dir.path(), &RunOptions::default()).unwrap();
    let text = std::fs::read_to_string(dir.path().join("queries.jsonl")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), report.rows[0].queries, "one line per query");
    for (n, line) in lines.iter().enumerate() {
        let s = cgd_scenario::file::parse_scenario(line, &format!("line {n}")).unwrap();
        // the UAV's yaw relative to the world-aligned frame
        assert!(s.start.position.norm() < 1e-12);
        assert!(s.start.yaw.abs() <= std::f64::consts::FRAC_PI_4 + 1e-9);
        assert!(s.goal.norm() <= config.loop_.local_goal_m + 1e-9);
    }
    // an episode finished without its queries is run again by a recording resume
    std::fs::remove_file(dir.path().join("episodes/expert/queries/000.jsonl")).unwrap();
    let resumed = run_simulation(
        &config,
        dir.path(),
        &RunOptions {
            resume: true,
            ..RunOptions::default()
        },
    )
    .unwrap();
    assert_eq!(resumed.rows[0].queries, report.rows[0].queries);
    assert!(dir
        .path()
        .join("episodes/expert/queries/000.jsonl")
        .exists());
}

/// Records the start velocity of every query it is asked, then answers as the expert.
struct Recorder {
    inner: ExpertPlanner,
    velocities: Vec<nalgebra::Vector3<f64>>,
}

impl crate::episode::LocalPlanner for Recorder {
    fn propose(
        &mut self,
        scenario: &cgd_scenario::Scenario,
        seed: u64,
    ) -> Result<(crate::episode::Proposal, Vec<String>), String> {
        self.velocities.push(scenario.start.velocity);
        self.inner.propose(scenario, seed)
    }
}

#[test]
fn a_query_start_yaw_within_45_degrees_is_valid_and_beyond_is_refused_by_field() {
    // the world-aligned frame's relative yaw lies within ±45°: exactly what a scenario accepts
    let mut s = cgd_scenario::DistributionConfig::default()
        .sample(cgd_scenario::Distribution::Id, 3)
        .unwrap();
    for yaw in [
        0.0,
        std::f64::consts::FRAC_PI_4,
        -std::f64::consts::FRAC_PI_4,
    ] {
        s.start.yaw = yaw;
        assert!(s.validate("q").is_ok(), "{yaw}");
    }
    s.start.yaw = std::f64::consts::FRAC_PI_4 + 1e-6;
    let e = s.validate("q").unwrap_err().to_string();
    assert!(e.contains("start.yaw") && e.contains("45"), "{e}");
}

#[test]
fn a_diagonal_flight_keeps_the_worlds_limits_on_world_axes() {
    // the goal at 45° and the UAV facing it: a frame turned by the yaw would let the plan use
    // the limit on both of its axes, beyond the world's on one axis; the world-aligned frame
    // keeps every query's state and the flown path within the world's per-axis limits
    let l = quick_loop();
    let mut w = static_world();
    w.goal = [3.5, 3.5, 0.0];
    w.start_yaw_rad = std::f64::consts::FRAC_PI_4;
    let world = draw_world(&w, 0, 7, 31.0, l.path_segment_s, "test").unwrap();
    let mut planner = Recorder {
        inner: ExpertPlanner::new(fast_expert()),
        velocities: Vec::new(),
    };
    let episode = run_episode(&world, &l, &mut planner, 0, 7);
    let r = &episode.record;
    assert_eq!(r.outcome, Outcome::Success, "{r:?}");
    assert_eq!(
        r.fallback_reasons.get("invalid_agent_scenario"),
        None,
        "{r:?}"
    );
    let limit = world.limits.velocity;
    for v in &planner.velocities {
        assert!(v.iter().all(|c| c.abs() <= limit * (1.0 + 1e-9)), "{v:?}");
    }
    assert!(
        !crate::limit_use::exceeds_limits(&r.limit_use),
        "{:?}",
        r.limit_use
    );
    // the flight did use the limits (a test that could not fail otherwise), on world axes
    assert!(r.limit_use.velocity > 0.5, "{:?}", r.limit_use);
    for p in &episode.pieces {
        let u = crate::limit_use::world_limit_use(
            &p.trajectory,
            p.t_end_s - p.t_start_s,
            &world.limits,
        );
        assert!(u.velocity <= r.limit_use.velocity && u.acceleration <= r.limit_use.acceleration);
    }
}

#[test]
fn exact_prediction_judges_the_true_path_and_grows_the_planners_box_by_the_fit_error() {
    use crate::episode::{judged_clear, JudgedStretch};
    use crate::predict::{ExactPredictor, Predictor};
    use crate::{Prediction, World};
    use cgd_scenario::Obstacle;
    use cgd_trajectory::{BSpline, InitialState, Limits};
    use nalgebra::Vector3;
    // a fast trefoil (amplitude 1 m, period 8 s), fitted over the whole episode
    let long = crate::world::fit_long_path(
        |t| crate::world::unit_curve(Family::Trefoil, 0.3 + t * std::f64::consts::TAU / 8.0),
        51.0,
        0.25,
    )
    .unwrap();
    let truth = Obstacle {
        inflated_size: Vector3::repeat(1.0),
        path: long,
        growth: cgd_scenario::Growth::NONE,
    };
    let t_switch = 3.0;
    let predicted = ExactPredictor
        .predict(&truth, t_switch - 0.1, t_switch)
        .unwrap()
        .obstacle;
    // the planner's box covers the true box at every (densely sampled) instant of the horizon
    for k in 0..=2000 {
        let tau = k as f64 * 0.005;
        let gap = (predicted.path.value(tau) - truth.path.value(t_switch + tau)).abs();
        let slack = (predicted.inflated_size - truth.inflated_size) * 0.5;
        assert!(
            (0..3).all(|i| gap[i] <= slack[i]),
            "{tau}: {gap:?} {slack:?}"
        );
    }
    assert!(predicted.inflated_size.x > 1.0, "the fit is not exact here");
    // a hover at the true centre's position at t_switch + 1 s collides with the truth; a
    // constant-velocity prediction that has the box elsewhere does not see it, exact does
    let at = truth.path.value(t_switch + 1.0);
    let hover = BSpline::new(3, 2.0, vec![at; 10]).unwrap();
    let world = World {
        start: InitialState {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: 0.0,
            yaw_rate: 0.0,
        },
        goal: Vector3::new(10.0, 0.0, 0.0),
        limits: Limits::TRAINING,
        obstacles: vec![truth.clone()],
        families: vec![Family::Trefoil],
    };
    let elsewhere = Obstacle::fixed(at + Vector3::new(5.0, 0.0, 0.0), Vector3::repeat(1.0));
    let stretch = JudgedStretch {
        position: &hover,
        start_s: t_switch,
        from_s: 0.0,
        until_s: 2.0,
    };
    assert!(!judged_clear(
        &world,
        std::slice::from_ref(&elsewhere),
        Prediction::Exact,
        t_switch,
        &stretch
    ));
    assert!(judged_clear(
        &world,
        std::slice::from_ref(&elsewhere),
        Prediction::ConstantVelocity,
        t_switch,
        &stretch
    ));
}
