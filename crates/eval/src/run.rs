//! `run_eval`: every row of a table over the same scenarios (rows run by [`crate::query`]),
//! then `table.md`, `table.csv`, `summary.json` ([`crate::report`]) and
//! `plans/<NN>-<label>.json`, all replaced together or none; then the `plans/<NN>-*.json` an
//! earlier run left that this one did not write (other rows or labels) are removed, so the
//! folder holds one run's table and plans.
//!
//! Timing mode (`timing = true`, the default) runs every query one after another inside a
//! one-thread rayon pool, so that neither the students' kernels nor anything else spreads a
//! query over several cores: the computation column is then the wall time of one whole
//! query on one thread (docs/evaluation.md#protocol). With `timing = false` the scenarios of a row run in
//! parallel (one planner per worker) and the computation column only shows what it cost.
//! Each checkpoint is loaded once; its planner is reused across rows with `set_config`.
//!
//! With `best_known` on, the high-effort expert ([`crate::best_known`]) plans every scenario
//! after the rows, in the same timing mode, and `best_known.csv` is written with the rest; a
//! run without it removes the `best_known.csv` an earlier run left.

use std::path::{Path, PathBuf};

use cgd_metrics::PlanJson;
use cgd_models::CheckpointSource;
use cgd_scenario::{Distribution, DistributionConfig, Scenario};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::best_known::{
    best_known, best_known_csv, row_gap, run_high_effort, summarize_best_known,
};
use crate::config::{EvalConfig, RowConfig};
use crate::output::slug;
use crate::query::{
    kind_name, run_expert_row, run_student_row, student_label, PlannerCache, IGNORE_PLANS,
};
use crate::report::{EvalReport, RowReport};
use crate::stats::{summarize, QueryRecord};
use crate::EvalError;

/// The scenarios of a table: `(seed, scenario)` for `first_seed .. first_seed + count`.
pub(crate) fn sample_scenarios(
    distribution: Distribution,
    first_seed: u64,
    count: usize,
) -> Result<Vec<(u64, Scenario)>, EvalError> {
    let sampler = DistributionConfig::default();
    (0..count as u64)
        .map(|i| {
            let seed = first_seed + i;
            sampler
                .sample(distribution, seed)
                .map(|s| (seed, s))
                .map_err(|source| EvalError::Scenario { seed, source })
        })
        .collect()
}

/// A progress bar over `total` queries, hidden when `show` is false.
pub(crate) fn progress_bar(total: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:40}] {pos}/{len} queries, eta {eta} — {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Runs `work` on a one-thread rayon pool when `single_thread`, else directly.
pub(crate) fn on_one_thread<R: Send>(
    single_thread: bool,
    work: impl FnOnce() -> R + Send,
) -> Result<R, EvalError> {
    if !single_thread {
        return Ok(work());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .thread_name(|_| "cgd-eval-timing".into())
        .build()
        .map_err(|e| EvalError::Other(format!("cannot build the one-thread pool: {e}")))?;
    Ok(pool.install(work))
}

/// Stages `value` as JSON (pretty when `pretty`) for `path`.
pub(crate) fn stage_json<T: Serialize>(
    staged: &mut cgd_io::StagedOutputs,
    path: &Path,
    value: &T,
    pretty: bool,
) -> Result<(), EvalError> {
    let text = if pretty {
        serde_json::to_string_pretty(value)
    } else {
        serde_json::to_string(value)
    }
    .map_err(|e| EvalError::Serialize {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(staged.write(path, text.as_bytes())?)
}

/// Removes the `plans/<NN>-*.json` files in `out_dir` that are not among `written` (relative
/// to `out_dir`): an earlier run's rows.
fn remove_stale_plans(out_dir: &Path, written: &[String]) -> Result<(), EvalError> {
    let dir = out_dir.join("plans");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let bytes = name.as_bytes();
        let ours = name.len() > 8
            && bytes[..2].iter().all(u8::is_ascii_digit)
            && bytes[2] == b'-'
            && name.ends_with(".json");
        if ours && !written.iter().any(|w| w == &format!("plans/{name}")) {
            std::fs::remove_file(entry.path()).map_err(|source| EvalError::Io {
                path: entry.path(),
                source,
            })?;
        }
    }
    Ok(())
}

/// Runs every row of `config` over the same scenarios and writes the table into `out_dir`.
pub fn run_eval(
    config: &EvalConfig,
    out_dir: &Path,
    progress: bool,
) -> Result<EvalReport, EvalError> {
    let source = Path::new("<eval config>");
    config.validate(source)?;
    let mut staged = cgd_io::StagedOutputs::new();
    let scenarios = sample_scenarios(config.distribution, config.first_seed, config.scenarios)?;
    let high_effort = config.best_known_expert();
    let queries = (config.rows.len() + usize::from(high_effort.is_some())) * scenarios.len();
    let bar = progress_bar(queries as u64, progress);
    let (mut rows, high_effort) = on_one_thread(config.timing, || {
        let rows = run_rows(config, &scenarios, out_dir, &bar, &mut staged)?;
        let high_effort = match high_effort {
            Some(base) => {
                let queries = run_high_effort(&base, &scenarios, !config.timing, &bar)?;
                Some((base, queries))
            }
            None => None,
        };
        Ok::<_, EvalError>((rows, high_effort))
    })??;
    bar.finish_and_clear();
    let best_known = high_effort.map(|(base, queries)| {
        let labelled: Vec<(&str, &[QueryRecord])> = rows
            .iter()
            .map(|r| (r.label.as_str(), r.queries.as_slice()))
            .collect();
        summarize_best_known(base, best_known(&labelled, queries))
    });
    if let Some(best) = &best_known {
        for row in &mut rows {
            row.best_known = Some(row_gap(&row.queries, &best.scenarios));
        }
    }
    let report = EvalReport {
        title: config.title.clone(),
        distribution: config.distribution,
        first_seed: config.first_seed,
        scenarios: config.scenarios,
        timing: config.timing,
        rows,
        config: config.clone(),
        best_known,
    };
    staged.write(&out_dir.join("table.md"), report.markdown().as_bytes())?;
    staged.write(&out_dir.join("table.csv"), report.csv().as_bytes())?;
    stage_json(&mut staged, &out_dir.join("summary.json"), &report, true)?;
    let best_known_file = out_dir.join(BEST_KNOWN_FILE);
    if let Some(best) = &report.best_known {
        staged.write(&best_known_file, best_known_csv(best).as_bytes())?;
    }
    staged.commit()?;
    let written: Vec<String> = report.rows.iter().map(|r| r.plans_file.clone()).collect();
    remove_stale_plans(out_dir, &written)?;
    if report.best_known.is_none() {
        remove_stale_file(&best_known_file)?;
    }
    Ok(report)
}

/// The per-scenario best known costs, in the output folder.
pub const BEST_KNOWN_FILE: &str = "best_known.csv";

/// Removes `path` when it is a regular file an earlier run left (a run without the best
/// known reference leaves no `best_known.csv` of another run).
fn remove_stale_file(path: &Path) -> Result<(), EvalError> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.is_file() => std::fs::remove_file(path).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        }),
        _ => Ok(()),
    }
}

