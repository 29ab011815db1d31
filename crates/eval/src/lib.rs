//! Evaluation of CGD (docs/evaluation.md): the paper's Tables I–III from one TOML config per table
//! (`run_eval`), and a side-by-side comparison of checkpoints on the same scenarios
//! (`compare`).
//!
//! Every row of a table runs the same scenarios: scenario `i` is
//! `DistributionConfig::default().sample(distribution, first_seed + i)` and the sampler's noise
//! seed for that query is the scenario seed. A query's result is the best of its rollouts
//! (docs/cost.md#feasible-and-best-of-n, chosen by the sampler or, for the expert, its cheapest demonstration). Rows are
//! aggregated into cost mean / median / spread, collision and violation percentages, failures
//! and the median computation time of one whole query on one thread.
//!
//! Files written by `run_eval` into its output folder (staged as temporaries, then all renamed
//! over the earlier ones or none): `table.md`, `table.csv`, `summary.json` and
//! `plans/<NN>-<label>.json` (an array of plan objects, docs/formats.md#plan, one per query
//! that produced a trajectory); an earlier run's plans of other rows are then removed. With
//! `best_known` on, also `best_known.csv` and the best known columns ([`best_known`]).
//! `compare` writes `compare.md`, `compare.csv`, `compare.json` and `costs.png` the same way.

pub mod best_known;
pub mod compare;
pub mod config;
pub mod output;
pub mod query;
pub mod report;
pub mod run;
pub mod stats;

#[cfg(test)]
mod tests;

pub use best_known::{BestKnownConfig, BestKnownReport, RowGap};
pub use compare::{compare, CompareConfig, CompareReport, CompareRow};
pub use config::{EvalConfig, RowConfig};
pub use report::{EvalReport, RowReport};
pub use run::run_eval;
pub use stats::{mode_count, summarize, QueryRecord, QueryStatus, RowStats};

use std::path::PathBuf;

/// Errors of the evaluation; each names the file (and, for configs, the field) it concerns.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A config file that is not valid TOML or does not match the schema (unknown key, wrong
    /// type, missing key); the message is the TOML parser's, with line and key.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    /// A config file that is not valid TOML or does not fit its schema, already one line
    /// naming the file and the field.
    #[error("{0}")]
    Toml(String),
    /// A config value that parses but cannot be used.
    #[error("{path}: field `{field}`: {reason}")]
    Config {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("scenario {seed}: {source}")]
    Scenario {
        seed: u64,
        #[source]
        source: cgd_scenario::ScenarioError,
    },
    #[error("checkpoint {path}: {source}")]
    Model {
        path: PathBuf,
        #[source]
        source: cgd_models::ModelError,
    },
    #[error("{context}: {source}")]
    Sampler {
        context: String,
        #[source]
        source: cgd_sampler::SamplerError,
    },
    #[error("expert: {0}")]
    Expert(String),
    #[error("{path}: cannot serialise: {message}")]
    Serialize { path: PathBuf, message: String },
    #[error("{0}")]
    Other(String),
    /// Writing a file failed (the message names it).
    #[error(transparent)]
    File(#[from] cgd_io::IoError),
}
