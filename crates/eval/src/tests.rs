//! Tests of the evaluation: aggregation against hand-computed values, config errors naming the
//! file and field, the shipped table configs, mode counting, and a tiny end-to-end run (5
//! scenarios, checkpoints trained here in about a second) of `run_eval` and `compare`.

use std::path::{Path, PathBuf};

use cgd_models::{MlpConfig, StudentKind, UnetConfig};
use cgd_scenario::{observation, Distribution, DistributionConfig, Obstacle, Scenario};
use cgd_train::{Example, OptimizerConfig, TrainConfig};
use cgd_trajectory::{Action, InitialState, Limits, Trajectory};
use nalgebra::Vector3;

use super::*;

fn record(
    status: QueryStatus,
    cost: Option<f64>,
    collision: bool,
    violation: bool,
    ms: f64,
) -> QueryRecord {
    QueryRecord {
        seed: 0,
        status,
        cost,
        collision,
        dynamic_violation: violation,
        computation_ms: ms,
        rollouts: 8,
        feasible_rollouts: 0,
        modes: 0,
        note: None,
        certified: false,
        min_clearance_m: None,
        max_penetration_m: None,
    }
}

#[test]
fn aggregation_of_two_plans_by_hand() {
    // Plan A: cost 10, collides, 2 ms. Plan B: cost 30, violates a limit, 4 ms.
    let records = [
        record(QueryStatus::NoFeasibleRollout, Some(10.0), true, false, 2.0),
        record(QueryStatus::NoFeasibleRollout, Some(30.0), false, true, 4.0),
    ];
    let s = summarize(&records);
    assert_eq!(s.scenarios, 2);
    assert_eq!(s.planned, 2);
    assert_eq!(s.cost_mean, Some(20.0));
    assert_eq!(s.cost_median, Some(20.0));
    // sample std of {10, 30}: sqrt(((−10)² + 10²) / 1) = 14.142…
    assert!((s.cost_std.unwrap() - 200f64.sqrt()).abs() < 1e-12);
    // quartiles by linear interpolation: 10 + 0.25·20 = 15, 10 + 0.75·20 = 25
    assert_eq!(s.cost_q1, Some(15.0));
    assert_eq!(s.cost_q3, Some(25.0));
    assert_eq!(s.cost_iqr, Some(10.0));
    assert_eq!(s.collision_percent, Some(50.0));
    assert_eq!(s.violation_percent, Some(50.0));
    assert_eq!(s.failures, 2);
    assert_eq!(s.computation_median_ms, Some(3.0));
    assert_eq!(s.computation_mean_ms, Some(3.0));
}

#[test]
fn failures_without_a_trajectory_count_only_as_failures() {
    let records = [
        record(QueryStatus::Feasible, Some(18.0), false, false, 1.0),
        record(QueryStatus::Feasible, Some(20.0), false, false, 5.0),
        record(QueryStatus::ExpertInfeasible, None, false, false, 100.0),
    ];
    let s = summarize(&records);
    assert_eq!(s.planned, 2);
    assert_eq!(s.cost_mean, Some(19.0));
    assert_eq!(s.collision_percent, Some(0.0));
    assert_eq!(s.failures, 1);
    assert!((s.failure_percent.unwrap() - 100.0 / 3.0).abs() < 1e-12);
    // the infeasible query's time still counts: median of {1, 5, 100}
    assert_eq!(s.computation_median_ms, Some(5.0));
    let empty = summarize(&[record(QueryStatus::Error, None, false, false, 1.0)]);
    assert_eq!(empty.cost_mean, None);
    assert_eq!(empty.collision_percent, None);
    assert_eq!(crate::output::fmt_opt(empty.cost_mean, 1), "–");
}

#[test]
fn a_rows_sampler_seed_offsets_every_querys_noise_seed() {
    // Seed 0 (the default) keeps the scenario's seed, so default tables are unchanged.
    for scenario_seed in [0, 1, 99, 1000, u64::MAX] {
        assert_eq!(query::query_noise_seed(0, scenario_seed), scenario_seed);
    }
    // Other sampler seeds give other noise on the same scenarios, and no two of 100 scenarios
    // share a noise seed across sampler seeds 0..5.
    let mut seen = std::collections::HashSet::new();
    for sampler_seed in 0..5 {
        for scenario_seed in 0..100 {
            assert!(seen.insert(query::query_noise_seed(sampler_seed, scenario_seed)));
        }
    }
}

