//! The checkpoint folder: the one module that names, writes and reads its files, and loads a
//! trained student from it (docs/formats.md#checkpoints).
//!
//! A checkpoint directory holds, per completed epoch `E` (older ones are removed):
//! `model-eEEEE.bpk` (training weights), `inference-eEEEE.bpk` (what inference loads: the EMA
//! weights for the DDPM, the trained weights for the MLP), `optimizer-eEEEE.bpk` (AdamW state)
//! and `checkpoint.json`, written last (temp file + rename) as the commit marker naming them
//! and recording each one's SHA-256: a weight file whose bytes differ is refused on load, and
//! so is a checkpoint (format version 2) that names a weight file without recording its hash;
//! a version-1 checkpoint, from before every hash was required, loads an unhashed file with a
//! warning naming it ([`CheckpointMeta::unhashed_files`]). Beside them:
//! `envelope.json` (the training data's observation ranges), `losses.csv` (one row per
//! epoch) and `losses.png` (the same as a picture, drawn by the trainer).
//!
//! Inference reads `checkpoint.json` through [`CheckpointMeta`], a view of what it needs
//! (format version, kind, network, scheduler, normaliser, files, provenance) that ignores the
//! training record beside it (`train_config`, `losses`, ...): renaming a training field cannot
//! break loading a checkpoint. The trainer (cgd-train) writes its record with
//! [`write_checkpoint_json`] and reads it back with [`read_checkpoint_record`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::ddpm::DdpmPolicy;
use crate::envelope::ObservationEnvelope;
use crate::error::ModelError;
use crate::mlp::{MlpConfig, MlpPolicy};
use crate::normalizer::Normalizer;
use crate::scheduler::DdpmSchedulerConfig;
use crate::unet::UnetConfig;

/// Name of the commit-marker file.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// Name of the training envelope beside `checkpoint.json`.
pub const ENVELOPE_FILE: &str = "envelope.json";
/// Name of the per-epoch loss table.
pub const LOSSES_CSV: &str = "losses.csv";
/// Name of the loss curve picture.
pub const LOSSES_PNG: &str = "losses.png";
/// Version of the checkpoint layout this build writes: 2, which records the SHA-256 of every
/// weight file it names. Version 1 (hashes optional) is still read.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 2;
/// The oldest version this build reads.
pub const OLDEST_CHECKPOINT_FORMAT_VERSION: u32 = 1;

/// Files of one checkpoint, relative to its directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointFiles {
    /// Training weights.
    pub model_weights: String,
    /// Weights inference loads.
    pub inference_weights: String,
    /// Optimiser state.
    pub optimizer_state: String,
    /// SHA-256 (64 lowercase hex digits) of each file above, keyed by its name: every one in
    /// format version 2; possibly some or none in version 1 (those load with a warning).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sha256: BTreeMap<String, String>,
}

impl CheckpointFiles {
    /// The three weight files, without hashes yet.
    pub fn new(model_weights: String, inference_weights: String, optimizer_state: String) -> Self {
        Self {
            model_weights,
            inference_weights,
            optimizer_state,
            sha256: BTreeMap::new(),
        }
    }

    /// Records the SHA-256 of every file, read from `dir`.
    pub fn record_hashes(&mut self, dir: &Path) -> Result<(), ModelError> {
        for name in [
            &self.model_weights,
            &self.inference_weights,
            &self.optimizer_state,
        ] {
            let path = dir.join(name);
            let hash = cgd_io::sha256_file(&path).map_err(|e| ModelError::io(&path, e))?;
            self.sha256.insert(name.clone(), hash);
        }
        Ok(())
    }

