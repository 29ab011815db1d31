//! The broad phase of an expert query ([`plan`]): the expert plans against the obstacles that
//! can come within the UAV's reach ([`cgd_scenario::Scenario::local`]); each demonstration is
//! then judged against every other obstacle too (the exact test, which skips those it cannot
//! reach), and one that collides with any is dropped. When the cheapest demonstration was
//! dropped, or none is left, the query is planned again with the obstacles the dropped ones
//! reached, at most [`MAX_WIDENINGS`] times, and then against the whole scene. Obstacles a plan
//! cannot reach change nothing about it.

use cgd_scenario::{LocalScene, Obstacle, Scenario};

use crate::search::plan_scene;
use crate::{Demonstration, ExpertConfig, ExpertError, ExpertOutcome};

/// How often a query is planned again with the obstacles its demonstrations reached, before
/// it is planned against the whole scene.
pub const MAX_WIDENINGS: usize = 2;

/// Plans every mode of `scenario` (docs/problem.md#the-expert): up to `config.max_modes`
/// distinct, verified demonstrations, cheapest first, each judged against every obstacle.
/// `Err(Infeasible)` when no mode survives; solver failures are counted in the stats, never
/// turned into a plan.
pub fn plan(scenario: &Scenario, config: &ExpertConfig) -> Result<ExpertOutcome, ExpertError> {
    let mut also: Vec<usize> = Vec::new();
    let mut wall_time_ms = 0.0;
    for widening in 0..=MAX_WIDENINGS {
        let local = scenario.local(&also);
        if local.is_whole(scenario) {
            break;
        }
        let outcome = plan_scene(&local.scenario, config);
        let far = local.far_indices(scenario);
        let (kept, reached) = match outcome {
            Ok(outcome) => {
                wall_time_ms += outcome.stats.wall_time_ms;
                judge(outcome, scenario, &far)
            }
            // No plan against the near obstacles: none against more of them either.
            Err(e) => return Err(with_time(e, wall_time_ms)),
        };
        if reached.is_empty() || widening == MAX_WIDENINGS {
            if let Some(mut outcome) = kept.filter(|_| reached.is_empty()) {
                outcome.stats.wall_time_ms = wall_time_ms;
                return Ok(outcome);
            }
        }
        also.extend(reached);
    }
    let whole = LocalScene {
        scenario: scenario.clone(),
        indices: (0..scenario.obstacles.len()).collect(),
    };
    plan_scene(&whole.scenario, config)
        .map(|mut outcome| {
            outcome.stats.wall_time_ms += wall_time_ms;
            outcome
        })
        .map_err(|e| with_time(e, wall_time_ms))
}

/// The error with the time earlier rounds took added.
fn with_time(error: ExpertError, earlier_ms: f64) -> ExpertError {
    match error {
        ExpertError::Infeasible { reason, mut stats } => {
            stats.wall_time_ms += earlier_ms;
            ExpertError::Infeasible { reason, stats }
        }
        other => other,
    }
}

/// Judges each demonstration against the obstacles `far` of `whole`: the outcome with those
/// that stay feasible (None when the cheapest did not), and the far obstacles the dropped ones
/// may reach (empty: the outcome stands).
fn judge(
    mut outcome: ExpertOutcome,
    whole: &Scenario,
    far: &[usize],
) -> (Option<ExpertOutcome>, Vec<usize>) {
    let far_obstacles: Vec<&Obstacle> = far.iter().map(|&o| &whole.obstacles[o]).collect();
    let mut dropped: Vec<Demonstration> = Vec::new();
    let mut kept: Vec<Demonstration> = Vec::new();
    for mut d in std::mem::take(&mut outcome.demonstrations) {
        d.evaluation = d
            .evaluation
            .with_obstacles(&d.trajectory.position, &far_obstacles);
        if d.evaluation.is_feasible() {
            kept.push(d);
        } else {
            outcome.stats.rejected_candidates += 1;
            dropped.push(d);
        }
    }
    let cheapest_dropped = match (dropped.first(), kept.first()) {
        (Some(_), None) => true,
        (Some(a), Some(b)) => a.evaluation.cost.total <= b.evaluation.cost.total,
        _ => false,
    };
    let mut reached: Vec<usize> = dropped
        .iter()
        .flat_map(|d| whole.reached_by(far, &d.trajectory.position, cgd_safety::FAR_GAP_M))
        .collect();
    reached.sort_unstable();
    reached.dedup();
    outcome.demonstrations = kept;
    if cheapest_dropped {
        (None, reached)
    } else {
        (Some(outcome), Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SolveStats;
    use cgd_metrics::{evaluate, CostConfig};
    use cgd_trajectory::{Action, InitialState, Limits, Trajectory};
    use nalgebra::Vector3;

    fn scene(with_blocker: bool) -> Scenario {
        let beside = Obstacle::fixed(Vector3::new(5.0, 3.0, 0.0), Vector3::repeat(1.0));
        let far = Obstacle::fixed(Vector3::new(5.0, 80.0, 0.0), Vector3::repeat(1.0));
        let blocker = Obstacle::fixed(Vector3::new(5.0, 0.0, 0.0), Vector3::repeat(1.0));
        let mut obstacles = vec![beside, far];
        if with_blocker {
            obstacles.push(blocker);
        }
        Scenario {
            start: InitialState::at_rest(),
            goal: Vector3::new(10.0, 0.0, 0.0),
            obstacles,
            limits: Limits::TRAINING,
        }
    }

    /// One demonstration flying straight to the goal, judged against the first obstacle only.
    fn straight(whole: &Scenario) -> ExpertOutcome {
        let local = Scenario {
            obstacles: vec![whole.obstacles[0].clone()],
            ..whole.clone()
        };
        let action = Action {
            free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| whole.goal * f),
            free_yaw: [0.0; 6],
            t_final_s: 6.0,
        };
        let trajectory = Trajectory::from_action(&whole.start, &action).unwrap();
        let evaluation = evaluate(&trajectory, &local, &CostConfig::default());
        assert!(evaluation.is_feasible());
        ExpertOutcome {
            demonstrations: vec![Demonstration {
                trajectory,
                evaluation,
                mode: "straight".into(),
            }],
            stats: SolveStats::default(),
        }
    }

    #[test]
    fn a_demonstration_clear_of_the_far_obstacles_stands() {
        let whole = scene(false);
        let (kept, reached) = judge(straight(&whole), &whole, &[1]);
        assert!(reached.is_empty());
        assert_eq!(kept.unwrap().demonstrations.len(), 1);
    }

    #[test]
    fn a_demonstration_through_a_far_obstacle_is_dropped_and_names_it() {
        let whole = scene(true);
        let (kept, reached) = judge(straight(&whole), &whole, &[1, 2]);
        assert!(kept.is_none());
        assert_eq!(reached, vec![2]);
    }
}
