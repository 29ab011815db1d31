//! End-to-end tests of what `cgd train` and `cgd sample` write (issue #16): a checkpoint is
//! never destroyed, a second writer is refused, outputs are replaced whole or not at all, hostile
//! inputs are refused quickly on one line, and a killed training run resumes to the same result.

use std::path::Path;
use std::process::Command;

mod common;

use common::{
    assert_refused, cgd, expert_plan, mlp_config, path, stderr, tiny_dataset, write_scenario,
};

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

#[test]
fn train_never_destroys_a_checkpoint_and_checks_everything_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(dir.path(), "tiny", 12);
    let checkpoint = dir.path().join("ck");
    let config = mlp_config(dir.path(), "mlp", &dataset, &checkpoint, 2);
    let o = cgd(&["train", "--config", path(&config)]);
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
    let o = cgd(&["train", "--config", path(&config)]);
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
    let o = cgd(&["train", "--config", path(&missing)]);
    assert_refused(&o, &["absent.mcap", "cgd generate"]);
    assert!(!dir.path().join("ck-missing").exists());

    // a truncated data set is named as such and refused unless --allow-truncated
    let bytes = std::fs::read(&dataset).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let cut_out = dir.path().join("ck-cut");
    let cut_config = mlp_config(dir.path(), "cut", &cut, &cut_out, 1);
    let o = cgd(&["train", "--config", path(&cut_config)]);
    assert_refused(&o, &["cut.mcap", "truncated", "--allow-truncated"]);
    assert!(!cut_out.exists());
    let o = cgd(&["train", "--config", path(&cut_config), "--allow-truncated"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning"), "{}", stderr(&o));

    // --out chooses the folder; --overwrite replaces a checkpoint
    let o = cgd(&[
        "train",
        "--config",
        path(&cut_config),
        "--out",
        path(&checkpoint),
    ]);
    assert_refused(&o, &["already holds a checkpoint"]);
    let o = cgd(&[
        "train",
        "--config",
        path(&cut_config),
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
        let o = cgd(&["train", "--config", path(&config)]);
        assert_refused(&o, &[&pid]);
        assert!(!checkpoint.join("checkpoint.json").exists());
    }
    let o = cgd(&["train", "--config", path(&config)]);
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
    write_scenario(3, &scenario);
    expert_plan(&scenario, &plan);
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
    let o = cgd(&["train", "--config", path(&config)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let full_ms = started.elapsed().as_millis() as u64;
    let killed = dir.path().join("killed");
    let delay_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos() as u64)
        .unwrap_or(0)
        % full_ms.max(1);
    let mut child = Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args(["train", "--config", path(&config), "--out", path(&killed)])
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
        path(&config),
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
