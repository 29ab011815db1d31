//! What an evaluation produces: one [`RowReport`] per row and the [`EvalReport`] of the whole
//! table, rendered as `table.md` (Markdown) and `table.csv`; `summary.json` is the report
//! itself. The best known columns and the note under the table appear only with `best_known`
//! on, so a table without it is rendered as before.

use std::path::PathBuf;

use cgd_sampler::ModuleSet;
use cgd_scenario::Distribution;
use serde::Serialize;

use crate::best_known::{BestKnownReport, RowGap};
use crate::config::EvalConfig;
use crate::output::{csv_line, csv_number, fmt_ms, fmt_opt, markdown_table};
use crate::stats::{QueryRecord, RowStats};

/// One evaluated row.
#[derive(Clone, Debug, Serialize)]
pub struct RowReport {
    /// Position in the config (0-based).
    pub index: usize,
    pub label: String,
    /// `expert`, `ddpm` or `mlp`.
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<PathBuf>,
    /// Modules of a student row (`None` for the expert).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modules: Option<ModuleSet>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_step: Option<usize>,
    pub stats: RowStats,
    /// How far the row is from the best known plans (only with `best_known` on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_known: Option<RowGap>,
    /// Plans file, relative to the output folder.
    pub plans_file: String,
    /// One record per scenario, in scenario order.
    pub queries: Vec<QueryRecord>,
}

/// The result of `run_eval` (also what `summary.json` holds).
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub title: String,
    pub distribution: Distribution,
    pub first_seed: u64,
    pub scenarios: usize,
    /// Whether queries ran one at a time on one thread (computation times are comparable).
    pub timing: bool,
    pub rows: Vec<RowReport>,
    /// The config the table came from.
    pub config: EvalConfig,
    /// The best known costs per scenario (only with `best_known` on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_known: Option<BestKnownReport>,
}

