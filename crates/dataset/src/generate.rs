//! Generating a data set: scenario `i` is sampled with [`scenario_seed`]`(seed, i)`, the expert
//! runs on a rayon pool, and each scenario's message is written in index order (out-of-order
//! results wait in a buffer), so that a seed always gives the same bytes.
//!
//! Durability and resumption: the file is written as `<output>.partial`, one zstd chunk per
//! scenario (its `/demonstrations` and `/scene` messages), flushed to the OS after each, so a
//! killed run loses at most the scenarios in flight. A restart with the same config reads the
//! partial's whole messages (a truncated MCAP yields each whole chunk, then an end-of-file
//! error), rewrites them into a fresh partial that replaces the old one by rename, and goes on
//! from the first missing index. When every scenario is in, the `cgd.dataset` metadata record
//! and the summary are written, the file is synced and renamed to the output.
//!
//! A shard (`shard = "K/N"`, [`crate::shard`]) is the same run over its block of indices only,
//! into its own file: each scenario is drawn, planned and written exactly as in the whole run.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use cgd_expert::{ExpertError, ExpertOutcome};
use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::iter::{ParallelBridge, ParallelIterator};

use crate::config::DatasetConfig;
use crate::read::{scan, DatasetMetadata, METADATA_NAME};
use crate::record::{
    message_schema, ScenarioMessage, ScenarioRecord, Status, DEMONSTRATIONS_TOPIC, SCENE_TOPIC,
    SCHEMA_NAME, SCHEMA_VERSION,
};
use crate::DatasetError;

/// The expert as the generator sees it (tests pass a fake one).
pub type Planner<'a> = dyn Fn(&Scenario) -> Result<ExpertOutcome, ExpertError> + Sync + 'a;

pub use crate::record::CONFIG_KEY;

const NANOS_PER_SECOND: u64 = 1_000_000_000;

/// What one call to [`generate`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateSummary {
    pub output: PathBuf,
    pub scenarios: usize,
    pub solved: usize,
    pub infeasible: usize,
    pub demonstrations: usize,
    /// Scenarios recovered from an interrupted run's partial file.
    pub resumed: usize,
    /// The output already held this data set: nothing was done.
    pub already_complete: bool,
    /// Sum of the expert's wall time over the scenarios solved in this call (s).
    pub expert_time_s: f64,
    /// Wall time of this call (s).
    pub elapsed_s: f64,
}

/// The sampler seed of scenario `index` of a data set with master seed `seed`:
/// `splitmix64(splitmix64(seed) ^ index)`.
pub fn scenario_seed(seed: u64, index: u64) -> u64 {
    splitmix64(splitmix64(seed) ^ index)
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Generates (or finishes, or recognises as done) the data set of `config` with the expert of
/// `cgd-expert`; `progress` shows a progress bar on a terminal.
pub fn generate(config: &DatasetConfig, progress: bool) -> Result<GenerateSummary, DatasetError> {
    let expert = config.expert.clone();
    generate_with_planner(config, progress, &move |scenario: &Scenario| {
        cgd_expert::plan(scenario, &expert)
    })
}

/// One scenario, ready to write.
struct Encoded {
    index: u64,
    demonstrations: Vec<u8>,
    scene: Vec<u8>,
    status: Status,
    demos: usize,
    expert_time_s: f64,
}

/// The scene of one scenario: every demonstration, the cheapest highlighted, stamped at the
/// scenario's log time.
fn scene_bytes(index: u64, scenario: &Scenario, trajectories: &[Trajectory]) -> Vec<u8> {
    let highlight = (!trajectories.is_empty()).then_some(0);
    cgd_viz::foxglove::scene_update_at(scenario, trajectories, highlight, 0.0, index as f64)
        .to_string()
        .into_bytes()
}

/// Scenario `index`: drawn from the distribution with its seed, or (`flight`) line
/// `⌊index · lines / scenarios⌋` of the queries file, whose number is then its "seed".
fn scenario_of(
    config: &DatasetConfig,
    queries: Option<&[Scenario]>,
    index: u64,
) -> Result<(u64, Scenario), DatasetError> {
    match queries {
        Some(lines) => {
            let line = (index as u128 * lines.len() as u128 / config.scenarios as u128) as usize;
            lines
                .get(line)
                .map(|s| (line as u64, s.clone()))
                .ok_or_else(|| DatasetError::Scenario {
                    index,
                    message: format!("the queries file has no line {line}"),
                })
        }
        None => {
            let seed = scenario_seed(config.seed, index);
            config
                .scenario
                .sample(config.distribution, seed)
                .map(|s| (seed, s))
                .map_err(|e| DatasetError::Scenario {
                    index,
                    message: e.to_string(),
                })
        }
    }
}

fn run_one(
    config: &DatasetConfig,
    queries: Option<&[Scenario]>,
    planner: &Planner<'_>,
    index: u64,
) -> Result<Encoded, DatasetError> {
    let (seed, scenario) = scenario_of(config, queries, index)?;
    let started = Instant::now();
    let outcome = match planner(&scenario) {
        Ok(outcome) => Ok(outcome),
        Err(ExpertError::Infeasible { reason, stats }) => Err((reason, stats)),
        Err(e) => {
            return Err(DatasetError::Expert {
                index,
                message: e.to_string(),
            })
        }
    };
    let expert_time_s = started.elapsed().as_secs_f64();
    let message = ScenarioMessage::new(index, seed, config.distribution, &scenario, &outcome)?;
    let trajectories: Vec<Trajectory> = match &outcome {
        Ok(o) => o
            .demonstrations
            .iter()
            .map(|d| d.trajectory.clone())
            .collect(),
        Err(_) => Vec::new(),
    };
    let demonstrations = serde_json::to_vec(&message).map_err(|e| DatasetError::Expert {
        index,
        message: format!("encoding the message: {e}"),
    })?;
    Ok(Encoded {
        index,
        demonstrations,
        scene: scene_bytes(index, &scenario, &trajectories),
        status: message.status,
        demos: message.demonstrations.len(),
        expert_time_s,
    })
}

/// The MCAP being written, with its channels and running counts.
struct PartialWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    demonstrations_channel: u16,
    scene_channel: u16,
    written: usize,
    solved: usize,
    infeasible: usize,
    demonstrations: usize,
}

