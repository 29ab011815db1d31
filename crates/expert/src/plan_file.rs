//! The expert's answer as a plan file (docs/formats.md): its best demonstration with metrics and a
//! certificate, and what the expert adds — the mode, the solver's statistics and, when asked,
//! every mode. `cgd expert` writes it; the Python package returns it as a dict.

use cgd_metrics::{MetricsJson, PlanJson, TrajectoryJson};
use cgd_scenario::Scenario;
use serde_json::json;

use crate::{ExpertConfig, ExpertOutcome};

/// The plan file of `outcome`, the expert's answer for `scenario` under `config`, with every
/// mode in its `modes` field when `all_modes`; `None` for an outcome without demonstrations.
pub fn plan_file(
    scenario: &Scenario,
    outcome: &ExpertOutcome,
    config: &ExpertConfig,
    all_modes: bool,
) -> Option<PlanJson> {
    let best = outcome.demonstrations.first()?;
    let mut extra =
        json!({ "planner": "expert", "mode": best.mode, "solver_stats": outcome.stats });
    if all_modes {
        let modes: Vec<serde_json::Value> = outcome
            .demonstrations
            .iter()
            .map(|d| {
                json!({
                    "mode": d.mode,
                    "trajectory": TrajectoryJson::from_trajectory(&d.trajectory),
                    "metrics": MetricsJson::from_evaluation(&d.evaluation, None),
                })
            })
            .collect();
        extra["modes"] = json!(modes);
    }
    let serde_json::Value::Object(extra) = extra else {
        return None;
    };
    let certificate = cgd_safety::certify(
        &best.trajectory.position,
        &scenario.obstacles,
        config.sweep_samples_per_segment,
    );
    Some(PlanJson::new(
        scenario,
        &best.trajectory,
        &best.evaluation,
        Some(outcome.stats.wall_time_ms),
        certificate,
        extra,
    ))
}
