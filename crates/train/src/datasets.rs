//! From expert data sets (MCAP, whole or sharded) to training [`Example`]s: each solved
//! scenario's observation, demonstrations and costs, in scenario order, with the data sets'
//! combined hash.
//!
//! `datasets` takes files and glob patterns; the shards of one data set (`cgd generate
//! --shard K/N`) must all be given, each once, and train as the unsharded file would.

use std::path::{Path, PathBuf};

use crate::data::Example;
use crate::error::TrainError;

fn dataset_error(e: cgd_dataset::DatasetError) -> TrainError {
    TrainError::Dataset(e.to_string())
}

/// One data-set file read for training: its examples, its part of which
/// data set, and its SHA-256.
struct FileExamples {
    examples: Vec<Example>,
    part: Option<cgd_dataset::DatasetPart>,
    hash: String,
}

/// Reads one data set and converts its records into examples (skipping scenarios the expert
/// could not solve). A missing file is refused with the hint to generate it; one that is
/// truncated or unfinished is refused unless `allow_truncated`, and then used with a warning.
fn read_examples(path: &Path, allow_truncated: bool) -> Result<FileExamples, TrainError> {
    if !path.exists() {
        return Err(TrainError::Dataset(format!(
            "field `datasets`: {} does not exist; run `cgd generate --config CONFIG` first \
             with the data-set config whose `output` it is (e.g. configs/dataset.toml)",
            path.display()
        )));
    }
    let dataset = cgd_dataset::read_dataset(path).map_err(dataset_error)?;
    let incomplete = if dataset.truncated {
        Some("truncated (the file ends inside a record: its writer was killed)")
    } else if dataset.metadata.is_none() {
        Some("unfinished (no `cgd.dataset` record: its writer did not finish)")
    } else {
        None
    };
    if let Some(what) = incomplete {
        if !allow_truncated {
            return Err(TrainError::Dataset(format!(
                "{}: {what}, {} whole records; rerun `cgd generate` with its config to \
                 finish it, or pass --allow-truncated to train on them",
                path.display(),
                dataset.records.len()
            )));
        }
        eprintln!(
            "warning: {} is {what}; using its {} whole records (--allow-truncated)",
            path.display(),
            dataset.records.len()
        );
    }
    let part = dataset.part();
    let mut examples = Vec::new();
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
    }
    Ok(FileExamples {
        examples,
        part,
        hash: cgd_dataset::file_hash(path).map_err(dataset_error)?,
    })
}

/// Converts the data sets `entries` name into examples. An entry is a file or a glob pattern
/// (`datasets/id-train.shard-*-of-4.mcap`, expanded in name order; one that matches nothing is
/// refused). The shards of one data set must be all there, each once (a missing, repeated or
/// overlapping shard is refused); they are read in scenario order at the place of the first,
/// so that N shards train exactly as the unsharded file. `max_scenarios` keeps the first
/// solved scenarios in that order. Returns the examples and the data
/// sets' hash (their SHA-256s joined by `+`, in reading order).
pub fn examples_from_datasets(
    entries: &[PathBuf],
    max_scenarios: Option<usize>,
    allow_truncated: bool,
) -> Result<(Vec<Example>, String), TrainError> {
    let files = cgd_dataset::expand_dataset_paths(entries)
        .map_err(|e| TrainError::Dataset(format!("field `datasets`: {e}")))?;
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
    let order = cgd_dataset::order_dataset_parts(&parts)
        .map_err(|e| TrainError::Dataset(format!("field `datasets`: {e}")))?;
    let mut slots: Vec<Option<FileExamples>> = read.into_iter().map(Some).collect();
    let mut examples = Vec::new();
    let mut hashes = Vec::new();
    for i in order {
        let Some(file) = slots[i].take() else {
            continue;
        };
        hashes.push(file.hash);
        examples.extend(file.examples);
    }
    if let Some(m) = max_scenarios {
        examples.truncate(m);
    }
    if examples.is_empty() {
        return Err(TrainError::Dataset(format!(
            "field `datasets`: no solved scenario in {files:?}"
        )));
    }
    Ok((examples, hashes.join("+")))
}
