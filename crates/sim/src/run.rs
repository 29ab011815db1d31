//! A whole simulation run: every row of a config over the same drawn worlds (episode `i` uses
//! seed `seed + i`), episodes in parallel under the frozen clock (one at a time under the wall
//! clock), each written as it finishes — `episodes/ROW/NNN.json` (the flight) then
//! `episodes/ROW/records/NNN.json` (its [`EpisodeRecord`], which marks it finished) — and the
//! summary `summary.md`, `summary.csv`, `summary.json` (replaced together, or not at all).
//! The config a folder's episodes were run with is kept in `config.json`, and its SHA-256 (of
//! the resolved config without the episode count and output folder) in `config.sha256`.
//! `--resume` keeps every episode whose record is there (same seed) and runs only the others;
//! it is refused when the folder's config differs (the episode count may change), and with
//! `--rows` the summary keeps the other rows, from their records. A fresh run (no `--resume`)
//! first clears what an earlier run left (`episodes/`, `queries.jsonl`, the summaries, the
//! config record), so that a folder never mixes two configs' episodes. With
//! `record_queries` every episode's agent-frame queries go to `episodes/ROW/queries/NNN.jsonl`
//! (before its record) and all of them, row by row and episode by episode, to `queries.jsonl`.
//! The numbers of each row and their rendering are in [`crate::summary`].

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::config::{Clock, SimConfig};
use crate::episode::{run_episode, EpisodeRecord, LocalPlanner};
use crate::flight::{write_json, FlightJson};
use crate::rows::{resolve_rows, selected_rows, Row};
use crate::summary::{summarize, SimReport};
use crate::world::{draw_world, World, PREDICTION_HORIZON_S};
use crate::SimError;

/// How a run is done (the CLI's flags).
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Keep finished episodes of an earlier run in the same folder.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Run only these rows: indices, slugs or labels (all when empty).
    pub rows: Vec<String>,
    /// Also draw each episode (`episodes/ROW/NNN.png`).
    pub plot: bool,
    /// Also write each episode's Foxglove scene (`episodes/ROW/NNN.mcap`).
    pub mcap: bool,
    /// The config's file name, for errors (`<sim config>` when empty).
    pub config_name: String,
}

fn record_path(out_dir: &Path, slug: &str, index: usize) -> PathBuf {
    out_dir
        .join("episodes")
        .join(slug)
        .join("records")
        .join(format!("{index:03}.json"))
}

fn flight_path(out_dir: &Path, slug: &str, index: usize) -> PathBuf {
    out_dir
        .join("episodes")
        .join(slug)
        .join(format!("{index:03}.json"))
}

/// The agent-frame queries of one episode (with `record_queries`): one scenario JSON per line.
fn queries_path(out_dir: &Path, slug: &str, index: usize) -> PathBuf {
    out_dir
        .join("episodes")
        .join(slug)
        .join("queries")
        .join(format!("{index:03}.jsonl"))
}

/// The finished episode's record, if `--resume` may keep it (with `record_queries`, only if
/// its queries were recorded too).
fn finished(
    out_dir: &Path,
    slug: &str,
    index: usize,
    seed: u64,
    record_queries: bool,
) -> Option<EpisodeRecord> {
    let text = std::fs::read_to_string(record_path(out_dir, slug, index)).ok()?;
    let record: EpisodeRecord = serde_json::from_str(&text).ok()?;
    let flight = flight_path(out_dir, slug, index);
    let queries = !record_queries || queries_path(out_dir, slug, index).exists();
    (record.index == index && record.seed == seed && flight.exists() && queries).then_some(record)
}

/// Scenarios as JSON lines (the scenario file format, one per line).
fn scenario_lines(scenarios: &[cgd_scenario::Scenario]) -> Result<String, SimError> {
    let mut text = String::new();
    for s in scenarios {
        let line = serde_json::to_string(&cgd_scenario::file::ScenarioJson::from_scenario(s))
            .map_err(|e| SimError::Serialize {
                path: PathBuf::from("queries.jsonl"),
                message: e.to_string(),
            })?;
        text.push_str(&line);
        text.push('\n');
    }
    Ok(text)
}

/// The config as a resumed run compares it (the episode count and output may differ).
fn comparable(config: &SimConfig) -> Result<serde_json::Value, SimError> {
    let mut c = config.clone();
    c.episodes = 0;
    c.output = PathBuf::new();
    serde_json::to_value(&c).map_err(|e| SimError::Serialize {
        path: PathBuf::from("config.json"),
        message: e.to_string(),
    })
}

/// The SHA-256 of the config as a resumed run compares it ([`comparable`], as JSON): what
/// `config.sha256` records.
pub fn config_sha256(config: &SimConfig) -> Result<String, SimError> {
    let text = serde_json::to_string(&comparable(config)?).map_err(|e| SimError::Serialize {
        path: PathBuf::from(CONFIG_SHA256),
        message: e.to_string(),
    })?;
    Ok(cgd_io::sha256_bytes(text.as_bytes()))
}

