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
use std::sync::Mutex;

use cgd_sampler::{ModuleSet, Planner, SamplerConfig};
use cgd_scenario::Distribution;
use rayon::prelude::*;
use serde::Serialize;

use crate::output::{csv_line, csv_number, fmt_ms, fmt_opt, markdown_table};
use crate::query::{run_student_row, student_label};
use crate::run::{on_one_thread, progress_bar, sample_scenarios, stage_json};
use crate::stats::{match_demonstrations, summarize, DemonstrationMatch, QueryRecord, RowStats};
use crate::EvalError;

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
    /// Also run the expert on every scenario and measure how the rollouts sit among its
    /// demonstrations (distance to the nearest one, modes covered).
    pub demonstrations: bool,
}

/// A checkpoint's rollouts against the expert's demonstrations, averaged over the queries
/// where both exist (see [`crate::stats::match_demonstrations`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DemonstrationStats {
    /// Queries that entered the means.
    pub queries: usize,
    /// Mean over queries of the rollouts' mean distance to their nearest demonstration (m).
    pub nearest_distance_mean_m: f64,
    /// Mean number of the expert's modes that some rollout takes.
    pub modes_covered_mean: f64,
    /// Mean number of distinct modes among the expert's demonstrations.
    pub expert_modes_mean: f64,
}

