//! `compare`: the same scenarios (seeds `0..scenarios`) through several checkpoints with the
//! same modules, side by side — cost mean / median, collisions %, violations %, failures,
//! median computation time (one query at a time on one thread), feasible rollouts per query
//! and mode coverage — written as `compare.md`, `compare.csv`, `compare.json` and a box plot
//! of the chosen plans' costs, `costs.png`.
//!
//! Mode coverage of a query is the number of distinct sides of the obstacle its feasible
//! rollouts pass on: the sign pattern (left/right, above/below the centre) of the offset
//! from the obstacle centre at the instant of closest approach, in the frame of the
//! start→goal line (see [`crate::stats::passing_side`]); so 0..=4 per query. The table
//! reports its mean over queries.

use std::path::{Path, PathBuf};

use cgd_sampler::{ModuleSet, Planner, SamplerConfig};
use cgd_scenario::Distribution;
use serde::Serialize;

use crate::output::{csv_line, csv_number, fmt_ms, fmt_opt, markdown_table};
use crate::run::{
    on_one_thread, progress_bar, run_student_row, sample_scenarios, student_label, write_json,
};
use crate::stats::{summarize, QueryRecord, RowStats};
use crate::{write_file, EvalError};

/// What `cgd compare` asks for.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareConfig {
    /// Checkpoint directories (or their `checkpoint.json`).
    pub checkpoints: Vec<PathBuf>,
    pub distribution: Distribution,
    /// The modules every checkpoint runs with.
    pub modules: ModuleSet,
    /// Scenarios, seeds `0..scenarios` (each also the noise seed of its query).
    pub scenarios: usize,
    /// Rollouts N per query.
    pub rollouts: usize,
}

/// One checkpoint's column of the comparison.
#[derive(Clone, Debug, Serialize)]
pub struct CompareRow {
    pub checkpoint: PathBuf,
    pub label: String,
    /// `ddpm` or `mlp`.
    pub kind: String,
    pub stats: RowStats,
    /// Cost of the chosen plan of every query that produced one, in scenario order.
    pub costs: Vec<f64>,
    pub queries: Vec<QueryRecord>,
}

/// The result of `compare` (also what `compare.json` holds).
#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    pub config: CompareConfig,
    pub rows: Vec<CompareRow>,
    /// The cost plot, when it could be drawn.
    pub plot: Option<PathBuf>,
    /// Why the cost plot is missing, if it is.
    pub plot_error: Option<String>,
}

impl CompareReport {
    /// The comparison in Markdown (what `compare.md` holds).
    pub fn markdown(&self) -> String {
        let c = &self.config;
        let mut out = format!(
            "## Checkpoint comparison — `{}`, modules `{}`\n\n{} scenarios (seeds 0..={}), N = {}; \
             cost = best of N per query; computation = median wall time of one query on one thread; \
             modes = distinct obstacle-passing sides among a query's feasible rollouts (mean).\n\n",
            c.distribution,
            c.modules.label(),
            c.scenarios,
            c.scenarios.saturating_sub(1),
            c.rollouts
        );
        let header = [
            "Checkpoint",
            "Student",
            "N",
            "Cost mean",
            "Cost median",
            "Colls. [%]",
            "Dyn. viol. [%]",
            "Failures",
            "Comp. median [ms]",
            "Feasible rollouts",
            "Modes",
        ];
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| {
                let s = &r.stats;
                vec![
                    r.checkpoint.display().to_string(),
                    r.label.clone(),
                    s.rollouts_max.to_string(),
                    fmt_opt(s.cost_mean, 1),
                    fmt_opt(s.cost_median, 1),
                    fmt_opt(s.collision_percent, 1),
                    fmt_opt(s.violation_percent, 1),
                    format!("{}/{}", s.failures, s.scenarios),
                    fmt_ms(s.computation_median_ms),
                    fmt_opt(s.feasible_rollouts_mean, 2),
                    fmt_opt(s.modes_mean, 2),
                ]
            })
            .collect();
        out.push_str(&markdown_table(&header, &rows));
        match (&self.plot, &self.plot_error) {
            (Some(p), _) => out.push_str(&format!("\nCost distributions: `{}`\n", p.display())),
            (None, Some(e)) => out.push_str(&format!("\nNo cost plot: {e}\n")),
            (None, None) => {}
        }
        out
    }

    /// The comparison as CSV (what `compare.csv` holds).
    pub fn csv(&self) -> String {
        let header = [
            "checkpoint",
            "label",
            "kind",
            "modules",
            "rollouts",
            "scenarios",
            "planned",
            "cost_mean",
            "cost_median",
            "cost_std",
            "cost_iqr",
            "collision_percent",
            "violation_percent",
            "failures",
            "computation_median_ms",
            "feasible_rollouts_mean",
            "modes_mean",
        ];
        let mut out = csv_line(&header);
        out.push('\n');
        for r in &self.rows {
            let s = &r.stats;
            let fields = vec![
                r.checkpoint.display().to_string(),
                r.label.clone(),
                r.kind.clone(),
                self.config.modules.label(),
                s.rollouts_max.to_string(),
                s.scenarios.to_string(),
                s.planned.to_string(),
                csv_number(s.cost_mean),
                csv_number(s.cost_median),
                csv_number(s.cost_std),
                csv_number(s.cost_iqr),
                csv_number(s.collision_percent),
                csv_number(s.violation_percent),
                s.failures.to_string(),
                csv_number(s.computation_median_ms),
                csv_number(s.feasible_rollouts_mean),
                csv_number(s.modes_mean),
            ];
            out.push_str(&csv_line(&fields));
            out.push('\n');
        }
        out
    }
}

