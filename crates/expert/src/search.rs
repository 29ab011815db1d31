//! The expert's outer loops: initial guesses (pass the obstacle left, right, over, under, the
//! diagonals, and straight when the line is free), a 1-D search over `t_f` per guess (scan
//! down from a generous `t_f`, then golden section on the total cost), the yaw fit, the
//! verification by `cgd-metrics`, and deduplication of the local optima into modes.

#![allow(clippy::needless_range_loop)] // index loops mirror the matrix algebra

use std::time::Instant;

use cgd_metrics::evaluate;
use cgd_scenario::Scenario;
use cgd_trajectory::{Action, BSpline, Trajectory, FREE_POSITION_POINTS};
use nalgebra::Vector3;

use crate::planes::homotopy_mask;
use crate::position::{PositionOutcome, PositionProblem, PositionSolution};
use crate::t_final::{refine_t_final, Bracket};
use crate::view::{search_view, ViewRows};
use crate::yaw::{fit_yaw, YawProblem};
use crate::{Demonstration, ExpertConfig, ExpertError, ExpertOutcome, SolveStats};
use cgd_safety::hull::{full_control_points, segment_hulls};
use cgd_safety::planes::{best_direction, directions, separation, ObstacleSweep};

/// Greville abscissae (fractions of `t_f`) of q3..q6 of the clamped uniform cubic, 7 segments.
const GREVILLE_FREE: [f64; 4] = [2.0 / 7.0, 3.0 / 7.0, 4.0 / 7.0, 5.0 / 7.0];
/// A solution whose goal term is below this reaches the goal (α_gp · (3 cm)² ≈ 1).
pub(crate) const GOAL_REACHED_COST: f64 = 1.0;

/// One initial guess: a name and the free control points of a path through a waypoint.
#[derive(Clone, Debug)]
struct Guess {
    mode: &'static str,
    free: [Vector3<f64>; FREE_POSITION_POINTS],
    /// Normals allowed for this guess's homotopy class (`None`: any).
    allowed: Option<Vec<bool>>,
}

/// Free control points of the polyline `points` parametrised by arc length (the last free
/// point is the goal).
fn polyline_guess(points: &[Vector3<f64>]) -> ([Vector3<f64>; FREE_POSITION_POINTS], f64) {
    let lengths: Vec<f64> = points.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let total: f64 = lengths.iter().sum();
    let at = |fraction: f64| -> Vector3<f64> {
        let mut remaining = fraction * total;
        for (w, &l) in points.windows(2).zip(&lengths) {
            if remaining <= l || l <= 0.0 {
                let u = if l > 0.0 { remaining / l } else { 0.0 };
                return w[0] + (w[1] - w[0]) * u.clamp(0.0, 1.0);
            }
            remaining -= l;
        }
        points[points.len() - 1]
    };
    let last = points[points.len() - 1];
    let free = std::array::from_fn(|k| {
        if k < GREVILLE_FREE.len() {
            at(GREVILLE_FREE[k])
        } else {
            last
        }
    });
    (free, total)
}

