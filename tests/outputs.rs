//! End-to-end tests of what the `cgd` binary does to its outputs (issue #30, parts 3 and 4):
//! a simulation folder never mixes two configs' episodes (a resume over another config is
//! refused, a fresh run clears the old episodes, `--rows` on resume keeps the other rows);
//! two outputs of one command that are one file, a pipe, or a read-only file are refused
//! before anything is written; `cgd eval` leaves no plans of an earlier run's rows; and
//! `train --overwrite` keeps the old checkpoint until its first epoch is saved.

use std::path::{Path, PathBuf};

mod common;

use common::{
    assert_refused, cgd, json, mlp_config, names, path, stderr, tiny_dataset, write_scenario,
};

/// A small world the expert flies in a moment; `{rows}` is replaced by the `[[rows]]` tables.
const SIM: &str = r#"
title = "outputs"
episodes = 3
output = "unused"
[loop]
period_s = 0.2
timeout_s = 20.0
local_goal_m = 3.0
[world]
goal = [5.0, 0.0, 0.0]
[[world.obstacles]]
families = ["static", "trefoil", "square"]
crossing_fraction = [0.4, 0.5]
crossing_time_s = [1.0, 2.0]
[expert]
max_modes = 2
"#;

const ONE_ROW: &str = "[[rows]]\nkind = \"expert\"\n";

/// Every file of a folder (recursively) and its bytes.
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

fn simulate(config: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "simulate",
        "--config",
        path(config),
        "--out",
        path(out),
        "--quiet",
    ];
    args.extend(extra);
    cgd(&args)
}

