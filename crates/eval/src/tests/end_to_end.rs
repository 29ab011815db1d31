//! End-to-end tests of the evaluation: students trained here in about a second on synthetic demonstrations, then `run_eval` and `compare` on 5 scenarios, and rows asking what their checkpoint cannot do.

use super::*;

/// Synthetic demonstrations on real observations: a left and a right detour to the goal.
fn examples(count: u64) -> Vec<Example> {
    let sampler = DistributionConfig::default();
    (0..count)
        .map(|i| {
            let scenario = sampler.sample(Distribution::Id, 1000 + i).unwrap();
            let goal = scenario.goal;
            let lateral = Vector3::z().cross(&goal).normalize();
            let demo = |side: f64| {
                let action = Action {
                    free_position: bump_points(goal, lateral, side),
                    free_yaw: [0.0; 6],
                    t_final_s: 1.0 + 0.6 * goal.norm(),
                };
                action
                    .to_flat()
                    .iter()
                    .map(|&v| v as f32)
                    .collect::<Vec<f32>>()
            };
            Example {
                observation: observation(&scenario).iter().map(|&v| v as f32).collect(),
                demonstrations: vec![demo(0.8), demo(-0.8)],
                costs: vec![20.0, 20.0],
            }
        })
        .collect()
}

fn train_tiny(kind: StudentKind, dir: &Path) {
    let config = TrainConfig {
        unet: UnetConfig::new()
            .with_down_dims(vec![8, 16])
            .with_step_embedding_dim(8)
            .with_observation_embedding_dim(8),
        mlp: MlpConfig::new().with_hidden_sizes(vec![16]).with_heads(3),
        epochs: 1,
        batch_size: 8,
        optimizer: OptimizerConfig {
            learning_rate: 1e-3,
            warmup_steps: 1,
            ..Default::default()
        },
        validation_fraction: 0.2,
        seed: 3,
        progress_bar: false,
        ..Default::default()
    };
    let device = cgd_models::default_device();
    if let Err(e) = cgd_train::train(
        kind,
        &config,
        &examples(10),
        "tiny",
        dir,
        false,
        &device,
        &mut |_| {},
    ) {
        panic!("training a tiny {kind:?}: {e}");
    }
}