    /// Refuses `dir/name` when checkpoint.json records a hash for it that its bytes do not
    /// have; a file without a recorded hash passes (only a version-1 checkpoint has one:
    /// [`parse_checkpoint_meta`] refuses a newer one that lacks a hash).
    pub fn verify(&self, dir: &Path, name: &str) -> Result<(), ModelError> {
        let Some(expected) = self.sha256.get(name) else {
            return Ok(());
        };
        let path = dir.join(name);
        if !path.exists() {
            return Err(ModelError::io(
                &path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "weights file missing"),
            ));
        }
        let found = cgd_io::sha256_file(&path).map_err(|e| ModelError::io(&path, e))?;
        if &found != expected {
            return Err(ModelError::Corrupted {
                path,
                expected: expected.clone(),
                found,
            });
        }
        Ok(())
    }

    /// The weight files named without a recorded hash, each once, in the order model,
    /// inference, optimiser.
    pub fn unhashed_files(&self) -> Vec<&str> {
        let mut names: Vec<&str> = Vec::new();
        for name in [
            &self.model_weights,
            &self.inference_weights,
            &self.optimizer_state,
        ] {
            if !self.sha256.contains_key(name) && !names.contains(&name.as_str()) {
                names.push(name);
            }
        }
        names
    }
}

/// Which student.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StudentKind {
    /// FiLM U-Net diffusion policy.
    Ddpm,
    /// Multi-head MLP (Deep-PANTHER).
    Mlp,
}

/// What one epoch reports (also one row of `losses.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochReport {
    /// 0-based epoch.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation loss (none without validation data).
    pub valid_loss: Option<f64>,
    /// Learning rate of the epoch's last step.
    pub lr: f64,
    /// Wall time of the epoch (s).
    pub wall_s: f64,
}

/// What inference reads of `checkpoint.json`: everything but the training record, which it
/// ignores (see the module's doc).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Layout version.
    pub format_version: u32,
    /// Which student.
    pub student_kind: StudentKind,
    /// U-Net hyper-parameters (DDPM).
    pub unet: Option<UnetConfig>,
    /// MLP hyper-parameters (MLP).
    pub mlp: Option<MlpConfig>,
    /// Scheduler.
    pub scheduler: DdpmSchedulerConfig,
    /// Normaliser.
    pub normalizer: Normalizer,
    /// Hash of the data set the student was trained on.
    pub dataset_hash: String,
    /// Completed epochs.
    pub epoch: usize,
    /// The weight files.
    pub files: CheckpointFiles,
}

/// `checkpoint.json` as written: the inference view and, flattened beside it, the trainer's
/// own record (`T`), whose fields the inference view ignores.
#[derive(Serialize)]
struct CheckpointRecordOut<'a, T: Serialize> {
    #[serde(flatten)]
    meta: &'a CheckpointMeta,
    #[serde(flatten)]
    training: &'a T,
}

/// A loaded student.
#[derive(Debug, Clone)]
pub enum Student {
    /// The diffusion student.
    Ddpm(DdpmPolicy),
    /// The multi-head MLP student.
    Mlp(MlpPolicy),
}

impl Student {
    /// Its normaliser.
    pub fn normalizer(&self) -> &Normalizer {
        match self {
            Student::Ddpm(p) => p.normalizer(),
            Student::Mlp(p) => p.normalizer(),
        }
    }

    /// Which student.
    pub fn kind(&self) -> StudentKind {
        match self {
            Student::Ddpm(_) => StudentKind::Ddpm,
            Student::Mlp(_) => StudentKind::Mlp,
        }
    }
}

/// `dir/checkpoint.json` from a directory or the file itself.
pub fn checkpoint_json_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join(CHECKPOINT_FILE)
    } else {
        path.to_path_buf()
    }
}

/// Reads `checkpoint.json` (at most [`cgd_io::MAX_INPUT_BYTES`], a regular file) as text.
fn read_checkpoint_text(json_path: &Path) -> Result<String, ModelError> {
    cgd_io::read_to_string_limited(json_path, cgd_io::MAX_INPUT_BYTES)
        .map_err(|e| ModelError::io(json_path, e))
}

