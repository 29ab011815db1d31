//! The broad phase of a query ([`Planner::plan`]): the sampler plans against the obstacles
//! that can come within the UAV's reach ([`cgd_scenario::Scenario::local`]), then every
//! rollout is checked against the others — its evaluation merged with the exact test's report
//! of every obstacle it may reach, its certificate extended with a far plane for each obstacle
//! it cannot ([`cgd_safety::extend_with_far_planes`]: sound by construction; where a rollout
//! may reach one, [`cgd_safety::extend_certificate`] adds its segment planes and checks the
//! whole certificate). When the chosen rollout reaches an obstacle
//! it was not planned against (it collides, or its certificate does not extend), the query is
//! planned again with those obstacles added, at most [`MAX_WIDENINGS`] times, and then against
//! the whole scene. Obstacles a plan cannot reach change nothing about it.

use std::cmp::Ordering;
use std::time::Instant;

use cgd_scenario::{Aabb, LocalScene, Obstacle, Scenario};

use crate::planner::Planner;
use crate::results::{Plan, PlanStatus, RolloutStatus};
use crate::SamplerError;

/// How often a query is planned again with the obstacles its chosen rollout reached, before
/// it is planned against the whole scene.
pub const MAX_WIDENINGS: usize = 2;

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

impl Planner {
    /// One whole query: the broad phase (see the module doc), every rollout, every module,
    /// metrics and selection. Every evaluation and certificate of the returned plan is
    /// against every obstacle of `scenario`.
    pub fn plan(&mut self, scenario: &Scenario) -> Result<Plan, SamplerError> {
        let started = Instant::now();
        let mut also: Vec<usize> = Vec::new();
        for widening in 0..=MAX_WIDENINGS + 1 {
            let t0 = Instant::now();
            let local = if widening > MAX_WIDENINGS {
                LocalScene {
                    scenario: scenario.clone(),
                    indices: (0..scenario.obstacles.len()).collect(),
                }
            } else {
                scenario.local(&also)
            };
            let mut broad_phase_ms = ms(t0);
            let mut plan = self.plan_scene(&local.scenario)?;
            let t1 = Instant::now();
            let reached = if local.is_whole(scenario) {
                Vec::new()
            } else {
                widen(
                    &mut plan,
                    scenario,
                    &local,
                    self.config().safe.sweep_samples_per_segment,
                )
            };
            broad_phase_ms += ms(t1);
            plan.timing.broad_phase_ms += broad_phase_ms;
            if reached.is_empty() {
                plan.timing.total_ms = ms(started);
                self.last_timing = Some(plan.timing);
                return Ok(plan);
            }
            also.extend(reached);
        }
        // the last round plans against the whole scene, which reaches nothing beyond it
        Err(SamplerError::Config {
            field: "scenario.obstacles".into(),
            reason: "the broad phase did not settle".into(),
        })
    }
}