/// Runs the same scenarios through every checkpoint and writes the comparison to `out_dir`.
pub fn compare(
    config: &CompareConfig,
    out_dir: &Path,
    progress: bool,
) -> Result<CompareReport, EvalError> {
    let bad = |field: String, reason: String| EvalError::Config {
        path: PathBuf::from("<compare arguments>"),
        field,
        reason,
    };
    if config.checkpoints.is_empty() {
        return Err(bad(
            "checkpoints".into(),
            "give at least one checkpoint".into(),
        ));
    }
    if config.scenarios == 0 {
        return Err(bad("scenarios".into(), "must be at least 1".into()));
    }
    if config.rollouts == 0 {
        return Err(bad("rollouts".into(), "must be at least 1".into()));
    }
    for (i, checkpoint) in config.checkpoints.iter().enumerate() {
        let json = cgd_models::checkpoint::checkpoint_json_path(checkpoint);
        if !json.is_file() {
            return Err(bad(
                format!("checkpoints[{i}]"),
                format!(
                    "no checkpoint at {} ({} does not exist)",
                    checkpoint.display(),
                    json.display()
                ),
            ));
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|source| EvalError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let scenarios = sample_scenarios(config.distribution, 0, config.scenarios)?;
    let mut sampler = SamplerConfig::default().with_modules(config.modules, None);
    sampler.rollouts = config.rollouts;
    let bar = progress_bar(
        (config.checkpoints.len() * scenarios.len()) as u64,
        progress,
    );
    let rows = on_one_thread(true, || -> Result<Vec<CompareRow>, EvalError> {
        let device = cgd_models::default_device();
        let mut rows = Vec::with_capacity(config.checkpoints.len());
        for checkpoint in &config.checkpoints {
            let mut planner = Planner::from_checkpoint(checkpoint, sampler.clone(), &device)
                .map_err(|source| EvalError::Sampler {
                    context: format!("checkpoint {}", checkpoint.display()),
                    source,
                })?;
            let kind = planner.student().kind();
            let label = student_label(kind, config.modules, None);
            bar.set_message(format!("{} ({label})", checkpoint.display()));
            let outcomes =
                run_student_row(&mut planner, checkpoint, &scenarios, false, &label, &bar)?;
            let queries: Vec<QueryRecord> = outcomes.into_iter().map(|(q, _)| q).collect();
            rows.push(CompareRow {
                checkpoint: checkpoint.clone(),
                label,
                kind: match kind {
                    cgd_models::StudentKind::Ddpm => "ddpm".into(),
                    cgd_models::StudentKind::Mlp => "mlp".into(),
                },
                stats: summarize(&queries),
                costs: queries.iter().filter_map(|q| q.cost).collect(),
                queries,
            });
        }
        Ok(rows)
    })??;
    bar.finish_and_clear();
    let mut report = CompareReport {
        config: config.clone(),
        rows,
        plot: None,
        plot_error: None,
    };
    let plot_path = out_dir.join("costs.png");
    // Drawn beside it under a temporary name, then renamed: the write is atomic.
    let plot_tmp = out_dir.join(format!(".costs.{}.tmp.png", std::process::id()));
    let series: Vec<(String, Vec<f64>)> = report
        .rows
        .iter()
        .map(|r| (r.checkpoint.display().to_string(), r.costs.clone()))
        .collect();
    let title = format!(
        "Cost of the chosen plan — {}, modules {}",
        config.distribution,
        config.modules.label()
    );
    let drawn = cgd_viz::plot_cost_distributions(&plot_tmp, &series, &title)
        .map_err(|e| e.to_string())
        .and_then(|()| {
            std::fs::rename(&plot_tmp, &plot_path)
                .map_err(|e| format!("{}: {e}", plot_path.display()))
        });
    match drawn {
        Ok(()) => report.plot = Some(plot_path),
        Err(e) => {
            let _ = std::fs::remove_file(&plot_tmp);
            report.plot_error = Some(e)
        }
    }
    write_file(&out_dir.join("compare.md"), report.markdown().as_bytes())?;
    write_file(&out_dir.join("compare.csv"), report.csv().as_bytes())?;
    write_json(&out_dir.join("compare.json"), &report, true)?;
    Ok(report)
}
