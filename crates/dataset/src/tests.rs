//! Tests of generation, resumption and reading with a fast fake planner.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use cgd_expert::{Demonstration, ExpertError, ExpertOutcome, SolveStats};
use cgd_metrics::{evaluate, CostConfig};
use cgd_scenario::{Distribution, Scenario};
use cgd_trajectory::{Action, Trajectory};
use nalgebra::Vector3;

use crate::*;

/// A deterministic stand-in for the expert: every fifth scenario (by goal) is infeasible, the
/// others get up to three trajectories bending left, right and over, cheapest first.
pub(crate) fn fake_plan(scenario: &Scenario) -> Result<ExpertOutcome, ExpertError> {
    let stats = SolveStats {
        qp_solves: 7,
        solver_failures: 0,
        infeasible_qps: 1,
        rejected_candidates: 2,
        wall_time_ms: 0.123,
        qp_iterations: 63,
        ..Default::default()
    };
    let key = (scenario.goal.x * 1000.0).round() as i64;
    if key % 5 == 0 {
        return Err(ExpertError::Infeasible {
            reason: format!("fake: goal x {:.3}", scenario.goal.x),
            stats,
        });
    }
    let modes = 1 + (key.rem_euclid(3)) as usize;
    let goal = scenario.goal;
    let mut demonstrations: Vec<Demonstration> = [
        ("left", Vector3::new(0.0, 0.8, 0.0)),
        ("right", Vector3::new(0.0, -0.8, 0.0)),
        ("over", Vector3::new(0.0, 0.0, 0.8)),
    ]
    .iter()
    .take(modes)
    .map(|(mode, bend)| {
        let mut free_position = [Vector3::zeros(); 5];
        for (k, p) in free_position.iter_mut().enumerate() {
            let s = (k as f64 + 1.0) / 5.0;
            *p = goal * s + bend * (4.0 * s * (1.0 - s));
        }
        let action = Action {
            free_position,
            free_yaw: [0.01, 0.02, 0.03, 0.02, 0.01, 0.0],
            t_final_s: 2.0 + 0.1 * goal.norm() + bend.y.abs(),
        };
        let trajectory = Trajectory::from_action(&scenario.start, &action).unwrap();
        let evaluation = evaluate(&trajectory, scenario, &CostConfig::default());
        Demonstration {
            trajectory,
            evaluation,
            mode: mode.to_string(),
        }
    })
    .collect();
    demonstrations.sort_by(|a, b| a.evaluation.cost.total.total_cmp(&b.evaluation.cost.total));
    Ok(ExpertOutcome {
        demonstrations,
        stats,
    })
}

pub(crate) fn config_in(dir: &Path, scenarios: usize, seed: u64) -> DatasetConfig {
    DatasetConfig {
        name: "test".into(),
        output: Some(dir.join("out/test.mcap")),
        scenarios,
        seed,
        threads: Some(2),
        ..Default::default()
    }
}

#[test]
fn scenario_seeds_are_distinct_and_stable() {
    let seeds: std::collections::HashSet<u64> = (0..1000).map(|i| scenario_seed(42, i)).collect();
    assert_eq!(seeds.len(), 1000);
    assert_eq!(scenario_seed(42, 7), scenario_seed(42, 7));
    assert_ne!(scenario_seed(42, 7), scenario_seed(43, 7));
}

#[test]
fn same_seed_same_bytes_regardless_of_threads_and_output() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let config_a = config_in(a.path(), 12, 5);
    let config_b = DatasetConfig {
        threads: Some(1),
        output: Some(b.path().join("elsewhere.mcap")),
        ..config_in(b.path(), 12, 5)
    };
    let summary = generate_with_planner(&config_a, false, &fake_plan).unwrap();
    assert_eq!(summary.scenarios, 12);
    assert_eq!(summary.solved + summary.infeasible, 12);
    assert!(!summary.already_complete);
    generate_with_planner(&config_b, false, &fake_plan).unwrap();
    let bytes_a = std::fs::read(config_a.output_path()).unwrap();
    let bytes_b = std::fs::read(config_b.output_path()).unwrap();
    assert!(bytes_a == bytes_b, "two runs of one seed differ");
    assert!(!config_a.partial_path().exists(), "no partial file is left");
    let config_c = DatasetConfig {
        seed: 6,
        output: Some(b.path().join("c.mcap")),
        ..config_a.clone()
    };
    generate_with_planner(&config_c, false, &fake_plan).unwrap();
    let records_a = read_dataset(&config_a.output_path()).unwrap().records;
    let records_c = read_dataset(&config_c.output_path()).unwrap().records;
    assert_ne!(records_a, records_c);
}

