//! The Python package `cgd`: its functions in plain Rust (`api`, JSON text in, values out,
//! tested by `cargo test`) and the pyo3 module over them (`python`): dicts in the formats of
//! docs/formats.md, trajectories' knots and control points as numpy arrays, errors as `ValueError`
//! / `RuntimeError` with the CLI's one-line messages.
//!
//! The bindings are left out of the unit-test harness: an executable cannot link the Python
//! symbols that the interpreter importing the extension provides (.cargo/config.toml).

pub mod api;

#[cfg(not(test))]
mod python;
