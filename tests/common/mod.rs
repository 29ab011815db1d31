//! What every end-to-end test of the `cgd` binary uses: running it (from the repository root,
//! or from another directory), and reading its answer.

use std::path::Path;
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
