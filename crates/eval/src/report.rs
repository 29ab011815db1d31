//! What an evaluation produces: one [`RowReport`] per row and the [`EvalReport`] of the whole
//! table, rendered as `table.md` (Markdown) and `table.csv`; `summary.json` is the report
//! itself.

use std::path::PathBuf;

use cgd_sampler::ModuleSet;
use cgd_scenario::Distribution;
use serde::Serialize;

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
        let header = [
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
                vec![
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
                ]
            })
            .collect();
        out.push_str(&markdown_table(&header, &rows));
        out
    }

    /// The table as CSV (what `table.csv` holds), full precision, empty cells for "no sample".
    pub fn csv(&self) -> String {
        let header = [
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
        let mut out = csv_line(&header);
        out.push('\n');
        for r in &self.rows {
            let s = &r.stats;
            let fields = vec![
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
            out.push_str(&csv_line(&fields));
            out.push('\n');
        }
        out
    }
}
