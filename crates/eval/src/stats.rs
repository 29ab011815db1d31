//! Per-query records and their aggregation into one table row (docs/cost.md#failure,
//! docs/evaluation.md#columns), plus the mode
//! count used by `compare`.
//!
//! Definitions (documented here because the paper leaves them open):
//! - A query "plans" when it produced a trajectory (the sampler's chosen rollout, the expert's
//!   cheapest demonstration). Cost statistics, collision % and violation % are taken over the
//!   queries that planned; queries without a trajectory (expert infeasible, every rollout
//!   non-finite, sampler error) count only as failures.
//! - A failure is any query whose result is not both collision-free and within every limit:
//!   expert infeasible, no feasible rollout (the best infeasible is still scored), network
//!   failure, or an error.
//! - Cost spread: sample standard deviation (n − 1; 0 for one value) and the quartiles by
//!   linear interpolation between order statistics (numpy's default), IQR = Q3 − Q1.
//! - Computation: wall time of one whole query (ms), over every query including failures.

use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// How one query ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryStatus {
    /// The result is collision-free and within every limit.
    Feasible,
    /// Student: no rollout is feasible; the best infeasible one is scored.
    NoFeasibleRollout,
    /// Student: every rollout was non-finite (no trajectory).
    NetworkFailure,
    /// Expert: no demonstration found (no trajectory).
    ExpertInfeasible,
    /// The query returned an error (no trajectory); see the record's note.
    Error,
}

/// What a table keeps about one query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QueryRecord {
    /// Scenario seed (also the sampler's noise seed).
    pub seed: u64,
    pub status: QueryStatus,
    /// Cost J of the chosen trajectory; `None` without a trajectory.
    pub cost: Option<f64>,
    pub collision: bool,
    pub dynamic_violation: bool,
    /// Wall time of the whole query (ms).
    pub computation_ms: f64,
    /// Rollouts (student) or demonstrations (expert) the query produced.
    pub rollouts: usize,
    /// Of those, how many are collision-free and within every limit.
    pub feasible_rollouts: usize,
    /// Distinct modes among the feasible rollouts (see [`mode_count`]).
    pub modes: usize,
    /// Error or infeasibility reason, warnings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The chosen trajectory carries a certificate that verifies (separating planes from
    /// every obstacle on every segment).
    #[serde(default)]
    pub certified: bool,
    /// The exact test's smallest clearance and deepest penetration of the chosen trajectory
    /// over every obstacle (m).
    #[serde(default)]
    pub min_clearance_m: Option<f64>,
    #[serde(default)]
    pub max_penetration_m: Option<f64>,
}

impl QueryRecord {
    /// Whether the query produced a trajectory that was scored.
    pub fn planned(&self) -> bool {
        self.cost.is_some()
    }
}

/// The aggregate of one row. Statistics that have no sample are `None` (shown as "–").
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RowStats {
    /// Queries run.
    pub scenarios: usize,
    /// Queries that produced a trajectory.
    pub planned: usize,
    pub cost_mean: Option<f64>,
    pub cost_median: Option<f64>,
    pub cost_std: Option<f64>,
    pub cost_q1: Option<f64>,
    pub cost_q3: Option<f64>,
    pub cost_iqr: Option<f64>,
    /// % of planned queries whose result collides.
    pub collision_percent: Option<f64>,
    /// % of planned queries whose result violates a dynamic limit.
    pub violation_percent: Option<f64>,
    /// Queries whose result is not feasible (any reason), and as % of all queries.
    pub failures: usize,
    pub failure_percent: Option<f64>,
    pub computation_median_ms: Option<f64>,
    pub computation_mean_ms: Option<f64>,
    /// Mean over queries of the distinct modes among feasible rollouts.
    pub modes_mean: Option<f64>,
    /// Mean over queries of the feasible rollouts (or demonstrations) per query.
    pub feasible_rollouts_mean: Option<f64>,
    /// Largest number of rollouts (or demonstrations) one query produced.
    pub rollouts_max: usize,
    /// % of planned queries whose chosen trajectory is certified.
    #[serde(default)]
    pub certified_percent: Option<f64>,
    /// Smallest clearance over the planned queries (m; exact test).
    #[serde(default)]
    pub min_clearance_m: Option<f64>,
    /// Deepest penetration over the planned queries (m; exact test, 0 when none collides).
    #[serde(default)]
    pub max_penetration_m: Option<f64>,
}

