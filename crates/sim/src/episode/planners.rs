//! The planners the loop can ask ([`LocalPlanner`]): the expert, and a student through the
//! guided sampler, each answering one agent-frame query with a [`Proposal`].

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_sampler::{PlanStatus, Planner};
use cgd_scenario::Scenario;
use cgd_trajectory::Trajectory;

/// What a planner answered to one agent-frame query.
pub enum Proposal {
    /// A plan the planner reports feasible (agent frame).
    Feasible(Trajectory),
    /// No feasible plan, and why.
    Infeasible(String),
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
}

/// The optimisation expert; its answer is its cheapest demonstration.
pub struct ExpertPlanner {
    pub config: ExpertConfig,
}

impl LocalPlanner for ExpertPlanner {
    fn propose(
        &mut self,
        scenario: &Scenario,
        _seed: u64,
    ) -> Result<(Proposal, Vec<String>), String> {
        let proposal = match cgd_expert::plan(scenario, &self.config) {
            Ok(outcome) => Ok(match outcome.demonstrations.into_iter().next() {
                Some(d) => Proposal::Feasible(d.trajectory),
                None => Proposal::Infeasible("the expert returned no demonstration".into()),
            }),
            Err(ExpertError::Infeasible { reason, .. }) => Ok(Proposal::Infeasible(reason)),
            Err(e) => Err(e.to_string()),
        }?;
        Ok((proposal, Vec::new()))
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
}
