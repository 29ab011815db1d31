//! The "best known" reference of a table (docs/evaluation.md#best-known): per scenario the
//! lowest cost of a feasible result over every row of the table and over a high-effort expert
//! run ([`cgd_expert::plan_best_effort`]), and per row how far it is from it: the mean gap in %
//! and the share of the scenarios it planned within 1 %. Switched on by `best_known = true` or
//! a `[best_known]` table in the eval config; written into `table.md`, `table.csv`,
//! `summary.json` and `best_known.csv`.

use std::time::Instant;

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_scenario::Scenario;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Deserializer, Serialize};

use crate::output::{csv_line, csv_number};
use crate::stats::{quantile_sorted, QueryRecord, QueryStatus};
use crate::EvalError;

/// The source name of a best known cost that the high-effort expert found.
pub const HIGH_EFFORT_SOURCE: &str = "high-effort expert";

/// A result within this factor of the best known cost counts as "within 1 %".
pub const WITHIN_FACTOR: f64 = 1.01;

/// The `[best_known]` table of an eval config (`best_known = true` is the same with defaults).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BestKnownConfig {
    /// Base config of the high-effort expert; the table's `[expert]` (or the defaults) when
    /// absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert: Option<ExpertConfig>,
}

/// Reads `best_known = true | false` or a `[best_known]` table (`false`: off).
pub(crate) fn deserialize_option<'de, D: Deserializer<'de>>(
    deserializer: D,
) -> Result<Option<BestKnownConfig>, D::Error> {
    struct Switch;
    impl<'de> serde::de::Visitor<'de> for Switch {
        type Value = Option<BestKnownConfig>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("true, false or a [best_known] table")
        }
        fn visit_bool<E: serde::de::Error>(self, on: bool) -> Result<Self::Value, E> {
            Ok(on.then(BestKnownConfig::default))
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
            BestKnownConfig::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                .map(Some)
        }
    }
    deserializer.deserialize_any(Switch)
}

/// The high-effort expert on one scenario.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HighEffortQuery {
    pub seed: u64,
    /// Cost of its cheapest feasible demonstration (`None`: it found none).
    pub cost: Option<f64>,
    /// The start that found it (`cgd_expert::best_effort_starts`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start: Option<String>,
    /// Wall time of the whole high-effort query, every start (ms).
    pub computation_ms: f64,
    /// Why it found nothing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// One scenario's best known cost.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BestKnownScenario {
    pub seed: u64,
    /// Lowest cost of a feasible result on this scenario (`None`: no row and not the
    /// high-effort expert found one).
    pub cost: Option<f64>,
    /// Who found it: a row's label, or [`HIGH_EFFORT_SOURCE`] when it was cheaper than every
    /// row (a tie goes to the first row).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    pub high_effort: HighEffortQuery,
}

/// How far one row is from the best known plans.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowGap {
    /// Mean over the row's feasible results on scenarios with a best known cost of
    /// (cost / best − 1) × 100 (`None`: no such result).
    pub gap_mean_percent: Option<f64>,
    /// % of the scenarios with a best known cost whose result is feasible and costs at most
    /// 1.01 × best; failures count as not within (`None`: no scenario has a best known).
    pub within_1_percent: Option<f64>,
}

/// The best known reference of a whole table (in `summary.json` under `best_known`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BestKnownReport {
    /// The high-effort expert's base config.
    pub expert: ExpertConfig,
    /// Scenarios with a best known cost.
    pub found: usize,
    /// Of those, the ones whose best the high-effort expert found (cheaper than every row).
    pub from_high_effort: usize,
    /// Scenarios the high-effort expert found no feasible plan for.
    pub high_effort_failures: usize,
    /// Median wall time of one high-effort query (ms), failures included.
    pub high_effort_median_ms: Option<f64>,
    /// One entry per scenario, in scenario order.
    pub scenarios: Vec<BestKnownScenario>,
}

/// A feasible result's finite cost, else `None` (what may set or match a best known cost).
fn feasible_cost(record: &QueryRecord) -> Option<f64> {
    (record.status == QueryStatus::Feasible)
        .then_some(record.cost)
        .flatten()
        .filter(|c| c.is_finite())
}

/// Per scenario the lowest feasible cost over `rows` (label and records, in scenario order)
/// and the high-effort expert (`high_effort`, in the same order). A row's record whose seed is
/// not the scenario's is ignored.
pub fn best_known(
    rows: &[(&str, &[QueryRecord])],
    high_effort: Vec<HighEffortQuery>,
) -> Vec<BestKnownScenario> {
    high_effort
        .into_iter()
        .enumerate()
        .map(|(i, high)| {
            let mut best: Option<(f64, String)> = None;
            let candidates = rows
                .iter()
                .filter_map(|(label, records)| {
                    let record = records.get(i).filter(|r| r.seed == high.seed)?;
                    Some((feasible_cost(record)?, label.to_string()))
                })
                .chain(
                    high.cost
                        .filter(|c| c.is_finite())
                        .map(|c| (c, HIGH_EFFORT_SOURCE.to_string())),
                );
            for (cost, source) in candidates {
                if best.as_ref().is_none_or(|(b, _)| cost < *b) {
                    best = Some((cost, source));
                }
            }
            let (cost, source) = best.unzip();
            BestKnownScenario {
                seed: high.seed,
                cost,
                source,
                high_effort: high,
            }
        })
        .collect()
}

