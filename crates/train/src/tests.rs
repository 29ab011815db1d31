//! Training, checkpoint and resume tests (tiny models, seconds).

use std::path::Path;

use cgd_models::checkpoint::{
    load_weights, read_checkpoint_meta, read_checkpoint_record, write_weights, CHECKPOINT_FILE,
};
use cgd_models::layout::{
    observation_goal_m, ACTION_DIM, ACT_FINAL_POSITION, ACT_T_FINAL, ACT_YAW, OBSERVATION_DIM,
    OBS_GOAL,
};
use cgd_models::{load_student, load_student_with_meta};
use cgd_models::{
    locked_init, seeded_init, DdpmPolicy, DdpmSchedulerConfig, EpochReport, MlpConfig, MlpPolicy,
    ModelError, Normalizer, Student, StudentKind, UnetConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::prepare;
use crate::*;

/// Scenarios whose demonstrations are a simple function of the goal: a straight line, and a
/// second mode bent to one side.
fn examples(count: usize, seed: u64) -> Vec<Example> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let mut observation: Vec<f32> = (0..OBSERVATION_DIM)
                .map(|_| rng.random_range(-0.5..0.5))
                .collect();
            let goal = [
                rng.random_range(2.0..4.0f32),
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-0.3..0.3f32),
            ];
            observation[OBS_GOAL..OBS_GOAL + 3].copy_from_slice(&goal);
            observation[40..43].copy_from_slice(&[1.0, 1.0, 1.0]);
            let demo = |side: f32| {
                let mut a = vec![0.0f32; ACTION_DIM];
                for i in 0..5 {
                    let s = (i + 1) as f32 / 5.0;
                    a[3 * i] = goal[0] * s;
                    a[3 * i + 1] = goal[1] * s + side * (1.0 - (2.0 * s - 1.0).powi(2));
                    a[3 * i + 2] = goal[2] * s;
                }
                a[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3].copy_from_slice(&goal);
                for j in 0..6 {
                    a[ACT_YAW + j] = 0.1 * j as f32 * side;
                }
                a[ACT_T_FINAL] = 1.0 + goal[0] * 0.5;
                a
            };
            Example {
                observation,
                demonstrations: vec![demo(0.0), demo(0.8), demo(0.8)],
                costs: vec![10.0, 11.0, 30.0],
            }
        })
        .collect()
}

fn tiny_config(epochs: usize) -> TrainConfig {
    TrainConfig {
        unet: UnetConfig::new()
            .with_down_dims(vec![8, 16])
            .with_step_embedding_dim(8)
            .with_observation_embedding_dim(8),
        mlp: MlpConfig::new().with_hidden_sizes(vec![32]).with_heads(3),
        epochs,
        batch_size: 16,
        optimizer: OptimizerConfig {
            learning_rate: 3e-3,
            warmup_steps: 4,
            ..Default::default()
        },
        validation_fraction: 0.2,
        seed: 9,
        progress_bar: false,
        ..Default::default()
    }
}

fn run(
    kind: StudentKind,
    config: &TrainConfig,
    data: &[Example],
    dir: &Path,
    resume: bool,
) -> TrainSummary {
    train(
        kind,
        config,
        data,
        "hash-1",
        dir,
        resume,
        &cgd_models::default_device(),
        &mut |_| {},
    )
    .unwrap()
}

#[test]
fn ddpm_training_loss_drops() {
    let dir = tempfile::tempdir().unwrap();
    let data = examples(40, 1);
    let s = run(
        StudentKind::Ddpm,
        &tiny_config(30),
        &data,
        dir.path(),
        false,
    );
    let first = s.reports[0].train_loss;
    let last = s.reports.last().unwrap().train_loss;
    assert!(last < 0.8 * first, "ddpm loss {first} -> {last}");
    assert!(s.reports.iter().all(|r| r.valid_loss.is_some()));
    let csv = std::fs::read_to_string(dir.path().join("losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 31);
    // Only the last epoch's weight files remain.
    let bpk = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "bpk")
        })
        .count();
    assert_eq!(bpk, 3);
}