/// Where a run's folder records its config's hash.
const CONFIG_SHA256: &str = "config.sha256";

/// What a run writes at the top of its folder (besides `episodes/`): what a fresh run clears.
const RUN_FILES: [&str; 6] = [
    "summary.md",
    "summary.csv",
    "summary.json",
    "queries.jsonl",
    "config.json",
    CONFIG_SHA256,
];

/// Refuses to resume in `out_dir` unless what it records (`config.sha256`, `config.json`)
/// is `config`, and refuses any run into a folder that holds episodes but no record of the
/// config they were run with (not a folder `cgd simulate` wrote).
fn check_folder(
    config: &SimConfig,
    hash: &str,
    out_dir: &Path,
    resume: bool,
) -> Result<(), SimError> {
    let config_path = out_dir.join("config.json");
    let hash_path = out_dir.join(CONFIG_SHA256);
    let differs = || {
        SimError::Resume(format!(
            "{}: its episodes were run with a different config: resume with the same config, or \
             start afresh without --resume (which clears them)",
            out_dir.display()
        ))
    };
    let recorded = config_path.exists() || hash_path.exists();
    if !recorded && out_dir.join("episodes").exists() {
        return Err(SimError::Io {
            path: out_dir.to_path_buf(),
            source: std::io::Error::other(
                "holds episodes/ but no config.json: not a folder `cgd simulate` wrote; name \
                 another --out",
            ),
        });
    }
    if !resume {
        return Ok(());
    }
    if let Ok(text) = std::fs::read_to_string(&hash_path) {
        if text.trim() != hash {
            return Err(differs());
        }
    }
    if let Ok(text) = std::fs::read_to_string(&config_path) {
        // a config this version cannot read (a field renamed since) is another config
        let same = match serde_json::from_str::<SimConfig>(&text) {
            Ok(earlier) => comparable(&earlier)? == comparable(config)?,
            Err(_) => false,
        };
        if !same {
            return Err(differs());
        }
    }
    Ok(())
}

/// Removes what an earlier run left in `out_dir` (its episodes, summaries and config record).
fn clear_earlier_run(out_dir: &Path) -> Result<(), SimError> {
    let gone = |path: PathBuf, result: std::io::Result<()>| match result {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(SimError::Io { path, source: e }),
        _ => Ok(()),
    };
    let episodes = out_dir.join("episodes");
    gone(episodes.clone(), std::fs::remove_dir_all(&episodes))?;
    for name in RUN_FILES {
        let path = out_dir.join(name);
        gone(path.clone(), std::fs::remove_file(&path))?;
    }
    Ok(())
}

/// The finished episodes `0..k` of a row this run does not run (a `--rows` resume): the
/// longest run of them from episode 0.
fn earlier_records(
    out_dir: &Path,
    row: &Row,
    worlds: &[(u64, World)],
    record_queries: bool,
) -> Vec<EpisodeRecord> {
    worlds
        .iter()
        .enumerate()
        .map_while(|(i, (seed, _))| finished(out_dir, &row.slug, i, *seed, record_queries))
        .collect()
}

