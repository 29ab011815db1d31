//! What one query returns: every rollout (its action, trajectory, metrics, status and
//! certificate), the chosen one, the plan's status and the time each module took.

use cgd_metrics::Evaluation;
use cgd_safety::Certificate;
use cgd_trajectory::{Action, Trajectory};
use serde::{Deserialize, Serialize};

/// What happened to one rollout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "detail")]
pub enum RolloutStatus {
    Ok,
    /// The network produced NaN or infinity.
    NonFinite(String),
    /// No t_f within the allowed raises made the QP feasible, or the solver failed.
    QpFailed(String),
    /// The safe QP found no plan beyond separating planes (the dynamic-limits QP's answer is
    /// kept, judged by the exact collision test, and carries no certificate).
    Uncertified(String),
}

/// One of the N trajectories of a query.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub action: Action,
    pub trajectory: Option<Trajectory>,
    pub evaluation: Option<Evaluation>,
    pub status: RolloutStatus,
    /// How often the QP raised t_f for this rollout.
    pub t_final_raises: usize,
    /// How often a shorter t_f replaced the QP's first feasible one (`qp.t_final_shortenings`;
    /// only the chosen rollout is shortened).
    pub t_final_shortenings: usize,
    /// The safe QP's planes, when it solved: the rollout is collision-free by construction
    /// relative to the scenario's (predicted) obstacle paths.
    pub certificate: Option<Certificate>,
}

/// Wall time of each module over one whole query (ms). With `threads` > 1 the QP's and the
/// metrics' times are summed over the rollouts, so they may exceed `total_ms`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModuleTiming {
    /// The broad phase: choosing the obstacles the query plans against, and checking the
    /// plans against the others.
    #[serde(default)]
    pub broad_phase_ms: f64,
    pub network_ms: f64,
    pub goal_ms: f64,
    pub tf_guide_ms: f64,
    pub collision_guide_ms: f64,
    pub qp_ms: f64,
    pub metrics_ms: f64,
    pub total_ms: f64,
}

/// The outcome of a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    /// The chosen rollout is collision-free and within every limit.
    Feasible,
    /// No rollout is both: the chosen one is the best infeasible, kept apart and marked.
    NoFeasibleRollout,
    /// Every rollout was non-finite: there is no trajectory at all.
    NetworkFailure,
}

/// The result of one query.
#[derive(Clone, Debug)]
pub struct Plan {
    pub rollouts: Vec<Rollout>,
    /// Index of the chosen rollout (best of N), if any rollout has a trajectory.
    pub best: Option<usize>,
    pub status: PlanStatus,
    pub timing: ModuleTiming,
    /// Out-of-training-range fields and other notes.
    pub warnings: Vec<String>,
}

impl Plan {
    pub fn best_rollout(&self) -> Option<&Rollout> {
        self.best.map(|i| &self.rollouts[i])
    }
    pub fn best_evaluation(&self) -> Option<&Evaluation> {
        self.best_rollout().and_then(|r| r.evaluation.as_ref())
    }
}