#[test]
fn every_record_field_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let config = DatasetConfig {
        distribution: Distribution::OodTight,
        ..config_in(dir.path(), 15, 11)
    };
    let summary = generate_with_planner(&config, false, &fake_plan).unwrap();
    let dataset = read_dataset(&config.output_path()).unwrap();
    assert!(!dataset.truncated);
    assert_eq!(dataset.records.len(), 15);
    let mut solved = 0;
    let mut demos = 0;
    for (i, record) in dataset.records.iter().enumerate() {
        assert_eq!(record.index, i as u64);
        assert_eq!(record.seed, scenario_seed(11, i as u64));
        assert_eq!(record.distribution, Distribution::OodTight);
        let scenario = config
            .scenario
            .sample(Distribution::OodTight, record.seed)
            .unwrap();
        assert_eq!(record.scenario, scenario);
        assert_eq!(
            record.observation,
            cgd_scenario::observation(&scenario).to_vec()
        );
        match fake_plan(&scenario) {
            Ok(outcome) => {
                solved += 1;
                assert_eq!(record.infeasible_reason, None);
                assert_eq!(record.demonstrations.len(), outcome.demonstrations.len());
                for (got, want) in record.demonstrations.iter().zip(&outcome.demonstrations) {
                    assert_eq!(got.mode, want.mode);
                    assert_eq!(got.trajectory, want.trajectory);
                    assert_eq!(
                        got.action,
                        want.trajectory.action().unwrap().to_flat().to_vec()
                    );
                    assert_eq!(got.cost, want.evaluation.cost.total);
                    assert_eq!(got.cost_terms, want.evaluation.cost);
                    assert_eq!(got.collision, want.evaluation.collision);
                    assert_eq!(got.dynamic_violation, want.evaluation.dynamic_violation);
                    demos += 1;
                }
                assert_eq!(record.solver_stats, SolverStatsRecord::from(&outcome.stats));
            }
            Err(ExpertError::Infeasible { reason, stats }) => {
                assert_eq!(record.infeasible_reason.as_deref(), Some(reason.as_str()));
                assert!(record.demonstrations.is_empty());
                assert_eq!(record.solver_stats, SolverStatsRecord::from(&stats));
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(solved > 0 && solved < 15, "the fake planner mixes outcomes");
    let metadata = dataset.metadata.unwrap();
    assert_eq!(metadata.scenarios, 15);
    assert_eq!(metadata.solved, solved);
    assert_eq!(metadata.infeasible, 15 - solved);
    assert_eq!(metadata.demonstrations, demos);
    assert_eq!(metadata.seed, 11);
    assert_eq!(metadata.name, "test");
    assert_eq!(metadata.distribution, Distribution::OodTight);
    assert_eq!(metadata.schema_version, SCHEMA_VERSION);
    assert_eq!(metadata.crate_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(
        metadata.config().unwrap().identity_toml().unwrap(),
        config.identity_toml().unwrap()
    );
    assert_eq!(summary.solved, solved);
    assert_eq!(summary.demonstrations, demos);

    // topics, schemas and one scene per scenario
    let bytes = std::fs::read(config.output_path()).unwrap();
    let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(message.channel.message_encoding, "json");
        if message.channel.topic == SCENE_TOPIC {
            assert_eq!(schema.name, "foxglove.SceneUpdate");
            let scene: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
            assert!(!scene["entities"].as_array().unwrap().is_empty());
        } else {
            assert_eq!(schema.name, SCHEMA_NAME);
        }
        assert_eq!(message.log_time % 1_000_000_000, 0);
        *per_topic.entry(message.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(per_topic[DEMONSTRATIONS_TOPIC], 15);
    assert_eq!(per_topic[SCENE_TOPIC], 15);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.metadata_indexes.len(), 1);
    assert_eq!(summary.metadata_indexes[0].name, METADATA_NAME);
}

#[test]
fn complete_output_is_recognised_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 4, 1);
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let before = std::fs::read(config.output_path()).unwrap();
    let calls = AtomicUsize::new(0);
    let counting = |s: &Scenario| {
        calls.fetch_add(1, Ordering::Relaxed);
        fake_plan(s)
    };
    let again = generate_with_planner(
        &DatasetConfig {
            threads: None,
            ..config.clone()
        },
        false,
        &counting,
    )
    .unwrap();
    assert!(again.already_complete);
    assert_eq!(again.scenarios, 4);
    assert_eq!(calls.load(Ordering::Relaxed), 0);
    assert_eq!(std::fs::read(config.output_path()).unwrap(), before);
    // a different config must not overwrite it
    let other = DatasetConfig {
        seed: 2,
        ..config.clone()
    };
    match generate_with_planner(&other, false, &fake_plan) {
        Err(DatasetError::OutputExists { path, .. }) => {
            assert_eq!(path, config.output_path().display().to_string())
        }
        other => panic!("expected OutputExists, got {other:?}"),
    }
}

#[test]
fn a_stored_config_this_version_cannot_read_is_another_config() {
    let config = DatasetConfig::default();
    let identity = config.identity_toml().unwrap();
    let metadata = |config_toml: String| DatasetMetadata {
        name: "x".into(),
        distribution: config.distribution,
        config_toml,
        seed: 0,
        scenarios: 1,
        solved: 1,
        infeasible: 0,
        demonstrations: 1,
        crate_version: String::new(),
        schema_version: 1,
    };
    assert!(metadata(identity.clone()).made_with(&identity));
    // the same config with a field an older expert had: not the same, and no error
    let renamed = identity.replace("[expert]", "[expert]\nt_final_golden_iterations = 6");
    assert_ne!(renamed, identity);
    assert!(!metadata(renamed).made_with(&identity));
    assert!(!metadata("not toml [".into()).made_with(&identity));
}

/// Runs `config` with an expert that fails at scenario `fail_at`, on one worker, so that the
/// partial file left behind holds exactly scenarios `0..fail_at` (with more workers the
/// failure may come before earlier scenarios are written).
fn interrupted_run(config: &DatasetConfig, fail_at: u64) {
    let config = &DatasetConfig {
        threads: Some(1),
        ..config.clone()
    };
    let fail_goal_x = config
        .scenario
        .sample(config.distribution, scenario_seed(config.seed, fail_at))
        .unwrap()
        .goal
        .x;
    let failing = |s: &Scenario| {
        if s.goal.x == fail_goal_x {
            Err(ExpertError::Config {
                field: "test".into(),
                reason: "simulated crash".into(),
            })
        } else {
            fake_plan(s)
        }
    };
    let err = generate_with_planner(config, false, &failing).unwrap_err();
    assert!(matches!(err, DatasetError::Expert { .. }), "{err}");
    assert!(config.partial_path().exists());
    assert!(!config.output_path().exists());
}

#[test]
fn resume_after_truncation_at_any_byte_loses_and_duplicates_nothing() {
    let reference_dir = tempfile::tempdir().unwrap();
    let total = 10;
    let reference_config = config_in(reference_dir.path(), total, 9);
    generate_with_planner(&reference_config, false, &fake_plan).unwrap();

    let reference_bytes = std::fs::read(reference_config.output_path()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), total, 9);

    interrupted_run(&config, 7);
    let full_partial = std::fs::read(config.partial_path()).unwrap();
    let len = full_partial.len();
    let mut cuts: Vec<usize> = (0..24).map(|k| k * len / 24).collect();
    cuts.extend([1, 7, 8, 9, 20, len - 1, len]);
    let mut most_resumed = 0;
    for cut in cuts {
        std::fs::write(config.partial_path(), &full_partial[..cut]).unwrap();
        let calls = AtomicUsize::new(0);
        let counting = |s: &Scenario| {
            calls.fetch_add(1, Ordering::Relaxed);
            fake_plan(s)
        };
        let summary = generate_with_planner(&config, false, &counting).unwrap();
        assert_eq!(summary.scenarios, total);
        assert!(
            summary.resumed <= 7,
            "cut {cut}: resumed {}",
            summary.resumed
        );
        most_resumed = most_resumed.max(summary.resumed);
        assert_eq!(
            calls.load(Ordering::Relaxed),
            total - summary.resumed,
            "cut {cut}: each missing scenario is planned exactly once"
        );
        let bytes = std::fs::read(config.output_path()).unwrap();
        assert!(
            bytes == reference_bytes,
            "cut {cut} of {len}: resumed file differs from an uninterrupted run"
        );
        assert!(!config.partial_path().exists());
        std::fs::remove_file(config.output_path()).unwrap();
    }
    assert_eq!(
        most_resumed, 7,
        "the whole partial gives back its seven scenarios"
    );
}

mod resume;