impl PartialWriter {
    fn create(path: &Path, identity_toml: &str) -> Result<Self, DatasetError> {
        let shown = path.display().to_string();
        let mcap_err = |e: mcap::McapError| DatasetError::McapWrite {
            path: shown.clone(),
            message: e.to_string(),
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| DatasetError::Io {
                path: parent.display().to_string(),
                source: e,
            })?;
        }
        let file = File::create(path).map_err(|e| DatasetError::Io {
            path: shown.clone(),
            source: e,
        })?;
        let mut writer = mcap::Writer::with_options(
            BufWriter::new(file),
            mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                // single-threaded zstd: the same bytes on every machine
                .compression_threads(0)
                .profile("cgd"),
        )
        .map_err(mcap_err)?;
        let demonstrations_schema = writer
            .add_schema(
                SCHEMA_NAME,
                "jsonschema",
                message_schema().to_string().as_bytes(),
            )
            .map_err(mcap_err)?;
        let scene_schema =
            cgd_viz::foxglove::add_scene_update_schema(&mut writer).map_err(mcap_err)?;
        let channel_metadata: BTreeMap<String, String> = [
            (CONFIG_KEY.to_string(), identity_toml.to_string()),
            ("schema_version".to_string(), SCHEMA_VERSION.to_string()),
        ]
        .into_iter()
        .collect();
        let demonstrations_channel = writer
            .add_channel(
                demonstrations_schema,
                DEMONSTRATIONS_TOPIC,
                "json",
                &channel_metadata,
            )
            .map_err(mcap_err)?;
        let scene_channel = writer
            .add_channel(scene_schema, SCENE_TOPIC, "json", &BTreeMap::new())
            .map_err(mcap_err)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            demonstrations_channel,
            scene_channel,
            written: 0,
            solved: 0,
            infeasible: 0,
            demonstrations: 0,
        })
    }

    fn mcap_err(&self) -> impl Fn(mcap::McapError) -> DatasetError + '_ {
        move |e| DatasetError::McapWrite {
            path: self.path.display().to_string(),
            message: e.to_string(),
        }
    }

    /// Writes one scenario (both topics, one chunk) and flushes it to the OS.
    fn write_scenario(
        &mut self,
        index: u64,
        demonstrations: &[u8],
        scene: &[u8],
        status: Status,
        demos: usize,
    ) -> Result<(), DatasetError> {
        let time_ns = index.saturating_mul(NANOS_PER_SECOND);
        let sequence = index as u32;
        let result = (|| {
            self.writer.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.demonstrations_channel,
                    sequence,
                    log_time: time_ns,
                    publish_time: time_ns,
                },
                demonstrations,
            )?;
            self.writer.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.scene_channel,
                    sequence,
                    log_time: time_ns,
                    publish_time: time_ns,
                },
                scene,
            )?;
            self.writer.flush()
        })();
        result.map_err(self.mcap_err())?;
        self.written += 1;
        match status {
            Status::Solved => self.solved += 1,
            Status::Infeasible => self.infeasible += 1,
        }
        self.demonstrations += demos;
        Ok(())
    }

    /// Writes the metadata and the summary, syncs the file and renames it to `output`.
    fn finish(mut self, metadata: &DatasetMetadata, output: &Path) -> Result<(), DatasetError> {
        let shown = self.path.display().to_string();
        let mcap_err = |e: mcap::McapError| DatasetError::McapWrite {
            path: shown.clone(),
            message: e.to_string(),
        };
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: metadata.to_map(),
            })
            .map_err(mcap_err)?;
        self.writer.finish().map_err(mcap_err)?;
        let io = |e: std::io::Error| DatasetError::Io {
            path: shown.clone(),
            source: e,
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&self.path, output).map_err(|e| DatasetError::Io {
            path: output.display().to_string(),
            source: e,
        })
    }
}

