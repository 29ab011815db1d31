//! End-to-end tests of the `cgd` binary: scenario → expert → check, bad input and exit codes,
//! and the whole pipeline generate → train → sample → check on tiny data.
//!
//! One file, though over 600 lines: the end-to-end tests share the binary runner and the
//! fixtures defined here, and cargo links every file of `tests/` as its own binary.

use std::path::Path;
use std::process::Command;

mod common;

use common::{assert_refused, cgd, cgd_in, path, stderr};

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
    assert!(cgd(&["scenario", "--seed", "1", "--out", path(&scenario)])
        .status
        .success());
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

// ---- Issue #16: nothing lost, nothing hangs -------------------------------------------------

/// Every file of a folder (recursively) and its bytes, to show a refused command changed none.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push((p.display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

fn tiny_dataset(dir: &Path, name: &str, scenarios: usize) -> std::path::PathBuf {
    let dataset = dir.join(format!("{name}.mcap"));
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(
        &config,
        format!(
            "name = \"{name}\"\noutput = \"{}\"\ndistribution = \"id\"\nscenarios = {scenarios}\nseed = 5\nthreads = 2\n",
            path(&dataset)
        ),
    )
    .unwrap();
    let o = cgd(&["generate", "--config", path(&config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    dataset
}

fn mlp_config(dir: &Path, name: &str, dataset: &Path, output: &Path, epochs: usize) -> String {
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(
        &config,
        format!(
            "student = \"mlp\"\ndatasets = [\"{}\"]\noutput = \"{}\"\n\n[train]\nepochs = {epochs}\nbatch_size = 16\nprogress_bar = false\n\n[train.mlp]\nobservation_dim = 43\nhidden_sizes = [32]\nheads = 4\n",
            path(dataset),
            path(output)
        ),
    )
    .unwrap();
    path(&config).to_string()
}

#[test]
fn train_never_destroys_a_checkpoint_and_checks_everything_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(dir.path(), "tiny", 12);
    let checkpoint = dir.path().join("ck");
    let config = mlp_config(dir.path(), "mlp", &dataset, &checkpoint, 2);
    let o = cgd(&["train", "--config", &config]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = snapshot(&checkpoint);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(checkpoint.join("checkpoint.json")).unwrap())
            .unwrap();
    // every weight file's SHA-256 is recorded
    let hashes = meta["files"]["sha256"].as_object().unwrap();
    assert_eq!(hashes.len(), 3, "{meta}");
    assert!(hashes.values().all(|h| h.as_str().unwrap().len() == 64));

    // a second run into the same folder, without --resume or --overwrite: refused, nothing changed
    let o = cgd(&["train", "--config", &config]);
    assert_refused(
        &o,
        &["already holds a checkpoint", "--resume", "--overwrite"],
    );
    assert!(snapshot(&checkpoint) == before);
    // epochs = 0, and a DDPM config resumed on this MLP folder: refused before any write
    let zero = std::fs::read_to_string(&config)
        .unwrap()
        .replace("epochs = 2", "epochs = 0");
    let zero_path = dir.path().join("zero.toml");
    std::fs::write(&zero_path, zero).unwrap();
    let o = cgd(&["train", "--config", path(&zero_path), "--resume"]);
    assert_refused(&o, &["epochs"]);
    let ddpm = std::fs::read_to_string(&config)
        .unwrap()
        .replace("student = \"mlp\"", "student = \"ddpm\"");
    let ddpm_path = dir.path().join("ddpm.toml");
    std::fs::write(&ddpm_path, ddpm).unwrap();
    let o = cgd(&["train", "--config", path(&ddpm_path), "--resume"]);
    assert_refused(&o, &["Mlp", "Ddpm"]);
    // max_scenarios = 0
    let none = std::fs::read_to_string(&config)
        .unwrap()
        .replace("[train]", "max_scenarios = 0\n\n[train]");
    let none_path = dir.path().join("none.toml");
    std::fs::write(&none_path, none).unwrap();
    let o = cgd(&["train", "--config", path(&none_path), "--resume"]);
    assert_refused(&o, &["max_scenarios"]);
    assert!(snapshot(&checkpoint) == before);

    // a missing data set: the hint names `cgd generate`
    let missing = mlp_config(
        dir.path(),
        "missing",
        &dir.path().join("absent.mcap"),
        &dir.path().join("ck-missing"),
        2,
    );
    let o = cgd(&["train", "--config", &missing]);
    assert_refused(&o, &["absent.mcap", "cgd generate"]);
    assert!(!dir.path().join("ck-missing").exists());

    // a truncated data set is named as such and refused unless --allow-truncated
    let bytes = std::fs::read(&dataset).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let cut_out = dir.path().join("ck-cut");
    let cut_config = mlp_config(dir.path(), "cut", &cut, &cut_out, 1);
    let o = cgd(&["train", "--config", &cut_config]);
    assert_refused(&o, &["cut.mcap", "truncated", "--allow-truncated"]);
    assert!(!cut_out.exists());
    let o = cgd(&["train", "--config", &cut_config, "--allow-truncated"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning"), "{}", stderr(&o));

    // --out chooses the folder; --overwrite replaces a checkpoint
    let o = cgd(&["train", "--config", &cut_config, "--out", path(&checkpoint)]);
    assert_refused(&o, &["already holds a checkpoint"]);
    let o = cgd(&[
        "train",
        "--config",
        &cut_config,
        "--out",
        path(&checkpoint),
        "--overwrite",
        "--allow-truncated",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(checkpoint.join("checkpoint.json")).unwrap())
            .unwrap();
    assert_eq!(meta["epoch"], 1);

    // a flipped byte in the inference weights is refused, naming the file, on one line
    let inference = checkpoint.join(meta["files"]["inference_weights"].as_str().unwrap());
    let mut weights = std::fs::read(&inference).unwrap();
    let middle = weights.len() / 2;
    weights[middle] ^= 0xff;
    std::fs::write(&inference, &weights).unwrap();
    let plan = dir.path().join("p.json");
    let sample = |checkpoint: &Path| {
        cgd(&[
            "sample",
            "--checkpoint",
            path(checkpoint),
            "--out",
            path(&plan),
            "--plot",
            path(&dir.path().join("p.png")),
            "--mcap",
            path(&dir.path().join("p.mcap")),
        ])
    };
    let o = sample(&checkpoint);
    assert_refused(
        &o,
        &[
            meta["files"]["inference_weights"].as_str().unwrap(),
            "corrupted",
        ],
    );
    weights[middle] ^= 0xff;
    std::fs::write(&inference, &weights).unwrap();
    // a weight file named without its hash: refused, naming it (issue #30)
    let inference_name = meta["files"]["inference_weights"].as_str().unwrap();
    let mut unhashed = meta.clone();
    unhashed["files"]["sha256"]
        .as_object_mut()
        .unwrap()
        .remove(inference_name);
    std::fs::write(checkpoint.join("checkpoint.json"), unhashed.to_string()).unwrap();
    let o = sample(&checkpoint);
    assert_refused(&o, &["files.sha256", "records no SHA-256", inference_name]);
    assert!(!plan.exists());
    // without hashes in an older checkpoint (format version 1), and without envelope.json: it
    // loads, with warnings naming the file
    let mut old = meta.clone();
    old["format_version"] = serde_json::json!(1);
    old["files"].as_object_mut().unwrap().remove("sha256");
    std::fs::write(checkpoint.join("checkpoint.json"), old.to_string()).unwrap();
    std::fs::remove_file(checkpoint.join("envelope.json")).unwrap();
    let o = sample(&checkpoint);
    assert!(
        matches!(o.status.code(), Some(0) | Some(1)),
        "{}",
        stderr(&o)
    );
    assert!(
        stderr(&o).contains("envelope.json: missing"),
        "{}",
        stderr(&o)
    );
    assert!(stderr(&o).contains("no SHA-256"), "{}", stderr(&o));
    assert!(stderr(&o).contains(inference_name), "{}", stderr(&o));
}

#[test]
fn a_second_writer_is_refused_at_once_naming_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let dataset_config = dir.path().join("d.toml");
    let dataset = dir.path().join("d.mcap");
    std::fs::write(
        &dataset_config,
        format!(
            "name = \"d\"\noutput = \"{}\"\nscenarios = 2\n",
            path(&dataset)
        ),
    )
    .unwrap();
    let pid = format!("pid {}", std::process::id());
    {
        let _held = cgd_io::OutputLock::for_file(&dataset).unwrap();
        let o = cgd(&["generate", "--config", path(&dataset_config), "--quiet"]);
        assert_refused(&o, &["d.mcap", &pid, "d.mcap.lock"]);
        assert!(!dataset.exists());
    }
    let checkpoint = dir.path().join("ck");
    let config = mlp_config(dir.path(), "mlp", &dataset, &checkpoint, 1);
    let o = cgd(&["generate", "--config", path(&dataset_config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    {
        let _held = cgd_io::OutputLock::for_dir(&checkpoint).unwrap();
        let o = cgd(&["train", "--config", &config]);
        assert_refused(&o, &[&pid]);
        assert!(!checkpoint.join("checkpoint.json").exists());
    }
    let o = cgd(&["train", "--config", &config]);
    assert!(o.status.success(), "{}", stderr(&o));
    // no lock file is left behind
    assert!(!checkpoint.join(".cgd.lock").exists());
    assert!(!dir.path().join("d.mcap.lock").exists());
    let sim_out = dir.path().join("sim");
    let _held = cgd_io::OutputLock::for_dir(&sim_out).unwrap();
    let o = cgd(&[
        "simulate",
        "--config",
        "configs/sim/single.toml",
        "--out",
        path(&sim_out),
        "--quiet",
    ]);
    assert_refused(&o, &[&pid]);
}

#[test]
fn sample_replaces_every_output_or_none() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan.json");
    let plot = dir.path().join("plan.png");
    std::fs::write(&out, "old plan").unwrap();
    std::fs::write(&plot, "old plot").unwrap();
    // the MCAP target cannot be written (its folder is a file): nothing is replaced
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, "").unwrap();
    for mcap in [blocker.join("plan.mcap"), dir.path().to_path_buf()] {
        let o = cgd(&[
            "sample",
            "--checkpoint",
            "checkpoints/mlp",
            "--out",
            path(&out),
            "--plot",
            path(&plot),
            "--mcap",
            path(&mcap),
        ]);
        assert_refused(&o, &[]);
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "old plan");
        assert_eq!(std::fs::read_to_string(&plot).unwrap(), "old plot");
    }
    // and no temporary is left behind
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["file", "plan.json", "plan.png"]);
}

#[test]
fn hostile_inputs_are_refused_quickly_on_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.json");
    let plan = dir.path().join("e.json");
    assert!(cgd(&["scenario", "--seed", "3", "--out", path(&scenario)])
        .status
        .success());
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&scenario),
        "--out",
        path(&plan),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let write = |name: &str, text: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    // a plan whose t_final (and knots) reach 1e308
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    let t = value["trajectory"]["t_final"].as_f64().unwrap();
    let scale = 1e308 / t;
    value["trajectory"]["t_final"] = serde_json::json!(1e308);
    for spline in ["position", "yaw"] {
        for k in value["trajectory"][spline]["knots"].as_array_mut().unwrap() {
            *k = serde_json::json!(k.as_f64().unwrap() * scale);
        }
    }
    let big = write("big.json", value.to_string());
    let started = std::time::Instant::now();
    let o = cgd(&["check", path(&big)]);
    assert_refused(&o, &["big.json", "t_final", "600"]);
    assert!(started.elapsed().as_secs() < 10);

    let mut s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scenario).unwrap()).unwrap();
    s["goal"] = serde_json::json!([0.0, 0.0, 0.0]);
    let at_start = write("at-start.json", s.to_string());
    s["goal"] = serde_json::json!([1e308, 0.0, 0.0]);
    let far = write("far.json", s.to_string());
    let s = path(&scenario);
    let out = dir.path().join("q.json");
    let q = path(&out);
    let sampler_inf = write("inf.toml", "[qp]\nt_final_raise_factor = inf\n".into());
    let syntax = write("syntax.toml", "rollouts = \n".into());
    let reversed = write(
        "range.toml",
        "name = \"r\"\nscenarios = 2\n[scenario]\ngoal_distance_m = [4.0, 2.0]\n".into(),
    );
    let eval = write(
        "eval.toml",
        std::fs::read_to_string("configs/eval/table1_id.toml")
            .unwrap()
            .replacen(
                "checkpoint = \"checkpoints/ddpm\"",
                "checkpoint = \"checkpoints/ddpm\"\nstart_step = 99",
                1,
            ),
    );
    let absent = dir.path().join("absent.toml");
    let eval_out = dir.path().join("ev");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (
            vec!["expert", "--scenario", path(&at_start), "--out", q],
            vec!["goal", "0.01"],
        ),
        (
            vec!["expert", "--scenario", path(&far), "--out", q],
            vec!["goal", "1000"],
        ),
        (
            vec![
                "sample",
                "--scenario",
                s,
                "--rollouts",
                "100000",
                "--out",
                q,
            ],
            vec!["--rollouts", "1024"],
        ),
        (
            vec!["sample", "--scenario", s, "--start-step", "99", "--out", q],
            vec!["--start-step", "99", "5 denoising steps"],
        ),
        (
            vec!["sample", "--scenario", s, "--threads", "0", "--out", q],
            vec!["--threads", "1..=64"],
        ),
        (
            vec![
                "sample",
                "--checkpoint",
                "checkpoints/mlp",
                "--scenario",
                s,
                "--inference-steps",
                "10",
                "--out",
                q,
            ],
            vec!["--inference-steps", "MLP"],
        ),
        (
            vec![
                "sample",
                "--scenario",
                s,
                "--config",
                path(&sampler_inf),
                "--out",
                q,
            ],
            vec!["t_final_raise_factor"],
        ),
        (
            vec![
                "sample",
                "--scenario",
                s,
                "--config",
                path(&syntax),
                "--out",
                q,
            ],
            vec!["syntax.toml", "line 1"],
        ),
        (
            vec!["generate", "--config", path(&reversed)],
            vec!["range.toml", "scenario.goal_distance_m", "[4, 2]"],
        ),
        (
            vec!["generate", "--config", path(&absent)],
            vec!["absent.toml"],
        ),
        (
            vec![
                "eval",
                "--config",
                path(&eval),
                "--out",
                path(&eval_out),
                "--quiet",
            ],
            vec!["eval.toml", "rows[2].start_step", "99"],
        ),
    ];
    for (args, wanted) in cases {
        let started = std::time::Instant::now();
        let o = cgd(&args);
        assert_refused(&o, &wanted);
        assert!(started.elapsed().as_secs() < 20, "{args:?}");
        // each cause once
        let e = stderr(&o);
        assert!(e.matches("os error").count() <= 1, "{e}");
    }
    assert!(!out.exists());
    assert!(!eval_out.exists());
}