#[test]
fn tiny_eval_and_compare_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let ddpm = dir.path().join("tiny-ddpm");
    let mlp = dir.path().join("tiny-mlp");
    train_tiny(StudentKind::Ddpm, &ddpm);
    train_tiny(StudentKind::Mlp, &mlp);
    let config = parse_shipped("tiny_test.toml", dir.path());
    assert_eq!(config.scenarios, 5);

    let out = dir.path().join("table");
    let report = run_eval(&config, &out, false).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(report.rows.len(), 4);
    let labels: Vec<&str> = report.rows.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "Expert",
            "MLP + QP",
            "DDPM + QP",
            "DDPM [goal,tf,collision,qp] t≤2"
        ]
    );
    assert_eq!(report.rows[0].kind, "expert");
    assert_eq!(report.rows[1].kind, "mlp");
    assert_eq!(report.rows[1].stats.rollouts_max, 3, "the MLP has 3 heads");
    assert_eq!(report.rows[2].stats.rollouts_max, 4);
    for row in &report.rows {
        assert_eq!(row.queries.len(), 5);
        let seeds: Vec<u64> = row.queries.iter().map(|q| q.seed).collect();
        assert_eq!(seeds, [100, 101, 102, 103, 104]);
        assert_eq!(row.stats, summarize(&row.queries));
        assert!(row.stats.computation_median_ms.is_some_and(|t| t > 0.0));
        // the plans file holds one plan (docs/formats.md#plan) per query with a trajectory
        let text = std::fs::read_to_string(out.join(&row.plans_file)).unwrap();
        let plans: Vec<serde_json::Value> = serde_json::from_str(&text).unwrap();
        assert_eq!(plans.len(), row.stats.planned);
        for plan in &plans {
            let (_, _, _) = cgd_metrics::parse_plan(&plan.to_string(), "plan").unwrap();
            assert!(plan["metrics"]["computation_ms"].as_f64().is_some());
        }
    }
    // the QP rows never violate a limit
    for row in &report.rows[1..] {
        assert_eq!(
            row.stats.violation_percent.unwrap_or(0.0),
            0.0,
            "{}",
            row.label
        );
    }
    // Markdown: title, header, one line per row; CSV: header + 4 rows
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(md, report.markdown());
    assert!(md.contains("## Tiny end-to-end check"));
    for column in [
        "Cost mean",
        "Cost median",
        "Colls. [%]",
        "Dyn. viol. [%]",
        "Certified [%]",
        "Deepest pen. [mm]",
        "Failures",
        "Comp. median [ms]",
    ] {
        assert!(md.contains(column), "{column}");
    }
    assert_eq!(md.lines().filter(|l| l.starts_with("| ")).count(), 5);
    assert!(md.contains("| DDPM + QP | 4 | ✗ | ✗ | ✗ | ✓ | ✗ |"), "{md}");
    assert!(md.contains("✓ (t≤2)"));
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5);
    assert!(lines[0].starts_with("row,label,kind,checkpoint,modules,start_step,rollouts"));
    assert!(lines[2].starts_with("1,MLP + QP,mlp,"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["rows"].as_array().map(Vec::len), Some(4));
    assert_eq!(summary["distribution"], "id");

    // Parallel (timing = false) gives the same plans: the noise is seeded per scenario. (Not
    // bit for bit: a reused QP solver keeps the scaling of its first problem, so plans agree to
    // the solver's accuracy, about 1e-5 m.)
    let mut parallel = config.clone();
    parallel.timing = false;
    parallel.rows.remove(0);
    let again =
        run_eval(&parallel, &dir.path().join("parallel"), false).unwrap_or_else(|e| panic!("{e}"));
    for (a, b) in report.rows[1..].iter().zip(&again.rows) {
        for (qa, qb) in a.queries.iter().zip(&b.queries) {
            assert_eq!(qa.seed, qb.seed);
            assert_eq!(qa.status, qb.status, "{} seed {}", a.label, qa.seed);
            let (ca, cb) = (qa.cost.unwrap_or(0.0), qb.cost.unwrap_or(0.0));
            assert!(
                (ca - cb).abs() <= 1e-4 * (1.0 + ca.abs()),
                "{}: {ca} vs {cb}",
                a.label
            );
        }
    }

    // compare: the two checkpoints side by side
    let compared = compare(
        &CompareConfig {
            checkpoints: vec![ddpm.clone(), mlp.clone()],
            distribution: Distribution::Id,
            modules: "qp".parse().unwrap(),
            scenarios: 3,
            rollouts: 4,
            demonstrations: true,
        },
        &dir.path().join("compare"),
        false,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(compared.rows.len(), 2);
    assert_eq!(compared.rows[0].kind, "ddpm");
    assert!(compared.rows.iter().all(|r| r.queries.len() == 3));
    assert!(compared
        .rows
        .iter()
        .all(|r| r.stats.modes_mean.is_some_and(|m| m <= 4.0)));
    // the same scenario seeds as the table: DDPM + QP on seeds 0..3 is deterministic
    let cmp_dir = dir.path().join("compare");
    for file in ["compare.md", "compare.csv", "compare.json"] {
        assert!(cmp_dir.join(file).is_file(), "{file}");
    }
    assert_eq!(compared.plot_error, None);
    assert!(cmp_dir.join("costs.png").is_file());
    let md = compared.markdown();
    assert!(md.contains("Modes") && md.contains("Feasible rollouts"));
    assert!(md.contains("Demo distance [m]"));
    for row in &compared.rows {
        let d = row
            .demonstrations
            .expect("the expert solves these scenarios");
        assert_eq!(d.queries, 3);
        assert!(d.nearest_distance_mean_m.is_finite() && d.nearest_distance_mean_m >= 0.0);
        assert!(d.modes_covered_mean <= d.expert_modes_mean && d.expert_modes_mean <= 4.0);
    }
    assert_eq!(
        std::fs::read_to_string(cmp_dir.join("compare.csv"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    // a missing checkpoint is refused up front
    let missing = compare(
        &CompareConfig {
            checkpoints: vec![dir.path().join("nope")],
            distribution: Distribution::Id,
            modules: cgd_sampler::ModuleSet::ALL,
            scenarios: 1,
            rollouts: 1,
            demonstrations: false,
        },
        &dir.path().join("compare2"),
        false,
    );
    assert!(
        matches!(missing, Err(EvalError::Config { ref field, .. }) if field == "checkpoints[0]")
    );
}

#[test]
fn rows_asking_what_their_checkpoint_cannot_do_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let ddpm = fake_checkpoint(dir.path(), "ddpm");
    let mlp = fake_checkpoint(dir.path(), "mlp");
    let config = |checkpoint: &Path, extra: &str| {
        format!(
            "distribution = \"id\"\noutput = \"out\"\n[[rows]]\nkind = \"student\"\ncheckpoint = \"{}\"\nmodules = \"all\"\n{extra}\n",
            checkpoint.display()
        )
    };
    assert!(EvalConfig::parse(&config(&ddpm, "start_step = 5"), Path::new("x.toml")).is_ok());
    for (checkpoint, extra, field) in [
        (&ddpm, "start_step = 99", "rows[0].start_step"),
        (&mlp, "start_step = 2", "rows[0].start_step"),
        (
            &mlp,
            "[rows.sampler]\ninference_steps = 10",
            "rows[0].sampler.inference_steps",
        ),
    ] {
        let e = EvalConfig::parse(&config(checkpoint, extra), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.toml") && e.contains(field), "{extra}: {e}");
    }
    // more denoising steps make a later start step valid
    assert!(EvalConfig::parse(
        &config(
            &ddpm,
            "start_step = 8\n[rows.sampler]\ninference_steps = 10"
        ),
        Path::new("x.toml")
    )
    .is_ok());
}