/// Whole scenarios `first..first + k` of an interrupted run's partial file, re-encoded for
/// writing.
fn recover_partial(
    partial: &Path,
    identity_toml: &str,
    first: u64,
) -> Result<Vec<Encoded>, DatasetError> {
    let source = partial.display().to_string();
    let bytes = match cgd_io::read_limited(partial, crate::read::MAX_DATASET_BYTES) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => {
            return Err(DatasetError::Io {
                path: source,
                source: e,
            })
        }
    };
    let scan = scan(&bytes, &source, true)?;
    let mut recovered = Vec::with_capacity(scan.messages.len());
    for raw in scan.messages {
        if raw.channel_metadata.get(CONFIG_KEY).map(String::as_str) != Some(identity_toml) {
            return Err(DatasetError::PartialMismatch { path: source });
        }
        if raw.message.index != first + recovered.len() as u64 {
            break;
        }
        let record: ScenarioRecord = raw.message.to_record(&source)?;
        let trajectories: Vec<Trajectory> = record
            .demonstrations
            .iter()
            .map(|d| d.trajectory.clone())
            .collect();
        recovered.push(Encoded {
            index: record.index,
            scene: scene_bytes(record.index, &record.scenario, &trajectories),
            demonstrations: raw.bytes,
            status: raw.message.status,
            demos: raw.message.demonstrations.len(),
            expert_time_s: 0.0,
        });
    }
    Ok(recovered)
}

fn progress_bar(enabled: bool, total: usize, position: usize) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:40.cyan/blue}] {pos}/{len} scenarios  {per_sec}  ETA {eta}  {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_position(position as u64);
    bar.reset_eta();
    bar
}

