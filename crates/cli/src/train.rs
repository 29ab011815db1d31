//! `cgd train`: reads a run config (data sets, output folder, the student's training config),
//! turns expert demonstrations into training examples, trains, and keeps a loss CSV (written
//! by the trainer), a PNG loss curve and the training envelope beside each checkpoint.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use cgd_models::{Device, Example, StudentKind, TrainConfig};
use cgd_sampler::envelope::{ObservationEnvelope, ENVELOPE_FILE};
use serde::Deserialize;

use crate::Failure;

/// One training run, as written in configs/ddpm.toml or configs/mlp.toml.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainRunConfig {
    /// "ddpm" or "mlp".
    pub student: StudentKind,
    /// Expert data sets (MCAP) to train on.
    pub datasets: Vec<PathBuf>,
    /// Checkpoint folder.
    pub output: PathBuf,
    /// Use at most this many scenarios (all when absent).
    #[serde(default)]
    pub max_scenarios: Option<usize>,
    /// Everything the trainer needs (model sizes, schedule, optimiser, epochs, seed, split).
    #[serde(default)]
    pub train: TrainConfig,
}

/// Converts data-set records into examples (skipping scenarios the expert could not solve).
pub fn examples_from_datasets(
    paths: &[PathBuf],
    max_scenarios: Option<usize>,
) -> anyhow::Result<(Vec<Example>, Vec<Vec<f64>>, String)> {
    let mut examples = Vec::new();
    let mut observations = Vec::new();
    let mut hashes = Vec::new();
    for path in paths {
        let dataset = cgd_dataset::read_dataset(path)?;
        if dataset.truncated {
            eprintln!(
                "warning: {} is truncated; using its {} whole records",
                path.display(),
                dataset.records.len()
            );
        }
        hashes.push(cgd_dataset::file_hash(path)?);
        for record in dataset.records {
            if record.demonstrations.is_empty() {
                continue;
            }
            let demonstrations = record
                .demonstrations
                .iter()
                .map(|d| d.action.iter().map(|&v| v as f32).collect())
                .collect();
            examples.push(Example {
                observation: record.observation.iter().map(|&v| v as f32).collect(),
                demonstrations,
                costs: record.demonstrations.iter().map(|d| d.cost).collect(),
            });
            observations.push(record.observation);
            if max_scenarios.is_some_and(|m| examples.len() >= m) {
                break;
            }
        }
    }
    if examples.is_empty() {
        return Err(anyhow!("no solved scenario in {:?}", paths));
    }
    Ok((examples, observations, hashes.join("+")))
}

pub fn train(config_path: &Path, resume: bool, device: Device) -> Result<(), Failure> {
    let run: TrainRunConfig = crate::commands::read_toml(config_path)?;
    if run.datasets.is_empty() {
        return Err(anyhow!(
            "{}: field `datasets`: name at least one data set",
            config_path.display()
        )
        .into());
    }
    let (examples, observations, dataset_hash) =
        examples_from_datasets(&run.datasets, run.max_scenarios)
            .with_context(|| config_path.display().to_string())?;
    std::fs::create_dir_all(&run.output).with_context(|| run.output.display().to_string())?;
    let envelope = ObservationEnvelope::from_observations(observations.iter().map(|o| &o[..]))
        .ok_or_else(|| anyhow!("empty training set"))?;
    cgd_scenario::file::write_atomically(
        &run.output.join(ENVELOPE_FILE),
        serde_json::to_string_pretty(&envelope)
            .map_err(anyhow::Error::from)?
            .as_bytes(),
    )
    .with_context(|| run.output.display().to_string())?;
    eprintln!(
        "training {:?} on {} scenarios ({} demonstrations) from {:?} into {}",
        run.student,
        examples.len(),
        examples
            .iter()
            .map(|e| e.demonstrations.len())
            .sum::<usize>(),
        run.datasets,
        run.output.display()
    );
    let training_device = cgd_models::training_device(&device);
    let loss_png = run.output.join("losses.png");
    let mut rows: Vec<cgd_viz::LossRow> = Vec::new();
    let started = std::time::Instant::now();
    let mut on_epoch = |report: &cgd_models::EpochReport| {
        rows.push(cgd_viz::LossRow {
            epoch: report.epoch,
            train_loss: report.train_loss,
            valid_loss: report.valid_loss,
        });
        if let Err(e) = cgd_viz::plot_loss_curve(&loss_png, &rows) {
            eprintln!("warning: loss curve: {e}");
        }
    };
    let summary = cgd_models::train(
        run.student,
        &run.train,
        &examples,
        &dataset_hash,
        &run.output,
        resume,
        &training_device,
        &mut on_epoch,
    )
    .map_err(anyhow::Error::from)?;
    let last = summary.reports.last();
    println!(
        "trained {} epochs{} on {} of {} demonstrations in {:.1} s: train loss {:.5}, valid loss \
         {}; checkpoint {}",
        summary.epochs_completed,
        summary
            .resumed_from_epoch
            .map(|e| format!(" (resumed after epoch {e})"))
            .unwrap_or_default(),
        summary.demonstrations_used,
        summary.demonstrations_given,
        started.elapsed().as_secs_f64(),
        last.map_or(f64::NAN, |r| r.train_loss),
        last.and_then(|r| r.valid_loss)
            .map_or("-".into(), |v| format!("{v:.5}")),
        summary.checkpoint.display()
    );
    Ok(())
}