/// `cgd train` SIGKILLed at a random point (the delay printed on failure), then resumed with
/// `--resume`: the finished run's losses, step count and epochs equal an uninterrupted run's.
#[test]
fn train_killed_at_a_random_point_then_resumed_equals_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(dir.path(), "tiny", 12);
    let whole = dir.path().join("whole");
    let config = mlp_config(dir.path(), "whole", &dataset, &whole, 12);
    let started = std::time::Instant::now();
    let o = cgd(&["train", "--config", &config]);
    assert!(o.status.success(), "{}", stderr(&o));
    let full_ms = started.elapsed().as_millis() as u64;
    let killed = dir.path().join("killed");
    let delay_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or(0)
        % full_ms.max(1);
    let mut child = Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args(["train", "--config", &config, "--out", path(&killed)])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(delay_ms));
    child.kill().unwrap();
    child.wait().unwrap();
    let o = cgd(&[
        "train",
        "--config",
        &config,
        "--out",
        path(&killed),
        "--resume",
    ]);
    assert!(
        o.status.success(),
        "killed after {delay_ms} ms: {}",
        stderr(&o)
    );
    let meta = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("checkpoint.json")).unwrap())
            .unwrap()
    };
    let (a, b) = (meta(&whole), meta(&killed));
    assert_eq!(a["epoch"], b["epoch"], "killed after {delay_ms} ms");
    assert_eq!(
        a["global_step"], b["global_step"],
        "killed after {delay_ms} ms"
    );
    let (la, lb) = (
        a["losses"].as_array().unwrap(),
        b["losses"].as_array().unwrap(),
    );
    assert_eq!(la.len(), lb.len());
    for (x, y) in la.iter().zip(lb) {
        for key in ["train_loss", "valid_loss", "lr"] {
            let (x, y) = (x[key].as_f64().unwrap(), y[key].as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-6 * x.abs().max(1e-3),
                "killed after {delay_ms} ms: {key} {x} vs {y}"
            );
        }
    }
    assert!(!killed.join(".cgd.lock").exists());
}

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
    assert!(cgd(&["scenario", "--seed", "4", "--out", path(&scenario)])
        .status
        .success());
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&scenario),
        "--out",
        path(&plan),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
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
    assert!(cgd(&["scenario", "--seed", "6", "--out", path(&scenario)])
        .status
        .success());
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&scenario),
        "--out",
        path(&plan),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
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