impl DemonstrationStats {
    fn from_matches(matches: &[DemonstrationMatch]) -> Option<Self> {
        if matches.is_empty() {
            return None;
        }
        let n = matches.len() as f64;
        Some(Self {
            queries: matches.len(),
            nearest_distance_mean_m: matches
                .iter()
                .map(|m| m.nearest_distance_mean_m)
                .sum::<f64>()
                / n,
            modes_covered_mean: matches.iter().map(|m| m.modes_covered as f64).sum::<f64>() / n,
            expert_modes_mean: matches.iter().map(|m| m.expert_modes as f64).sum::<f64>() / n,
        })
    }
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
    /// Present when the comparison was asked for `demonstrations`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub demonstrations: Option<DemonstrationStats>,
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
             modes = distinct obstacle-passing sides among a query's feasible rollouts (mean).{}\n\n",
            c.distribution,
            c.modules.label(),
            c.scenarios,
            c.scenarios.saturating_sub(1),
            c.rollouts,
            if c.demonstrations {
                " Against the expert (every rollout, before feasibility): demo distance = mean \
                 shape distance of a rollout to its nearest demonstration (RMS over 50 instants \
                 at equal fractions of t_f); modes covered = the expert's modes some rollout \
                 takes, of the expert's modes."
            } else {
                ""
            }
        );
        let mut header = vec![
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
        if c.demonstrations {
            header.extend(["Demo distance [m]", "Modes covered / expert's"]);
        }
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| {
                let s = &r.stats;
                let mut cells = vec![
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
                ];
                if c.demonstrations {
                    let d = r.demonstrations;
                    cells.push(fmt_opt(d.map(|d| d.nearest_distance_mean_m), 3));
                    cells.push(match d {
                        Some(d) => {
                            format!("{:.2} / {:.2}", d.modes_covered_mean, d.expert_modes_mean)
                        }
                        None => "–".into(),
                    });
                }
                cells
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
        let mut header = vec![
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
        if self.config.demonstrations {
            header.extend([
                "demonstration_distance_mean_m",
                "modes_covered_mean",
                "expert_modes_mean",
            ]);
        }
        let mut out = csv_line(&header);
        out.push('\n');
        for r in &self.rows {
            let s = &r.stats;
            let mut fields = vec![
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
            if self.config.demonstrations {
                let d = r.demonstrations;
                fields.push(csv_number(d.map(|d| d.nearest_distance_mean_m)));
                fields.push(csv_number(d.map(|d| d.modes_covered_mean)));
                fields.push(csv_number(d.map(|d| d.expert_modes_mean)));
            }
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
    let mut sources = Vec::with_capacity(config.checkpoints.len());
    for (i, checkpoint) in config.checkpoints.iter().enumerate() {
        let source = cgd_models::CheckpointSource::resolve(checkpoint)
            .map_err(|e| bad(format!("checkpoints[{i}]"), e.to_string()))?;
        sources.push(source);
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
    let demonstrations = if config.demonstrations {
        let expert = cgd_expert::ExpertConfig::default();
        let demos: Vec<Vec<cgd_trajectory::Trajectory>> = scenarios
            .par_iter()
            .map(|(_, s)| match cgd_expert::plan(s, &expert) {
                Ok(outcome) => outcome
                    .demonstrations
                    .into_iter()
                    .map(|d| d.trajectory)
                    .collect(),
                Err(_) => Vec::new(),
            })
            .collect();
        Some(demos)
    } else {
        None
    };
    let rows =
        on_one_thread(true, || -> Result<Vec<CompareRow>, EvalError> {
            let device = cgd_models::default_device();
            let mut rows = Vec::with_capacity(config.checkpoints.len());
            for checkpoint in &sources {
                let mut planner = Planner::from_source(checkpoint, sampler.clone(), &device)
                    .map_err(|source| EvalError::Sampler {
                        context: format!("checkpoint {}", checkpoint.label()),
                        source,
                    })?;
                let kind = planner.student().kind();
                let label = student_label(kind, config.modules, None);
                bar.set_message(format!("{} ({label})", checkpoint.label()));
                // Each query's rollouts against its demonstrations, matched after it was timed.
                let matches: Mutex<Vec<Option<DemonstrationMatch>>> =
                    Mutex::new(vec![None; scenarios.len()]);
                let inspect = |i: usize, plan: &cgd_sampler::Plan| {
                    let Some(demos) = &demonstrations else {
                        return;
                    };
                    let rollouts: Vec<&cgd_trajectory::Trajectory> = plan
                        .rollouts
                        .iter()
                        .filter_map(|r| r.trajectory.as_ref())
                        .collect();
                    let demos: Vec<&cgd_trajectory::Trajectory> = demos[i].iter().collect();
                    let found = match_demonstrations(&rollouts, &demos, &scenarios[i].1);
                    if let Ok(mut all) = matches.lock() {
                        all[i] = found;
                    }
                };
                let outcomes = run_student_row(
                    &mut planner,
                    checkpoint,
                    &scenarios,
                    false,
                    &label,
                    &bar,
                    &inspect,
                )?;
                let queries: Vec<QueryRecord> = outcomes.into_iter().map(|(q, _)| q).collect();
                let matches: Vec<DemonstrationMatch> = matches
                    .into_inner()
                    .unwrap_or_default()
                    .into_iter()
                    .flatten()
                    .collect();
                // empty, hence `None`, unless `demonstrations` was asked for
                let demonstration_stats = DemonstrationStats::from_matches(&matches);
                rows.push(CompareRow {
                    checkpoint: PathBuf::from(checkpoint.label()),
                    label,
                    kind: match kind {
                        cgd_models::StudentKind::Ddpm => "ddpm".into(),
                        cgd_models::StudentKind::Mlp => "mlp".into(),
                    },
                    stats: summarize(&queries),
                    costs: queries.iter().filter_map(|q| q.cost).collect(),
                    queries,
                    demonstrations: demonstration_stats,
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
    // every output is staged: they replace the earlier ones together, or none does
    let mut staged = cgd_io::StagedOutputs::new();
    let plot_tmp = staged.stage(&plot_path)?;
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
    match cgd_viz::plot_cost_distributions(&plot_tmp, &series, &title) {
        Ok(()) => report.plot = Some(plot_path),
        Err(e) => {
            // the table is still written; the picture is not (an earlier one would mislead)
            staged.discard(&plot_path);
            report.plot_error = Some(e.to_string())
        }
    }
    staged.write(&out_dir.join("compare.md"), report.markdown().as_bytes())?;
    staged.write(&out_dir.join("compare.csv"), report.csv().as_bytes())?;
    stage_json(&mut staged, &out_dir.join("compare.json"), &report, true)?;
    staged.commit()?;
    Ok(report)
}