impl EvalReport {
    /// The table in Markdown (what `table.md` holds).
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        if !self.title.is_empty() {
            out.push_str(&format!("## {}\n\n", self.title));
        }
        let last_seed = self.first_seed + self.scenarios.saturating_sub(1) as u64;
        out.push_str(&format!(
            "Distribution `{}`, {} scenarios (seeds {}..={}); cost = best of N per query (docs/cost.md#feasible-and-best-of-n); \
             collisions and violations in % of the queries that produced a trajectory; computation = \
             median wall time of one whole query{}.\n\n",
            self.distribution,
            self.scenarios,
            self.first_seed,
            last_seed,
            if self.timing {
                ", one query at a time on one thread"
            } else {
                " (queries ran in parallel: times are not comparable)"
            }
        ));
        let mut header = vec![
            "Row",
            "N",
            "Goal cond.",
            "Coll. guide",
            "Guided t_f",
            "QP",
            "Safe",
            "Cost mean",
            "Cost median",
            "Cost IQR",
            "Colls. [%]",
            "Dyn. viol. [%]",
            "Certified [%]",
            "Deepest pen. [mm]",
            "Failures",
            "Comp. median [ms]",
        ];
        if self.best_known.is_some() {
            header.extend(["Gap to best [%]", "Within 1 % [%]"]);
        }
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| {
                let module = |on: fn(&ModuleSet) -> bool, guided: bool| match r.modules {
                    None => "–".to_string(),
                    Some(m) if on(&m) => match (guided, r.start_step) {
                        (true, Some(k)) => format!("✓ (t≤{k})"),
                        _ => "✓".to_string(),
                    },
                    Some(_) => "✗".to_string(),
                };
                let mut cells = vec![
                    r.label.clone(),
                    r.stats.rollouts_max.to_string(),
                    module(|m| m.goal, true),
                    module(|m| m.collision, true),
                    module(|m| m.tf, true),
                    module(|m| m.qp, false),
                    module(|m| m.safe && m.qp, false),
                    fmt_opt(r.stats.cost_mean, 1),
                    fmt_opt(r.stats.cost_median, 1),
                    fmt_opt(r.stats.cost_iqr, 1),
                    fmt_opt(r.stats.collision_percent, 1),
                    fmt_opt(r.stats.violation_percent, 1),
                    fmt_opt(r.stats.certified_percent, 0),
                    fmt_opt(r.stats.max_penetration_m.map(|m| 1e3 * m), 2),
                    format!("{}/{}", r.stats.failures, r.stats.scenarios),
                    fmt_ms(r.stats.computation_median_ms),
                ];
                if self.best_known.is_some() {
                    let gap = r.best_known;
                    cells.push(fmt_opt(gap.and_then(|g| g.gap_mean_percent), 2));
                    cells.push(fmt_opt(gap.and_then(|g| g.within_1_percent), 0));
                }
                cells
            })
            .collect();
        out.push_str(&markdown_table(&header, &rows));
        if let Some(best) = &self.best_known {
            out.push_str(&best_known_note(best, self.scenarios, self.timing));
        }
        out
    }

    /// The table as CSV (what `table.csv` holds), full precision, empty cells for "no sample".
    pub fn csv(&self) -> String {
        let mut header = vec![
            "row",
            "label",
            "kind",
            "checkpoint",
            "modules",
            "start_step",
            "rollouts",
            "scenarios",
            "planned",
            "cost_mean",
            "cost_median",
            "cost_std",
            "cost_q1",
            "cost_q3",
            "cost_iqr",
            "collision_percent",
            "violation_percent",
            "failures",
            "failure_percent",
            "computation_median_ms",
            "computation_mean_ms",
            "modes_mean",
            "certified_percent",
            "min_clearance_m",
            "max_penetration_m",
        ];
        if self.best_known.is_some() {
            header.extend(["best_known_gap_mean_percent", "best_known_within_1_percent"]);
        }
        let mut out = csv_line(&header);
        out.push('\n');
        for r in &self.rows {
            let s = &r.stats;
            let mut fields = vec![
                r.index.to_string(),
                r.label.clone(),
                r.kind.clone(),
                r.checkpoint
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
                r.modules.map(|m| m.label()).unwrap_or_default(),
                r.start_step.map(|k| k.to_string()).unwrap_or_default(),
                s.rollouts_max.to_string(),
                s.scenarios.to_string(),
                s.planned.to_string(),
                csv_number(s.cost_mean),
                csv_number(s.cost_median),
                csv_number(s.cost_std),
                csv_number(s.cost_q1),
                csv_number(s.cost_q3),
                csv_number(s.cost_iqr),
                csv_number(s.collision_percent),
                csv_number(s.violation_percent),
                s.failures.to_string(),
                csv_number(s.failure_percent),
                csv_number(s.computation_median_ms),
                csv_number(s.computation_mean_ms),
                csv_number(s.modes_mean),
                csv_number(s.certified_percent),
                csv_number(s.min_clearance_m),
                csv_number(s.max_penetration_m),
            ];
            if self.best_known.is_some() {
                fields.push(csv_number(r.best_known.and_then(|g| g.gap_mean_percent)));
                fields.push(csv_number(r.best_known.and_then(|g| g.within_1_percent)));
            }
            out.push_str(&csv_line(&fields));
            out.push('\n');
        }
        out
    }
}

/// The paragraph under a table with the best known reference: what it is, for how many
/// scenarios it was found, and the high-effort expert's own time.
fn best_known_note(best: &BestKnownReport, scenarios: usize, timing: bool) -> String {
    format!(
        "\nBest known: per scenario the lowest cost of a feasible result over every row and a \
         high-effort expert (the expert from its config, then with 16 guess directions and a finer \
         t_f search from guess clearances 0.15, 0.3 and 0.6 m and from a 1.5x later starting t_f; \
         the cheapest of them); found for {} of {} scenarios, {} of them by the high-effort \
         expert alone (best_known.csv). Gap to best = mean over a row's feasible results of \
         (cost / best - 1) x 100; within 1 % = % of those {} scenarios whose result is feasible \
         and costs at most 1.01 x best (failures count as not within). High-effort expert: \
         median {} ms per query{}, no feasible plan for {} of {} scenarios.\n",
        best.found,
        scenarios,
        best.from_high_effort,
        best.found,
        fmt_ms(best.high_effort_median_ms),
        if timing {
            " (one query at a time on one thread)"
        } else {
            " (queries ran in parallel: not comparable)"
        },
        best.high_effort_failures,
        scenarios,
    )
}
