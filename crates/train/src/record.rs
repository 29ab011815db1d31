//! The trainer's record in `checkpoint.json` (beside the inference view cgd-models owns), and
//! the checks on a checkpoint a run continues or an output folder it writes into.

use std::path::Path;

use cgd_models::checkpoint::{read_checkpoint_meta, read_checkpoint_record, CHECKPOINT_FILE};
use cgd_models::{CheckpointMeta, EpochReport, StudentKind};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::error::TrainError;

/// What the trainer writes into `checkpoint.json` beside the inference view, and reads back
/// to resume: the whole training configuration, the step and EMA counters, and every
/// epoch's report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainingRecord {
    /// The whole training configuration.
    pub train_config: TrainConfig,
    /// Optimisation steps made.
    pub global_step: u64,
    /// EMA updates made (DDPM).
    pub ema_updates: u64,
    /// One report per completed epoch.
    pub losses: Vec<EpochReport>,
}

/// The checkpoint in `out_dir` a resumed run continues (none when there is none): refused
/// unless it holds the same student, data set and configuration (only `epochs` may change)
/// and its training weights and optimiser state are intact.
pub(crate) fn resume_meta(
    kind: StudentKind,
    config: &TrainConfig,
    dataset_hash: &str,
    out_dir: &Path,
) -> Result<Option<(CheckpointMeta, TrainingRecord)>, TrainError> {
    let json_path = out_dir.join(CHECKPOINT_FILE);
    if !json_path.exists() {
        return Ok(None);
    }
    let (meta, record): (CheckpointMeta, TrainingRecord) = read_checkpoint_record(&json_path)?;
    let bad = |reason: String| TrainError::Checkpoint {
        path: json_path.clone(),
        reason,
    };
    if meta.student_kind != kind {
        return Err(bad(format!(
            "holds a {:?} student, asked to train {kind:?}",
            meta.student_kind
        )));
    }
    if meta.dataset_hash != dataset_hash {
        return Err(bad(format!(
            "data set hash {} differs from {dataset_hash}",
            meta.dataset_hash
        )));
    }
    if record.train_config.without_epochs() != config.without_epochs() {
        return Err(bad(
            "training configuration differs (only `epochs` may change on resume)".into(),
        ));
    }
    for name in [
        &meta.files.model_weights,
        &meta.files.inference_weights,
        &meta.files.optimizer_state,
    ] {
        meta.files.verify(out_dir, name)?;
    }
    Ok(Some((meta, record)))
}

/// Refuses an output folder that holds a checkpoint unless the run continues it (`resume`)
/// or was told to replace it (`overwrite`).
pub fn check_output_folder(out: &Path, resume: bool, overwrite: bool) -> Result<(), TrainError> {
    let json = out.join(CHECKPOINT_FILE);
    if json.exists() && !resume && !overwrite {
        let epoch = read_checkpoint_meta(&json)
            .map(|m| format!(" (epoch {})", m.epoch))
            .unwrap_or_default();
        return Err(TrainError::Output {
            path: out.to_path_buf(),
            reason: format!(
                "already holds a checkpoint{epoch}; use --resume to continue it, --overwrite \
                 to replace it, or --out for another folder"
            ),
        });
    }
    Ok(())
}