/// Aggregates the records of one row (see the module doc for the definitions).
pub fn summarize(records: &[QueryRecord]) -> RowStats {
    let planned: Vec<&QueryRecord> = records.iter().filter(|r| r.planned()).collect();
    let mut costs: Vec<f64> = planned
        .iter()
        .filter_map(|r| r.cost)
        .filter(|c| c.is_finite())
        .collect();
    costs.sort_by(f64::total_cmp);
    let mut times: Vec<f64> = records
        .iter()
        .map(|r| r.computation_ms)
        .filter(|t| t.is_finite())
        .collect();
    times.sort_by(f64::total_cmp);
    let percent = |count: usize, of: usize| (of > 0).then(|| 100.0 * count as f64 / of as f64);
    let failures = records
        .iter()
        .filter(|r| r.status != QueryStatus::Feasible)
        .count();
    let q1 = quantile_sorted(&costs, 0.25);
    let q3 = quantile_sorted(&costs, 0.75);
    RowStats {
        scenarios: records.len(),
        planned: planned.len(),
        cost_mean: mean(&costs),
        cost_median: quantile_sorted(&costs, 0.5),
        cost_std: sample_std(&costs),
        cost_q1: q1,
        cost_q3: q3,
        cost_iqr: q1.zip(q3).map(|(a, b)| b - a),
        collision_percent: percent(
            planned.iter().filter(|r| r.collision).count(),
            planned.len(),
        ),
        violation_percent: percent(
            planned.iter().filter(|r| r.dynamic_violation).count(),
            planned.len(),
        ),
        failures,
        failure_percent: percent(failures, records.len()),
        computation_median_ms: quantile_sorted(&times, 0.5),
        computation_mean_ms: mean(&times),
        modes_mean: mean(&records.iter().map(|r| r.modes as f64).collect::<Vec<_>>()),
        feasible_rollouts_mean: mean(
            &records
                .iter()
                .map(|r| r.feasible_rollouts as f64)
                .collect::<Vec<_>>(),
        ),
        rollouts_max: records.iter().map(|r| r.rollouts).max().unwrap_or(0),
        certified_percent: percent(
            planned.iter().filter(|r| r.certified).count(),
            planned.len(),
        ),
        min_clearance_m: planned
            .iter()
            .filter_map(|r| r.min_clearance_m)
            .reduce(f64::min),
        max_penetration_m: planned
            .iter()
            .filter_map(|r| r.max_penetration_m)
            .reduce(f64::max),
    }
}

/// Arithmetic mean; `None` for no values.
pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Sample standard deviation (n − 1); 0 for one value, `None` for none.
pub fn sample_std(values: &[f64]) -> Option<f64> {
    let m = mean(values)?;
    if values.len() < 2 {
        return Some(0.0);
    }
    let ss: f64 = values.iter().map(|v| (v - m) * (v - m)).sum();
    Some((ss / (values.len() - 1) as f64).sqrt())
}

/// Quantile `q` in [0, 1] of ascending `sorted` values, linear between order statistics
/// (the median of an even count is the mean of the two middle values).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let position = q.clamp(0.0, 1.0) * (n - 1) as f64;
    let lower = position.floor() as usize;
    let upper = (lower + 1).min(n - 1);
    let fraction = position - lower as f64;
    Some(sorted[lower] + fraction * (sorted[upper] - sorted[lower]))
}

/// Sampling period of the closest-approach search in [`mode_count`] (s).
pub const MODE_SAMPLE_PERIOD_S: f64 = 0.01;