/// [`generate`] with any planner (tests use a fast fake).
pub fn generate_with_planner(
    config: &DatasetConfig,
    progress: bool,
    planner: &Planner<'_>,
) -> Result<GenerateSummary, DatasetError> {
    let started = Instant::now();
    config.validate("<dataset config>")?;
    let queries = config.load_queries()?;
    // a flight data set is also tied to the bytes of its queries file
    let identity = match &queries {
        Some((_, sha)) => format!("{}# queries sha256 {sha}\n", config.identity_toml()?),
        None => config.identity_toml()?,
    };
    let queries = queries.map(|(scenarios, _)| scenarios);
    let output = config.output_path();
    let partial = config.partial_path();
    // a shard writes its block of the whole data set's indices, each under its own index
    let range = config.scenario_range();
    let total = (range.end - range.start) as usize;
    // a pipe or device at the output is refused before it is opened (reading it could block)
    for path in [&output, &partial] {
        if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
            return Err(DatasetError::Config {
                path: path.display().to_string(),
                message: "is not a regular file (a folder, a named pipe or a device): name a \
                          file as `output`"
                    .into(),
            });
        }
    }
    // one writer at a time: held until this call returns, released by the OS if it is killed
    let _lock =
        cgd_io::OutputLock::for_file(&output).map_err(|e| DatasetError::Locked(e.to_string()))?;

    if output.exists() {
        let shown = output.display().to_string();
        let existing = crate::read::read_dataset(&output)?;
        let same = match &existing.metadata {
            Some(m) => m.made_with(&identity),
            None => false,
        };
        return match existing.metadata {
            Some(m) if same && !existing.truncated && existing.records.len() == total => {
                Ok(GenerateSummary {
                    output,
                    scenarios: m.scenarios,
                    solved: m.solved,
                    infeasible: m.infeasible,
                    demonstrations: m.demonstrations,
                    resumed: 0,
                    already_complete: true,
                    expert_time_s: 0.0,
                    elapsed_s: started.elapsed().as_secs_f64(),
                })
            }
            _ => Err(DatasetError::OutputExists {
                path: shown,
                reason: if existing.truncated || existing.metadata.is_none() {
                    format!(
                        "it is truncated ({} whole records, no `{METADATA_NAME}` record: an \
                         interrupted writer left it)",
                        existing.records.len()
                    )
                } else if same {
                    "it is incomplete".to_string()
                } else {
                    "it was made with a different config".to_string()
                },
            }),
        };
    }

    // Recover an interrupted run, rewrite its scenarios into a fresh partial, replace the old.
    let recovered = recover_partial(&partial, &identity, range.start)?;
    let resumed = recovered.len().min(total);
    let fresh = {
        let mut name = partial
            .file_name()
            .map(|n| n.to_os_string())
            .unwrap_or_default();
        name.push(format!(".{}.new", std::process::id()));
        partial.with_file_name(name)
    };
    let mut writer = PartialWriter::create(&fresh, &identity)?;
    for e in recovered.iter().take(total) {
        writer.write_scenario(e.index, &e.demonstrations, &e.scene, e.status, e.demos)?;
    }
    drop(recovered);
    std::fs::rename(&fresh, &partial).map_err(|e| DatasetError::Io {
        path: partial.display().to_string(),
        source: e,
    })?;
    writer.path = partial.clone();

    let bar = progress_bar(progress, total, resumed);
    let mut expert_time_s = 0.0;
    if resumed < total {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads.unwrap_or(0))
            .build()
            .map_err(|e| DatasetError::Threads(e.to_string()))?;
        let cancel = AtomicBool::new(false);
        let (sender, receiver) = mpsc::channel::<Result<Encoded, (u64, DatasetError)>>();
        let mut failure: Option<DatasetError> = None;
        std::thread::scope(|scope| {
            let cancel = &cancel;
            scope.spawn(move || {
                pool.install(|| {
                    (range.start + resumed as u64..range.end)
                        .par_bridge()
                        .for_each_with(sender, |sender, index| {
                            if cancel.load(Ordering::Relaxed) {
                                return;
                            }
                            let result = run_one(config, queries.as_deref(), planner, index)
                                .map_err(|e| (index, e));
                            // the receiver only goes away once every worker has stopped
                            let _ = sender.send(result);
                        });
                });
            });
            let mut pending: HashMap<u64, Encoded> = HashMap::new();
            let mut next = range.start + resumed as u64;
            for result in receiver {
                if failure.is_some() {
                    continue;
                }
                match result {
                    Ok(encoded) => {
                        pending.insert(encoded.index, encoded);
                    }
                    Err((_, e)) => {
                        cancel.store(true, Ordering::Relaxed);
                        failure = Some(e);
                        continue;
                    }
                }
                while let Some(e) = pending.remove(&next) {
                    if let Err(err) = writer.write_scenario(
                        e.index,
                        &e.demonstrations,
                        &e.scene,
                        e.status,
                        e.demos,
                    ) {
                        cancel.store(true, Ordering::Relaxed);
                        failure = Some(err);
                        break;
                    }
                    expert_time_s += e.expert_time_s;
                    next += 1;
                    bar.set_position(next - range.start);
                    bar.set_message(format!(
                        "{} solved, {} infeasible",
                        writer.solved, writer.infeasible
                    ));
                }
            }
        });
        if let Some(e) = failure {
            bar.abandon();
            return Err(e);
        }
    }
    bar.finish();

    if writer.written != total {
        return Err(DatasetError::Incomplete {
            path: partial.display().to_string(),
            written: writer.written,
            expected: total,
        });
    }
    let metadata = DatasetMetadata {
        name: config.name.clone(),
        distribution: config.distribution,
        // without `threads`, so that the file does not depend on the thread count
        config_toml: identity.clone(),
        seed: config.seed,
        scenarios: writer.written,
        solved: writer.solved,
        infeasible: writer.infeasible,
        demonstrations: writer.demonstrations,
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        schema_version: SCHEMA_VERSION,
    };
    let summary = GenerateSummary {
        output: output.clone(),
        scenarios: writer.written,
        solved: writer.solved,
        infeasible: writer.infeasible,
        demonstrations: writer.demonstrations,
        resumed,
        already_complete: false,
        expert_time_s,
        elapsed_s: 0.0,
    };
    writer.finish(&metadata, &output)?;
    Ok(GenerateSummary {
        elapsed_s: started.elapsed().as_secs_f64(),
        ..summary
    })
}
