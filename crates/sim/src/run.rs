//! A whole simulation run: every row of a config over the same drawn worlds (episode `i` uses
//! seed `seed + i`), episodes in parallel under the frozen clock (one at a time under the wall
//! clock), each written as it finishes — `episodes/ROW/NNN.json` (the flight) then
//! `episodes/ROW/records/NNN.json` (its [`EpisodeRecord`], which marks it finished) — and the
//! summary `summary.md`, `summary.csv`, `summary.json`. `--resume` keeps every episode whose
//! record is there (same seed) and runs only the others; the config it ran with is kept in
//! `config.json` and a resumed run must match it (the episode count may change). With
//! `record_queries` every episode's agent-frame queries go to `episodes/ROW/queries/NNN.jsonl`
//! (before its record) and all of them, row by row and episode by episode, to `queries.jsonl`.
//! The numbers of each row and their rendering are in [`crate::summary`].

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::config::{Clock, SimConfig};
use crate::episode::{run_episode, EpisodeRecord, LocalPlanner};
use crate::flight::{write_json, FlightJson};
use crate::rows::{resolve_rows, select_rows};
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
    if options.resume {
        if let Ok(text) = std::fs::read_to_string(&config_path) {
            // a config this version cannot read (a field renamed since) is another config
            let same = match serde_json::from_str::<SimConfig>(&text) {
                Ok(earlier) => comparable(&earlier)? == comparable(config)?,
                Err(_) => false,
            };
            if !same {
                return Err(SimError::Resume(format!(
                    "{} was written by a run with a different config: resume with the same one, or start afresh without --resume",
                    config_path.display()
                )));
            }
        }
    }
    let rows = select_rows(resolve_rows(config)?, &options.rows)?;
    let l = &config.loop_;
    let episode_s = l.timeout_s + PREDICTION_HORIZON_S + 1.0;
    let worlds: Vec<(u64, World)> = (0..config.episodes)
        .map(|i| {
            let seed = config.seed + i as u64;
            draw_world(&config.world, i, seed, episode_s, l.path_segment_s, &source)
                .map(|w| (seed, w))
        })
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(out_dir).map_err(|source| SimError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    write_json(&config_path, config)?;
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
    let mut summaries = Vec::with_capacity(rows.len());
    for (row, todo) in rows.iter().zip(&todo) {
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
    let write = |name: &str, text: String| {
        let path = out_dir.join(name);
        cgd_scenario::file::write_atomically(&path, text.as_bytes())
            .map_err(|source| SimError::Io { path, source })
    };
    if l.record_queries {
        // every row's queries, episode by episode: the DAgger input of `cgd generate`
        let mut all = String::new();
        for row in &rows {
            for i in 0..config.episodes {
                let path = queries_path(out_dir, &row.slug, i);
                all.push_str(
                    &std::fs::read_to_string(&path)
                        .map_err(|source| SimError::Io { path, source })?,
                );
            }
        }
        write("queries.jsonl", all)?;
    }
    write("summary.md", report.markdown())?;
    write("summary.csv", report.csv())?;
    write_json(&out_dir.join("summary.json"), &report)?;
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