/// Checks every rollout of `plan` (made against `local`) against the rest of `whole`;
/// returns the obstacles the chosen rollout reaches and is not proven clear of (empty: the
/// plan stands).
fn widen(
    plan: &mut Plan,
    whole: &Scenario,
    local: &LocalScene,
    sweep_samples: usize,
) -> Vec<usize> {
    let far = local.far_indices(whole);
    // one bound per far obstacle, over the longest rollout (boxes never shrink: it holds
    // each obstacle over every rollout's [0, t_f])
    let longest_s = plan
        .rollouts
        .iter()
        .filter_map(|r| r.trajectory.as_ref().map(|t| t.t_final_s()))
        .fold(0.0, f64::max);
    let bounds: Vec<(usize, Aabb)> = far
        .iter()
        .map(|&o| (o, whole.obstacles[o].bound_until(longest_s)))
        .collect();
    // The box of every rollout's control points: a far obstacle apart from it is apart from
    // each rollout, and one plane serves them all; the others are taken rollout by rollout.
    let plans: Vec<Option<Aabb>> = plan
        .rollouts
        .iter()
        .map(|r| {
            r.trajectory
                .as_ref()
                .map(|t| Aabb::of_points(t.position.control_points()))
        })
        .collect();
    let all_plans = Aabb::of_points(plans.iter().flatten().flat_map(|b| [&b.lo, &b.hi]));
    let mut shared: Vec<cgd_safety::FarPlane> = Vec::with_capacity(bounds.len());
    let mut each: Vec<(usize, Aabb)> = Vec::new();
    // each far obstacle's distance to every plan (a lower bound on its clearance)
    let mut distances_m: Vec<(usize, &Aabb, f64)> = Vec::with_capacity(bounds.len());
    for (o, bound) in &bounds {
        match cgd_safety::far_plane(*o, &all_plans, bound) {
            Some(plane) => shared.push(plane),
            None => each.push((*o, *bound)),
        }
        distances_m.push((*o, bound, bound.distance_m(&all_plans)));
    }
    let before = plan.best_rollout().map(|r| {
        (
            r.evaluation.is_some_and(|e| e.is_feasible()),
            r.certificate.is_some(),
        )
    });
    let best_index = plan.best;
    for (index, rollout) in plan.rollouts.iter_mut().enumerate() {
        let Some(trajectory) = rollout.trajectory.as_ref() else {
            continue;
        };
        let position = &trajectory.position;
        let this_plan = plans[index].unwrap_or(all_plans);
        rollout.evaluation = rollout.evaluation.map(|e| {
            // only those that may collide or come closer than the nearest so far, to every
            // plan and then to this one (NaN keeps the obstacle)
            let within =
                |d: f64| d.partial_cmp(&e.safety.min_clearance_m) != Some(Ordering::Greater);
            let nearer: Vec<&Obstacle> = distances_m
                .iter()
                .filter(|(_, bound, d)| within(*d) && within(bound.distance_m(&this_plan)))
                .map(|&(o, _, _)| &whole.obstacles[o])
                .collect();
            e.with_obstacles(position, &nearer)
        });
        if let Some(certificate) = rollout.certificate.take() {
            // far planes alone are sound by construction (each lies in a gap between the
            // rollouts' box and a box that holds the obstacle; the local certificate was
            // checked by the safe QP); `cgd check` verifies them as any other, and so does
            // the filter below for the chosen rollout
            // the obstacles no plane serves for every rollout: bound over this one's t_f
            let each_here: Vec<(usize, Aabb)> = each
                .iter()
                .map(|&(o, _)| (o, whole.obstacles[o].bound_until(trajectory.t_final_s())))
                .collect();
            let by_construction = cgd_safety::extend_with_far_planes(
                &certificate,
                &local.indices,
                &shared,
                &each_here,
                position,
                &whole.obstacles,
            )
            // the chosen rollout's, which a plan file carries, is checked as `cgd check` will
            .filter(|c| {
                Some(index) != best_index
                    || cgd_safety::verify(c, position, &whole.obstacles).is_ok()
            });
            rollout.certificate = by_construction.or_else(|| {
                cgd_safety::extend_certificate(
                    &certificate,
                    &local.indices,
                    &shared,
                    &each_here,
                    position,
                    &whole.obstacles,
                    sweep_samples,
                )
            });
            if rollout.certificate.is_none() && rollout.status == RolloutStatus::Ok {
                rollout.status = RolloutStatus::Uncertified(
                    "it reaches an obstacle it was not planned against".into(),
                );
            }
        }
    }
    let Some(best) = plan.best_rollout() else {
        return Vec::new();
    };
    let after = (
        best.evaluation.is_some_and(|e| e.is_feasible()),
        best.certificate.is_some(),
    );
    let reached = match &best.trajectory {
        Some(t) if before != Some(after) => {
            whole.reached_by(&far, &t.position, cgd_safety::FAR_GAP_M)
        }
        _ => Vec::new(),
    };
    if plan.status == PlanStatus::Feasible && !after.0 {
        plan.status = PlanStatus::NoFeasibleRollout;
    }
    reached
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::{ModuleTiming, Rollout};
    use cgd_metrics::{evaluate, CostConfig};
    use cgd_trajectory::{Action, InitialState, Limits, Trajectory};
    use nalgebra::Vector3;

    /// A plan of one rollout flying straight to x = 10 m, made (and certified) against the
    /// local scene only.
    fn straight_plan(local: &Scenario) -> Plan {
        let action = Action {
            free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| local.goal * f),
            free_yaw: [0.0; 6],
            t_final_s: 6.0,
        };
        let trajectory = Trajectory::from_action(&local.start, &action).unwrap();
        let evaluation = evaluate(&trajectory, local, &CostConfig::default());
        let certificate = cgd_safety::certify(&trajectory.position, &local.obstacles, 4);
        assert!(certificate.is_some());
        Plan {
            rollouts: vec![Rollout {
                action,
                trajectory: Some(trajectory),
                evaluation: Some(evaluation),
                status: RolloutStatus::Ok,
                t_final_raises: 0,
                t_final_shortenings: 0,
                certificate,
            }],
            best: Some(0),
            status: if evaluation.is_feasible() {
                PlanStatus::Feasible
            } else {
                PlanStatus::NoFeasibleRollout
            },
            timing: ModuleTiming::default(),
            warnings: Vec::new(),
        }
    }

    fn whole(with_blocker: bool) -> Scenario {
        let beside = Obstacle::fixed(Vector3::new(5.0, 3.0, 0.0), Vector3::repeat(1.0));
        let far = Obstacle::fixed(Vector3::new(5.0, 80.0, 0.0), Vector3::repeat(1.0));
        // on the path: left out of the local scene below, as if it lay beyond the reach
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

    fn local_of(whole: &Scenario) -> LocalScene {
        LocalScene {
            scenario: Scenario {
                obstacles: vec![whole.obstacles[0].clone()],
                ..whole.clone()
            },
            indices: vec![0],
        }
    }

    #[test]
    fn a_plan_clear_of_the_far_obstacles_stands_with_a_certificate_of_all_of_them() {
        let whole = whole(false);
        let local = local_of(&whole);
        let mut plan = straight_plan(&local.scenario);
        assert_eq!(plan.status, PlanStatus::Feasible);
        assert!(widen(&mut plan, &whole, &local, 4).is_empty());
        let rollout = &plan.rollouts[0];
        let certificate = rollout.certificate.as_ref().unwrap();
        let position = &rollout.trajectory.as_ref().unwrap().position;
        cgd_safety::verify(certificate, position, &whole.obstacles).unwrap();
        // the box 80 m away (index 1 of the whole scene): one far plane
        assert!(
            certificate.far.iter().any(|p| p.obstacle == 1),
            "{certificate:?}"
        );
        assert_eq!(plan.status, PlanStatus::Feasible);
    }

    #[test]
    fn a_plan_through_an_obstacle_it_was_not_planned_against_asks_for_it() {
        let whole = whole(true);
        let local = local_of(&whole);
        let mut plan = straight_plan(&local.scenario);
        assert_eq!(widen(&mut plan, &whole, &local, 4), vec![2]);
        let rollout = &plan.rollouts[0];
        assert!(rollout.evaluation.unwrap().collision);
        assert!(rollout.certificate.is_none());
        assert!(matches!(rollout.status, RolloutStatus::Uncertified(_)));
        assert_eq!(plan.status, PlanStatus::NoFeasibleRollout);
    }
}
