//! The crate's one error type: every failure names the file or field it concerns.

use std::path::PathBuf;

/// Everything that can go wrong while building, running, saving or loading a student.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid configuration: field `{field}`: {reason}")]
    InvalidConfig {
        /// The offending field, dotted path (e.g. `unet.down_dims`).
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
    /// The network produced NaN or infinity.
    #[error("non-finite value produced by {stage}")]
    NonFinite {
        /// Where the value appeared (e.g. `ddpm denoising step 3`).
        stage: String,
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
    /// A JSON file is malformed or does not match the expected schema.
    #[error("malformed json in {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// A file could not be written through the workspace's atomic writer (cgd-io); the
    /// message names it.
    #[error(transparent)]
    Write(#[from] cgd_io::IoError),
    /// A weights file could not be read or does not fit the recorded architecture.
    #[error(
        "weights file {path} does not match the architecture recorded in the checkpoint: {reason}"
    )]
    WeightsMismatch {
        /// The weights file.
        path: PathBuf,
        /// What did not fit (parameter names and shapes).
        reason: String,
    },
    /// A weight file's bytes differ from the SHA-256 its checkpoint.json records.
    #[error(
        "{path}: corrupted: its SHA-256 begins {found:.12}, checkpoint.json records \
         {expected:.12}…; restore the file or retrain"
    )]
    Corrupted {
        /// The weight file.
        path: PathBuf,
        /// The recorded hash.
        expected: String,
        /// The file's hash.
        found: String,
    },
    /// A checkpoint reference names nothing: no such directory, and not a shipped name.
    #[error("{reference}: no checkpoint: {reason} (give a checkpoint directory, or a shipped checkpoint: {shipped})")]
    NoCheckpoint {
        /// What was given.
        reference: String,
        /// Why it names nothing.
        reason: String,
        /// The shipped names.
        shipped: String,
    },
    /// A checkpoint is incomplete or inconsistent.
    #[error("bad checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A tensor could not be read back from the device.
    #[error("tensor read-back failed in {stage}: {reason}")]
    TensorRead {
        /// Where.
        stage: String,
        /// The backend's message.
        reason: String,
    },
}

impl ModelError {
    /// Shorthand for [`ModelError::InvalidConfig`].
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidConfig {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`ModelError::InvalidInput`].
    pub fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidInput {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`ModelError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