#[test]
fn quantiles_and_formatting() {
    use crate::stats::quantile_sorted;
    assert_eq!(quantile_sorted(&[], 0.5), None);
    assert_eq!(quantile_sorted(&[4.0], 0.5), Some(4.0));
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 10.0], 0.5), Some(2.5));
    assert_eq!(quantile_sorted(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.25), Some(2.0));
    assert_eq!(crate::output::fmt_ms(Some(0.277)), "0.28");
    assert_eq!(crate::output::fmt_ms(Some(4543.04)), "4543.0");
    assert_eq!(crate::output::csv_field("a,b"), "\"a,b\"");
    assert_eq!(
        crate::output::slug("DDPM + goal + t_f (t≤3) + QP"),
        "ddpm-goal-t-f-t-3-qp"
    );
}

/// Free position control points from the origin to `goal` through a bump of `side` (m) along
/// `lateral` mid-way (the last one the goal itself).
fn bump_points(goal: Vector3<f64>, lateral: Vector3<f64>, side: f64) -> [Vector3<f64>; 5] {
    [0.2, 0.4, 0.6, 0.8, 1.0].map(|f: f64| {
        let bump = if f < 1.0 {
            side * (1.0 - (2.0 * f - 1.0).powi(2))
        } else {
            0.0
        };
        goal * f + lateral * bump
    })
}

/// A trajectory from rest to `goal` through a bump of `side` (m) along `lateral` mid-way.
fn bent(goal: Vector3<f64>, lateral: Vector3<f64>, side: f64) -> Trajectory {
    let action = Action {
        free_position: bump_points(goal, lateral, side),
        free_yaw: [0.0; 6],
        t_final_s: 3.0,
    };
    match Trajectory::from_action(&InitialState::at_rest(), &action) {
        Ok(t) => t,
        Err(e) => panic!("{e}"),
    }
}

/// A start at rest, `goal`, and a fixed 1 m box at (2, 0, 0), on the straight line to a goal on x.
fn blocked(goal: Vector3<f64>) -> Scenario {
    Scenario {
        start: InitialState::at_rest(),
        goal,
        obstacles: vec![Obstacle::fixed(
            Vector3::new(2.0, 0.0, 0.0),
            Vector3::repeat(1.0),
        )],
        limits: Limits::TRAINING,
    }
}

#[test]
fn modes_count_the_sides_passed() {
    let goal = Vector3::new(4.0, 0.0, 0.0);
    let scenario = blocked(goal);
    let diagonal = |y: f64, z: f64| Vector3::new(0.0, y, z).normalize();
    let up_left = bent(goal, diagonal(1.0, 1.0), 1.5);
    let up_left_again = bent(goal, diagonal(1.0, 1.0), 1.2);
    let down_left = bent(goal, diagonal(1.0, -1.0), 1.5);
    let up_right = bent(goal, diagonal(-1.0, 1.0), 1.5);
    let down_right = bent(goal, diagonal(-1.0, -1.0), 1.5);
    assert_eq!(mode_count([&up_left, &up_left_again], &scenario), 1);
    assert_eq!(mode_count([&up_left, &down_right], &scenario), 2);
    assert_eq!(
        mode_count(
            [&up_left, &down_left, &up_right, &down_right, &up_left_again],
            &scenario
        ),
        4
    );
    assert_eq!(mode_count(std::iter::empty::<&Trajectory>(), &scenario), 0);
    assert_eq!(
        crate::stats::passing_side(&up_right, &scenario),
        (false, true)
    );
    assert_eq!(
        crate::stats::passing_side(&down_left, &scenario),
        (true, false)
    );
}

#[test]
fn rollouts_match_their_nearest_demonstration_and_its_mode() {
    use crate::stats::{match_demonstrations, shape_distance};
    let goal = Vector3::new(4.0, 0.0, 0.0);
    let scenario = blocked(goal);
    let left = bent(goal, Vector3::new(0.0, 1.0, 0.1).normalize(), 1.5);
    let right = bent(goal, Vector3::new(0.0, -1.0, 0.1).normalize(), 1.5);
    let near_left = bent(goal, Vector3::new(0.0, 1.0, 0.1).normalize(), 1.3);
    // the same path flown slower has distance zero; a different bump a positive one
    let mut slower = left.clone();
    slower = Trajectory::from_action(
        &InitialState::at_rest(),
        &Action {
            free_position: std::array::from_fn(|i| slower.position.control_points()[3 + i]),
            free_yaw: [0.0; 6],
            t_final_s: 4.5,
        },
    )
    .unwrap();
    assert!(shape_distance(&left, &slower) < 1e-12);
    let d = shape_distance(&left, &near_left);
    assert!(d > 0.01 && d < 0.2, "{d}");
    assert!((shape_distance(&left, &right) - shape_distance(&right, &left)).abs() < 1e-12);

    let m = match_demonstrations(&[&near_left, &near_left], &[&left, &right], &scenario).unwrap();
    assert!((m.nearest_distance_mean_m - d).abs() < 1e-12);
    assert_eq!((m.modes_covered, m.expert_modes), (1, 2));
    let both = match_demonstrations(&[&near_left, &right], &[&left, &right], &scenario).unwrap();
    assert!((both.nearest_distance_mean_m - d / 2.0).abs() < 1e-12);
    assert_eq!((both.modes_covered, both.expert_modes), (2, 2));
    // a rollout on a side no demonstration takes covers nothing
    let only_left = match_demonstrations(&[&right], &[&left], &scenario).unwrap();
    assert_eq!((only_left.modes_covered, only_left.expert_modes), (0, 1));
    assert!(match_demonstrations(&[], &[&left], &scenario).is_none());
}

