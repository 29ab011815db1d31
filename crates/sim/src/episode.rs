//! One episode of closed-loop replanning ([`run_episode`]).
//!
//! The loop and its replanning instant live here; the planners it asks (`planners`), the state
//! and judged test on a plan (`judge`), the agent-frame query (`query`) and the flight metrics
//! (`metrics`) in child modules.
//!
//! A perfect tracker flies the committed plan (at first: hovering at the start). At each
//! replanning instant `t` the planner is asked for a plan that takes over at the switch time
//! `t_s = t + Δ` (clock `frozen`; `wall`: see below):
//!
//! 1. the committed plan's state at `t_s` (beyond its end: hovering at its end point) gives
//!    the agent frame: translated to the position `p`, rotated by the multiple `φ` of 90°
//!    nearest the yaw `ψ` ([`AgentFrame::world_aligned`]: it only permutes and negates the x
//!    and y axes, so the world's per-axis limits and axis-aligned boxes hold unchanged in it);
//!    the query's start yaw is the UAV's yaw relative to the frame, `ψ − φ` (within ±45°;
//!    the planners' yaw tracks a bearing measured in the frame, so a plan made from yaw 0 and
//!    shifted by `ψ − φ` afterwards would look that far off its target);
//! 2. the local goal is the global goal if it lies within `local_goal_m` of `p`, else the
//!    point `local_goal_m` along the straight line to it; a local goal inside a predicted box
//!    (at 0 or 10 s, without its growth: the scenario validator's rule; a growing box also at
//!    about the arrival, `2 |goal| / v_max` within [1, 10] s) is moved back toward `p` in steps of
//!    `goal_backoff_step_m` (none left: a fallback);
//! 3. every obstacle's predicted centre path over `[t_s, t_s + 10]` ([`crate::predict`]) —
//!    `exact`: the true path; `constant-velocity`: the centre and velocity observed at `t`, on
//!    a line; `tracked`: the Kalman filter's mean after the noisy measurements up to `t`,
//!    extrapolated with its model — is fitted with `cgd_scenario::distribution::fit_path` in
//!    world coordinates (10 control points, the planners' format; an exact prediction's box
//!    grows by the fit's deviation from the true path), then mapped into the agent frame
//!    (control points, exactly); the box is the rotated box's bounding box, which in the
//!    world-aligned frame is the same box with its x and y sides swapped at odd quarter turns
//!    (`agent_box = "same"` keeps the world's side order);
//! 4. the agent-frame scenario is validated (a state whose per-axis velocity or acceleration
//!    exceeds a limit is a fallback, never a clamp, so the flown path stays continuous; every
//!    committed plan keeps the world's per-axis limits, so this only catches a planner's
//!    rounding), the planner plans, and its trajectory returns to the world (position control
//!    points rotated and translated, `φ` added to the yaw);
//! 5. the plan is committed only if the planner reports it feasible *and* the exact test finds
//!    it clear, in the world frame, of every true path (exact prediction) or predicted path
//!    (constant velocity, tracked: what the drone knows, its box grown by `[loop.growth]`),
//!    with the true axis-aligned box, over `[0, H]` from the switch time, `H` =
//!    `hover_horizon_s` (by default 10 s, the prediction horizon): the plan's flight *and* the
//!    hover at its end point that follows it until `H` (safe after `t_f`). Else the
//!    drone keeps its plan (a fallback), and the fallback records whether the kept plan's
//!    remainder, from `t_s` to `t_s + H` (its hover included), is clear of the same judged
//!    obstacles (`kept_plan_clear`; a blocked one is counted, `kept_plan_blocked`): nothing
//!    safer is known then, so the loop keeps it either way (under `exact` prediction the
//!    judged obstacles are the true ones, so a committed plan stays clear for `H` after its
//!    switch time, hover included: only `H` without a commit can let a box reach the UAV,
//!    and a blocked kept plan says so beforehand). A planner error ends the episode
//!    as a failure with the reason. A committed plan that ends within `goal_tolerance_m` of
//!    the goal and is clear of every judged obstacle (as in 5) over the next `H` (exact test)
//!    is kept without a query: near the goal a fresh plan only adds detours (the students,
//!    asked for goals closer than they were trained on, otherwise circle it).
//!
//! Clock `wall`: the state at `t + max(Δ, planning time)` cannot be known before the query
//! ends, so the query plans from the state at `t + max(Δ, the previous query's time)`; a query
//! that takes longer than that is late and dropped (a fallback, counted in the queries past Δ),
//! and the next instant is `t + max(that step, planning time)`.
//!
//! Safety is decided exactly, never sampled: each flown stretch `[t, t_next]` of the committed
//! piece is run through [`cgd_metrics::exact_collision_window`] against every true world path
//! (the obstacle's clock shifted by the piece's start). A collision ends the episode at the end
//! of the stretch in which it begins (so the deepest penetration is that stretch's);
//! `flight_time_s` is then the first instant inside. Success is checked at the replanning
//! instants: within `goal_tolerance_m` of the goal at under `goal_speed_m_s`; so is `stuck`:
//! a UAV not at the goal whose position at every instant of the last `stuck_after_s` lies
//! within `stuck_radius_m` of where it was at their start (a timeout due at the same instant
//! wins). Path length and
//! FOV are sampled every `sample_period_s`; the jerk integral and the limit use are exact, the
//! limit use per axis of the WORLD ([`crate::limit_use`]: what the user's limits promise); a
//! flight whose use exceeds 1 (beyond a 1e-9 rounding allowance) is a limit violation.

