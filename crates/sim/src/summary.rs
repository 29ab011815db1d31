//! One simulation row's numbers over its episodes ([`RowSummary`]: outcomes, flight, limit
//! use, clearance, planning times, fallbacks, camera cone, training envelope), the whole run's
//! [`SimReport`], and their rendering as `summary.md` and `summary.csv`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::config::{Clock, SimConfig};
use crate::episode::{EpisodeRecord, Outcome};
use crate::limit_use::exceeds_limits;
use crate::rows::Row;

/// One row's numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowSummary {
    pub label: String,
    /// Folder name under `episodes/`.
    pub slug: String,
    pub kind: String,
    pub checkpoint: Option<PathBuf>,
    pub modules: Option<String>,
    pub start_step: Option<usize>,
    pub episodes: usize,
    pub success_pct: f64,
    pub collision_pct: f64,
    pub timeout_pct: f64,
    pub failure_pct: f64,
    /// Episodes that ended `stuck` (%).
    #[serde(default)]
    pub stuck_pct: f64,
    /// Deepest penetration over every episode (m).
    pub deepest_penetration_m: f64,
    /// Means over the successful episodes (None without one).
    pub mean_flight_time_s: Option<f64>,
    pub mean_path_length_m: Option<f64>,
    pub mean_jerk_integral: Option<f64>,
    /// Largest |value| / limit of velocity, acceleration, jerk (per world axis) or yaw rate
    /// over every flight (exact).
    pub max_limit_use: f64,
    /// Episodes whose flight broke a world limit (use above 1 beyond a 1e-9 rounding
    /// allowance).
    #[serde(default)]
    pub limit_violations: usize,
    /// Smallest exact clearance over every episode (m).
    pub min_clearance_m: f64,
    pub planning_ms_mean: f64,
    pub planning_ms_p50: f64,
    pub planning_ms_p99: f64,
    pub planning_ms_max: f64,
    pub queries: usize,
    /// Queries that took longer than Δ (%).
    pub past_period_pct: f64,
    /// Replanning instants whose plan was not committed (%).
    pub fallback_pct: f64,
    /// Mean fraction of flight time with the nearest obstacle in the camera cone (%).
    pub fov_pct: f64,
    /// Queries whose observation left the student's training envelope (%), and how often
    /// each observation field did.
    pub out_of_envelope_pct: f64,
    pub out_of_envelope_fields: std::collections::BTreeMap<String, usize>,
    /// Fallbacks by reason, over every episode.
    pub fallback_reasons: std::collections::BTreeMap<String, usize>,
    /// Fallbacks whose kept plan was not clear of the judged obstacles until the prediction
    /// horizon (its hover included), over every episode.
    #[serde(default)]
    pub kept_plan_blocked: usize,
    /// Replans committed to a detour local goal (routing around), over every episode.
    #[serde(default)]
    pub detours: usize,
    /// Where the planning time went: mean ms per query of each stage, over every query
    /// (broad phase, network, guides, QP, metrics, the rest).
    #[serde(default)]
    pub planning_stages_ms_mean: crate::PlanningStages,
    /// Each failure's reason, with its episode.
    pub failures: Vec<String>,
}

/// What a run wrote.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SimReport {
    pub title: String,
    pub episodes: usize,
    pub seed: u64,
    pub warnings: Vec<String>,
    pub rows: Vec<RowSummary>,
    pub config: SimConfig,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

