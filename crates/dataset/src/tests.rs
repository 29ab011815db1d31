//! Tests of generation, resumption and reading with a fast fake planner.
//!
//! One file, though over 600 lines: every test here drives generation, resumption and reading
//! through the fake planner and the config fixtures defined at its top.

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

#[test]
fn resume_from_the_middle_recovers_whole_scenarios() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 8, 4);
    interrupted_run(&config, 6);
    let partial = std::fs::read(config.partial_path()).unwrap();
    // cut off the summary and half of the last chunks: keep about two thirds
    std::fs::write(config.partial_path(), &partial[..partial.len() * 2 / 3]).unwrap();
    let summary = generate_with_planner(&config, false, &fake_plan).unwrap();
    assert!(summary.resumed >= 1, "whole chunks before the cut are kept");
    let records = read_dataset(&config.output_path()).unwrap().records;
    let indices: Vec<u64> = records.iter().map(|r| r.index).collect();
    assert_eq!(indices, (0..8).collect::<Vec<_>>());
}

#[test]
fn partial_with_another_config_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 6, 4);
    interrupted_run(&config, 4);
    let other = DatasetConfig {
        seed: 5,
        ..config.clone()
    };
    match generate_with_planner(&other, false, &fake_plan) {
        Err(DatasetError::PartialMismatch { path }) => {
            assert_eq!(path, config.partial_path().display().to_string())
        }
        other => panic!("expected PartialMismatch, got {other:?}"),
    }
}

#[test]
fn truncated_final_file_is_recovered_up_to_its_last_whole_message() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 8, 21);
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let bytes = std::fs::read(config.output_path()).unwrap();
    let full = read_dataset(&config.output_path()).unwrap();
    let cut_path = dir.path().join("cut.mcap");
    let mut seen_partial_prefix = false;
    for k in 1..20 {
        let cut = k * bytes.len() / 20;
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let dataset = read_dataset(&cut_path).unwrap();
        assert!(dataset.truncated, "cut {cut}");
        assert!(dataset.records.len() <= full.records.len());
        assert_eq!(dataset.records[..], full.records[..dataset.records.len()]);
        if !dataset.records.is_empty() && dataset.records.len() < full.records.len() {
            seen_partial_prefix = true;
        }
    }
    assert!(seen_partial_prefix);
}

fn write_mcap(path: &Path, schema_name: &str, message: &serde_json::Value) {
    let file = std::fs::File::create(path).unwrap();
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(file)).unwrap();
    let schema = writer.add_schema(schema_name, "jsonschema", b"{}").unwrap();
    let channel = writer
        .add_channel(schema, DEMONSTRATIONS_TOPIC, "json", &BTreeMap::new())
        .unwrap();
    writer
        .write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            message.to_string().as_bytes(),
        )
        .unwrap();
    writer.finish().unwrap();
}

#[test]
fn foreign_newer_missing_and_non_mcap_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let foreign = dir.path().join("foreign.mcap");
    write_mcap(
        &foreign,
        "other.Thing",
        &serde_json::json!({"schema_version": 1}),
    );
    match read_dataset(&foreign) {
        Err(e @ DatasetError::ForeignSchema { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("foreign.mcap") && text.contains("other.Thing"),
                "{text}"
            );
        }
        other => panic!("expected ForeignSchema, got {other:?}"),
    }
    let newer = dir.path().join("newer.mcap");
    write_mcap(
        &newer,
        SCHEMA_NAME,
        &serde_json::json!({"schema_version": SCHEMA_VERSION + 1, "index": 0}),
    );
    match read_dataset(&newer) {
        Err(e @ DatasetError::NewerSchema { .. }) => {
            assert!(e.to_string().contains("newer.mcap"), "{e}")
        }
        other => panic!("expected NewerSchema, got {other:?}"),
    }
    let missing = dir.path().join("missing.mcap");
    match read_dataset(&missing) {
        Err(e @ DatasetError::Io { .. }) => assert!(e.to_string().contains("missing.mcap")),
        other => panic!("expected Io, got {other:?}"),
    }
    let text = dir.path().join("text.mcap");
    std::fs::write(&text, "this is not an MCAP file at all").unwrap();
    match read_dataset(&text) {
        Err(e @ DatasetError::NotMcap { .. }) => assert!(e.to_string().contains("text.mcap")),
        other => panic!("expected NotMcap, got {other:?}"),
    }
    // an MCAP without data-set content
    let empty = dir.path().join("empty.mcap");
    {
        let file = std::fs::File::create(&empty).unwrap();
        let mut writer = mcap::Writer::new(std::io::BufWriter::new(file)).unwrap();
        writer.finish().unwrap();
    }
    assert!(matches!(
        read_dataset(&empty),
        Err(DatasetError::NotADataset { .. })
    ));
}

#[test]
fn file_hash_is_sha256_hex() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("abc.txt");
    std::fs::write(&path, "abc").unwrap();
    assert_eq!(
        file_hash(&path).unwrap(),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    assert!(matches!(
        file_hash(&dir.path().join("nope")),
        Err(DatasetError::Io { .. })
    ));
}

#[test]
fn real_expert_small_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 3, 1);
    let summary = generate(&config, false).unwrap();
    eprintln!("{summary:?}");
    let dataset = read_dataset(&config.output_path()).unwrap();
    assert_eq!(dataset.records.len(), 3);
    for record in &dataset.records {
        for demo in &record.demonstrations {
            assert!(!demo.collision && !demo.dynamic_violation);
        }
    }
}

/// Environment variable telling [`child_generates_slowly`] where to write (only set by
/// [`sigkill_mid_run_then_resume`]).
const CHILD_DIR_VAR: &str = "CGD_DATASET_TEST_CHILD_DIR";