fn guesses(scenario: &Scenario, config: &ExpertConfig, t_estimate_s: f64) -> Vec<Guess> {
    let goal = scenario.goal;
    let start = scenario.start.position;
    let along = (goal - start).try_normalize(1e-9).unwrap_or(Vector3::x());
    let right = along
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or(Vector3::y());
    let left = -right;
    let up = right.cross(&along);
    let distance = (goal - start).norm().max(1e-9);
    // The homotopy classes go round the obstacle the students observe.
    let obstacle = scenario.observed_obstacle();
    let fraction = ((obstacle.center_at(0.0) - start).dot(&along) / distance).clamp(0.0, 1.0);
    let center = obstacle.center_at(t_estimate_s * fraction);
    let half = obstacle.half_size_at(t_estimate_s * fraction);
    let named: [(&'static str, f64); 8] = [
        ("left", 0.0),
        ("right", 180.0),
        ("over", 90.0),
        ("under", 270.0),
        ("left-over", 45.0),
        ("right-over", 135.0),
        ("right-under", 225.0),
        ("left-under", 315.0),
    ];
    // With 16 directions, the eight between the named ones (after them: an earlier guess wins
    // when two lead to the same optimum).
    let between: [(&'static str, f64); 8] = [
        ("left+22.5", 22.5),
        ("left+67.5", 67.5),
        ("left+112.5", 112.5),
        ("left+157.5", 157.5),
        ("left+202.5", 202.5),
        ("left+247.5", 247.5),
        ("left+292.5", 292.5),
        ("left+337.5", 337.5),
    ];
    let extra: &[(&'static str, f64)] = if config.guess_directions == 16 {
        &between
    } else {
        &[]
    };
    let mut out = Vec::with_capacity(1 + named.len() + extra.len());
    // Straight, only when the line is free at the estimated timing.
    let (straight, _) = polyline_guess(&[start, goal]);
    let pinned = scenario.start.pinned_position(t_estimate_s);
    let hulls = segment_hulls(&full_control_points(&pinned, &straight));
    let line_free = scenario.obstacles.iter().all(|o| {
        let boxes =
            ObstacleSweep::new(o, config.sweep_samples_per_segment).segment_boxes(t_estimate_s);
        (0..boxes.len()).all(|s| {
            let window = &hulls[s];
            let n = directions()[best_direction(window, 0, &boxes[s], 0.0, None)];
            separation(window, &boxes[s], &n) > config.plane_margin_m
        })
    });
    if line_free {
        out.push(Guess {
            mode: "straight",
            free: straight,
            allowed: None,
        });
    }
    for &(mode, angle_deg) in named.iter().chain(extra) {
        let angle = f64::to_radians(angle_deg);
        let direction = left * angle.cos() + up * angle.sin();
        let reach = direction.abs().dot(&half) + config.guess_clearance_m;
        let waypoint = center + direction * reach;
        let (free, _) = polyline_guess(&[start, waypoint, goal]);
        let allowed = homotopy_mask(
            &along,
            &direction,
            config.homotopy_half_angle_deg.to_radians(),
            config.homotopy_along_tolerance,
        );
        out.push(Guess {
            mode,
            free,
            allowed: Some(allowed),
        });
    }
    out
}

/// Factors of the starting `t_f` tried in turn until a solution reaches the goal.
const T_FINAL_LADDER: [f64; 7] = [1.0, 1.3, 1.69, 0.8, 0.65, 0.5, 2.2];

/// The common starting `t_f` of every guess: a generous time for the straight distance plus a
/// detour, and time to cancel the initial velocity, times `t_final_start_factor`.
fn starting_t_final(scenario: &Scenario, config: &ExpertConfig) -> f64 {
    let limits = &scenario.limits;
    let distance = (scenario.goal - scenario.start.position).norm();
    let t = (distance + 1.0) / (0.55 * limits.velocity)
        + scenario.start.velocity.norm() / limits.acceleration;
    (t * config.t_final_start_factor).clamp(0.2, config.t_final_max_s)
}

/// First stage of one guess: the SCP at the starting `t_f` (then along a ladder of other
/// `t_f` until the goal is reached).
fn first_solution(
    problem: &mut PositionProblem,
    guess: &Guess,
    t_start: f64,
    config: &ExpertConfig,
    stats: &mut SolveStats,
) -> Option<PositionSolution> {
    let mut best: Option<PositionSolution> = None;
    for factor in T_FINAL_LADDER {
        let t = (t_start * factor).min(config.t_final_max_s);
        if let PositionOutcome::Solved(s) =
            problem.scp(t, &guess.free, guess.allowed.as_deref(), stats)
        {
            let reached = s.goal_cost < GOAL_REACHED_COST;
            if best.as_ref().is_none_or(|b| s.cost < b.cost) {
                best = Some(s);
            }
            if reached {
                break;
            }
        }
    }
    best
}

/// One mode's position after the `t_f` search (its bracket), with the homotopy mask it was
/// planned in.
pub(crate) struct Candidate {
    pub mode: &'static str,
    pub bracket: Bracket,
    pub allowed: Option<Vec<bool>>,
}

/// A demonstration with what planned it: its mode's bracket and mask, and the view search's
/// elevation rows when they shaped it.
pub(crate) struct Planned {
    pub demonstration: Demonstration,
    pub bracket: Bracket,
    pub allowed: Option<Vec<bool>>,
    pub view: Option<ViewRows>,
}

/// A verified demonstration of one position solution: the yaw fit, the trajectory and its
/// evaluation (`None` when it cannot be built or breaks a limit or the obstacle).
pub(crate) fn demonstration(
    scenario: &Scenario,
    config: &ExpertConfig,
    mode: &str,
    solution: &PositionSolution,
    position: &BSpline<3>,
    stats: &mut SolveStats,
) -> Option<Demonstration> {
    let free_yaw = fit_yaw(
        &YawProblem {
            start: &scenario.start,
            position,
            obstacle: scenario.observed_obstacle(),
            yaw_rate_limit: scenario.limits.yaw_rate * (1.0 - config.limit_margin),
            yaw_acceleration_weight: config.cost.yaw_acceleration_weight,
            samples: config.yaw_samples,
        },
        stats,
    );
    let action = Action {
        free_position: solution.free,
        free_yaw,
        t_final_s: solution.t_final_s,
    };
    let trajectory = Trajectory::from_action(&scenario.start, &action).ok()?;
    let evaluation = evaluate(&trajectory, scenario, &config.cost);
    evaluation.is_feasible().then(|| Demonstration {
        trajectory,
        evaluation,
        mode: mode.to_string(),
    })
}

/// The polish: the cheapest demonstration's `t_f` search goes on inside its bracket to
/// `t_final_polish_tolerance` (at most `t_final_polish_evaluations` new `t_f`), with the view
/// search's rows when they shaped it; the new plan replaces it only when cheaper.
fn polish(
    problem: &mut PositionProblem,
    best: &mut Planned,
    scenario: &Scenario,
    config: &ExpertConfig,
    stats: &mut SolveStats,
) {
    if config.t_final_polish_evaluations == 0 {
        return;
    }
    problem.set_view_rows(best.view.clone());
    let mut bracket = best.bracket.clone();
    bracket.golden(
        problem,
        best.allowed.as_deref(),
        config.t_final_polish_evaluations,
        config.t_final_polish_tolerance,
        stats,
    );
    problem.set_view_rows(None);
    if bracket.best.t_final_s == best.bracket.best.t_final_s {
        return;
    }
    let mode = best.demonstration.mode.clone();
    let Some(position) = position_spline(scenario, &bracket.best) else {
        return;
    };
    if let Some(d) = demonstration(scenario, config, &mode, &bracket.best, &position, stats) {
        if d.evaluation.cost.total < best.demonstration.evaluation.cost.total {
            best.demonstration = d;
            best.bracket = bracket;
        }
    }
}

pub(crate) fn position_spline(
    scenario: &Scenario,
    solution: &PositionSolution,
) -> Option<BSpline<3>> {
    let pinned = scenario.start.pinned_position(solution.t_final_s);
    let points = full_control_points(&pinned, &solution.free).to_vec();
    BSpline::new(3, solution.t_final_s, points).ok()
}

/// Largest distance between two position curves at the same normalised time.
fn curve_distance(a: &BSpline<3>, b: &BSpline<3>) -> f64 {
    (0..=20)
        .map(|k| {
            let u = k as f64 / 20.0;
            (a.value(u * a.t_final_s()) - b.value(u * b.t_final_s())).norm()
        })
        .fold(0.0, f64::max)
}

/// Plans every mode of `scenario` against all of its obstacles (the broad phase's scene comes
/// from [`crate::plan`]): up to `config.max_modes` distinct, verified demonstrations, cheapest
/// first. `Err(Infeasible)` when no mode survives; solver failures are counted in the stats,
/// never turned into a plan.
pub(crate) fn plan_scene(
    scenario: &Scenario,
    config: &ExpertConfig,
) -> Result<ExpertOutcome, ExpertError> {
    config.validate()?;
    let clock = Instant::now();
    let mut stats = SolveStats::default();
    let mut problem = PositionProblem::new(scenario, config);
    let t_start = starting_t_final(scenario, config);
    // Guesses whose first solution coincides with an earlier one's lead to the same optimum.
    let mut firsts: Vec<(Guess, PositionSolution, BSpline<3>)> = Vec::new();
    for guess in guesses(scenario, config, t_start) {
        let Some(first) = first_solution(&mut problem, &guess, t_start, config, &mut stats) else {
            continue;
        };
        let Some(curve) = position_spline(scenario, &first) else {
            continue;
        };
        let duplicate = firsts.iter().any(|(_, other, other_curve)| {
            (other.t_final_s - first.t_final_s).abs() < 1e-9
                && curve_distance(other_curve, &curve) < config.dedupe_distance_m
        });
        if !duplicate {
            firsts.push((guess, first, curve));
        }
    }
    let mut candidates: Vec<Candidate> = Vec::new();
    for (guess, first, _) in firsts {
        let allowed = guess.allowed.as_deref();
        let bracket = refine_t_final(&mut problem, first, allowed, scenario, config, &mut stats);
        candidates.push(Candidate {
            mode: guess.mode,
            bracket,
            allowed: guess.allowed,
        });
    }
    candidates.sort_by(|a, b| a.bracket.best.cost.total_cmp(&b.bracket.best.cost));
    let candidate_count = candidates.len();
    let mut planned: Vec<Planned> = Vec::new();
    for Candidate {
        mode,
        bracket,
        allowed,
    } in candidates
    {
        if planned.len() >= config.max_modes {
            break;
        }
        let Some(position) = position_spline(scenario, &bracket.best) else {
            stats.rejected_candidates += 1;
            continue;
        };
        let known = planned.iter().any(|p| {
            curve_distance(&p.demonstration.trajectory.position, &position)
                < config.dedupe_distance_m
        });
        if known {
            continue;
        }
        match demonstration(scenario, config, mode, &bracket.best, &position, &mut stats) {
            Some(demonstration) => planned.push(Planned {
                demonstration,
                bracket,
                allowed,
                view: None,
            }),
            None => stats.rejected_candidates += 1,
        }
    }
    search_view(&mut problem, &mut planned, scenario, config, &mut stats);
    let total = |p: &Planned| p.demonstration.evaluation.cost.total;
    planned.sort_by(|a, b| total(a).total_cmp(&total(b)));
    // the view search can bring two modes onto one path: the cheaper stays
    let mut distinct: Vec<Planned> = Vec::with_capacity(planned.len());
    for p in planned {
        let seen = distinct.iter().any(|e| {
            curve_distance(
                &e.demonstration.trajectory.position,
                &p.demonstration.trajectory.position,
            ) < config.dedupe_distance_m
        });
        if !seen {
            distinct.push(p);
        }
    }
    if let Some(best) = distinct.first_mut() {
        polish(&mut problem, best, scenario, config, &mut stats);
    }
    distinct.sort_by(|a, b| total(a).total_cmp(&total(b)));
    let demonstrations: Vec<Demonstration> =
        distinct.into_iter().map(|p| p.demonstration).collect();
    stats.wall_time_ms = clock.elapsed().as_secs_f64() * 1e3;
    if demonstrations.is_empty() {
        let reason = if candidate_count == 0 {
            if stats.solver_failures == 0 {
                "every QP infeasible: the UAV cannot stop before the obstacle or steer around it within the limits".to_string()
            } else {
                format!(
                    "every QP infeasible or failed ({} solver failures of {} solves)",
                    stats.solver_failures, stats.qp_solves
                )
            }
        } else {
            format!(
                "no candidate passed verification ({} rejected)",
                stats.rejected_candidates
            )
        };
        return Err(ExpertError::Infeasible { reason, stats });
    }
    Ok(ExpertOutcome {
        demonstrations,
        stats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{Distribution, DistributionConfig};

    #[test]
    fn sixteen_directions_add_the_eight_between_after_the_named_ones() {
        let scenario = DistributionConfig::default()
            .sample(Distribution::Id, 0)
            .unwrap();
        let eight = ExpertConfig::default();
        let sixteen = ExpertConfig {
            guess_directions: 16,
            ..eight.clone()
        };
        let t = starting_t_final(&scenario, &eight);
        let (a, b) = (
            guesses(&scenario, &eight, t),
            guesses(&scenario, &sixteen, t),
        );
        assert_eq!(b.len(), a.len() + 8);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.mode, &x.free, &x.allowed), (y.mode, &y.free, &y.allowed));
        }
        assert!(b[a.len()..].iter().all(|g| g.mode.starts_with("left+")));
        let mut names: Vec<&str> = b.iter().map(|g| g.mode).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), b.len(), "every guess has its own name");
    }

    #[test]
    fn the_start_factor_scales_the_starting_t_final() {
        let scenario = DistributionConfig::default()
            .sample(Distribution::Id, 0)
            .unwrap();
        let base = ExpertConfig::default();
        let t = starting_t_final(&scenario, &base);
        let later = ExpertConfig {
            t_final_start_factor: 1.5,
            ..base.clone()
        };
        let expected = (t * 1.5).min(base.t_final_max_s);
        assert!((starting_t_final(&scenario, &later) - expected).abs() < 1e-12);
    }
}