#[test]
fn mlp_training_loss_drops() {
    let dir = tempfile::tempdir().unwrap();
    let data = examples(40, 2);
    let s = run(StudentKind::Mlp, &tiny_config(15), &data, dir.path(), false);
    let first = s.reports[0].train_loss;
    let last = s.reports.last().unwrap().train_loss;
    assert!(last < 0.7 * first, "mlp loss {first} -> {last}");
    let student = load_student(dir.path(), &cgd_models::default_device()).unwrap();
    assert_eq!(student.kind(), StudentKind::Mlp);
    let Student::Mlp(p) = student else {
        panic!("wrong kind")
    };
    let obs = p
        .normalizer()
        .normalize_observation(&data[0].observation)
        .unwrap();
    assert_eq!(p.predict(&obs).unwrap().len(), 3 * ACTION_DIM);
    // the library's own run leaves a complete folder: the envelope covers what it trained on
    let source = cgd_models::CheckpointSource::Directory(dir.path().to_path_buf());
    let envelope = cgd_models::read_envelope(&source).unwrap().unwrap();
    let trained_on: Vec<f64> = data[0].observation.iter().map(|&v| f64::from(v)).collect();
    assert!(
        envelope.check(&trained_on).is_empty(),
        "{:?}",
        envelope.check(&trained_on)
    );
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let device = cgd_models::default_device();
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config(1);
    let model = seeded_init(&device, 5, |d| cfg.unet.init(d));
    let path = dir.path().join("u.bpk");
    write_weights(model.clone(), &path).unwrap();
    let loaded = load_weights(locked_init(&device, |d| cfg.unet.init(d)), &path).unwrap();
    let p1 = DdpmPolicy::new(
        model,
        cfg.unet.clone(),
        &cfg.scheduler,
        cfg.normalizer.clone(),
        &device,
    )
    .unwrap();
    let p2 = DdpmPolicy::new(
        loaded,
        cfg.unet.clone(),
        &cfg.scheduler,
        cfg.normalizer.clone(),
        &device,
    )
    .unwrap();
    let obs = vec![0.1; OBSERVATION_DIM];
    let a = p1
        .sample(&obs, 8, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    let b = p2
        .sample(&obs, 8, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(a, b);

    let mlp = seeded_init(&device, 6, |d| cfg.mlp.init(d));
    let path = dir.path().join("m.bpk");
    write_weights(mlp.clone(), &path).unwrap();
    let loaded = load_weights(locked_init(&device, |d| cfg.mlp.init(d)), &path).unwrap();
    let q1 = MlpPolicy::new(mlp, cfg.mlp.clone(), cfg.normalizer.clone()).unwrap();
    let q2 = MlpPolicy::new(loaded, cfg.mlp.clone(), cfg.normalizer.clone()).unwrap();
    assert_eq!(q1.predict(&obs).unwrap(), q2.predict(&obs).unwrap());
}

fn assert_same_run(a: &TrainSummary, b: &TrainSummary, dir_a: &Path, dir_b: &Path) {
    assert_eq!(a.reports.len(), b.reports.len());
    for (x, y) in a.reports.iter().zip(&b.reports) {
        assert_eq!(x.epoch, y.epoch);
        assert!(
            (x.train_loss - y.train_loss).abs() <= 1e-6 * x.train_loss.abs().max(1e-3),
            "{x:?} vs {y:?}"
        );
        let (vx, vy) = (x.valid_loss.unwrap(), y.valid_loss.unwrap());
        assert!(
            (vx - vy).abs() <= 1e-6 * vx.abs().max(1e-3),
            "{x:?} vs {y:?}"
        );
        assert_eq!(x.lr, y.lr);
    }
    let device = cgd_models::default_device();
    let (sa, ma) = load_student_with_meta(dir_a, &device).unwrap();
    let (sb, mb) = load_student_with_meta(dir_b, &device).unwrap();
    assert_eq!(ma.epoch, mb.epoch);
    let (_, ra): (_, TrainingRecord) = read_checkpoint_record(dir_a).unwrap();
    let (_, rb): (_, TrainingRecord) = read_checkpoint_record(dir_b).unwrap();
    assert_eq!(ra.global_step, rb.global_step);
    assert_eq!(ra.ema_updates, rb.ema_updates);
    let obs = vec![0.2; OBSERVATION_DIM];
    let out = |s: &Student| match s {
        Student::Ddpm(p) => p
            .sample(&obs, 4, &mut ChaCha8Rng::seed_from_u64(3))
            .unwrap(),
        Student::Mlp(p) => p.predict(&obs).unwrap(),
    };
    for (x, y) in out(&sa).iter().zip(&out(&sb)) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

fn interrupted_then_resumed(kind: StudentKind) {
    let data = examples(30, 3);
    let config = tiny_config(4);
    let dir_a = tempfile::tempdir().unwrap();
    let full = run(kind, &config, &data, dir_a.path(), false);

    let dir_b = tempfile::tempdir().unwrap();
    let killed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut kill_after_two = |r: &EpochReport| {
            if r.epoch == 1 {
                panic!("simulated kill after epoch 2");
            }
        };
        let _ = train(
            kind,
            &config,
            &data,
            "hash-1",
            dir_b.path(),
            false,
            &cgd_models::default_device(),
            &mut kill_after_two,
        );
    }));
    assert!(killed.is_err());
    let meta = read_checkpoint_meta(dir_b.path()).unwrap();
    assert_eq!(meta.epoch, 2);
    let resumed = run(kind, &config, &data, dir_b.path(), true);
    assert_eq!(resumed.resumed_from_epoch, Some(2));
    assert_same_run(&full, &resumed, dir_a.path(), dir_b.path());

    // A resume against other data is refused.
    let err = train(
        kind,
        &config,
        &data,
        "hash-2",
        dir_b.path(),
        true,
        &cgd_models::default_device(),
        &mut |_| {},
    );
    assert!(matches!(err, Err(TrainError::Checkpoint { .. })), "{err:?}");
}