fn run_rows(
    config: &EvalConfig,
    scenarios: &[(u64, Scenario)],
    out_dir: &Path,
    bar: &ProgressBar,
    staged: &mut cgd_io::StagedOutputs,
) -> Result<Vec<RowReport>, EvalError> {
    let parallel = !config.timing;
    let mut cache = PlannerCache::new();
    let mut reports = Vec::with_capacity(config.rows.len());
    for (index, row) in config.rows.iter().enumerate() {
        let (label, kind, checkpoint, modules, start_step, outcomes) = match row {
            RowConfig::Expert { label, .. } => {
                let expert = config.expert_config(index).unwrap_or_default();
                let label = label.clone().unwrap_or_else(|| "Expert".into());
                bar.set_message(label.clone());
                let outcomes = run_expert_row(&expert, scenarios, parallel, &label, bar)?;
                (label, "expert".to_string(), None, None, None, outcomes)
            }
            RowConfig::Student {
                label,
                checkpoint,
                start_step,
                ..
            } => {
                let sampler = config
                    .sampler_config(index)
                    .ok_or_else(|| EvalError::Config {
                        path: PathBuf::from("<eval config>"),
                        field: format!("rows[{index}].modules"),
                        reason: "not a valid module list".into(),
                    })?;
                let modules = sampler.modules();
                let source =
                    CheckpointSource::resolve(checkpoint).map_err(|e| EvalError::Config {
                        path: PathBuf::from("<eval config>"),
                        field: format!("rows[{index}].checkpoint"),
                        reason: e.to_string(),
                    })?;
                let planner = cache.get(&source, sampler)?;
                let kind = planner.student().kind();
                let label = label
                    .clone()
                    .unwrap_or_else(|| student_label(kind, modules, *start_step));
                bar.set_message(label.clone());
                let outcomes = run_student_row(
                    planner,
                    &source,
                    scenarios,
                    parallel,
                    &label,
                    bar,
                    IGNORE_PLANS,
                )?;
                (
                    label,
                    kind_name(kind).to_string(),
                    Some(PathBuf::from(source.label())),
                    Some(modules),
                    *start_step,
                    outcomes,
                )
            }
        };
        let plans_file = format!("plans/{index:02}-{}.json", slug(&label));
        let (queries, plans): (Vec<QueryRecord>, Vec<Option<PlanJson>>) =
            outcomes.into_iter().unzip();
        let plans: Vec<PlanJson> = plans.into_iter().flatten().collect();
        stage_json(staged, &out_dir.join(&plans_file), &plans, false)?;
        reports.push(RowReport {
            index,
            label,
            kind,
            checkpoint,
            modules,
            start_step,
            stats: summarize(&queries),
            best_known: None,
            plans_file,
            queries,
        });
    }
    Ok(reports)
}
