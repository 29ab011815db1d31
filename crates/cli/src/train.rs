//! `cgd train`: reads a run config (data sets, output folder, the student's training config),
//! turns expert demonstrations into training examples, trains, and keeps a loss CSV (written
//! by the trainer), a PNG loss curve and the training envelope beside each checkpoint.
//!
//! `datasets` takes files and glob patterns; the shards of one data set (`cgd generate
//! --shard K/N`) must all be given, each once, and train as the unsharded file would.
//!
//! Nothing is written before everything was checked: the config, every data set (present,
//! whole unless `--allow-truncated`, its shards complete), the trainer's own checks, and the output folder (a
//! checkpoint there is continued only with `--resume` and replaced only with `--overwrite`).
//! The folder is locked for the whole run, so a second `train` into it is refused at once.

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

/// What `cgd train` was asked on the command line.
pub struct TrainArgs<'a> {
    pub config: &'a Path,
    pub out: Option<&'a Path>,
    pub resume: bool,
    pub overwrite: bool,
    pub allow_truncated: bool,
    pub device: Device,
}

/// One data-set file read for training: its examples and observations, its part of which
/// data set, and its SHA-256.
struct FileExamples {
    examples: Vec<Example>,
    observations: Vec<Vec<f64>>,
    part: Option<cgd_dataset::DatasetPart>,
    hash: String,
}

/// Reads one data set and converts its records into examples (skipping scenarios the expert
/// could not solve). A missing file is refused with the hint to generate it; one that is
/// truncated or unfinished is refused unless `allow_truncated`, and then used with a warning.
fn read_examples(path: &Path, allow_truncated: bool) -> anyhow::Result<FileExamples> {
    if !path.exists() {
        return Err(anyhow!(
            "field `datasets`: {} does not exist; run `cgd generate --config CONFIG` first \
             with the data-set config whose `output` it is (e.g. configs/dataset.toml)",
            path.display()
        ));
    }
    let dataset = cgd_dataset::read_dataset(path)?;
    let incomplete = if dataset.truncated {
        Some("truncated (the file ends inside a record: its writer was killed)")
    } else if dataset.metadata.is_none() {
        Some("unfinished (no `cgd.dataset` record: its writer did not finish)")
    } else {
        None
    };
    if let Some(what) = incomplete {
        if !allow_truncated {
            return Err(anyhow!(
                "{}: {what}, {} whole records; rerun `cgd generate` with its config to \
                 finish it, or pass --allow-truncated to train on them",
                path.display(),
                dataset.records.len()
            ));
        }
        eprintln!(
            "warning: {} is {what}; using its {} whole records (--allow-truncated)",
            path.display(),
            dataset.records.len()
        );
    }
    let part = dataset.part();
    let mut examples = Vec::new();
    let mut observations = Vec::new();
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
    }
    Ok(FileExamples {
        examples,
        observations,
        part,
        hash: cgd_dataset::file_hash(path)?,
    })
}

/// Converts the data sets `entries` name into examples. An entry is a file or a glob pattern
/// (`datasets/id-train.shard-*-of-4.mcap`, expanded in name order; one that matches nothing is
/// refused). The shards of one data set must be all there, each once (a missing, repeated or
/// overlapping shard is refused); they are read in scenario order at the place of the first,
/// so that N shards train exactly as the unsharded file. `max_scenarios` keeps the first
/// solved scenarios in that order. Returns the examples, their observations and the data
/// sets' hash (their SHA-256s joined by `+`, in reading order).
pub fn examples_from_datasets(
    entries: &[PathBuf],
    max_scenarios: Option<usize>,
    allow_truncated: bool,
) -> anyhow::Result<(Vec<Example>, Vec<Vec<f64>>, String)> {
    let files =
        cgd_dataset::expand_dataset_paths(entries).map_err(|e| anyhow!("field `datasets`: {e}"))?;
    let mut read = Vec::with_capacity(files.len());
    for path in &files {
        read.push(read_examples(path, allow_truncated)?);
    }
    // files that record no identity (a partial file cut before its first message) hold no
    // scenario: they stand alone
    let parts: Vec<(String, cgd_dataset::DatasetPart)> = files
        .iter()
        .zip(&read)
        .enumerate()
        .map(|(i, (path, r))| {
            let part = r.part.clone().unwrap_or(cgd_dataset::DatasetPart {
                name: path.display().to_string(),
                set_identity: format!("<no identity: file {i}>"),
                scenarios: 0,
                shard: None,
            });
            (path.display().to_string(), part)
        })
        .collect();
    let order =
        cgd_dataset::order_dataset_parts(&parts).map_err(|e| anyhow!("field `datasets`: {e}"))?;
    let mut slots: Vec<Option<FileExamples>> = read.into_iter().map(Some).collect();
    let mut examples = Vec::new();
    let mut observations = Vec::new();
    let mut hashes = Vec::new();
    for i in order {
        let Some(file) = slots[i].take() else {
            continue;
        };
        hashes.push(file.hash);
        examples.extend(file.examples);
        observations.extend(file.observations);
    }
    if let Some(m) = max_scenarios {
        examples.truncate(m);
        observations.truncate(m);
    }
    if examples.is_empty() {
        return Err(anyhow!("no solved scenario in {:?}", files));
    }
    Ok((examples, observations, hashes.join("+")))
}

