//! End-to-end tests of the `cgd` binary: scenario → expert → check, bad input and exit codes,
//! and the whole pipeline generate → train → sample → check on tiny data (more in
//! `cli_outputs.rs` and `cli_check.rs`).

mod common;

use common::{cgd, path, stderr, write_scenario};

#[test]
fn scenario_expert_check_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    let plan = dir.path().join("p.json");
    let plot = dir.path().join("p.png");
    let o = cgd(&[
        "scenario",
        "--dist",
        "id",
        "--seed",
        "3",
        "--out",
        path(&scenario),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&scenario),
        "--all",
        "--out",
        path(&plan),
        "--plot",
        path(&plot),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);
    let o = cgd(&["check", path(&plan), "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(metrics["collision"], false);
    assert_eq!(metrics["dynamic_violation"], false);
    assert!(metrics["cost"].as_f64().unwrap() > 0.0);
    assert!(metrics["cost_terms"]["time"].as_f64().unwrap() > 0.0);
    // The expert's plan carries a certificate, and check verifies it independently.
    assert_eq!(metrics["certificate"], "valid", "{metrics}");
    assert!(metrics["min_clearance_m"].as_f64().unwrap() > 0.0);
    assert_eq!(metrics["max_penetration_m"], 0.0);
    let original: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    // A plane pushed into the box, or one plane missing: check fails and names what is wrong.
    let mut cut = original.clone();
    let normal = cut["certificate"]["planes"][3]["normal"].clone();
    let offset = cut["certificate"]["planes"][3]["offset"].as_f64().unwrap();
    let norm = normal
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap().powi(2))
        .sum::<f64>()
        .sqrt();
    cut["certificate"]["planes"][3]["offset"] = serde_json::json!(offset - 0.3 * norm);
    let cut_path = dir.path().join("cut.json");
    std::fs::write(&cut_path, cut.to_string()).unwrap();
    let o = cgd(&["check", path(&cut_path)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("segment 3"), "{}", stderr(&o));
    let mut short = original.clone();
    short["certificate"]["planes"].as_array_mut().unwrap().pop();
    let short_path = dir.path().join("short.json");
    std::fs::write(&short_path, short.to_string()).unwrap();
    let o = cgd(&["check", path(&short_path), "--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(metrics["certificate"], "invalid");
    assert!(stderr(&o).contains("6 planes"), "{}", stderr(&o));
    // Without a certificate a safe plan still passes, and says so.
    let mut bare = original.clone();
    bare.as_object_mut().unwrap().remove("certificate");
    let bare_path = dir.path().join("bare.json");
    std::fs::write(&bare_path, bare.to_string()).unwrap();
    let o = cgd(&["check", path(&bare_path)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("certificate absent"));

    // Move the obstacle onto the middle of the plan: check must now report a collision (exit 1).
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    let points = value["trajectory"]["position"]["control_points"]
        .as_array()
        .unwrap()
        .clone();
    let middle = points[5].clone();
    for p in value["scenario"]["obstacle"]["path"]["control_points"]
        .as_array_mut()
        .unwrap()
    {
        *p = middle.clone();
    }
    let colliding = dir.path().join("colliding.json");
    std::fs::write(&colliding, value.to_string()).unwrap();
    let o = cgd(&["check", path(&colliding)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("collides"), "{}", stderr(&o));
    // the certificate no longer holds either
    assert!(stderr(&o).contains("certificate"), "{}", stderr(&o));
}

#[test]
fn several_obstacles_from_scenario_to_certified_plans() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("multi.json");
    let o = cgd(&[
        "scenario",
        "--dist",
        "id-multi-5",
        "--seed",
        "2",
        "--out",
        path(&scenario),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scenario).unwrap()).unwrap();
    assert_eq!(value["obstacles"].as_array().unwrap().len(), 5);
    for (planner, args) in [
        ("expert", vec!["expert", "--scenario", path(&scenario)]),
        (
            "mlp",
            vec![
                "sample",
                "--checkpoint",
                "checkpoints/mlp",
                "--scenario",
                path(&scenario),
            ],
        ),
    ] {
        let plan = dir.path().join(format!("{planner}.json"));
        let mut args = args.clone();
        args.extend(["--out", path(&plan)]);
        if planner == "mlp" {
            let mcap = dir.path().join("m.mcap");
            let png = dir.path().join("m.png");
            args.extend(["--mcap", path(&mcap), "--plot", path(&png)]);
            let o = cgd(&args);
            assert!(o.status.success(), "{planner}: {}", stderr(&o));
        } else {
            let o = cgd(&args);
            assert!(o.status.success(), "{planner}: {}", stderr(&o));
        }
        let o = cgd(&["check", path(&plan), "--json"]);
        assert_eq!(o.status.code(), Some(0), "{planner}: {}", stderr(&o));
        let metrics: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(metrics["collision"], false, "{planner}");
        assert_eq!(metrics["certificate"], "valid", "{planner}: {metrics}");
        let plan_value: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
        // every obstacle covered: seven segment planes, or one far plane where the plan
        // cannot reach it (the broad phase)
        let count = |key: &str| {
            plan_value["certificate"][key]
                .as_array()
                .map_or(0, |a| a.len())
        };
        assert_eq!(count("planes") + 7 * count("far"), 5 * 7, "{planner}");
    }
    // an empty list is refused by name
    let mut empty = value.clone();
    empty["obstacles"] = serde_json::json!([]);
    empty.as_object_mut().unwrap().remove("obstacle");
    let empty_path = dir.path().join("empty.json");
    std::fs::write(&empty_path, empty.to_string()).unwrap();
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&empty_path),
        "--out",
        path(&dir.path().join("x.json")),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("obstacles"), "{}", stderr(&o));
}

#[test]
fn bad_input_names_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    write_scenario(1, &scenario);
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scenario).unwrap()).unwrap();
    value["limits"]["snap"] = serde_json::json!(100.0);
    let unknown = dir.path().join("unknown.json");
    std::fs::write(&unknown, value.to_string()).unwrap();
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&unknown),
        "--out",
        path(&dir.path().join("x.json")),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("unknown.json") && e.contains("snap"), "{e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");

    value["limits"].as_object_mut().unwrap().remove("snap");
    value["goal"] = value["obstacle"]["path"]["control_points"][0].clone();
    let inside = dir.path().join("inside.json");
    std::fs::write(&inside, value.to_string()).unwrap();
    let o = cgd(&["sample", "--scenario", path(&inside)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("inside.json") && stderr(&o).contains("`goal`"),
        "{}",
        stderr(&o)
    );

    let text = std::fs::read_to_string(&scenario).unwrap();
    let truncated = dir.path().join("truncated.json");
    std::fs::write(&truncated, &text[..text.len() / 3]).unwrap();
    let o = cgd(&["check", path(&truncated)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("truncated.json"));

    let o = cgd(&[
        "sample",
        "--checkpoint",
        path(&dir.path().join("missing")),
        "--dist",
        "id",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("missing"), "{}", stderr(&o));

    let o = cgd(&["sample", "--modules", "goal,warp"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("warp"));
}

#[test]
fn generate_train_sample_check_on_tiny_data() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("tiny.mcap");
    let dataset_config = dir.path().join("dataset.toml");
    std::fs::write(
        &dataset_config,
        format!(
            "name = \"tiny\"\noutput = \"{}\"\ndistribution = \"id\"\nscenarios = 12\nseed = 5\nthreads = 2\n",
            path(&dataset)
        ),
    )
    .unwrap();
    let o = cgd(&["generate", "--config", path(&dataset_config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // generating again is a no-op
    let o = cgd(&["generate", "--config", path(&dataset_config), "--quiet"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("already complete"));

    // the DDPM as the shipped configs train it, the MLP with the defaults
    for (student, frame, prediction, ratio) in [
        ("ddpm", "goal_line", "sample", Some(2.0)),
        ("mlp", "absolute", "epsilon", None),
    ] {
        let ratio_line = ratio
            .map(|r: f64| format!("max_demonstration_cost_ratio = {r:?}\n"))
            .unwrap_or_default();
        let checkpoint = dir.path().join(student);
        let train_config = dir.path().join(format!("{student}.toml"));
        std::fs::write(
            &train_config,
            format!(
                r#"student = "{student}"
datasets = ["{}"]
output = "{}"

[train]
epochs = 2
batch_size = 16
progress_bar = false
{ratio_line}
[train.unet]
action_channels = 4
observation_dim = 43
observation_embedding_dim = 16
step_embedding_dim = 8
down_dims = [8, 16]
kernel_size = 3
group_norm_groups = 4

[train.mlp]
observation_dim = 43
hidden_sizes = [32]
heads = 4

[train.normalizer]
action_position_frame = "{frame}"

[train.scheduler]
prediction_type = "{prediction}"
"#,
                path(&dataset),
                path(&checkpoint)
            ),
        )
        .unwrap();
        let o = cgd(&["train", "--config", path(&train_config)]);
        assert!(o.status.success(), "{student}: {}", stderr(&o));
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(checkpoint.join("checkpoint.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["normalizer"]["action_position_frame"], frame);
        assert_eq!(meta["scheduler"]["prediction_type"], prediction);
        assert_eq!(
            meta["train_config"]["max_demonstration_cost_ratio"].as_f64(),
            ratio
        );
        // "trained … on N of M demonstrations": the ratio keeps some, never more than all
        let out = String::from_utf8_lossy(&o.stdout).to_string();
        let counts: Vec<usize> = out
            .split(" on ")
            .nth(1)
            .and_then(|rest| rest.split(" demonstrations").next())
            .map(|n_of_m| n_of_m.split(" of ").map(|v| v.parse().unwrap()).collect())
            .unwrap_or_default();
        assert_eq!(counts.len(), 2, "{out}");
        assert!(counts[0] >= 1 && counts[0] <= counts[1], "{out}");
        if ratio.is_none() {
            assert_eq!(counts[0], counts[1], "{out}");
        }
        assert!(checkpoint.join("losses.csv").exists());
        assert!(checkpoint.join("losses.png").exists());
        assert!(checkpoint.join("envelope.json").exists());

        let plan = dir.path().join(format!("{student}-plan.json"));
        let o = cgd(&[
            "sample",
            "--checkpoint",
            path(&checkpoint),
            "--dist",
            "ood-goal",
            "--seed",
            "4",
            "--out",
            path(&plan),
            "--plot",
            path(&dir.path().join(format!("{student}.png"))),
            "--mcap",
            path(&dir.path().join(format!("{student}.mcap"))),
        ]);
        let code = o.status.code();
        assert!(
            matches!(code, Some(0) | Some(1)),
            "{student}: {}",
            stderr(&o)
        );
        // the goal is beyond the tiny training set's radius: a warning names it
        assert!(stderr(&o).contains("warning: goal"), "{}", stderr(&o));
        let written: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
        let feasible = written["status"] == "feasible";
        assert_eq!(feasible, code == Some(0));
        // every plan `sample` reports feasible passes `check`; an infeasible one fails it
        let o = cgd(&["check", path(&plan)]);
        assert_eq!(
            o.status.code(),
            Some(if feasible { 0 } else { 1 }),
            "{}",
            stderr(&o)
        );
    }
}
