//! The expert's 1-D search over `t_f` for one mode: scan up while the goal is missed, down by
//! `t_final_scan_factor` while the cost falls, then a golden-section search (on `ln t_f`)
//! inside the bracket the scans leave; and the polish, which goes on with the same bracket on
//! the cheapest mode only, to a finer tolerance.

use cgd_scenario::Scenario;

use crate::position::{PositionOutcome, PositionProblem, PositionSolution};
use crate::search::GOAL_REACHED_COST;
use crate::{ExpertConfig, SolveStats};

/// Where a bracket's new point goes in its larger part (1 − 1/φ: golden-section search).
const GOLDEN_FRACTION: f64 = 0.381_966_011_250_105_1;

/// Refines one guess's first solution over `t_f`: up while the goal is missed, down by
/// `t_final_scan_factor` while the cost falls, then a golden-section search (on `ln t_f`)
/// inside the bracket the scans leave. The scans' own points are the bracket's ends and its
/// middle, so every new evaluation narrows it.
pub(crate) fn refine_t_final(
    problem: &mut PositionProblem,
    first: PositionSolution,
    allowed: Option<&[bool]>,
    scenario: &Scenario,
    config: &ExpertConfig,
    stats: &mut SolveStats,
) -> Bracket {
    let limits = &scenario.limits;
    let goal_offset = scenario.goal - scenario.start.position;
    let t_lower = (goal_offset.amax() / limits.velocity).max(0.1);
    let t_max = config.t_final_max_s.max(t_lower * 1.01);
    let factor = config.t_final_scan_factor;
    let mut search = Bracket {
        best: first,
        below_s: None,
        above_s: None,
    };
    let mut step = |search: &mut Bracket, t: f64, stats: &mut SolveStats| {
        search.try_t_final(problem, t, allowed, stats)
    };
    // Up while the goal is missed and the cost falls.
    for _ in 0..6 {
        if search.best.goal_cost < GOAL_REACHED_COST || search.best.t_final_s / factor > t_max {
            break;
        }
        let t_next = search.best.t_final_s / factor;
        if !step(&mut search, t_next, stats) {
            break;
        }
    }
    // Down while the cost falls.
    while search.below_s.is_none() {
        let t_next = search.best.t_final_s * factor;
        if t_next < t_lower {
            search.below_s = Some(t_lower);
            break;
        }
        step(&mut search, t_next, stats);
    }
    // The bracket's upper end, where no scan went above the best.
    if search.above_s.is_none() && config.t_final_bracket_evaluations > 0 {
        let t_next = (search.best.t_final_s / factor).min(t_max);
        if t_next > search.best.t_final_s {
            step(&mut search, t_next, stats);
        }
    }
    search.golden(
        problem,
        allowed,
        config.t_final_bracket_evaluations,
        config.t_final_tolerance,
        stats,
    );
    search
}

/// The `t_f` search's state: the best solution so far, and the evaluated `t_f` nearest its
/// own from below and from above (each costlier than the best, or failed).
#[derive(Clone, Debug)]
pub(crate) struct Bracket {
    pub best: PositionSolution,
    below_s: Option<f64>,
    above_s: Option<f64>,
}

impl Bracket {
    /// Golden-section search of the bracket, on ln t_f: each new point in the bracket's
    /// larger part (the part below on a tie), until both parts are narrower than `tolerance`
    /// (relative) or `evaluations` new points were tried.
    pub(crate) fn golden(
        &mut self,
        problem: &mut PositionProblem,
        allowed: Option<&[bool]>,
        evaluations: usize,
        tolerance: f64,
        stats: &mut SolveStats,
    ) {
        let tolerance = tolerance.max(1e-6);
        for _ in 0..evaluations {
            let b = self.best.t_final_s;
            let below_width = self.below_s.map_or(0.0, |a| (b / a).ln());
            let above_width = self.above_s.map_or(0.0, |c| (c / b).ln());
            if below_width.max(above_width) <= tolerance {
                break;
            }
            let t = if below_width >= above_width {
                b * (-GOLDEN_FRACTION * below_width).exp()
            } else {
                b * (GOLDEN_FRACTION * above_width).exp()
            };
            self.try_t_final(problem, t, allowed, stats);
        }
    }

    /// Runs the SCP at `t` from the best solution's control points: a cheaper solution
    /// becomes the best (the old best the bracket's end on the far side), else `t` becomes
    /// the end on its side. Whether it improved.
    fn try_t_final(
        &mut self,
        problem: &mut PositionProblem,
        t: f64,
        allowed: Option<&[bool]>,
        stats: &mut SolveStats,
    ) -> bool {
        let t_before = self.best.t_final_s;
        let improved = match problem.scp(t, &self.best.free, allowed, stats) {
            PositionOutcome::Solved(solution) if solution.cost < self.best.cost => {
                self.best = solution;
                true
            }
            _ => false,
        };
        let (near_side, far_side) = if t < t_before {
            (&mut self.below_s, &mut self.above_s)
        } else {
            (&mut self.above_s, &mut self.below_s)
        };
        if improved {
            *far_side = Some(t_before);
        } else {
            *near_side = Some(t);
        }
        improved
    }
}