/// A folder with an (empty) `checkpoint.json`: enough for config validation.
/// A checkpoint folder holding only the shipped `checkpoints/NAME/checkpoint.json` (`ddpm`
/// or `mlp`): config validation reads the student kind and steps, never the weights.
fn fake_checkpoint(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::create_dir_all(&path).unwrap();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../checkpoints")
        .join(name)
        .join("checkpoint.json");
    std::fs::copy(shipped, path.join("checkpoint.json")).unwrap();
    path
}

fn repo_config(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs/eval")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Parses a shipped config with `checkpoints/` pointing into `dir`.
fn parse_shipped(name: &str, dir: &Path) -> EvalConfig {
    let text = repo_config(name).replace("\"checkpoints/", &format!("\"{}/", dir.display()));
    EvalConfig::parse(&text, Path::new(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// (label, checkpoint file name, modules, start step) of each student row; `None` = expert.
fn row_summary(config: &EvalConfig) -> Vec<Option<(String, ModuleSetKey, Option<usize>)>> {
    config
        .rows
        .iter()
        .map(|row| match row {
            RowConfig::Expert { .. } => None,
            RowConfig::Student {
                checkpoint,
                modules,
                start_step,
                ..
            } => {
                let m: cgd_sampler::ModuleSet = modules.parse().unwrap();
                let name = checkpoint
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                Some((name, (m.goal, m.collision, m.tf, m.qp), *start_step))
            }
        })
        .collect()
}

/// (goal, collision, tf, qp)
type ModuleSetKey = (bool, bool, bool, bool);

#[test]
fn shipped_configs_reproduce_the_papers_rows() {
    let dir = tempfile::tempdir().unwrap();
    fake_checkpoint(dir.path(), "ddpm");
    fake_checkpoint(dir.path(), "mlp");
    let qp = (false, false, false, true);
    let none = (false, false, false, false);
    let tf = (false, false, true, true);
    let coll = (false, true, true, true);
    let goal_all = (true, true, true, true);
    let goal_tf = (true, false, true, true);
    let s = |ck: &str, m: ModuleSetKey, k: Option<usize>| Some((ck.to_string(), m, k));

    let t1 = parse_shipped("table1_id.toml", dir.path());
    assert_eq!(t1.distribution, Distribution::Id);
    assert_eq!((t1.scenarios, t1.rollouts, t1.timing), (100, 8, true));
    // Tables I-III carry the best known reference, from the default expert
    for name in [
        "table1_id.toml",
        "table2_ood_tight.toml",
        "table3_ood_goal.toml",
    ] {
        let table = parse_shipped(name, dir.path());
        assert_eq!(
            table.best_known_expert(),
            Some(cgd_expert::ExpertConfig::default()),
            "{name}"
        );
    }
    let tiny: EvalConfig = toml::from_str(&repo_config("tiny_test.toml")).unwrap();
    assert_eq!(tiny.best_known, None);
    assert_eq!(
        row_summary(&t1),
        vec![None, s("mlp", qp, None), s("ddpm", qp, None)]
    );

    let t2 = parse_shipped("table2_ood_tight.toml", dir.path());
    assert_eq!(t2.distribution, Distribution::OodTight);
    let mut expected = vec![None];
    for ck in ["mlp", "ddpm"] {
        for m in [none, qp, tf, coll, goal_all] {
            expected.push(s(ck, m, None));
        }
    }
    // ours, beyond the paper: every module from the last denoising step
    expected.push(s("ddpm", goal_all, Some(1)));
    assert_eq!(row_summary(&t2), expected);

    let t3 = parse_shipped("table3_ood_goal.toml", dir.path());
    assert_eq!(t3.distribution, Distribution::OodGoal);
    let mut expected = vec![
        None,
        s("mlp", none, None),
        s("mlp", goal_tf, None),
        s("ddpm", none, None),
    ];
    for k in 1..=5 {
        expected.push(s("ddpm", goal_tf, Some(k)));
    }
    // ours, beyond the paper: every module, for both students
    expected.push(s("mlp", goal_all, None));
    for k in 1..=5 {
        expected.push(s("ddpm", goal_all, Some(k)));
    }
    assert_eq!(row_summary(&t3), expected);
    for c in [&t1, &t2, &t3] {
        assert_eq!((c.first_seed, c.scenarios), (0, 100));
        // no row of the paper's tables changes the sampler beyond its modules
        assert!(c.sampler.is_none());
        assert!(c.rows.iter().all(|r| matches!(
            r,
            RowConfig::Expert { .. } | RowConfig::Student { sampler: None, .. }
        )));
    }

    // every module in distribution, from t = 5, 2 and 1
    let every = parse_shipped("id_every_module.toml", dir.path());
    assert_eq!(every.distribution, Distribution::Id);
    assert_eq!(
        row_summary(&every),
        vec![
            s("mlp", goal_all, None),
            s("ddpm", goal_all, None),
            s("ddpm", goal_all, Some(2)),
            s("ddpm", goal_all, Some(1)),
        ]
    );

    // the inference-schedule ablation of Table I's DDPM + QP row
    let steps = parse_shipped("table1_inference_steps.toml", dir.path());
    assert_eq!(steps.distribution, Distribution::Id);
    let schedules: Vec<(Option<usize>, Option<cgd_models::SchedulerKind>)> = (0..steps.rows.len())
        .map(|i| {
            let sampler = steps.sampler_config(i).expect("student rows");
            (sampler.inference_steps, sampler.inference_scheduler)
        })
        .collect();
    use cgd_models::SchedulerKind::Ddim;
    assert_eq!(
        schedules,
        vec![
            (None, None),
            (Some(10), None),
            (Some(20), None),
            (Some(10), Some(Ddim))
        ]
    );
}

fn assert_config_error(text: &str, needles: &[&str]) {
    let path = Path::new("configs/eval/broken.toml");
    match EvalConfig::parse(text, path) {
        Ok(_) => panic!("accepted: {text}"),
        Err(e) => {
            let message = e.to_string();
            assert!(message.contains("configs/eval/broken.toml"), "{message}");
            for n in needles {
                assert!(message.contains(n), "`{n}` not in: {message}");
            }
        }
    }
}

#[test]
fn bad_configs_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let ck = fake_checkpoint(dir.path(), "ddpm");
    let head = "distribution = \"id\"\noutput = \"out\"\n";
    let row = |extra: &str| {
        format!(
            "{head}[[rows]]\nkind = \"expert\"\n[[rows]]\nkind = \"student\"\ncheckpoint = \"{}\"\n{extra}\n",
            ck.display()
        )
    };
    // the good one parses
    assert!(EvalConfig::parse(&row("modules = \"qp\""), Path::new("x.toml")).is_ok());
    // unknown key at the top, in a row, in a sampler override
    assert_config_error(
        &format!("scenarioz = 3\n{}", row("modules = \"qp\"")),
        &["scenarioz"],
    );
    assert_config_error(
        &row("modules = \"qp\"\nstart_stepp = 2"),
        &["rows[1]", "start_stepp"],
    );
    assert_config_error(
        &row("modules = \"qp\"\n[rows.sampler]\nrolouts = 2"),
        &["rows[1]", "rolouts"],
    );
    // unknown module, distribution, kind
    assert_config_error(
        &row("modules = \"goal,warp\""),
        &["rows[1].modules", "warp"],
    );
    assert_config_error(
        &row("modules = \"qp\"").replace("\"id\"", "\"far\""),
        &["far"],
    );
    assert_config_error(
        &row("modules = \"qp\"").replace("\"expert\"", "\"oracle\""),
        &["rows[0]", "oracle"],
    );
    // missing and non-existent checkpoint
    assert_config_error(
        &format!("{head}[[rows]]\nkind = \"student\"\nmodules = \"qp\"\n"),
        &["rows[0]", "missing field `checkpoint`"],
    );
    assert_config_error(
        &format!(
            "{head}[[rows]]\nkind = \"student\"\nmodules = \"qp\"\ncheckpoint = \"{}\"\n",
            dir.path().join("nowhere").display()
        ),
        &["rows[0].checkpoint", "nowhere"],
    );
    // values that parse but cannot be used
    assert_config_error(
        &row("modules = \"qp\"\nstart_step = 0"),
        &["rows[1].start_step"],
    );
    assert_config_error(
        &format!("scenarios = 0\n{}", row("modules = \"qp\"")),
        &["scenarios"],
    );
    assert_config_error(
        &row("modules = \"qp\"\n[rows.sampler.qp]\nt_final_raise_factor = 0.5"),
        &["rows[1].sampler.qp.t_final_raise_factor"],
    );
    assert_config_error(&format!("{head}rows = []\n"), &["rows"]);
    // a missing file names itself
    match EvalConfig::load(&dir.path().join("absent.toml")) {
        Err(e) => assert!(e.to_string().contains("absent.toml"), "{e}"),
        Ok(_) => panic!("loaded a missing file"),
    }
}

mod end_to_end;