#[test]
fn ddpm_resume_matches_uninterrupted_run() {
    interrupted_then_resumed(StudentKind::Ddpm);
}

#[test]
fn mlp_resume_matches_uninterrupted_run() {
    interrupted_then_resumed(StudentKind::Mlp);
}

#[test]
fn loading_into_another_architecture_is_a_clear_error() {
    let data = examples(10, 4);
    let dir = tempfile::tempdir().unwrap();
    run(StudentKind::Ddpm, &tiny_config(1), &data, dir.path(), false);
    let json_path = dir.path().join(CHECKPOINT_FILE);
    let text = std::fs::read_to_string(&json_path).unwrap();
    let mut value: serde_json::Value = serde_json::from_str(&text).unwrap();
    value["unet"]["down_dims"] = serde_json::json!([8, 24]);
    std::fs::write(&json_path, serde_json::to_string(&value).unwrap()).unwrap();
    let err = load_student(dir.path(), &cgd_models::default_device()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, ModelError::WeightsMismatch { .. }), "{msg}");
    assert!(
        msg.contains("inference-e0001.bpk") && msg.contains("shape"),
        "{msg}"
    );

    std::fs::write(&json_path, "{ not json").unwrap();
    let err = load_student(&json_path, &cgd_models::default_device()).unwrap_err();
    assert!(matches!(err, ModelError::Json { .. }), "{err}");
    let err = load_student(&dir.path().join("missing"), &cgd_models::default_device()).unwrap_err();
    assert!(matches!(err, ModelError::NoCheckpoint { .. }), "{err}");
}

#[test]
fn split_is_deterministic_and_disjoint() {
    let (t1, v1) = split_indices(50, 0.2, 7);
    let (t2, v2) = split_indices(50, 0.2, 7);
    assert_eq!((t1.clone(), v1.clone()), (t2, v2));
    assert_eq!(v1.len(), 10);
    assert!(t1.iter().all(|i| !v1.contains(i)));
    let c = OptimizerConfig::default();
    assert!(c.learning_rate_at(0, 1000) < c.learning_rate_at(499, 1000));
    assert!((c.learning_rate_at(500, 1000) - 1e-4).abs() < 1e-12);
    assert!(c.learning_rate_at(999, 1000) < 1e-6);
}