fn slow_plan(scenario: &Scenario) -> Result<ExpertOutcome, ExpertError> {
    std::thread::sleep(std::time::Duration::from_millis(15));
    fake_plan(scenario)
}

/// The child half of [`sigkill_mid_run_then_resume`]: it only generates when that test
/// starts it (with [`CHILD_DIR_VAR`] set); in an ordinary run it returns at once.
#[test]
fn child_generates_slowly() {
    if let Ok(dir) = std::env::var(CHILD_DIR_VAR) {
        let config = config_in(Path::new(&dir), 60, 13);
        generate_with_planner(&config, false, &slow_plan).unwrap();
    }
}

/// SIGKILLs the generating child at random points (a fresh seed each run, printed on
/// failure), up to three times, each kill resumed by the next child, then finishes in this
/// process: the result equals an uninterrupted run byte for byte. The lock a killed child held
/// is released by the OS, and its stale lock file does not stop the next run.
#[test]
fn sigkill_mid_run_then_resume() {
    let reference_dir = tempfile::tempdir().unwrap();
    let reference = config_in(reference_dir.path(), 60, 13);
    generate_with_planner(&reference, false, &fake_plan).unwrap();
    let reference_bytes = std::fs::read(reference.output_path()).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 60, 13);
    let seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or(1);
    let mut state = seed;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        state >> 33
    };
    let mut kills = 0;
    for _ in 0..3 {
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "tests::child_generates_slowly",
                "--test-threads=1",
            ])
            .env(CHILD_DIR_VAR, dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // a random point: the partial's size passing a random threshold, or a random delay
        let threshold = next() % 60_000;
        let delay = std::time::Duration::from_millis(next() % 300);
        let started = std::time::Instant::now();
        while started.elapsed() < delay
            || std::fs::metadata(config.partial_path())
                .map(|m| m.len() < threshold)
                .unwrap_or(true)
        {
            if config.output_path().exists() || started.elapsed().as_secs() > 30 {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        if config.output_path().exists() {
            break;
        }
        kills += 1;
    }
    let summary = generate_with_planner(&config, false, &fake_plan).unwrap();
    assert!(
        summary.already_complete || summary.resumed < 60,
        "seed {seed}: {summary:?}"
    );
    assert!(
        std::fs::read(config.output_path()).unwrap() == reference_bytes,
        "seed {seed}, {kills} kills: the resumed data set differs from an uninterrupted one"
    );
    assert!(!cgd_io::lock_path_for_file(&config.output_path()).exists());
}

/// A second writer on the same output is refused at once, naming the holder's pid.
#[test]
fn a_second_writer_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 3, 1);
    let held = cgd_io::OutputLock::for_file(&config.output_path()).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
    assert!(!config.partial_path().exists());
    drop(held);
    generate_with_planner(&config, false, &fake_plan).unwrap();
}

/// A truncated output (its writer was killed after the rename, or it was cut) is named as
/// truncated, not as made with another config.
#[test]
fn a_truncated_output_is_named_as_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let config = config_in(dir.path(), 6, 2);
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let bytes = std::fs::read(config.output_path()).unwrap();
    std::fs::write(config.output_path(), &bytes[..bytes.len() / 2]).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");
    assert!(!e.contains("different config"), "{e}");
}

#[test]
fn a_flight_data_set_labels_the_lines_of_its_queries_file_spread_and_tied_to_its_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let queries = dir.path().join("queries.jsonl");
    let scenarios: Vec<Scenario> = (0..9)
        .map(|i| {
            cgd_scenario::DistributionConfig::default()
                .sample(Distribution::Id, 100 + i)
                .unwrap()
        })
        .collect();
    let mut text = String::new();
    for s in &scenarios {
        text.push_str(
            &serde_json::to_string(&cgd_scenario::file::ScenarioJson::from_scenario(s)).unwrap(),
        );
        text.push('\n');
    }
    std::fs::write(&queries, &text).unwrap();
    let config = DatasetConfig {
        distribution: Distribution::Flight,
        queries: Some(queries.clone()),
        ..config_in(dir.path(), 3, 0)
    };
    generate_with_planner(&config, false, &fake_plan).unwrap();
    let data = read_dataset(&config.output_path()).unwrap();
    assert_eq!(data.records.len(), 3);
    // lines 0, 3 and 6 of 9
    for (record, line) in data.records.iter().zip([0usize, 3, 6]) {
        assert_eq!(record.seed, line as u64);
        assert_eq!(record.distribution, Distribution::Flight);
        assert_eq!(
            record.observation,
            cgd_scenario::observation(&scenarios[line]).to_vec()
        );
    }
    // done: recognised as complete; the same config over other bytes is not that data set
    assert!(
        generate_with_planner(&config, false, &fake_plan)
            .unwrap()
            .already_complete
    );
    std::fs::write(&queries, text.replace("\n", "\n\n")).unwrap();
    let e = generate_with_planner(&config, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different config"), "{e}");
    // more scenarios than lines, a bad line, and the wrong pairings are refused by field
    let too_many = DatasetConfig {
        scenarios: 10,
        output: Some(dir.path().join("b.mcap")),
        ..config.clone()
    };
    let e = generate_with_planner(&too_many, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("scenarios") && e.contains("holds 9"), "{e}");
    std::fs::write(&queries, "{\"start\": 3}\n").unwrap();
    let e = generate_with_planner(&too_many, false, &fake_plan)
        .unwrap_err()
        .to_string();
    assert!(e.contains("queries.jsonl:1"), "{e}");
    let e = DatasetConfig::parse("distribution = \"flight\"\n", "d.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("d.toml") && e.contains("queries"), "{e}");
    let e = DatasetConfig::parse("queries = \"q.jsonl\"\n", "d.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("queries") && e.contains("`id`"), "{e}");
}
