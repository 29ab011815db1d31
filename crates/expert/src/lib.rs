//! The expert (docs/problem.md#the-expert): an optimisation-based, multimodal planner on clarabel. For each initial
//! guess (pass the obstacle left, right, over, under, …) it runs sequential convex programming:
//! for fixed separating planes and a fixed `t_f` the problem is a QP; the planes are refreshed
//! from the last solution, and `t_f` is searched in an outer loop. A second small QP fits the
//! yaw so that the obstacle stays in the camera cone within the yaw-rate limit; the view search
//! (`view`) plans again a mode whose path takes the obstacle above or below the cone, and the
//! polish (`t_final`) refines the cheapest mode's `t_f`. Every returned
//! demonstration is verified collision-free and feasible by `cgd-metrics`.

mod best_effort;
mod broad;
pub mod plan_file;
pub mod planes;
pub mod position;
mod qp;
mod search;
mod t_final;
pub mod view;
mod whitened;
pub mod yaw;

use cgd_metrics::{CostConfig, Evaluation};
use cgd_trajectory::Trajectory;
use serde::{Deserialize, Serialize};

pub use best_effort::{best_effort_starts, plan_best_effort, BestEffort};
pub use broad::{plan, MAX_WIDENINGS};
pub use plan_file::plan_file;

/// One demonstration: a verified local optimum of the expert's problem.
#[derive(Clone, Debug)]
pub struct Demonstration {
    pub trajectory: Trajectory,
    pub evaluation: Evaluation,
    /// The initial guess it came from, e.g. "left", "over".
    pub mode: String,
}

/// Counters of one expert query.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    pub qp_solves: usize,
    /// QP solves that ended in a solver failure (not infeasibility): counted, never a plan.
    pub solver_failures: usize,
    pub infeasible_qps: usize,
    /// Candidates rejected by the metrics crate's verification.
    pub rejected_candidates: usize,
    pub wall_time_ms: f64,
    /// Interior-point iterations summed over every QP solve.
    #[serde(default)]
    pub qp_iterations: usize,
    /// Wall time spent inside clarabel (setup/update and solve), ms.
    #[serde(default)]
    pub qp_time_ms: f64,
}

/// What one expert query returns: up to `max_modes` distinct demonstrations, cheapest first.
#[derive(Clone, Debug)]
pub struct ExpertOutcome {
    pub demonstrations: Vec<Demonstration>,
    pub stats: SolveStats,
}

/// Errors of the expert.
#[derive(Debug, thiserror::Error)]
pub enum ExpertError {
    #[error("infeasible scenario: {reason}")]
    Infeasible { reason: String, stats: SolveStats },
    #[error("invalid expert config: field `{field}`: {reason}")]
    Config { field: String, reason: String },
}

/// Most modes the expert may return (what a training example holds at most).
pub const MAX_MODES: usize = 6;

/// The initial-guess directions by default (every 45°).
pub const DEFAULT_GUESS_DIRECTIONS: usize = 8;

fn is_default_guess_directions(directions: &usize) -> bool {
    *directions == DEFAULT_GUESS_DIRECTIONS
}

fn is_default_start_factor(factor: &f64) -> bool {
    *factor == 1.0
}

/// Every number of the expert, defaults in one place. The knobs added after the first data
/// sets (`guess_directions`, `t_final_start_factor`) are written only when they differ from
/// their defaults, so a config that keeps them serialises as before.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    pub cost: CostConfig,
    /// At most this many distinct modes are returned.
    pub max_modes: usize,
    /// Relative margin by which the QP tightens every dynamic limit (0.005 = 0.5 %).
    pub limit_margin: f64,
    /// Distance kept between the control points and each separating plane (m).
    pub plane_margin_m: f64,
    /// Plane refreshes per `t_f` (sequential convex programming).
    pub max_scp_iterations: usize,
    /// The plane refreshes stop when the cost improves by less than this (relative).
    pub scp_relative_tolerance: f64,
    /// Obstacle-centre samples per segment when bounding its sweep.
    pub sweep_samples_per_segment: usize,
    /// Clearance of the initial-guess waypoints beyond the obstacle's box (m).
    pub guess_clearance_m: f64,
    /// Directions of the initial guesses around the observed obstacle: 8 (every 45°: left,
    /// left-over, over, …) or 16 (also the eight between them, `left+22.5`, `left+67.5`, …:
    /// the angle from left towards over).
    #[serde(skip_serializing_if = "is_default_guess_directions")]
    pub guess_directions: usize,
    /// Half-angle of the cone of lateral plane normals allowed for one guess (deg): keeps the
    /// guess in its homotopy class (left stays left).
    pub homotopy_half_angle_deg: f64,
    /// Normals whose lateral part is shorter than this are always allowed (behind/ahead).
    pub homotopy_along_tolerance: f64,
    /// Longest total time searched (s).
    pub t_final_max_s: f64,
    /// The starting `t_f` of every guess (a generous time for the distance and a detour) is
    /// multiplied by this, in [0.25, 4]; 1 by default.
    #[serde(skip_serializing_if = "is_default_start_factor")]
    pub t_final_start_factor: f64,
    /// Each step of the downward `t_f` scan multiplies `t_f` by this factor (in (0, 1)).
    pub t_final_scan_factor: f64,
    /// Most new `t_f` evaluated by the golden-section search inside the bracket the scan
    /// leaves (0: the scan's best is kept).
    pub t_final_bracket_evaluations: usize,
    /// The golden-section search stops when both parts of the bracket (below and above the
    /// best) are narrower than this, relative (0.01 = 1 %).
    pub t_final_tolerance: f64,
    /// The polish of the cheapest mode: at most this many more `t_f` in its bracket (0: none).
    pub t_final_polish_evaluations: usize,
    /// The polish stops when both parts of the bracket are narrower than this (relative).
    pub t_final_polish_tolerance: f64,
    /// Two modes closer than this everywhere (same normalised time) are one (m).
    pub dedupe_distance_m: f64,
    /// The view search: a mode that loses the observed obstacle from the camera (above or
    /// below the cone) is planned again keeping it within the cone's elevation (`view.rs`).
    pub view_search: bool,
    /// Angle the view search keeps inside the edge of the camera cone (deg): absorbs the
    /// path between its samples.
    pub view_margin_deg: f64,
    /// Bearing samples of the yaw fit.
    pub yaw_samples: usize,
    /// Tiny diagonal regulariser of the position QP.
    pub regularization: f64,
    /// Reuse the clarabel solver (same sparsity) with `update_*` instead of rebuilding it.
    pub reuse_solver: bool,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            cost: CostConfig::default(),
            max_modes: 6,
            limit_margin: 0.005,
            plane_margin_m: 0.02,
            max_scp_iterations: 4,
            scp_relative_tolerance: 1e-3,
            sweep_samples_per_segment: 4,
            guess_clearance_m: 0.3,
            guess_directions: DEFAULT_GUESS_DIRECTIONS,
            homotopy_half_angle_deg: 67.5,
            homotopy_along_tolerance: 0.5,
            t_final_max_s: 10.0,
            t_final_start_factor: 1.0,
            t_final_scan_factor: 0.88,
            t_final_bracket_evaluations: 2,
            t_final_tolerance: 0.01,
            t_final_polish_evaluations: 6,
            t_final_polish_tolerance: 0.002,
            dedupe_distance_m: 0.15,
            view_search: true,
            view_margin_deg: 1.0,
            yaw_samples: 30,
            regularization: 1e-9,
            reuse_solver: true,
        }
    }
}

