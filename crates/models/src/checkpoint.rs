//! Checkpoints on disk and loading a trained student.
//!
//! A checkpoint directory holds, per completed epoch `E` (older ones are removed):
//! `model-eEEEE.bpk` (training weights), `inference-eEEEE.bpk` (what inference loads: the EMA
//! weights for the DDPM, the trained weights for the MLP), `optimizer-eEEEE.bpk` (AdamW state)
//! and `checkpoint.json`, written last (temp file + rename) as the commit marker naming them
//! and recording each one's SHA-256: a weight file whose bytes differ is refused on load
//! (checkpoints written before the hashes were recorded load without the check).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::ddpm::DdpmPolicy;
use crate::error::ModelError;
use crate::location::CheckpointSource;
use crate::mlp::{MlpConfig, MlpPolicy};
use crate::normalizer::Normalizer;
use crate::scheduler::DdpmSchedulerConfig;
use crate::train::{EpochReport, StudentKind, TrainConfig};
use crate::unet::UnetConfig;

/// Name of the commit-marker file.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// Version of the checkpoint layout.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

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
    /// SHA-256 (64 lowercase hex digits) of each file above, keyed by its name; empty in
    /// checkpoints written before hashes were recorded (those load without the check).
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
    /// have; a file without a recorded hash passes.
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

    /// Whether checkpoint.json records no hashes (an older checkpoint).
    pub fn unhashed(&self) -> bool {
        self.sha256.is_empty()
    }
}

/// Everything `checkpoint.json` records.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// The whole training configuration.
    pub train_config: TrainConfig,
    /// Hash of the data set the student was trained on.
    pub dataset_hash: String,
    /// Completed epochs.
    pub epoch: usize,
    /// Optimisation steps made.
    pub global_step: u64,
    /// EMA updates made (DDPM).
    pub ema_updates: u64,
    /// One report per completed epoch.
    pub losses: Vec<EpochReport>,
    /// The weight files.
    pub files: CheckpointFiles,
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

/// Reads and checks `checkpoint.json`.
pub fn read_checkpoint_meta(path: &Path) -> Result<CheckpointMeta, ModelError> {
    let json_path = checkpoint_json_path(path);
    let text = std::fs::read_to_string(&json_path).map_err(|e| ModelError::io(&json_path, e))?;
    parse_checkpoint_meta(&text, &json_path)
}

/// Parses and checks the text of a `checkpoint.json`; `json_path` names it in errors. The
/// format version is read first, so that a checkpoint from a newer cgd is refused as such
/// rather than for a field this build does not know.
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
    match version
        .format_version
        .as_ref()
        .and_then(serde_json::Value::as_u64)
    {
        Some(v) if v == u64::from(CHECKPOINT_FORMAT_VERSION) => {}
        Some(v) if v > u64::from(CHECKPOINT_FORMAT_VERSION) => {
            return Err(bad(format!(
                "field `format_version`: {v} is newer than this build of cgd reads \
                 ({CHECKPOINT_FORMAT_VERSION}): update cgd to load it"
            )))
        }
        _ => {
            return Err(bad(format!(
                "field `format_version`: must be {CHECKPOINT_FORMAT_VERSION}, got {}",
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
    Ok(meta)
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
pub(crate) fn load_weights<M: Module>(module: M, path: &Path) -> Result<M, ModelError> {
    if !path.exists() {
        return Err(ModelError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "weights file missing"),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| ModelError::io(path, e))?;
    load_weights_bytes(module, path, &bytes)
}

/// Loads the student of a checkpoint directory (or its `checkpoint.json`) for inference on
/// `device`. Names of shipped checkpoints are resolved by [`CheckpointSource::resolve`], not here.
pub fn load_student(checkpoint: &Path, device: &Device) -> Result<Student, ModelError> {
    load_student_with_meta(checkpoint, device).map(|(s, _)| s)
}

/// [`load_student`] plus the checkpoint's metadata (data set hash, epoch, training config).
pub fn load_student_with_meta(
    checkpoint: &Path,
    device: &Device,
) -> Result<(Student, CheckpointMeta), ModelError> {
    CheckpointSource::Directory(checkpoint.to_path_buf()).load_student_with_meta(device)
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
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(128))]
        /// Random mutations of a shipped checkpoint.json never panic: each is accepted or
        /// refused naming the file.
        #[test]
        fn mutated_checkpoint_metadata_is_accepted_or_refused(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            let text = include_str!("../../../checkpoints/ddpm/checkpoint.json");
            let mutated = cgd_io::mutate(text, &operations);
            if let Err(e) = parse_checkpoint_meta(&mutated, Path::new("m/checkpoint.json")) {
                let e = e.to_string();
                proptest::prop_assert!(e.contains("m/checkpoint.json"), "{}", e);
            }
        }

        /// Random mutations of the shipped training config (its `[train]` table) never panic.
        #[test]
        fn mutated_train_configs_are_accepted_or_refused(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            #[derive(Deserialize)]
            #[allow(dead_code)]
            struct Run {
                #[serde(default)]
                train: TrainConfig,
            }
            let text = include_str!("../../../configs/ddpm.toml");
            let mutated = cgd_io::mutate(text, &operations);
            match cgd_io::parse_toml::<Run>(&mutated, "m.toml") {
                Ok(run) => {
                    let _ = run.train.validate();
                }
                Err(e) => {
                    let e = e.to_string();
                    proptest::prop_assert!(e.starts_with("m.toml"), "{}", e);
                    proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
                }
            }
        }
    }

    #[test]
    fn shipped_checkpoints_record_their_weight_hashes_and_match_them() {
        for dir in ["ddpm", "mlp", "ddpm-flight", "mlp-flight"] {
            let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../checkpoints")
                .join(dir);
            let meta = read_checkpoint_meta(&dir).unwrap();
            assert_eq!(meta.files.sha256.len(), 3);
            for name in [
                &meta.files.model_weights,
                &meta.files.inference_weights,
                &meta.files.optimizer_state,
            ] {
                meta.files.verify(&dir, name).unwrap();
            }
        }
    }

    #[test]
    fn a_changed_weight_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("w.bpk"), b"weights").unwrap();
        let mut files = CheckpointFiles::new("w.bpk".into(), "w.bpk".into(), "w.bpk".into());
        files.record_hashes(dir.path()).unwrap();
        files.verify(dir.path(), "w.bpk").unwrap();
        std::fs::write(dir.path().join("w.bpk"), b"weighty").unwrap();
        let e = files.verify(dir.path(), "w.bpk").unwrap_err().to_string();
        assert!(e.contains("w.bpk") && e.contains("corrupted"), "{e}");
        // no recorded hash: no check
        CheckpointFiles::new("w.bpk".into(), "w.bpk".into(), "w.bpk".into())
            .verify(dir.path(), "w.bpk")
            .unwrap();
    }
}