/// Config X, then config Y with fewer episodes, then Y resumed: Y's summary equals a clean Y
/// run's (the old code kept X's episodes 1 and 2 and summarised them as Y's), and a resume
/// straight over X's folder is refused.
#[test]
fn a_simulation_folder_never_mixes_two_configs() {
    let dir = tempfile::tempdir().unwrap();
    let x = dir.path().join("x.toml");
    std::fs::write(&x, format!("{SIM}{ONE_ROW}")).unwrap();
    let y = dir.path().join("y.toml");
    std::fs::write(
        &y,
        format!("{SIM}{ONE_ROW}").replace("local_goal_m = 3.0", "local_goal_m = 2.0"),
    )
    .unwrap();
    let out = dir.path().join("out");
    let o = simulate(&x, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let hash = std::fs::read_to_string(out.join("config.sha256")).unwrap();
    assert_eq!(hash.trim().len(), 64, "{hash}");

    // resuming X's folder with Y: refused, naming the folder, nothing changed
    let before = snapshot(&out);
    let o = simulate(&y, &out, &["--resume"]);
    assert_refused(&o, &["--resume", path(&out), "different config"]);
    assert!(snapshot(&out) == before);

    // a fresh Y run of one episode clears X's three
    let o = simulate(&y, &out, &["--episodes", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(names(&out.join("episodes/expert")), ["000.json", "records"]);
    assert_eq!(names(&out.join("episodes/expert/records")), ["000.json"]);
    assert_ne!(
        std::fs::read_to_string(out.join("config.sha256")).unwrap(),
        hash
    );
    // resumed to three episodes, it summarises Y's episodes only: as a clean Y run does
    let o = simulate(&y, &out, &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let clean = dir.path().join("clean");
    let o = simulate(&y, &clean, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (resumed, clean) = (
        json(&out.join("summary.json")),
        json(&clean.join("summary.json")),
    );
    for key in [
        "episodes",
        "success_pct",
        "collision_pct",
        "timeout_pct",
        "min_clearance_m",
        "mean_path_length_m",
        "queries",
    ] {
        assert_eq!(resumed["rows"][0][key], clean["rows"][0][key], "{key}");
    }

    // a folder with episodes but no config record is not one `cgd simulate` wrote: refused
    let alien = dir.path().join("alien");
    std::fs::create_dir_all(alien.join("episodes/mine")).unwrap();
    std::fs::write(alien.join("episodes/mine/notes.txt"), "keep").unwrap();
    let o = simulate(&y, &alien, &[]);
    assert_refused(&o, &["alien", "no config.json"]);
    assert_eq!(
        std::fs::read_to_string(alien.join("episodes/mine/notes.txt")).unwrap(),
        "keep"
    );
}

/// `--resume --rows 0` runs only row 0's new episodes; the summary (JSON, CSV, Markdown)
/// keeps row 1, as its records have it.
#[test]
fn resume_with_rows_keeps_the_other_rows_in_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("two.toml");
    std::fs::write(
        &config,
        format!(
            "{SIM}[[rows]]\nkind = \"expert\"\nlabel = \"First\"\n[[rows]]\nkind = \"expert\"\nlabel = \"Second\"\n"
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let o = simulate(&config, &out, &["--episodes", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = json(&out.join("summary.json"));
    assert_eq!(first["rows"].as_array().unwrap().len(), 2);
    let o = simulate(
        &config,
        &out,
        &["--resume", "--rows", "0", "--episodes", "2"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = json(&out.join("summary.json"));
    let rows = summary["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{summary}");
    assert_eq!(rows[0]["label"], "First");
    assert_eq!(rows[0]["episodes"], 2);
    assert_eq!(rows[1]["label"], "Second");
    assert_eq!(rows[1]["episodes"], 1);
    for key in ["success_pct", "collision_pct", "min_clearance_m", "queries"] {
        assert_eq!(rows[1][key], first["rows"][1][key], "{key}");
    }
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let markdown = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(markdown.contains("| Second |"), "{markdown}");
    // a fresh run of one row is that row alone
    let o = simulate(&config, &out, &["--rows", "1", "--episodes", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        json(&out.join("summary.json"))["rows"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
    assert_eq!(names(&out.join("episodes")), ["second"]);
}

fn scenario(dir: &Path) -> PathBuf {
    let s = dir.join("s.json");
    write_scenario(3, &s);
    s
}

/// `sample --out p.mcap` (its scene would be p.mcap too), `--out q.png` (its plot) and
/// `expert --out e.png --plot e.png`: refused before planning, nothing written.
#[test]
fn two_outputs_that_are_one_file_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario(dir.path());
    let work = dir.path().join("work");
    std::fs::create_dir(&work).unwrap();
    let p = work.join("p.mcap");
    let q = work.join("q.png");
    let e = work.join("e.png");
    let sample = |out: &Path| {
        cgd(&[
            "sample",
            "--checkpoint",
            "checkpoints/mlp",
            "--scenario",
            path(&s),
            "--out",
            path(out),
        ])
    };
    let o = sample(&p);
    assert_refused(&o, &["p.mcap", "--out", "--mcap (default: beside --out)"]);
    let o = sample(&q);
    assert_refused(&o, &["q.png", "--out", "--plot (default: beside --out)"]);
    // the same file through another spelling of its folder
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/mlp",
        "--scenario",
        path(&s),
        "--out",
        path(&work.join("plan.json")),
        "--mcap",
        path(&dir.path().join("work/../work/./plan.json")),
    ]);
    assert_refused(&o, &["--out", "--mcap"]);
    let o = cgd(&[
        "expert",
        "--scenario",
        path(&s),
        "--out",
        path(&e),
        "--plot",
        path(&e),
    ]);
    assert_refused(&o, &["e.png", "--out", "--plot"]);
    assert!(names(&work).is_empty(), "{:?}", names(&work));
}

/// A read-only plot target: `sample` refuses before planning, the plan and the plot keep
/// their bytes, no temporary is left.
#[test]
fn a_read_only_output_leaves_every_output_unchanged_and_no_temporaries() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan.json");
    let plot = dir.path().join("plan.png");
    std::fs::write(&out, "old plan").unwrap();
    std::fs::write(&plot, "old plot").unwrap();
    let mut permissions = std::fs::metadata(&plot).unwrap().permissions();
    permissions.set_readonly(true);
    std::fs::set_permissions(&plot, permissions).unwrap();
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/mlp",
        "--out",
        path(&out),
    ]);
    assert_refused(&o, &["plan.png", "read-only"]);
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "old plan");
    assert_eq!(std::fs::read_to_string(&plot).unwrap(), "old plot");
    assert_eq!(names(dir.path()), ["plan.json", "plan.png"]);
}

/// An output that is a named pipe is refused without being opened (nothing blocks) and stays
/// a pipe: `cgd scenario --out`, `cgd sample --mcap`, `cgd generate`'s data set.
#[cfg(unix)]
#[test]
fn an_output_that_is_a_pipe_is_refused_and_left_a_pipe() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.json");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let o = cgd(&["scenario", "--out", path(&fifo)]);
    assert_refused(&o, &["pipe.json", "named pipe", "not a regular file"]);
    let o = cgd(&[
        "sample",
        "--checkpoint",
        "checkpoints/mlp",
        "--out",
        path(&dir.path().join("plan.json")),
        "--mcap",
        path(&fifo),
    ]);
    assert_refused(&o, &["pipe.json", "not a regular file"]);
    let dataset = dir.path().join("d.toml");
    std::fs::write(
        &dataset,
        format!(
            "name = \"d\"\noutput = \"{}\"\nscenarios = 1\n",
            path(&fifo)
        ),
    )
    .unwrap();
    let o = cgd(&["generate", "--config", path(&dataset), "--quiet"]);
    assert_refused(&o, &["pipe.json", "not a regular file"]);
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    let mut left = names(dir.path());
    left.retain(|n| n != "d.toml");
    assert_eq!(left, ["pipe.json"]);
}

/// A table run again with fewer rows leaves only its own plans, and its outputs are replaced
/// together.
#[test]
fn eval_leaves_no_plans_of_an_earlier_runs_rows() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("eval.toml");
    let out = dir.path().join("table");
    let rows = "[[rows]]\nkind = \"expert\"\nlabel = \"One\"\n";
    let write = |rows: &str| {
        std::fs::write(
            &config,
            format!(
                "distribution = \"id\"\nscenarios = 1\noutput = \"{}\"\n{rows}",
                path(&out)
            ),
        )
        .unwrap();
    };
    write(&format!(
        "{rows}[[rows]]\nkind = \"expert\"\nlabel = \"Two\"\n"
    ));
    let o = cgd(&["eval", "--config", path(&config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(names(&out.join("plans")), ["00-one.json", "01-two.json"]);
    std::fs::write(out.join("plans/notes.json"), "mine").unwrap();
    write(rows);
    let o = cgd(&["eval", "--config", path(&config), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(names(&out.join("plans")), ["00-one.json", "notes.json"]);
    assert_eq!(
        names(&out),
        ["plans", "summary.json", "table.csv", "table.md"]
    );
    assert_eq!(
        json(&out.join("summary.json"))["rows"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
}

/// The checkpoint.json, envelope and weight files of a checkpoint folder, with their bytes.
fn checkpoint_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let meta = json(&dir.join("checkpoint.json"));
    let mut files = vec!["checkpoint.json".to_string(), "envelope.json".to_string()];
    for key in ["model_weights", "inference_weights", "optimizer_state"] {
        files.push(meta["files"][key].as_str().unwrap().to_string());
    }
    files
        .into_iter()
        .map(|name| {
            let bytes = std::fs::read(dir.join(&name)).unwrap();
            (name, bytes)
        })
        .collect()
}

fn samples(checkpoint: &Path, dir: &Path) -> bool {
    let o = cgd(&[
        "sample",
        "--checkpoint",
        path(checkpoint),
        "--out",
        path(&dir.join("p.json")),
    ]);
    matches!(o.status.code(), Some(0) | Some(1))
}

/// `train --overwrite` whose first epoch cannot be saved (a folder where its optimiser state
/// goes): the old checkpoint, envelope and weights are as they were and it still loads. Then
/// an `--overwrite` of a checkpoint of the same epoch writes beside it and replaces it whole.
#[test]
fn train_overwrite_keeps_the_old_checkpoint_until_its_first_epoch_is_saved() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = tiny_dataset(dir.path(), "tiny", 12);
    let checkpoint = dir.path().join("ck");
    let two = mlp_config(dir.path(), "two", &dataset, &checkpoint, 2);
    let o = cgd(&["train", "--config", path(&two)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = checkpoint_files(&checkpoint);
    let blocker = checkpoint.join("optimizer-e0001.bpk");
    std::fs::create_dir(&blocker).unwrap();
    let one = mlp_config(dir.path(), "one", &dataset, &checkpoint, 1);
    let o = cgd(&["train", "--config", path(&one), "--overwrite"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("optimizer-e0001.bpk"), "{}", stderr(&o));
    assert!(checkpoint_files(&checkpoint) == before);
    assert!(samples(&checkpoint, dir.path()));

    std::fs::remove_dir(&blocker).unwrap();
    let o = cgd(&["train", "--config", path(&one), "--overwrite"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json(&checkpoint.join("checkpoint.json"))["epoch"], 1);
    let first = checkpoint_files(&checkpoint);
    // again: epoch 1 over epoch 1, under names the old checkpoint does not use
    let o = cgd(&["train", "--config", path(&one), "--overwrite"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let second = checkpoint_files(&checkpoint);
    let name = |files: &[(String, Vec<u8>)]| files[3].0.clone();
    assert_ne!(name(&first), name(&second));
    assert!(samples(&checkpoint, dir.path()));
    // the replaced checkpoint's weights are gone: only the live ones are left
    let weights: Vec<String> = names(&checkpoint)
        .into_iter()
        .filter(|n| n.ends_with(".bpk"))
        .collect();
    assert_eq!(weights.len(), 3, "{weights:?}");
}