impl ExpertConfig {
    /// Refuses numbers the expert cannot work with.
    pub fn validate(&self) -> Result<(), ExpertError> {
        let bad = |field: &str, reason: String| {
            Err(ExpertError::Config {
                field: field.to_string(),
                reason,
            })
        };
        let c = &self.cost;
        if let Err(e) = c.validate() {
            return bad(&format!("cost.{}", e.field), e.reason);
        }
        for (field, value) in [
            ("regularization", self.regularization),
            ("plane_margin_m", self.plane_margin_m),
            ("guess_clearance_m", self.guess_clearance_m),
            ("dedupe_distance_m", self.dedupe_distance_m),
            ("scp_relative_tolerance", self.scp_relative_tolerance),
            ("t_final_tolerance", self.t_final_tolerance),
            ("t_final_polish_tolerance", self.t_final_polish_tolerance),
            ("homotopy_half_angle_deg", self.homotopy_half_angle_deg),
            ("homotopy_along_tolerance", self.homotopy_along_tolerance),
            ("view_margin_deg", self.view_margin_deg),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(
                    field,
                    format!("must be finite and non-negative, got {value}"),
                );
            }
        }
        if c.goal_weight <= 0.0 {
            return bad(
                "cost.goal_weight",
                "must be positive (the goal is soft)".into(),
            );
        }
        if self.max_modes == 0 || self.max_modes > MAX_MODES {
            return bad(
                "max_modes",
                format!("must be in 1..={MAX_MODES}, got {}", self.max_modes),
            );
        }
        if !(self.limit_margin >= 0.0 && self.limit_margin < 0.5) {
            return bad(
                "limit_margin",
                format!("must be in [0, 0.5), got {}", self.limit_margin),
            );
        }
        // counts and factors that set how much work one plan is: bounded, so a typo cannot
        // make the expert run for hours
        for (field, value, max) in [
            ("max_scp_iterations", self.max_scp_iterations, 100),
            (
                "sweep_samples_per_segment",
                self.sweep_samples_per_segment,
                10_000,
            ),
            (
                "t_final_bracket_evaluations",
                self.t_final_bracket_evaluations,
                100,
            ),
            (
                "t_final_polish_evaluations",
                self.t_final_polish_evaluations,
                100,
            ),
            ("yaw_samples", self.yaw_samples, 10_000),
        ] {
            if value > max {
                return bad(field, format!("must be at most {max}, got {value}"));
            }
        }
        if self.max_scp_iterations == 0 {
            return bad("max_scp_iterations", "must be at least 1".into());
        }
        if self.sweep_samples_per_segment == 0 {
            return bad("sweep_samples_per_segment", "must be at least 1".into());
        }
        if !(self.t_final_max_s > 0.0 && self.t_final_max_s <= 600.0) {
            return bad(
                "t_final_max_s",
                format!("must be in (0, 600] s, got {:e}", self.t_final_max_s),
            );
        }
        if !(self.t_final_scan_factor >= 0.01 && self.t_final_scan_factor <= 0.99) {
            return bad(
                "t_final_scan_factor",
                format!("must be in [0.01, 0.99], got {}", self.t_final_scan_factor),
            );
        }
        if self.view_margin_deg >= self.cost.fov_half_angle_deg {
            return bad(
                "view_margin_deg",
                format!(
                    "must be below cost.fov_half_angle_deg ({}), got {}",
                    self.cost.fov_half_angle_deg, self.view_margin_deg
                ),
            );
        }
        if !matches!(self.guess_directions, 8 | 16) {
            return bad(
                "guess_directions",
                format!("must be 8 or 16, got {}", self.guess_directions),
            );
        }
        if !(self.t_final_start_factor >= 0.25 && self.t_final_start_factor <= 4.0) {
            return bad(
                "t_final_start_factor",
                format!("must be in [0.25, 4], got {}", self.t_final_start_factor),
            );
        }
        if self.yaw_samples < 2 {
            return bad("yaw_samples", "must be at least 2".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