/// Reads and checks `checkpoint.json`.
pub fn read_checkpoint_meta(path: &Path) -> Result<CheckpointMeta, ModelError> {
    let json_path = checkpoint_json_path(path);
    let text = read_checkpoint_text(&json_path)?;
    parse_checkpoint_meta(&text, &json_path)
}

/// Parses and checks the text of a `checkpoint.json`; `json_path` names it in errors. The
/// format version is read first, so that a checkpoint from a newer cgd is refused as such
/// rather than for a field this build does not know. Every number is then checked against
/// its range before anything is built from it: the network's sizes (`unet.down_dims` and the
/// other widths, `mlp.hidden_sizes`, the parameter count), the scheduler's timesteps
/// (`num_train_timesteps` at most 10000) and the normaliser; and the weight files must be
/// plain names of files in the folder.
pub fn parse_checkpoint_meta(text: &str, json_path: &Path) -> Result<CheckpointMeta, ModelError> {
    let json_path = json_path.to_path_buf();
    #[derive(Deserialize)]
    struct Version {
        format_version: Option<serde_json::Value>,
    }
    let version: Version = serde_json::from_str(text).map_err(|source| ModelError::Json {
        path: json_path.clone(),
        source,
    })?;
    let bad = |reason: String| ModelError::Checkpoint {
        path: json_path.clone(),
        reason,
    };
    let readable =
        u64::from(OLDEST_CHECKPOINT_FORMAT_VERSION)..=u64::from(CHECKPOINT_FORMAT_VERSION);
    match version
        .format_version
        .as_ref()
        .and_then(serde_json::Value::as_u64)
    {
        Some(v) if readable.contains(&v) => {}
        Some(v) if v > u64::from(CHECKPOINT_FORMAT_VERSION) => {
            return Err(bad(format!(
                "field `format_version`: {v} is newer than this build of cgd reads \
                 ({CHECKPOINT_FORMAT_VERSION}): update cgd to load it"
            )))
        }
        _ => {
            return Err(bad(format!(
                "field `format_version`: must be {OLDEST_CHECKPOINT_FORMAT_VERSION} to \
                 {CHECKPOINT_FORMAT_VERSION}, got {}",
                version
                    .format_version
                    .map_or_else(|| "nothing".to_string(), |v| v.to_string())
            )))
        }
    }
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let meta: CheckpointMeta =
        serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
            let field = e.path().to_string();
            if field.is_empty() || field == "." {
                ModelError::Json {
                    path: json_path.clone(),
                    source: e.into_inner(),
                }
            } else {
                bad(format!("field `{field}`: {}", e.into_inner()))
            }
        })?;
    let missing = match meta.student_kind {
        StudentKind::Ddpm => meta.unet.is_none().then_some("unet"),
        StudentKind::Mlp => meta.mlp.is_none().then_some("mlp"),
    };
    if let Some(field) = missing {
        return Err(bad(format!(
            "field `{field}` is missing, which a {} student needs",
            format!("{:?}", meta.student_kind).to_uppercase()
        )));
    }
    // the network's sizes and the schedule, before anything is allocated for them
    let network = match meta.student_kind {
        StudentKind::Ddpm => meta.unet.as_ref().map(UnetConfig::validate),
        StudentKind::Mlp => meta.mlp.as_ref().map(MlpConfig::validate),
    };
    for checked in [
        network.unwrap_or(Ok(())),
        meta.scheduler.validate(),
        meta.normalizer.validate(),
    ] {
        if let Err(ModelError::InvalidConfig { field, reason }) = checked {
            return Err(bad(format!("field `{field}`: {reason}")));
        }
        checked?;
    }
    // weight files are files of the checkpoint folder: plain names, never a path elsewhere
    for (field, name) in [
        ("files.model_weights", &meta.files.model_weights),
        ("files.inference_weights", &meta.files.inference_weights),
        ("files.optimizer_state", &meta.files.optimizer_state),
    ] {
        let plain =
            !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0']);
        if !plain {
            return Err(bad(format!(
                "field `{field}`: `{name}` must be the name of a file in the checkpoint folder, not a path"
            )));
        }
    }
    let hashes_ok = meta.files.sha256.values().all(|h| {
        h.len() == 64
            && h.bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    });
    if !hashes_ok {
        return Err(bad(
            "field `files.sha256`: every hash must be 64 lowercase hex digits".into(),
        ));
    }
    if meta.format_version >= 2 {
        if let Some(name) = meta.files.unhashed_files().first() {
            return Err(bad(format!(
                "field `files.sha256`: records no SHA-256 of {name}, which `files` names (format \
                 version {} records one for every weight file): the checkpoint was edited; \
                 retrain it or restore its checkpoint.json",
                meta.format_version
            )));
        }
    }
    Ok(meta)
}

