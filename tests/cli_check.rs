//! End-to-end tests of `cgd sample`'s defaults and `cgd check`: the best start step, plans
//! checked without metrics or as two files, a check that cannot be fooled (issue #30), runs
//! outside the repository, and bad checkpoints refused on one line.

use std::path::Path;

mod common;

use common::{assert_refused, cgd, cgd_in, expert_plan, path, stderr, write_scenario};

#[test]
fn sample_defaults_to_the_best_start_step_and_writes_beside_its_plan() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sub/plan-a.json");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/ddpm",
        "--out",
        path(&out),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(printed["start_step"], 1, "{printed}");
    // two worker threads plan the same trajectory as one (to 1e-4: which worker solves which
    // rollout varies, and each worker's solver equilibrates from its own first problem)
    let two = dir.path().join("two.json");
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/ddpm",
        "--threads",
        "2",
        "--out",
        path(&two),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let threaded: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let cost = |v: &serde_json::Value| v["metrics"]["cost"].as_f64().unwrap();
    assert!(
        (cost(&threaded) - cost(&printed)).abs() <= 1e-4 * cost(&printed).abs(),
        "{threaded} vs {printed}"
    );
    for derived in ["sub/plan-a.png", "sub/plan-a.mcap"] {
        assert!(
            dir.path().join(derived).exists(),
            "{derived} beside the plan"
        );
    }
    // the paper's configuration is one flag away; an MLP has no steps to choose
    let paper = dir.path().join("paper.json");
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/ddpm",
        "--all-steps",
        "--out",
        path(&paper),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(printed["start_step"].is_null(), "{printed}");
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/mlp",
        "--all-steps",
        "--out",
        path(&paper),
    ]);
    assert_refused(&o, &["--all-steps", "MLP"]);
}

