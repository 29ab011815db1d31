//! Demonstration data sets in MCAP: the config ([`DatasetConfig`], TOML), deterministic and
//! resumable generation with the expert on every core ([`generate`]), and reading back
//! ([`read_dataset`], truncated files recovered up to their last whole message); shards of one
//! data set for several machines and their reassembly for training ([`shard`]).
//!
//! File layout: topic `/demonstrations` holds one JSON message per scenario (schema
//! [`record::SCHEMA_NAME`], encoding `jsonschema`, with a `schema_version`), in index order,
//! log time = index seconds; topic `/scene` one `foxglove.SceneUpdate` per scenario at the same
//! log time, for browsing in Foxglove; a `cgd.dataset` metadata record (config as TOML, seed,
//! counts, versions) is written last.

pub mod config;
pub mod generate;
pub mod read;
pub mod record;
pub mod shard;

#[cfg(test)]
mod shard_tests;
#[cfg(test)]
mod tests;

pub use config::DatasetConfig;
pub use generate::{generate, generate_with_planner, scenario_seed, GenerateSummary, Planner};
pub use read::{file_hash, read_dataset, Dataset, DatasetMetadata, METADATA_NAME};
pub use record::{
    DemoRecord, ScenarioRecord, SolverStatsRecord, DEMONSTRATIONS_TOPIC, SCENE_TOPIC, SCHEMA_NAME,
    SCHEMA_VERSION,
};
pub use shard::{expand_dataset_paths, order_dataset_parts, DatasetPart, Shard};

/// Errors of the dataset crate; each names the file (and the field or scenario) it concerns.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    /// A TOML config that does not parse or fit, already one line naming file and field.
    #[error("{0}")]
    Toml(String),
    /// Another process is writing the same output (the message names it and its lock file).
    #[error("{0}")]
    Locked(String),
    #[error("{path}: field `{field}`: {reason}")]
    InvalidConfig {
        path: String,
        field: String,
        reason: String,
    },
    #[error("{path}: not an MCAP file (bad magic)")]
    NotMcap { path: String },
    #[error("{path}: not a cgd data set: {reason}")]
    NotADataset { path: String, reason: String },
    #[error("{path}: reading the MCAP failed: {message}")]
    Mcap { path: String, message: String },
    /// Writing a data set's (partial) file failed: a full disk, a lost mount.
    #[error("{path}: writing the MCAP failed: {message}")]
    McapWrite { path: String, message: String },
    #[error(
        "{path}: topic `/demonstrations` has schema `{found}`, expected `{}`",
        record::SCHEMA_NAME
    )]
    ForeignSchema { path: String, found: String },
    #[error("{path}: written with schema version {found}, this build reads up to {supported}; use a newer cgd")]
    NewerSchema {
        path: String,
        found: u64,
        supported: u32,
    },
    #[error("{path}: field `{field}`: {reason}")]
    Record {
        path: String,
        field: String,
        reason: String,
    },
    #[error("{path}: an interrupted run with a different config left this partial file; delete it to start over, or run with its config")]
    PartialMismatch { path: String },
    #[error("{path}: the output exists and {reason}; delete it or choose another `output`")]
    OutputExists { path: String, reason: String },
    #[error("{path}: only {written} of {expected} scenarios were written")]
    Incomplete {
        path: String,
        written: usize,
        expected: usize,
    },
    #[error("scenario {index}: sampling failed: {message}")]
    Scenario { index: u64, message: String },
    #[error("scenario {index}: expert: {message}")]
    Expert { index: u64, message: String },
    /// A `datasets` glob pattern that is malformed or matches no file.
    #[error("`{pattern}`: {reason}")]
    Pattern { pattern: String, reason: String },
    /// Data-set files that do not make whole data sets (a shard missing, a file given twice,
    /// overlapping shards); the message names the files or the shards.
    #[error("{0}")]
    ShardSet(String),
    #[error("thread pool: {0}")]
    Threads(String),
}