use std::collections::BTreeMap;
use std::time::Instant;

use cgd_metrics::{scene_collision_window, CollisionReport, CollisionWindow, LimitUsage};
use cgd_scenario::{Growth, Obstacle, Scenario, OBSERVED_WINDOW_BOUNDS_S};
use cgd_trajectory::{BSpline, InitialState, Trajectory};
use nalgebra::{Vector1, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{AgentBox, Clock, LoopConfig, Prediction};
use crate::frame::AgentFrame;
use crate::limit_use::world_limit_use;
use crate::predict::{predictors, Predictor, TrackInstant};
use crate::world::{World, PREDICTION_HORIZON_S};

/// Half-angle of the camera cone of the FOV metric (deg), as the cost's.
pub const FOV_HALF_ANGLE_DEG: f64 = 38.0;

mod judge;
mod metrics;
mod planners;
mod query;

pub use judge::{hover, judged_clear, state_at, JudgedStretch};
use metrics::flight_metrics;
pub use planners::{ExpertPlanner, LocalPlanner, PlanningStages, Proposal};
use query::agent_scenario;
mod record;
pub use record::{Episode, EpisodeRecord, Fallback, Outcome, Piece};

/// [`query::detour_directions`], for the tests of other modules.
#[cfg(test)]
pub(crate) fn detour_directions_for_tests(
    world: &World,
    config: &LoopConfig,
    p: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    query::detour_directions(world, config, p)
}

/// The exact test of `piece` over world time `[from_s, until_s]` against the true paths.
fn flown_collision(piece: &Piece, world: &World, from_s: f64, until_s: f64) -> CollisionReport {
    let window = CollisionWindow {
        obstacle_time_offset_s: piece.t_start_s,
        from_s: (from_s - piece.t_start_s).max(0.0),
        until_s: until_s - piece.t_start_s,
    };
    scene_collision_window(&piece.trajectory.position, &world.obstacles, &window)
}

/// What one replanning instant produced.
enum Replan {
    Committed(Trajectory),
    Fallback(&'static str),
    Skipped,
    Error(String),
}

/// The episode of a world that could not be flown at all (`reason` says why): a failure with
/// no piece flown.
fn failed_before_flight(world: &World, mut record: EpisodeRecord, reason: String) -> Episode {
    record.outcome = Outcome::Failure;
    record.reason = Some(reason);
    record.min_clearance_m = f64::MAX;
    Episode {
        world: world.clone(),
        pieces: Vec::new(),
        record,
        queries: Vec::new(),
        tracking: Vec::new(),
        fallbacks: Vec::new(),
    }
}

/// Runs one episode of `world` with `planner`; never panics on planner trouble (a planner
/// error is a failure outcome). `seed` is the episode's seed: query `k` uses
/// `seed × 1_000_003 + k` (wrapping) as its noise seed.
pub fn run_episode(
    world: &World,
    config: &LoopConfig,
    planner: &mut dyn LocalPlanner,
    index: usize,
    seed: u64,
) -> Episode {
    let period = config.period_s;
    let mut record = EpisodeRecord {
        index,
        seed,
        families: world
            .families
            .iter()
            .map(|f| f.name().to_string())
            .collect(),
        outcome: Outcome::Timeout,
        reason: None,
        flight_time_s: 0.0,
        collision: false,
        max_penetration_m: 0.0,
        min_clearance_m: f64::INFINITY,
        path_length_m: 0.0,
        jerk_integral: 0.0,
        limit_use: LimitUsage::default(),
        fov_fraction: 0.0,
        replans: 0,
        queries: 0,
        fallbacks: 0,
        fallback_reasons: BTreeMap::new(),
        detours: 0,
        planning_stages_ms: PlanningStages::default(),
        kept_plan_blocked: 0,
        queries_past_period: 0,
        out_of_envelope_queries: 0,
        out_of_envelope_fields: BTreeMap::new(),
        planning_ms: Vec::new(),
    };
    let mut pieces = match hover(world.start.position, world.start.yaw, period) {
        Ok(trajectory) => vec![Piece {
            t_start_s: 0.0,
            t_end_s: 0.0,
            trajectory,
        }],
        Err(e) => {
            return failed_before_flight(world, record, format!("cannot hover at the start: {e}"))
        }
    };
    let mut predictors = match predictors(config, world.obstacles.len(), seed) {
        Ok(p) => p,
        Err(reason) => return failed_before_flight(world, record, reason),
    };
    let mut tracking = Vec::new();
    let mut t = 0.0;
    let mut step_index: u64 = 0;
    let mut last_planning_s = 0.0;
    let mut safety = CollisionReport::CLEAR;
    let mut queries = Vec::new();
    let mut fallbacks = Vec::new();
    // where the UAV has stayed (within `stuck_radius_m`) since when: `stuck` after
    // `stuck_after_s`
    let (mut still_at_m, mut still_since_s) = (world.start.position, 0.0);
    let end_s = loop {
        let current = pieces.len() - 1;
        let state = state_at(&pieces[current].trajectory, t - pieces[current].t_start_s);
        if (state.position - world.goal).norm() <= config.goal_tolerance_m
            && state.velocity.norm() < config.goal_speed_m_s
        {
            record.outcome = Outcome::Success;
            break t;
        }
        if t >= config.timeout_s - 1e-9 {
            record.outcome = Outcome::Timeout;
            break t;
        }
        if (state.position - still_at_m).norm() > config.stuck_radius_m {
            (still_at_m, still_since_s) = (state.position, t);
        } else if t - still_since_s >= config.stuck_after_s - 1e-9 {
            record.outcome = Outcome::Stuck;
            break t;
        }
        // frozen: the k-th instant is exactly k Δ (no drift), and each stretch starts where
        // the last one ended, so the exact checks tile the flight without gaps
        let (step, t_switch) = match config.clock {
            Clock::Frozen => (period, (step_index + 1) as f64 * period),
            Clock::Wall => {
                let step = period.max(last_planning_s);
                (step, t + step)
            }
        };
        let query_seed = seed.wrapping_mul(1_000_003).wrapping_add(step_index);
        let started = Instant::now();
        let (outcome, predicted_world) = replan(
            world,
            config,
            &pieces[current],
            t,
            t_switch,
            planner,
            &mut predictors,
            &mut tracking,
            query_seed,
            &mut record,
            if config.record_queries {
                Some(&mut queries)
            } else {
                None
            },
        );
        let planning_s = started.elapsed().as_secs_f64();
        let (outcome, t_next) = match config.clock {
            Clock::Frozen => (outcome, t_switch),
            Clock::Wall => {
                if !matches!(outcome, Replan::Skipped) {
                    last_planning_s = planning_s;
                }
                if planning_s > step {
                    let late = match outcome {
                        Replan::Committed(_) => Replan::Fallback("late"),
                        other => other,
                    };
                    (late, t + planning_s)
                } else {
                    (outcome, t_switch)
                }
            }
        };
        // the stretch flown while planning, on the committed piece, against the true paths
        let flown = flown_collision(&pieces[current], world, t, t_next);
        safety = safety.merge(flown);
        if flown.collision {
            record.outcome = Outcome::Collision;
            record.collision = true;
            let first = flown.first_inside_s.unwrap_or(0.0) + pieces[current].t_start_s;
            record.flight_time_s = first;
            pieces[current].t_end_s = t_next;
            break t_next;
        }
        match outcome {
            Replan::Committed(trajectory) => {
                pieces[current].t_end_s = t_next;
                pieces.push(Piece {
                    t_start_s: t_next,
                    t_end_s: t_next,
                    trajectory,
                });
            }
            Replan::Fallback(why) => {
                record.fallbacks += 1;
                *record.fallback_reasons.entry(why.to_string()).or_insert(0) += 1;
                let piece = &pieces[current];
                let tau_switch_s = t_switch - piece.t_start_s;
                let kept_plan_clear = judged_clear(
                    world,
                    &predicted_world,
                    config.prediction,
                    t_switch,
                    &JudgedStretch {
                        position: &piece.trajectory.position,
                        start_s: piece.t_start_s,
                        from_s: tau_switch_s,
                        until_s: tau_switch_s + config.hover_horizon_s,
                    },
                );
                if !kept_plan_clear {
                    record.kept_plan_blocked += 1;
                }
                fallbacks.push(Fallback {
                    t,
                    reason: why.to_string(),
                    kept_plan_clear,
                });
            }
            Replan::Skipped => {}
            Replan::Error(reason) => {
                record.outcome = Outcome::Failure;
                record.reason = Some(reason);
                break t;
            }
        }
        step_index += 1;
        t = t_next;
    };
    if let Some(last) = pieces.last_mut() {
        last.t_end_s = last.t_end_s.max(end_s);
    }
    // a piece never flown (committed at the very end) is dropped
    pieces.retain(|p| p.t_end_s > p.t_start_s);
    if record.outcome != Outcome::Collision {
        record.flight_time_s = end_s;
    }
    record.max_penetration_m = safety.max_penetration_m;
    // finite, so that the record reads back (JSON has no infinity)
    record.min_clearance_m = if safety.min_clearance_m.is_finite() {
        safety.min_clearance_m
    } else {
        f64::MAX
    };
    flight_metrics(world, &pieces, config.sample_period_s, &mut record);
    Episode {
        world: world.clone(),
        pieces,
        record,
        queries,
        tracking,
        fallbacks,
    }
}

/// One replanning instant (see the module doc), and the predicted obstacles it planned
/// against (world coordinates, time 0 at `t_switch_s`; empty after a predictor error).
#[allow(clippy::too_many_arguments)]
fn replan(
    world: &World,
    config: &LoopConfig,
    current: &Piece,
    t_observe_s: f64,
    t_switch_s: f64,
    planner: &mut dyn LocalPlanner,
    predictors: &mut [Box<dyn Predictor>],
    tracking: &mut Vec<TrackInstant>,
    query_seed: u64,
    record: &mut EpisodeRecord,
    mut queries: Option<&mut Vec<Scenario>>,
) -> (Replan, Vec<Obstacle>) {
    let tau_switch_s = t_switch_s - current.t_start_s;
    let state = state_at(&current.trajectory, tau_switch_s);
    let p = state.position;
    let mut predicted_world = Vec::with_capacity(world.obstacles.len());
    let mut steps = Vec::new();
    for (o, predictor) in world.obstacles.iter().zip(predictors.iter_mut()) {
        match predictor.predict(o, t_observe_s, t_switch_s) {
            Ok(p) => {
                predicted_world.push(p.obstacle);
                steps.extend(p.track);
            }
            Err(e) => return (Replan::Error(e), Vec::new()),
        }
    }
    if !steps.is_empty() {
        tracking.push(TrackInstant {
            t_s: t_observe_s,
            obstacles: steps,
        });
    }
    let outcome = 'plan: {
        let clear_of_judged = |position: &BSpline<3>, start_s: f64, from_s: f64, until_s: f64| {
            judged_clear(
                world,
                &predicted_world,
                config.prediction,
                t_switch_s,
                &JudgedStretch {
                    position,
                    start_s,
                    from_s,
                    until_s,
                },
            )
        };
        // A committed plan that ends at the goal and stays clear of every predicted obstacle over
        // the next 10 s is kept without a query: near the goal a fresh plan only adds detours.
        let end_m = current
            .trajectory
            .position
            .value(current.trajectory.t_final_s());
        if (end_m - world.goal).norm() <= config.goal_tolerance_m
            && clear_of_judged(
                &current.trajectory.position,
                current.t_start_s,
                tau_switch_s,
                tau_switch_s + config.hover_horizon_s,
            )
        {
            break 'plan Replan::Skipped;
        }
        record.replans += 1;
        // The straight local goal first, then the detours (routing around), each until a plan
        // can be committed; the last reason is the fallback's.
        let detours = query::detour_directions(world, config, &p);
        let mut fallback = "infeasible";
        for detour in std::iter::once(None).chain(detours.iter().map(Some)) {
            // The world-aligned frame: the world's per-axis limits hold in it unchanged, so a
            // state the committed plan reaches (within them) is a valid start.
            let (frame, scenario) =
                match agent_scenario(world, config, p, &state, &predicted_world, detour) {
                    Ok(found) => found,
                    Err(why) => {
                        fallback = why;
                        continue;
                    }
                };
            if let Some(queries) = queries.as_deref_mut() {
                queries.push(scenario.clone());
            }
            let started = Instant::now();
            let answer = planner.propose(&scenario, query_seed);
            let ms = started.elapsed().as_secs_f64() * 1e3;
            record.queries += 1;
            record.planning_ms.push(ms);
            if let Some(stages) = planner.last_stages() {
                record.planning_stages_ms = record.planning_stages_ms.plus(&stages);
            }
            if ms > config.period_s * 1e3 {
                record.queries_past_period += 1;
            }
            if let Ok((_, warnings)) = &answer {
                if !warnings.is_empty() {
                    record.out_of_envelope_queries += 1;
                }
                for w in warnings {
                    let field = w.split(':').next().unwrap_or("").trim();
                    let field = field.split('[').next().unwrap_or(field).to_string();
                    *record.out_of_envelope_fields.entry(field).or_insert(0) += 1;
                }
            }
            let trajectory = match answer.map(|(proposal, _)| proposal) {
                Err(reason) => {
                    break 'plan Replan::Error(format!(
                        "planner error at t = {t_observe_s:.2} s: {reason}"
                    ))
                }
                Ok(Proposal::Infeasible(_)) => {
                    fallback = "infeasible";
                    continue;
                }
                // the query's start yaw is the UAV's relative to the frame: adding φ restores it
                Ok(Proposal::Feasible(t)) => frame.trajectory_to_world(&t),
            };
            // Safe after t_f: the plan's flight and the hover at its end point that follows,
            // until `hover_horizon_s` (by default the prediction horizon; the window holds the
            // position at the end point beyond t_f).
            let until_s = trajectory.t_final_s().max(config.hover_horizon_s);
            if !clear_of_judged(&trajectory.position, t_switch_s, 0.0, until_s) {
                fallback = "collides_with_prediction";
                continue;
            }
            if detour.is_some() {
                record.detours += 1;
            }
            break 'plan Replan::Committed(trajectory);
        }
        Replan::Fallback(fallback)
    };
    (outcome, predicted_world)
}