/// Reads a `checkpoint.json` (or the one in a directory) as the inference view plus the
/// trainer's record `T`, both checked: a malformed record is refused naming its field.
pub fn read_checkpoint_record<T: DeserializeOwned>(
    path: &Path,
) -> Result<(CheckpointMeta, T), ModelError> {
    let json_path = checkpoint_json_path(path);
    let text = read_checkpoint_text(&json_path)?;
    let meta = parse_checkpoint_meta(&text, &json_path)?;
    let mut deserializer = serde_json::Deserializer::from_str(&text);
    let training: T = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let field = e.path().to_string();
        ModelError::Checkpoint {
            path: json_path.clone(),
            reason: format!("field `{field}`: {}", e.into_inner()),
        }
    })?;
    Ok((meta, training))
}

/// Writes `dir/checkpoint.json` atomically, the commit marker of a checkpoint: `meta` with the
/// trainer's record `training` flattened beside it (their field names must differ).
pub fn write_checkpoint_json<T: Serialize>(
    dir: &Path,
    meta: &CheckpointMeta,
    training: &T,
) -> Result<PathBuf, ModelError> {
    let json_path = dir.join(CHECKPOINT_FILE);
    let record = CheckpointRecordOut { meta, training };
    cgd_io::write_json_atomically(&json_path, &record, cgd_io::JsonLayout::Pretty)?;
    Ok(json_path)
}

/// The file name of epoch `epoch`'s weights of one kind (`model`, `inference`, `optimizer`).
pub fn weight_file_name(prefix: &str, epoch: usize) -> String {
    format!("{prefix}-e{epoch:04}.bpk")
}

/// The three weight file names of epoch `epoch`, without hashes yet.
pub fn epoch_files(epoch: usize) -> CheckpointFiles {
    CheckpointFiles::new(
        weight_file_name("model", epoch),
        weight_file_name("inference", epoch),
        weight_file_name("optimizer", epoch),
    )
}

/// Saves `module`'s weights (burnpack) to `path`.
pub fn write_weights<M: Module>(module: M, path: &Path) -> Result<(), ModelError> {
    module
        .save_file(path)
        .map_err(|e| ModelError::io(path, std::io::Error::other(e.to_string())))
}

/// Writes `dir/losses.csv` atomically: one row per epoch report.
pub fn write_losses_csv(dir: &Path, reports: &[EpochReport]) -> Result<(), ModelError> {
    let mut text = String::from("epoch,train_loss,valid_loss,lr,wall_s\n");
    for r in reports {
        let valid = r.valid_loss.map(|v| format!("{v:.9}")).unwrap_or_default();
        text.push_str(&format!(
            "{},{:.9},{},{:e},{:.3}\n",
            r.epoch, r.train_loss, valid, r.lr, r.wall_s
        ));
    }
    write_atomic(&dir.join(LOSSES_CSV), text.as_bytes())
}

