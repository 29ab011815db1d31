//! The crate's one error type: every failure names the file or field it concerns.

use std::path::PathBuf;

use cgd_models::ModelError;

/// Everything that can go wrong while reading training data, training, or writing a
/// checkpoint folder.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A training configuration value is out of range or inconsistent.
    #[error("invalid configuration: field `{field}`: {reason}")]
    InvalidConfig {
        /// The offending field, dotted path (e.g. `optimizer.learning_rate`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An input slice or vector has the wrong length or content.
    #[error("invalid input `{what}`: {reason}")]
    InvalidInput {
        /// Which input.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The training data cannot be used.
    #[error("invalid training data: {reason}")]
    Data {
        /// What is wrong.
        reason: String,
    },
    /// A data set named by a run config cannot be used (missing, truncated, shards
    /// incomplete); the message names the file and the field.
    #[error("{0}")]
    Dataset(String),
    /// The output folder cannot be trained into as asked (it holds a checkpoint, or is
    /// locked by another run).
    #[error("{path}: {reason}")]
    Output {
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The output folder cannot be locked: another run holds it, or it cannot be made (a
    /// file is in the way); the message names it once.
    #[error(transparent)]
    Lock(cgd_io::IoError),
    /// A checkpoint could not be resumed from, or its files could not be written.
    #[error("bad checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A file could not be read, written or renamed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Building, running, saving or loading a network failed.
    #[error(transparent)]
    Model(#[from] ModelError),
}

impl TrainError {
    /// Shorthand for [`TrainError::InvalidConfig`].
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidConfig {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`TrainError::InvalidInput`].
    pub fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidInput {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`TrainError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