/// Which side of the obstacle a trajectory passes: the signs of its lateral and vertical
/// offset from the obstacle centre at the instant of closest approach (sampled every 10 ms),
/// in the frame of the start→goal line (lateral = along × z, vertical = lateral × along).
/// `(true, true)` = left of and above the centre, seen from the start looking at the goal.
pub fn passing_side(trajectory: &Trajectory, scenario: &Scenario) -> (bool, bool) {
    let along = {
        let d = scenario.goal - scenario.start.position;
        if d.norm() > 1e-9 {
            d.normalize()
        } else {
            Vector3::x()
        }
    };
    let lateral = {
        let s = Vector3::z().cross(&along);
        if s.norm() > 1e-9 {
            s.normalize()
        } else {
            Vector3::y()
        }
    };
    let vertical = along.cross(&lateral);
    let t_final = trajectory.t_final_s();
    let steps = ((t_final / MODE_SAMPLE_PERIOD_S).ceil() as usize).max(1);
    let mut best = (f64::INFINITY, Vector3::zeros());
    for k in 0..=steps {
        let t = t_final * k as f64 / steps as f64;
        let offset = trajectory.position.value(t) - scenario.observed_obstacle().center_at(t);
        let distance = offset.norm();
        if distance < best.0 {
            best = (distance, offset);
        }
    }
    (best.1.dot(&lateral) >= 0.0, best.1.dot(&vertical) >= 0.0)
}

/// Distinct modes among `trajectories` (pass them only the feasible rollouts): the number of
/// distinct [`passing_side`] sign patterns, so 0..=4.
pub fn mode_count<'a>(
    trajectories: impl IntoIterator<Item = &'a Trajectory>,
    scenario: &Scenario,
) -> usize {
    let mut seen = [false; 4];
    for t in trajectories {
        seen[mode_index(t, scenario)] = true;
    }
    seen.iter().filter(|s| **s).count()
}

/// The [`passing_side`] sign pattern as an index 0..4.
fn mode_index(trajectory: &Trajectory, scenario: &Scenario) -> usize {
    let (left, up) = passing_side(trajectory, scenario);
    usize::from(left) * 2 + usize::from(up)
}

/// Instants at which [`shape_distance`] compares two trajectories.
pub const SHAPE_SAMPLES: usize = 50;

/// Shape distance between two trajectories (m): the root mean square, over
/// [`SHAPE_SAMPLES`] instants at the same fractions of their own durations, of the distance
/// between their positions. Independent of how fast each one flies its path.
pub fn shape_distance(a: &Trajectory, b: &Trajectory) -> f64 {
    let (ta, tb) = (a.t_final_s(), b.t_final_s());
    let sum: f64 = (0..SHAPE_SAMPLES)
        .map(|k| {
            let f = k as f64 / (SHAPE_SAMPLES - 1) as f64;
            (a.position.value(f * ta) - b.position.value(f * tb)).norm_squared()
        })
        .sum();
    (sum / SHAPE_SAMPLES as f64).sqrt()
}

/// How a query's rollouts sit among the expert's demonstrations of the same scenario.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemonstrationMatch {
    /// Mean over rollouts of the [`shape_distance`] to the nearest demonstration (m).
    pub nearest_distance_mean_m: f64,
    /// Distinct modes ([`passing_side`]) of the demonstrations that some rollout also takes.
    pub modes_covered: usize,
    /// Distinct modes among the demonstrations.
    pub expert_modes: usize,
}

/// Matches every rollout (feasible or not: this measures what the student learned, before
/// any guide) against the demonstrations. `None` when either side is empty.
pub fn match_demonstrations(
    rollouts: &[&Trajectory],
    demonstrations: &[&Trajectory],
    scenario: &Scenario,
) -> Option<DemonstrationMatch> {
    if rollouts.is_empty() || demonstrations.is_empty() {
        return None;
    }
    let nearest_sum: f64 = rollouts
        .iter()
        .map(|r| {
            demonstrations
                .iter()
                .map(|d| shape_distance(r, d))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    let mut expert = [false; 4];
    for d in demonstrations {
        expert[mode_index(d, scenario)] = true;
    }
    let mut covered = [false; 4];
    for r in rollouts {
        let side = mode_index(r, scenario);
        covered[side] = expert[side];
    }
    Some(DemonstrationMatch {
        nearest_distance_mean_m: nearest_sum / rollouts.len() as f64,
        modes_covered: covered.iter().filter(|c| **c).count(),
        expert_modes: expert.iter().filter(|e| **e).count(),
    })
}