/// Removes the weight files of earlier epochs from `dir`, keeping those `keep` names.
pub fn remove_stale_weights(dir: &Path, keep: &CheckpointFiles) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let ours = ["model-e", "inference-e", "optimizer-e"]
            .iter()
            .any(|p| name.starts_with(p))
            && name.ends_with(".bpk");
        if ours
            && name != keep.model_weights
            && name != keep.inference_weights
            && name != keep.optimizer_state
        {
            // a file that will not go is harmless: checkpoint.json names the live ones
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Writes `dir/envelope.json` atomically.
pub fn write_envelope(dir: &Path, envelope: &ObservationEnvelope) -> Result<(), ModelError> {
    let path = dir.join(ENVELOPE_FILE);
    Ok(cgd_io::write_json_atomically(
        &path,
        envelope,
        cgd_io::JsonLayout::Pretty,
    )?)
}

/// Parses the bytes of an `envelope.json` (read from the file `path`, named in errors).
pub fn parse_envelope(bytes: &[u8], path: &Path) -> Result<ObservationEnvelope, ModelError> {
    serde_json::from_slice(bytes).map_err(|source| ModelError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Loads burnpack weights (the bytes of the file `path`) into `module`, turning every failure
/// into a [`ModelError`] that names the file.
pub(crate) fn load_weights_bytes<M: Module>(
    module: M,
    path: &Path,
    bytes: &[u8],
) -> Result<M, ModelError> {
    let mismatch = |reason: String| ModelError::WeightsMismatch {
        path: path.to_path_buf(),
        reason: cgd_io::one_line(&reason),
    };
    let record =
        burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| mismatch(e.to_string()))?;
    module
        .try_load_record(record)
        .map_err(|e| mismatch(e.to_string()))
}

/// Reads the burnpack weights file `path` into `module`.
pub fn load_weights<M: Module>(module: M, path: &Path) -> Result<M, ModelError> {
    if !path.exists() {
        return Err(ModelError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "weights file missing"),
        ));
    }
    let bytes =
        cgd_io::read_limited(path, cgd_io::MAX_DATA_BYTES).map_err(|e| ModelError::io(path, e))?;
    load_weights_bytes(module, path, &bytes)
}

/// Builds the student `meta` describes from the bytes of its inference weights (the file
/// `weights_path`); `json_path` names its checkpoint.json in errors.
pub(crate) fn build_student(
    meta: &CheckpointMeta,
    json_path: &Path,
    weights_path: &Path,
    weights: &[u8],
    device: &Device,
) -> Result<Student, ModelError> {
    Ok(match meta.student_kind {
        StudentKind::Ddpm => {
            let cfg = meta.unet.clone().unwrap_or_default_unet();
            cfg.validate().map_err(|e| ModelError::Checkpoint {
                path: json_path.to_path_buf(),
                reason: e.to_string(),
            })?;
            let model = load_weights_bytes(
                crate::locked_init(device, |d| cfg.init(d)),
                weights_path,
                weights,
            )?;
            Student::Ddpm(DdpmPolicy::new(
                model,
                cfg,
                &meta.scheduler,
                meta.normalizer.clone(),
                device,
            )?)
        }
        StudentKind::Mlp => {
            let cfg = meta.mlp.clone().unwrap_or_else(MlpConfig::new);
            cfg.validate().map_err(|e| ModelError::Checkpoint {
                path: json_path.to_path_buf(),
                reason: e.to_string(),
            })?;
            let model = load_weights_bytes(
                crate::locked_init(device, |d| cfg.init(d)),
                weights_path,
                weights,
            )?;
            Student::Mlp(MlpPolicy::new(model, cfg, meta.normalizer.clone())?)
        }
    })
}

trait UnwrapUnet {
    fn unwrap_or_default_unet(self) -> UnetConfig;
}

impl UnwrapUnet for Option<UnetConfig> {
    fn unwrap_or_default_unet(self) -> UnetConfig {
        self.unwrap_or_else(UnetConfig::new)
    }
}

/// Writes `bytes` to `path` atomically, with the workspace's one atomic writer.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    cgd_io::write_atomically(path, bytes).map_err(|e| ModelError::io(path, e))
}

#[cfg(test)]
mod tests;