/// Refuses an output folder that holds a checkpoint unless the run continues it (`resume`)
/// or was told to replace it (`overwrite`).
fn check_output_folder(out: &Path, resume: bool, overwrite: bool) -> anyhow::Result<()> {
    let json = out.join(cgd_models::checkpoint::CHECKPOINT_FILE);
    if json.exists() && !resume && !overwrite {
        let epoch = cgd_models::read_checkpoint_meta(&json)
            .map(|m| format!(" (epoch {})", m.epoch))
            .unwrap_or_default();
        return Err(anyhow!(
            "{}: already holds a checkpoint{epoch}; use --resume to continue it, --overwrite \
             to replace it, or --out for another folder",
            out.display()
        ));
    }
    Ok(())
}

pub fn train(args: TrainArgs<'_>) -> Result<(), Failure> {
    let config_path = args.config;
    let run: TrainRunConfig = crate::commands::read_toml(config_path)?;
    if run.datasets.is_empty() {
        return Err(anyhow!(
            "{}: field `datasets`: name at least one data set",
            config_path.display()
        )
        .into());
    }
    if run.max_scenarios == Some(0) {
        return Err(anyhow!(
            "{}: field `max_scenarios`: must be at least 1 (leave it out to use every scenario)",
            config_path.display()
        )
        .into());
    }
    let output = args
        .out
        .map_or_else(|| run.output.clone(), Path::to_path_buf);
    check_output_folder(&output, args.resume, args.overwrite)?;
    let (examples, observations, dataset_hash) =
        examples_from_datasets(&run.datasets, run.max_scenarios, args.allow_truncated)
            .map_err(|e| anyhow!("{}: {e}", config_path.display()))?;
    cgd_models::check_training(
        run.student,
        &run.train,
        &examples,
        &dataset_hash,
        &output,
        args.resume,
    )
    .map_err(|e| anyhow!("{}: {e}", config_path.display()))?;
    let envelope = ObservationEnvelope::from_observations(observations.iter().map(|o| &o[..]))
        .ok_or_else(|| anyhow!("empty training set"))?;
    let envelope_json = serde_json::to_string_pretty(&envelope).map_err(anyhow::Error::from)?;

    // Everything checked: from here on the folder is ours alone.
    let _lock = cgd_io::OutputLock::for_dir(&output).map_err(anyhow::Error::from)?;
    check_output_folder(&output, args.resume, args.overwrite)?;
    if args.overwrite && !args.resume {
        // the commit marker goes first: the folder holds no checkpoint until epoch 1 is in
        let json = output.join(cgd_models::checkpoint::CHECKPOINT_FILE);
        if json.exists() {
            std::fs::remove_file(&json).with_context(|| json.display().to_string())?;
        }
    }
    cgd_scenario::file::write_atomically(&output.join(ENVELOPE_FILE), envelope_json.as_bytes())
        .with_context(|| output.display().to_string())?;
    eprintln!(
        "training {:?} on {} scenarios ({} demonstrations) from {:?} into {}",
        run.student,
        examples.len(),
        examples
            .iter()
            .map(|e| e.demonstrations.len())
            .sum::<usize>(),
        run.datasets,
        output.display()
    );
    let training_device = cgd_models::training_device(&args.device);
    let loss_png = output.join("losses.png");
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
        &output,
        args.resume,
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
