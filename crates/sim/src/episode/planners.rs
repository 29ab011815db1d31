//! The planners the loop can ask ([`LocalPlanner`]): the expert, and a student through the
//! guided sampler, each answering one agent-frame query with a [`Proposal`].

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_sampler::{ModuleTiming, PlanStatus, Planner};
use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;
use serde::{Deserialize, Serialize};

/// What a planner answered to one agent-frame query.
pub enum Proposal {
    /// A plan the planner reports feasible (agent frame).
    Feasible(Trajectory),
    /// No feasible plan, and why.
    Infeasible(String),
}

/// Where one query's planning time went (ms): the broad phase, the student's network, the
/// guides (goal, t_f, collision), the QP, the metrics, and the rest (for the expert: all but
/// its QP solves).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanningStages {
    pub broad_phase_ms: f64,
    pub network_ms: f64,
    pub guides_ms: f64,
    pub qp_ms: f64,
    pub metrics_ms: f64,
    pub other_ms: f64,
}

impl PlanningStages {
    /// The stages of one sampler query.
    pub fn of_sampler(t: &ModuleTiming) -> Self {
        let guides_ms = t.goal_ms + t.tf_guide_ms + t.collision_guide_ms;
        let staged = t.broad_phase_ms + t.network_ms + guides_ms + t.qp_ms + t.metrics_ms;
        Self {
            broad_phase_ms: t.broad_phase_ms,
            network_ms: t.network_ms,
            guides_ms,
            qp_ms: t.qp_ms,
            metrics_ms: t.metrics_ms,
            other_ms: (t.total_ms - staged).max(0.0),
        }
    }

    /// The sum of two (stage by stage).
    pub fn plus(&self, o: &Self) -> Self {
        Self {
            broad_phase_ms: self.broad_phase_ms + o.broad_phase_ms,
            network_ms: self.network_ms + o.network_ms,
            guides_ms: self.guides_ms + o.guides_ms,
            qp_ms: self.qp_ms + o.qp_ms,
            metrics_ms: self.metrics_ms + o.metrics_ms,
            other_ms: self.other_ms + o.other_ms,
        }
    }

    /// Every stage divided by `n` (unchanged for 0).
    pub fn per(&self, n: usize) -> Self {
        let d = n.max(1) as f64;
        Self {
            broad_phase_ms: self.broad_phase_ms / d,
            network_ms: self.network_ms / d,
            guides_ms: self.guides_ms / d,
            qp_ms: self.qp_ms / d,
            metrics_ms: self.metrics_ms / d,
            other_ms: self.other_ms / d,
        }
    }
}

/// A planner the loop can ask: the expert or a student through the guided sampler.
pub trait LocalPlanner {
    /// One query: the answer and the planner's warnings (a student's observation fields
    /// outside its checkpoint's training envelope); `Err` is a planner error (the episode
    /// ends as a failure with it).
    fn propose(
        &mut self,
        scenario: &Scenario,
        seed: u64,
    ) -> Result<(Proposal, Vec<String>), String>;

    /// Where the last query's time went, when the planner measures it.
    fn last_stages(&self) -> Option<PlanningStages> {
        None
    }
}

/// The optimisation expert; its answer is its cheapest demonstration.
pub struct ExpertPlanner {
    pub config: ExpertConfig,
    last_stages: Option<PlanningStages>,
}

impl ExpertPlanner {
    pub fn new(config: ExpertConfig) -> Self {
        Self {
            config,
            last_stages: None,
        }
    }
}

impl LocalPlanner for ExpertPlanner {
    fn propose(
        &mut self,
        scenario: &Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        let answer = cgd_expert::plan(scenario, &self.config);
        let stats = match &answer {
            Ok(outcome) => Some(&outcome.stats),
            Err(ExpertError::Infeasible { stats, .. }) => Some(stats),
            Err(_) => None,
        };
        self.last_stages = stats.map(|s| PlanningStages {
            qp_ms: s.qp_time_ms,
            other_ms: (s.wall_time_ms - s.qp_time_ms).max(0.0),
            ..PlanningStages::default()
        });
        let proposal = match answer {
            Ok(outcome) => Ok(match outcome.demonstrations.into_iter().next() {
                Some(d) => Proposal::Feasible(d.trajectory),
                None => Proposal::Infeasible("the expert returned no demonstration".into()),
            }),
            Err(ExpertError::Infeasible { reason, .. }) => Ok(Proposal::Infeasible(reason)),
            Err(e) => Err(e.to_string()),
        }?;
        Ok((proposal, Vec::new()))
    }

    fn last_stages(&self) -> Option<PlanningStages> {
        self.last_stages
    }
}

impl LocalPlanner for Planner {
    fn propose(
        &mut self,
        scenario: &Scenario,
        seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        let plan = self
            .plan_seeded(scenario, seed)
            .map_err(|e| e.to_string())?;
        let proposal = match (
            plan.status,
            plan.best_rollout().and_then(|r| r.trajectory.clone()),
        ) {
            (PlanStatus::Feasible, Some(t)) => Proposal::Feasible(t),
            (status, _) => Proposal::Infeasible(format!("sampler: {status:?}")),
        };
        Ok((proposal, plan.warnings))
    }

    fn last_stages(&self) -> Option<PlanningStages> {
        self.last_timing().map(PlanningStages::of_sampler)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sampler_query_splits_into_its_stages_and_the_rest() {
        let timing = ModuleTiming {
            broad_phase_ms: 0.1,
            network_ms: 2.0,
            goal_ms: 0.01,
            tf_guide_ms: 0.2,
            collision_guide_ms: 0.05,
            qp_ms: 1.5,
            metrics_ms: 0.3,
            total_ms: 4.5,
        };
        let stages = PlanningStages::of_sampler(&timing);
        assert!((stages.guides_ms - 0.26).abs() < 1e-12);
        let sum = stages.broad_phase_ms
            + stages.network_ms
            + stages.guides_ms
            + stages.qp_ms
            + stages.metrics_ms
            + stages.other_ms;
        assert!((sum - 4.5).abs() < 1e-12, "{stages:?}");
        let twice = stages.plus(&stages).per(2);
        assert!((twice.qp_ms - 1.5).abs() < 1e-12);
    }
}
