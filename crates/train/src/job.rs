//! A whole training job as `cgd train` runs it: a run config (data sets, output folder, the
//! student's training config) → examples → checks → [`crate::train`] (the envelope, then the
//! epochs), with the loss curve drawn beside each checkpoint.
//!
//! Nothing is written before everything was checked: the config, every data set (present,
//! whole unless `allow_truncated`, its shards complete), the trainer's own checks, and the
//! output folder (a checkpoint there is continued only with `resume` and replaced only with
//! `overwrite`, and then only when the first epoch is saved: a run killed before that leaves
//! the old checkpoint as it was). The folder is locked for the whole run, so a second job into it is refused
//! at once.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use cgd_models::checkpoint::{read_checkpoint_record, CHECKPOINT_FILE, LOSSES_PNG};
use cgd_models::{EpochReport, StudentKind};
use serde::Deserialize;

use crate::config::TrainConfig;
use crate::datasets::examples_from_datasets;
use crate::error::TrainError;
use crate::record::{check_output_folder, TrainingRecord};
use crate::run::{check_training, train, TrainSummary};

/// One training run, as written in configs/ddpm.toml or configs/mlp.toml.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainRunConfig {
    /// "ddpm" or "mlp".
    pub student: StudentKind,
    /// Expert data sets (MCAP) to train on: files, or glob patterns of files such as
    /// `datasets/id-train.shard-*-of-4.mcap` (every shard of a data set, each once).
    pub datasets: Vec<PathBuf>,
    /// Checkpoint folder.
    pub output: PathBuf,
    /// Use at most this many scenarios (all when absent); at least 1.
    #[serde(default)]
    pub max_scenarios: Option<usize>,
    /// Everything the trainer needs (model sizes, schedule, optimiser, epochs, seed, split).
    #[serde(default)]
    pub train: TrainConfig,
}

impl TrainRunConfig {
    /// Checks the fields the trainer's own config does not cover.
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.datasets.is_empty() {
            return Err(TrainError::config("datasets", "name at least one data set"));
        }
        if self.max_scenarios == Some(0) {
            return Err(TrainError::config(
                "max_scenarios",
                "must be at least 1 (leave it out to use every scenario)",
            ));
        }
        Ok(())
    }
}

/// How a job treats the output folder and the data.
#[derive(Debug, Clone, Copy, Default)]
pub struct JobOptions {
    /// Continue the checkpoint in the folder (a fresh start when there is none).
    pub resume: bool,
    /// Replace the checkpoint in the folder.
    pub overwrite: bool,
    /// Train on the whole records of a truncated or unfinished data set, with a warning.
    pub allow_truncated: bool,
}

/// What a job is about to train on, reported before the first epoch.
#[derive(Debug, Clone)]
pub struct JobStart {
    /// Scenarios with at least one demonstration.
    pub scenarios: usize,
    /// Their demonstrations.
    pub demonstrations: usize,
    /// The checkpoint folder.
    pub output: PathBuf,
}

fn loss_row(report: &EpochReport) -> cgd_viz::LossRow {
    cgd_viz::LossRow {
        epoch: report.epoch,
        train_loss: report.train_loss,
        valid_loss: report.valid_loss,
    }
}

/// Runs a training job into `output`. `on_start` is called once everything is checked,
/// `on_epoch` after each epoch's checkpoint (the loss curve is already redrawn then).
pub fn run_job(
    run: &TrainRunConfig,
    output: &Path,
    options: JobOptions,
    device: &Device,
    on_start: &mut dyn FnMut(&JobStart),
    on_epoch: &mut dyn FnMut(&EpochReport),
) -> Result<TrainSummary, TrainError> {
    run.validate()?;
    check_output_folder(output, options.resume, options.overwrite)?;
    let (examples, dataset_hash) =
        examples_from_datasets(&run.datasets, run.max_scenarios, options.allow_truncated)?;
    check_training(
        run.student,
        &run.train,
        &examples,
        &dataset_hash,
        output,
        options.resume,
    )?;

    // Everything checked: from here on the folder is ours alone.
    let _lock = cgd_io::OutputLock::for_dir(output).map_err(TrainError::Lock)?;
    check_output_folder(output, options.resume, options.overwrite)?;
    // With `overwrite` the checkpoint in the folder stays, whole, until the first epoch's
    // checkpoint.json replaces it (`train` writes beside it under names it does not use).
    on_start(&JobStart {
        scenarios: examples.len(),
        demonstrations: examples.iter().map(|e| e.demonstrations.len()).sum(),
        output: output.to_path_buf(),
    });
    let loss_png = output.join(LOSSES_PNG);
    // a resumed run's curve starts with the epochs already trained
    let earlier: Vec<EpochReport> = match options.resume && output.join(CHECKPOINT_FILE).exists() {
        true => read_checkpoint_record::<TrainingRecord>(output)
            .map(|(_, record)| record.losses)
            .unwrap_or_default(),
        false => Vec::new(),
    };
    let mut rows: Vec<cgd_viz::LossRow> = earlier.iter().map(loss_row).collect();
    let mut draw_and_report = |report: &EpochReport| {
        rows.retain(|r| r.epoch < report.epoch);
        rows.push(loss_row(report));
        // the picture is a convenience: losses.csv (already written) holds the numbers
        if let Err(e) = cgd_viz::plot_loss_curve(&loss_png, &rows) {
            eprintln!("warning: loss curve: {e}");
        }
        on_epoch(report);
    };
    train(
        run.student,
        &run.train,
        &examples,
        &dataset_hash,
        output,
        options.resume,
        device,
        &mut draw_and_report,
    )
}