#[test]
fn a_ddpm_clip_range_that_leaves_demonstrations_outside_is_refused_by_field() {
    let dir = tempfile::tempdir().unwrap();
    // Half of the scenarios' expert yaw turns past π (a continuous yaw, as the expert's).
    let mut data = examples(20, 4);
    for e in data.iter_mut().step_by(2) {
        for d in &mut e.demonstrations {
            d[ACT_T_FINAL - 1] = 3.9;
        }
    }
    let narrow = TrainConfig {
        normalizer: Normalizer {
            yaw_half_range_rad: std::f32::consts::PI,
            ..Normalizer::default()
        },
        ..tiny_config(1)
    };
    let error = train(
        StudentKind::Ddpm,
        &narrow,
        &data,
        "hash-1",
        dir.path(),
        false,
        &cgd_models::default_device(),
        &mut |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(error.contains("normalizer.yaw_half_range_rad"), "{error}");
    assert!(error.contains("scheduler.clip_sample_range"), "{error}");
    // 30 of the 360 yaw values, at most 3.9 rad: the message says what would cover them.
    assert!(error.contains("30 of 360"), "{error}");
    assert!(error.contains("3.900 rad"), "{error}");
    assert!(!dir.path().join(CHECKPOINT_FILE).exists());

    // The default range (±1.5π) covers it; an MLP (no clipping) and a DDPM without clipping
    // train on the narrow range.
    run(
        StudentKind::Ddpm,
        &tiny_config(1),
        &data,
        &dir.path().join("wide"),
        false,
    );
    run(
        StudentKind::Mlp,
        &narrow,
        &data,
        &dir.path().join("mlp"),
        false,
    );
    let unclipped = TrainConfig {
        scheduler: DdpmSchedulerConfig {
            clip_sample_range: None,
            ..narrow.scheduler.clone()
        },
        ..narrow.clone()
    };
    run(
        StudentKind::Ddpm,
        &unclipped,
        &data,
        &dir.path().join("unclipped"),
        false,
    );
}

#[test]
fn the_cost_ratio_keeps_the_demonstrations_near_each_scenarios_best() {
    // Costs 10, 11, 30 per scenario: a ratio of 1.5 keeps the first two, 1 only the best,
    // none (the default) all three, and 3 all three again.
    let data = examples(10, 8);
    for (ratio, per_scenario) in [(None, 3), (Some(1.5), 2), (Some(1.0), 1), (Some(3.0), 3)] {
        let prepared = prepare(&data, &Normalizer::default(), ratio).unwrap();
        assert!(prepared
            .demonstrations
            .iter()
            .all(|d| d.len() == per_scenario));
        // Best first, as given: the kept ones are a prefix here.
        let goal = observation_goal_m(&data[0].observation);
        assert_eq!(
            prepared.demonstrations[0][0],
            Normalizer::default()
                .normalize_action(&data[0].demonstrations[0], goal)
                .unwrap()
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let config = TrainConfig {
        max_demonstration_cost_ratio: Some(1.5),
        ..tiny_config(1)
    };
    let summary = run(StudentKind::Mlp, &config, &data, dir.path(), false);
    assert_eq!(
        (summary.demonstrations_used, summary.demonstrations_given),
        (20, 30)
    );

    // A ratio below 1, or a cost list that does not match the demonstrations, is refused.
    for bad in [0.5, f64::NAN] {
        let config = TrainConfig {
            max_demonstration_cost_ratio: Some(bad),
            ..tiny_config(1)
        };
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains("max_demonstration_cost_ratio"), "{e}");
    }
    let mut short = data.clone();
    short[3].costs.pop();
    let e = prepare(&short, &Normalizer::default(), None)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("example 3: 2 costs for 3 demonstrations"), "{e}");
    let mut negative = data.clone();
    negative[2].costs[0] = -1.0;
    let e = prepare(&negative, &Normalizer::default(), Some(2.0))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("example 2") && e.contains("positive costs"),
        "{e}"
    );
}
