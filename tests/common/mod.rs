//! What every end-to-end test of the `cgd` binary uses: running it (from the repository root,
//! or from another directory), reading its answer, and checking a refusal.
// Each test binary uses part of this module.
#![allow(dead_code)]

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
