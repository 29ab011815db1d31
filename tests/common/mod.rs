//! What every end-to-end test of the `cgd` binary uses: running it (from the repository root,
//! or from another directory), reading its answer, checking a refusal, reading the files it
//! wrote, and the scenario and expert plan most tests start from.
// Each test binary uses part of this module.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the built `cgd` with `args`.
pub fn cgd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args(args)
        .output()
        .expect("the cgd binary runs")
}

/// Runs the built `cgd` with `args` in the directory `cwd`.
pub fn cgd_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cgd"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("the cgd binary runs")
}

/// A temporary path as the `&str` an argument list takes.
pub fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// What the command printed on stderr.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The names in a folder, sorted.
pub fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// A JSON file, parsed.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Generates a data set of `scenarios` `id` scenarios (seed 5) into `dir/name.mcap`.
pub fn tiny_dataset(dir: &Path, name: &str, scenarios: usize) -> PathBuf {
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

/// Writes `dir/name.toml`: a tiny MLP (one hidden layer of 32, 4 heads) trained `epochs` on
/// `dataset` into `output`.
pub fn mlp_config(dir: &Path, name: &str, dataset: &Path, output: &Path, epochs: usize) -> PathBuf {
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
    config
}

/// Writes the `id` scenario of `seed` to `out` (`cgd scenario`), which must succeed.
pub fn write_scenario(seed: u64, out: &Path) {
    let o = cgd(&["scenario", "--seed", &seed.to_string(), "--out", path(out)]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Plans `scenario` with the expert into `plan` (`cgd expert`), which must succeed.
pub fn expert_plan(scenario: &Path, plan: &Path) {
    let o = cgd(&["expert", "--scenario", path(scenario), "--out", path(plan)]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// A refusal: exit 2, one line, the wanted words, no 300-digit number.
#[allow(dead_code)] // not every test binary checks a refusal
pub fn assert_refused(o: &Output, wanted: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert_eq!(e.trim().lines().count(), 1, "{e}");
    for w in wanted {
        assert!(e.contains(w), "missing `{w}` in: {e}");
    }
    let longest_digits = e
        .split(|c: char| !c.is_ascii_digit())
        .map(str::len)
        .max()
        .unwrap_or(0);
    assert!(longest_digits <= 20, "{e}");
}