/// Whether `cost` is within 1 % of `best` (relative to |best|, so a zero best needs zero).
fn within(cost: f64, best: f64) -> bool {
    cost - best <= (WITHIN_FACTOR - 1.0) * best.abs()
}

/// The gap in % of `cost` to `best` (0 when both are 0).
fn gap_percent(cost: f64, best: f64) -> f64 {
    if best == 0.0 {
        if cost == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        (cost - best) / best.abs() * 100.0
    }
}

/// How far the row with `records` (in scenario order) is from `best` (see [`RowGap`]).
pub fn row_gap(records: &[QueryRecord], best: &[BestKnownScenario]) -> RowGap {
    let mut gaps: Vec<f64> = Vec::new();
    let mut with_best = 0usize;
    let mut within_count = 0usize;
    for (i, scenario) in best.iter().enumerate() {
        let Some(best_cost) = scenario.cost else {
            continue;
        };
        with_best += 1;
        let cost = records
            .get(i)
            .filter(|r| r.seed == scenario.seed)
            .and_then(feasible_cost);
        if let Some(cost) = cost {
            gaps.push(gap_percent(cost, best_cost));
            if within(cost, best_cost) {
                within_count += 1;
            }
        }
    }
    RowGap {
        gap_mean_percent: crate::stats::mean(&gaps),
        within_1_percent: (with_best > 0).then(|| 100.0 * within_count as f64 / with_best as f64),
    }
}

/// The report of the table's best known costs `scenarios`, planned from `expert`.
pub fn summarize_best_known(
    expert: ExpertConfig,
    scenarios: Vec<BestKnownScenario>,
) -> BestKnownReport {
    let mut times: Vec<f64> = scenarios
        .iter()
        .map(|s| s.high_effort.computation_ms)
        .filter(|t| t.is_finite())
        .collect();
    times.sort_by(f64::total_cmp);
    BestKnownReport {
        expert,
        found: scenarios.iter().filter(|s| s.cost.is_some()).count(),
        from_high_effort: scenarios
            .iter()
            .filter(|s| s.source.as_deref() == Some(HIGH_EFFORT_SOURCE))
            .count(),
        high_effort_failures: scenarios
            .iter()
            .filter(|s| s.high_effort.cost.is_none())
            .count(),
        high_effort_median_ms: quantile_sorted(&times, 0.5),
        scenarios,
    }
}

/// `best_known.csv`: one line per scenario (seed, best cost, its source, and the high-effort
/// expert's own cost, start and time), full precision, empty cells for "none".
pub fn best_known_csv(report: &BestKnownReport) -> String {
    let header = [
        "seed",
        "best_cost",
        "source",
        "high_effort_cost",
        "high_effort_start",
        "high_effort_ms",
    ];
    let mut out = csv_line(&header);
    out.push('\n');
    for s in &report.scenarios {
        let fields = [
            s.seed.to_string(),
            csv_number(s.cost),
            s.source.clone().unwrap_or_default(),
            csv_number(s.high_effort.cost),
            s.high_effort.start.clone().unwrap_or_default(),
            csv_number(Some(s.high_effort.computation_ms)),
        ];
        out.push_str(&csv_line(&fields));
        out.push('\n');
    }
    out
}

/// One high-effort expert query on `scenario`.
fn high_effort_query(
    base: &ExpertConfig,
    scenario: &Scenario,
    seed: u64,
) -> Result<HighEffortQuery, EvalError> {
    let t0 = Instant::now();
    let result = cgd_expert::plan_best_effort(scenario, base);
    let computation_ms = t0.elapsed().as_secs_f64() * 1e3;
    match result {
        Ok(found) => Ok(HighEffortQuery {
            seed,
            cost: Some(found.demonstration.evaluation.cost.total),
            start: Some(found.start),
            computation_ms,
            note: None,
        }),
        Err(ExpertError::Infeasible { reason, .. }) => Ok(HighEffortQuery {
            seed,
            cost: None,
            start: None,
            computation_ms,
            note: Some(reason),
        }),
        Err(e @ ExpertError::Config { .. }) => Err(EvalError::Expert(e.to_string())),
    }
}

/// The high-effort expert over `scenarios`: one scenario after another, or the scenarios in
/// parallel (each query's starts still one after another).
pub(crate) fn run_high_effort(
    base: &ExpertConfig,
    scenarios: &[(u64, Scenario)],
    parallel: bool,
    bar: &ProgressBar,
) -> Result<Vec<HighEffortQuery>, EvalError> {
    bar.set_message(HIGH_EFFORT_SOURCE);
    let one = |(seed, s): &(u64, Scenario)| {
        let query = high_effort_query(base, s, *seed);
        bar.inc(1);
        query
    };
    if parallel {
        scenarios.par_iter().map(one).collect()
    } else {
        scenarios.iter().map(one).collect()
    }
}

#[cfg(test)]
mod tests;
