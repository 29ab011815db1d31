//! `cgd train`: reads a run config and runs the training job of cgd-train on it (data sets →
//! examples → checks → envelope → epochs, a checkpoint, `losses.csv` and `losses.png` per
//! epoch), printing what it trains on and a summary. Everything is checked before anything
//! is written; see [`cgd_train::job`].

use std::path::Path;

use anyhow::anyhow;
use cgd_models::Device;
use cgd_train::{JobOptions, TrainError, TrainRunConfig};

use crate::Failure;

/// What `cgd train` was asked on the command line.
pub struct TrainArgs<'a> {
    pub config: &'a Path,
    pub out: Option<&'a Path>,
    pub resume: bool,
    pub overwrite: bool,
    pub allow_truncated: bool,
    pub device: Device,
}

/// A training error as one line: those about the run config's content name the config file
/// first; those about the output folder or a file already name it.
fn named(config_path: &Path, e: TrainError) -> anyhow::Error {
    match e {
        TrainError::InvalidConfig { .. }
        | TrainError::Dataset(_)
        | TrainError::Data { .. }
        | TrainError::Checkpoint { .. }
        | TrainError::Model(cgd_models::ModelError::InvalidConfig { .. }) => {
            anyhow!("{}: {e}", config_path.display())
        }
        other => anyhow!(other),
    }
}

pub fn train(args: TrainArgs<'_>) -> Result<(), Failure> {
    let config_path = args.config;
    let run: TrainRunConfig = cgd_io::read_toml(config_path).map_err(anyhow::Error::from)?;
    let output = args
        .out
        .map_or_else(|| run.output.clone(), Path::to_path_buf);
    let options = JobOptions {
        resume: args.resume,
        overwrite: args.overwrite,
        allow_truncated: args.allow_truncated,
    };
    let started = std::time::Instant::now();
    let mut on_start = |start: &cgd_train::JobStart| {
        eprintln!(
            "training {:?} on {} scenarios ({} demonstrations) from {:?} into {}",
            run.student,
            start.scenarios,
            start.demonstrations,
            run.datasets,
            start.output.display()
        );
    };
    let summary = cgd_train::run_job(
        &run,
        &output,
        options,
        &args.device,
        &mut on_start,
        &mut |_| {},
    )
    .map_err(|e| named(config_path, e))?;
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