/// Runs every (selected) row of `config` and writes the episodes and the summary into
/// `out_dir`.
pub fn run_simulation(
    config: &SimConfig,
    out_dir: &Path,
    options: &RunOptions,
) -> Result<SimReport, SimError> {
    let source = if options.config_name.is_empty() {
        "<sim config>".to_string()
    } else {
        options.config_name.clone()
    };
    config.validate(Path::new(&source))?;
    let config_path = out_dir.join("config.json");
    let hash = config_sha256(config)?;
    check_folder(config, &hash, out_dir, options.resume)?;
    let all_rows = resolve_rows(config)?;
    let selected = selected_rows(&all_rows, &options.rows)?;
    let l = &config.loop_;
    let episode_s = l.timeout_s + PREDICTION_HORIZON_S + 1.0;
    let worlds: Vec<(u64, World)> = (0..config.episodes)
        .map(|i| {
            let seed = config.seed + i as u64;
            draw_world(&config.world, i, seed, episode_s, l.path_segment_s, &source)
                .map(|w| (seed, w))
        })
        .collect::<Result<_, _>>()?;
    // everything checked: from here on the folder is this run's
    if !options.resume {
        clear_earlier_run(out_dir)?;
    }
    std::fs::create_dir_all(out_dir).map_err(|source| SimError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    write_json(&config_path, config)?;
    let hash_path = out_dir.join(CONFIG_SHA256);
    cgd_io::write_atomically(&hash_path, format!("{hash}\n").as_bytes()).map_err(|source| {
        SimError::Io {
            path: hash_path.clone(),
            source,
        }
    })?;
    let rows: Vec<&Row> = all_rows
        .iter()
        .zip(&selected)
        .filter_map(|(row, &run)| run.then_some(row))
        .collect();
    let mut todo: Vec<Vec<usize>> = Vec::with_capacity(rows.len());
    for row in &rows {
        todo.push(
            (0..config.episodes)
                .filter(|&i| {
                    !(options.resume
                        && finished(out_dir, &row.slug, i, worlds[i].0, l.record_queries).is_some())
                })
                .collect(),
        );
    }
    let total: usize = todo.iter().map(Vec::len).sum();
    let bar = progress_bar(total as u64, options.progress);
    let mut summaries = Vec::with_capacity(all_rows.len());
    let mut todo_rows = todo.iter();
    for (row, &run) in all_rows.iter().zip(&selected) {
        if !run {
            // a row this run leaves alone keeps its place in the summary, from its records
            let records = earlier_records(out_dir, row, &worlds, l.record_queries);
            if options.resume && !records.is_empty() {
                summaries.push(summarize(row, &records));
            }
            continue;
        }
        let Some(todo) = todo_rows.next() else { break };
        bar.set_message(row.label.clone());
        let one = |planner: &mut Box<dyn LocalPlanner>, i: usize| -> Result<(), SimError> {
            let (seed, world) = &worlds[i];
            let episode = run_episode(world, l, planner.as_mut(), i, *seed);
            write_json(
                &flight_path(out_dir, &row.slug, i),
                &FlightJson::from_episode(&episode),
            )?;
            if options.plot {
                let figure = flight_path(out_dir, &row.slug, i).with_extension("png");
                let title = format!(
                    "{} — episode {i} ({}): {}",
                    row.label,
                    episode.record.families.join(", "),
                    episode.record.outcome.name()
                );
                crate::plot::plot_flight(&figure, &episode, &title)?;
            }
            if options.mcap {
                let scene = flight_path(out_dir, &row.slug, i).with_extension("mcap");
                crate::plot::write_flight_mcap(&scene, &episode)?;
            }
            if l.record_queries {
                let path = queries_path(out_dir, &row.slug, i);
                let text = scenario_lines(&episode.queries)?;
                cgd_scenario::file::write_atomically(&path, text.as_bytes())
                    .map_err(|source| SimError::Io { path, source })?;
            }
            write_json(&record_path(out_dir, &row.slug, i), &episode.record)?;
            bar.inc(1);
            Ok(())
        };
        let planner_error = |reason: String| SimError::Planner {
            context: row.label.clone(),
            reason,
        };
        match l.clock {
            Clock::Frozen => todo
                .par_iter()
                .map_init(
                    || row.maker.make(),
                    |planner, &i| match planner {
                        Ok(p) => one(p, i),
                        Err(e) => Err(planner_error(e.clone())),
                    },
                )
                .collect::<Result<Vec<()>, SimError>>()?,
            Clock::Wall => {
                let mut planner = row.maker.make().map_err(planner_error)?;
                todo.iter()
                    .map(|&i| one(&mut planner, i))
                    .collect::<Result<Vec<()>, SimError>>()?
            }
        };
        let mut records = Vec::with_capacity(config.episodes);
        for (i, (seed, _)) in worlds.iter().enumerate() {
            let record =
                finished(out_dir, &row.slug, i, *seed, l.record_queries).ok_or_else(|| {
                    SimError::Io {
                        path: record_path(out_dir, &row.slug, i),
                        source: std::io::Error::new(
                            std::io::ErrorKind::NotFound,
                            "the episode's record is missing or unreadable",
                        ),
                    }
                })?;
            records.push(record);
        }
        summaries.push(summarize(row, &records));
    }
    bar.finish_and_clear();
    let report = SimReport {
        title: config.title.clone(),
        episodes: config.episodes,
        seed: config.seed,
        warnings: config.warnings(),
        rows: summaries,
        config: config.clone(),
    };
    // the summaries (and the queries) replace the earlier ones together, or not at all
    let mut staged = cgd_io::StagedOutputs::new();
    if l.record_queries {
        // every summarised row's queries, episode by episode: the DAgger input of
        // `cgd generate`
        let mut all = String::new();
        for row in &report.rows {
            for i in 0..row.episodes {
                let path = queries_path(out_dir, &row.slug, i);
                all.push_str(
                    &std::fs::read_to_string(&path)
                        .map_err(|source| SimError::Io { path, source })?,
                );
            }
        }
        staged.write(&out_dir.join("queries.jsonl"), all.as_bytes())?;
    }
    staged.write(&out_dir.join("summary.md"), report.markdown().as_bytes())?;
    staged.write(&out_dir.join("summary.csv"), report.csv().as_bytes())?;
    let json = serde_json::to_string_pretty(&report).map_err(|e| SimError::Serialize {
        path: out_dir.join("summary.json"),
        message: e.to_string(),
    })?;
    staged.write(&out_dir.join("summary.json"), json.as_bytes())?;
    staged.commit()?;
    Ok(report)
}

fn progress_bar(total: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:40}] {pos}/{len} episodes, eta {eta} — {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}