#[test]
fn check_takes_plans_without_metrics_or_as_two_files_and_never_trusts_the_claims() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    let plan = dir.path().join("p.json");
    write_scenario(4, &scenario);
    expert_plan(&scenario, &plan);
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    // without metrics: recomputed
    let bare = dir.path().join("bare.json");
    let mut without = value.clone();
    without.as_object_mut().unwrap().remove("metrics");
    std::fs::write(&bare, without.to_string()).unwrap();
    let o = cgd(&["check", path(&bare), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(metrics["collision"], false);
    // as a scenario file and a trajectory file
    let trajectory = dir.path().join("t.json");
    std::fs::write(&trajectory, value["trajectory"].to_string()).unwrap();
    let o = cgd(&[
        "check",
        "--scenario",
        path(&scenario),
        "--trajectory",
        path(&trajectory),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // a claim the recomputation contradicts fails the check
    value["metrics"]["collision"] = serde_json::json!(true);
    let lie = dir.path().join("lie.json");
    std::fs::write(&lie, value.to_string()).unwrap();
    let o = cgd(&["check", path(&lie)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("claim collision = true"),
        "{}",
        stderr(&o)
    );
    // a plan and the two files together are refused
    let o = cgd(&[
        "check",
        path(&plan),
        "--scenario",
        path(&scenario),
        "--trajectory",
        path(&trajectory),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

/// `check` cannot be fooled (issue #30): a trajectory that does not start at its scenario's
/// start, a file holding a clean plan and then a colliding one, a plan that stops short of its
/// goal, and a `[cost]` table that would loosen the violation verdict.
#[test]
fn check_refuses_a_moved_start_a_second_value_a_missed_goal_and_verdict_settings() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    let plan = dir.path().join("p.json");
    write_scenario(6, &scenario);
    expert_plan(&scenario, &plan);
    let o = cgd(&["check", path(&plan)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = std::fs::read_to_string(&plan).unwrap();
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    let write = |name: &str, body: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    // the whole trajectory moved 2 m and 20 m sideways (its certificate dropped: that it no
    // longer holds is checked elsewhere), or only its velocity at t = 0 off by 4 m/s
    for (name, shift_m) in [("moved2.json", 2.0), ("moved20.json", 20.0)] {
        let mut moved = value.clone();
        moved.as_object_mut().unwrap().remove("certificate");
        for p in moved["trajectory"]["position"]["control_points"]
            .as_array_mut()
            .unwrap()
        {
            p[1] = serde_json::json!(p[1].as_f64().unwrap() + shift_m);
        }
        let o = cgd(&["check", path(&write(name, moved.to_string()))]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("does not start in its scenario's start state: position"),
            "{}",
            stderr(&o)
        );
    }
    let mut fast = value.clone();
    let t_final = fast["trajectory"]["t_final"].as_f64().unwrap();
    // q1 = q0 + v(0) · (knot spacing at the start) / 3: 4 m/s more along x
    let h = fast["trajectory"]["position"]["knots"][4].as_f64().unwrap();
    assert!(h > 0.0 && h < t_final);
    let q1 = &mut fast["trajectory"]["position"]["control_points"][1];
    q1[0] = serde_json::json!(q1[0].as_f64().unwrap() + 4.0 * h / 3.0);
    let o = cgd(&["check", path(&write("fast.json", fast.to_string()))]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("start state: velocity"),
        "{}",
        stderr(&o)
    );

    // a clean plan followed by a colliding one: refused as input, never read as the first
    let mut colliding = value.clone();
    let middle = colliding["trajectory"]["position"]["control_points"][5].clone();
    for p in colliding["scenario"]["obstacle"]["path"]["control_points"]
        .as_array_mut()
        .unwrap()
    {
        *p = middle.clone();
    }
    let two = write("two.json", format!("{text}\n{colliding}\n"));
    let o = cgd(&["check", path(&two)]);
    assert_refused(&o, &["two.json", "trailing characters"]);
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&write("two-s.json", format!("{0}{0}", value["scenario"]))),
        "--out",
        path(&dir.path().join("x.json")),
    ]);
    assert_refused(&o, &["two-s.json", "trailing characters"]);

    // the goal 2.6 m beyond the plan's end: not feasible
    let mut short = value.clone();
    let gx = short["scenario"]["goal"][0].as_f64().unwrap();
    short["scenario"]["goal"][0] = serde_json::json!(gx + 2.6);
    let o = cgd(&[
        "check",
        path(&write("short.json", short.to_string())),
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("m from its goal"), "{}", stderr(&o));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        (metrics["goal_miss_m"].as_f64().unwrap() - 2.6).abs() < 0.11,
        "{metrics}"
    );

    // a config may change what a planner optimises, never a verdict: the tolerances are not
    // settings, and a weight must be a sane number
    let loose = write("loose.toml", "[cost]\ndense_tolerance = 1e9\n".into());
    let nan = write("nan.toml", "[cost]\ntime_weight = nan\n".into());
    for (config, field) in [(&loose, "dense_tolerance"), (&nan, "cost.time_weight")] {
        let out = dir.path().join("never.json");
        let o = cgd(&[
            "expert",
            "--scenario",
            path(&scenario),
            "--config",
            path(config),
            "--out",
            path(&out),
        ]);
        assert_refused(&o, &[path(config), field]);
        let o = cgd(&[
            "sample",
            "--scenario",
            path(&scenario),
            "--config",
            path(config),
            "--out",
            path(&out),
        ]);
        assert_refused(&o, &[path(config), field]);
        assert!(!out.exists());
    }
}

/// Outside the repository `cgd sample` plans with the compiled-in checkpoints, and a shipped
/// eval config, which names `checkpoints/ddpm` and `checkpoints/mlp`, runs too, writing its
/// output under the working directory.
#[test]
fn sample_and_eval_run_from_a_directory_outside_the_repository() {
    let dir = tempfile::tempdir().unwrap();
    for (args, checkpoint, student) in [
        (vec!["sample", "--json"], "embedded:ddpm", "ddpm"),
        (
            vec![
                "sample",
                "--checkpoint",
                "mlp",
                "--json",
                "--out",
                "mlp.json",
            ],
            "embedded:mlp",
            "mlp",
        ),
    ] {
        let o = cgd_in(dir.path(), &args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        let plan: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(plan["checkpoint"], checkpoint);
        assert_eq!(plan["student"], student);
    }
    for written in ["plan.json", "plan.png", "plan.mcap", "mlp.json"] {
        assert!(dir.path().join(written).is_file(), "{written}");
    }
    let o = cgd_in(dir.path(), &["check", "plan.json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // the repository's files and the compiled-in copy plan the same
    let here: serde_json::Value = serde_json::from_slice(
        &cgd(&[
            "sample",
            "--checkpoint",
            "mlp",
            "--json",
            "--out",
            path(&dir.path().join("repo.json")),
        ])
        .stdout,
    )
    .unwrap();
    let there: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("mlp.json")).unwrap())
            .unwrap();
    assert_eq!(here["checkpoint"], "checkpoints/mlp");
    assert_eq!(here["trajectory"], there["trajectory"]);
    let shipped = std::fs::read_to_string("configs/eval/table1_id.toml").unwrap();
    let config = dir.path().join("table1-small.toml");
    std::fs::write(&config, shipped.replace("scenarios = 100", "scenarios = 2")).unwrap();
    let o = cgd_in(dir.path(), &["eval", "--config", path(&config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = std::fs::read_to_string(dir.path().join("results/table1_id/table.csv")).unwrap();
    assert!(
        report.contains("embedded:ddpm") && report.contains("embedded:mlp"),
        "{report}"
    );
}

/// A checkpoint that is missing, incomplete, of an unknown student kind or from a newer
/// format version is refused on one line naming it and what is wrong, each cause once.
#[test]
fn bad_checkpoints_are_refused_on_one_line_naming_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = Path::new("checkpoints/mlp");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped.join("checkpoint.json")).unwrap())
            .unwrap();
    let make = |name: &str, meta: Option<&serde_json::Value>, weights: bool| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        if let Some(meta) = meta {
            std::fs::write(d.join("checkpoint.json"), meta.to_string()).unwrap();
        }
        if weights {
            std::fs::copy(
                shipped.join("inference-e0300.bpk"),
                d.join("inference-e0300.bpk"),
            )
            .unwrap();
        }
        d
    };
    let mut newer = meta.clone();
    newer["format_version"] = serde_json::json!(3);
    newer["a_field_of_version_3"] = serde_json::json!(true);
    let mut kind = meta.clone();
    kind["student_kind"] = serde_json::json!("transformer");
    let mut marked_ddpm = meta.clone();
    marked_ddpm["student_kind"] = serde_json::json!("ddpm");
    let mut ddpm_weights = meta.clone();
    ddpm_weights["files"]["sha256"]["inference-e0300.bpk"] = serde_json::json!("0".repeat(64));
    let cases = [
        (
            dir.path().join("missing"),
            "no checkpoint: no such file or directory",
        ),
        (
            make("empty", None, false),
            "incomplete: it holds no checkpoint.json",
        ),
        (
            make("no-weights", Some(&meta), false),
            "incomplete: its inference weights inference-e0300.bpk",
        ),
        (
            make("newer", Some(&newer), true),
            "field `format_version`: 3 is newer than this build of cgd reads (2)",
        ),
        (
            make("kind", Some(&kind), true),
            "field `student_kind`: unknown variant `transformer`",
        ),
        (
            make("marked-ddpm", Some(&marked_ddpm), true),
            "field `unet` is missing, which a DDPM student needs",
        ),
        (make("changed", Some(&ddpm_weights), true), "corrupted"),
    ];
    for (checkpoint, wanted) in &cases {
        let o = cgd_in(dir.path(), &["sample", "--checkpoint", path(checkpoint)]);
        assert_refused(&o, &["--checkpoint", path(checkpoint), wanted]);
        let e = stderr(&o);
        assert_eq!(e.matches(path(checkpoint)).count(), 1, "{e}");
        assert!(e.matches("os error").count() <= 1, "{e}");
    }
    assert!(!dir.path().join("plan.json").exists());
    // the same words from an eval config's row, naming the row
    let config = dir.path().join("eval.toml");
    std::fs::write(
        &config,
        format!(
            "distribution = \"id\"\nscenarios = 1\noutput = \"out\"\n[[rows]]\nkind = \"student\"\ncheckpoint = \"{}\"\nmodules = \"qp\"\n",
            path(&cases[3].0)
        ),
    )
    .unwrap();
    let o = cgd_in(dir.path(), &["eval", "--config", path(&config)]);
    assert_refused(&o, &["rows[0].checkpoint", "3 is newer than this build"]);
}