pub(crate) fn summarize(row: &Row, records: &[EpisodeRecord]) -> RowSummary {
    let n = records.len().max(1) as f64;
    let pct = |o: Outcome| 100.0 * records.iter().filter(|r| r.outcome == o).count() as f64 / n;
    let successes = || records.iter().filter(|r| r.outcome == Outcome::Success);
    let mut times: Vec<f64> = records
        .iter()
        .flat_map(|r| r.planning_ms.iter().copied())
        .collect();
    times.sort_by(f64::total_cmp);
    let queries: usize = records.iter().map(|r| r.queries).sum();
    let replans: usize = records.iter().map(|r| r.replans).sum();
    let fallbacks: usize = records.iter().map(|r| r.fallbacks).sum();
    let past: usize = records.iter().map(|r| r.queries_past_period).sum();
    RowSummary {
        label: row.label.clone(),
        slug: row.slug.clone(),
        kind: row.kind.to_string(),
        checkpoint: row.checkpoint.clone(),
        modules: row.modules.clone(),
        start_step: row.start_step,
        episodes: records.len(),
        success_pct: pct(Outcome::Success),
        collision_pct: pct(Outcome::Collision),
        timeout_pct: pct(Outcome::Timeout),
        failure_pct: pct(Outcome::Failure),
        stuck_pct: pct(Outcome::Stuck),
        deepest_penetration_m: records
            .iter()
            .map(|r| r.max_penetration_m)
            .fold(0.0, f64::max),
        mean_flight_time_s: mean(successes().map(|r| r.flight_time_s)),
        mean_path_length_m: mean(successes().map(|r| r.path_length_m)),
        mean_jerk_integral: mean(successes().map(|r| r.jerk_integral)),
        max_limit_use: records
            .iter()
            .map(|r| {
                let u = &r.limit_use;
                u.velocity.max(u.acceleration).max(u.jerk).max(u.yaw_rate)
            })
            .fold(0.0, f64::max),
        limit_violations: records
            .iter()
            .filter(|r| exceeds_limits(&r.limit_use))
            .count(),
        min_clearance_m: records
            .iter()
            .map(|r| r.min_clearance_m)
            .fold(f64::INFINITY, f64::min),
        planning_ms_mean: mean(times.iter().copied()).unwrap_or(0.0),
        planning_ms_p50: percentile(&times, 0.5),
        planning_ms_p99: percentile(&times, 0.99),
        planning_ms_max: times.last().copied().unwrap_or(0.0),
        queries,
        past_period_pct: 100.0 * past as f64 / queries.max(1) as f64,
        fallback_pct: 100.0 * fallbacks as f64 / replans.max(1) as f64,
        fov_pct: 100.0 * mean(records.iter().map(|r| r.fov_fraction)).unwrap_or(0.0),
        out_of_envelope_pct: 100.0
            * records
                .iter()
                .map(|r| r.out_of_envelope_queries)
                .sum::<usize>() as f64
            / queries.max(1) as f64,
        out_of_envelope_fields: records.iter().fold(Default::default(), |mut all, r| {
            for (k, n) in &r.out_of_envelope_fields {
                *all.entry(k.clone()).or_insert(0) += n;
            }
            all
        }),
        fallback_reasons: records.iter().fold(Default::default(), |mut all, r| {
            for (k, n) in &r.fallback_reasons {
                *all.entry(k.clone()).or_insert(0) += n;
            }
            all
        }),
        kept_plan_blocked: records.iter().map(|r| r.kept_plan_blocked).sum(),
        detours: records.iter().map(|r| r.detours).sum(),
        planning_stages_ms_mean: records
            .iter()
            .fold(crate::PlanningStages::default(), |acc, r| {
                acc.plus(&r.planning_stages_ms)
            })
            .per(records.iter().map(|r| r.queries).sum()),
        failures: records
            .iter()
            .filter_map(|r| {
                r.reason
                    .as_ref()
                    .map(|why| format!("episode {}: {why}", r.index))
            })
            .collect(),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

impl SimReport {
    /// The summary table (Markdown).
    pub fn markdown(&self) -> String {
        let l = &self.config.loop_;
        let mut s = String::new();
        if !self.title.is_empty() {
            s.push_str(&format!("## {}\n\n", self.title));
        }
        s.push_str(&format!(
            "{} episodes per row (seeds {} to {}), Δ = {} s, prediction {:?}, clock {:?}, timeout {} s, local goal {} m.\n\n",
            self.episodes,
            self.seed,
            (self.seed + self.episodes as u64).saturating_sub(1),
            l.period_s,
            l.prediction,
            l.clock,
            l.timeout_s,
            l.local_goal_m
        ));
        s.push_str("| row | success % | collision % | timeout % | stuck % | failure % | deepest pen. (m) | flight time (s) | path (m) | jerk ∫ | limit use | over limits | min clearance (m) | plan ms mean / p50 / p99 / max | past Δ % | fallbacks % | kept blocked | detours | FOV % |\n");
        s.push_str(
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for r in &self.rows {
            s.push_str(&format!(
                "| {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.3} | {} | {} | {} | {:.2} | {} | {:.3} | {:.1} / {:.1} / {:.1} / {:.1} | {:.1} | {:.1} | {} | {} | {:.0} |\n",
                r.label,
                r.success_pct,
                r.collision_pct,
                r.timeout_pct,
                r.stuck_pct,
                r.failure_pct,
                r.deepest_penetration_m,
                opt(r.mean_flight_time_s, 2),
                opt(r.mean_path_length_m, 2),
                opt(r.mean_jerk_integral, 0),
                r.max_limit_use,
                r.limit_violations,
                r.min_clearance_m,
                r.planning_ms_mean,
                r.planning_ms_p50,
                r.planning_ms_p99,
                r.planning_ms_max,
                r.past_period_pct,
                r.fallback_pct,
                r.kept_plan_blocked,
                r.detours,
                r.fov_pct
            ));
        }
        s.push_str("\nPlanning by stage, mean ms per query (broad phase / network / guides / QP / metrics / the rest; the expert's QP is its clarabel solves):");
        for r in &self.rows {
            let t = &r.planning_stages_ms_mean;
            s.push_str(&format!(
                " {}: {:.2} / {:.2} / {:.2} / {:.2} / {:.2} / {:.2};",
                r.label,
                t.broad_phase_ms,
                t.network_ms,
                t.guides_ms,
                t.qp_ms,
                t.metrics_ms,
                t.other_ms
            ));
        }
        s.push('\n');
        s.push_str(&format!(
            "\nStuck: the UAV stayed within {} m of one point for {} s away from the goal (`[loop] stuck_radius_m`, `stuck_after_s`).\n",
            l.stuck_radius_m, l.stuck_after_s
        ));
        s.push_str("\nLimit use is the largest |value| / limit per world axis (velocity, acceleration, jerk) or of the yaw rate over every flight, exact; over limits counts the episodes above 1. Kept blocked counts the fallbacks whose kept plan was not clear of the judged obstacles until the hover horizon (`[loop] hover_horizon_s`, by default the 10 s prediction horizon; its hover included). Detours counts the replans committed to a detour local goal (`[loop] detour_angles_deg`: routing around a blocked straight one).\n");
        s.push_str("\nFlight time, path length and jerk integral are means over the successful episodes; planning times are wall times of every query");
        if l.clock == Clock::Frozen {
            s.push_str(" (episodes ran in parallel, so they include contention)");
        }
        s.push_str(".\n");
        s.push_str("\nFallbacks by reason: ");
        let reasons: Vec<String> = self
            .rows
            .iter()
            .map(|r| {
                let parts: Vec<String> = r
                    .fallback_reasons
                    .iter()
                    .map(|(k, n)| format!("{k} {n}"))
                    .collect();
                format!(
                    "{}: {}",
                    r.label,
                    if parts.is_empty() {
                        "none".into()
                    } else {
                        parts.join(", ")
                    }
                )
            })
            .collect();
        s.push_str(&reasons.join("; "));
        s.push_str(".\n");
        let students: Vec<String> = self
            .rows
            .iter()
            .filter(|r| r.kind == "student")
            .map(|r| {
                let mut fields: Vec<(&String, &usize)> = r.out_of_envelope_fields.iter().collect();
                fields.sort_by(|a, b| b.1.cmp(a.1));
                let top: Vec<String> = fields
                    .iter()
                    .take(4)
                    .map(|(k, n)| format!("{k} {n}"))
                    .collect();
                format!(
                    "{}: {:.0} % of queries ({})",
                    r.label,
                    r.out_of_envelope_pct,
                    if top.is_empty() {
                        "none".into()
                    } else {
                        top.join(", ")
                    }
                )
            })
            .collect();
        if !students.is_empty() {
            s.push_str("\nStudent observations outside the training envelope: ");
            s.push_str(&students.join("; "));
            s.push_str(".\n");
        }
        for w in &self.warnings {
            s.push_str(&format!("\nWarning: {w}\n"));
        }
        for r in &self.rows {
            for f in &r.failures {
                s.push_str(&format!("\n{}: {f}", r.label));
            }
        }
        s.push('\n');
        s
    }

    /// One line per row (CSV).
    pub fn csv(&self) -> String {
        let mut s = String::from("label,slug,kind,checkpoint,modules,start_step,episodes,success_pct,collision_pct,timeout_pct,failure_pct,stuck_pct,deepest_penetration_m,mean_flight_time_s,mean_path_length_m,mean_jerk_integral,max_limit_use,limit_violations,min_clearance_m,planning_ms_mean,planning_ms_p50,planning_ms_p99,planning_ms_max,queries,past_period_pct,fallback_pct,kept_plan_blocked,detours,fov_pct\n");
        let o = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        for r in &self.rows {
            s.push_str(&format!(
                "\"{}\",{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                r.label.replace('"', "\"\""),
                r.slug,
                r.kind,
                r.checkpoint
                    .as_ref()
                    .map_or(String::new(), |p| p.display().to_string()),
                r.modules.as_deref().unwrap_or("").replace(',', "+"),
                r.start_step.map_or(String::new(), |k| k.to_string()),
                r.episodes,
                r.success_pct,
                r.collision_pct,
                r.timeout_pct,
                r.failure_pct,
                r.stuck_pct,
                r.deepest_penetration_m,
                o(r.mean_flight_time_s),
                o(r.mean_path_length_m),
                o(r.mean_jerk_integral),
                r.max_limit_use,
                r.limit_violations,
                r.min_clearance_m,
                r.planning_ms_mean,
                r.planning_ms_p50,
                r.planning_ms_p99,
                r.planning_ms_max,
                r.queries,
                r.past_period_pct,
                r.fallback_pct,
                r.kept_plan_blocked,
                r.detours,
                r.fov_pct
            ));
        }
        s
    }
}
