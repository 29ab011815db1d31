//! A query's result as a plan file (docs/formats.md): the chosen rollout's trajectory, metrics and
//! certificate, and what the sampler adds — its status, the checkpoint, the modules, the time
//! of every module and every rollout's status, trajectory and metrics. `cgd sample` writes it;
//! the Python package returns it as a dict.

use cgd_metrics::{MetricsJson, PlanJson, TrajectoryJson};
use cgd_scenario::Scenario;
use serde_json::json;

use crate::{Plan, PlanStatus, Planner};

impl PlanStatus {
    /// Its name in a plan file: `feasible`, `no_feasible_rollout` or `network_failure`.
    pub fn name(self) -> &'static str {
        match self {
            PlanStatus::Feasible => "feasible",
            PlanStatus::NoFeasibleRollout => "no_feasible_rollout",
            PlanStatus::NetworkFailure => "network_failure",
        }
    }
}

impl Planner {
    /// The plan file of `plan`, which this planner made for `scenario` with the checkpoint
    /// `checkpoint` names; `None` when no rollout has a trajectory (every one non-finite).
    pub fn plan_file(
        &self,
        plan: &Plan,
        scenario: &Scenario,
        checkpoint: &str,
    ) -> Option<PlanJson> {
        let best = plan.best_rollout()?;
        let (trajectory, evaluation) = (best.trajectory.as_ref()?, best.evaluation.as_ref()?);
        let t = &plan.timing;
        let rollouts: Vec<serde_json::Value> = plan
            .rollouts
            .iter()
            .map(|r| {
                json!({
                    "status": r.status,
                    "t_final_raises": r.t_final_raises,
                    "trajectory": r.trajectory.as_ref().map(TrajectoryJson::from_trajectory),
                    "metrics": r.evaluation.as_ref().map(|e| MetricsJson::from_evaluation(e, None)),
                })
            })
            .collect();
        let extra = json!({
            "planner": "cgd-sampler",
            "status": plan.status.name(),
            "checkpoint": checkpoint,
            "student": format!("{:?}", self.student().kind()).to_lowercase(),
            "modules": self.config().modules().label(),
            "start_step": self.config().goal_conditioning.start_step,
            "best_rollout": plan.best,
            "timing": {
                "broad_phase_ms": t.broad_phase_ms, "network_ms": t.network_ms, "goal_ms": t.goal_ms, "tf_guide_ms": t.tf_guide_ms,
                "collision_guide_ms": t.collision_guide_ms, "qp_ms": t.qp_ms,
                "metrics_ms": t.metrics_ms, "total_ms": t.total_ms,
            },
            "warnings": plan.warnings,
            "rollouts": rollouts,
        });
        let serde_json::Value::Object(extra) = extra else {
            return None;
        };
        Some(PlanJson::new(
            scenario,
            trajectory,
            evaluation,
            Some(t.total_ms),
            best.certificate.clone(),
            extra,
        ))
    }
}
