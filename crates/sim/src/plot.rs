//! `--plot`: one figure per episode (`episodes/ROW/NNN.png`, top and side views, drawn by
//! `cgd_viz::plot_trajectories`): the flown path (thick; a cubic spline fitted every 0.05 s
//! through the exact flown positions, for display only), every tenth committed plan in full
//! (thin), the start, the goal and each box with its true centre path.

use std::path::Path;

use cgd_scenario::Scenario;
use cgd_trajectory::{BSpline, Trajectory};
use nalgebra::Vector1;

use crate::episode::{Episode, Piece};
use crate::world::fit_long_path;
use crate::SimError;

/// Where the UAV is at world time `t_s` on the flown pieces.
fn flown_position(pieces: &[Piece], t_s: f64) -> nalgebra::Vector3<f64> {
    let piece = pieces
        .iter()
        .rev()
        .find(|p| p.t_start_s <= t_s)
        .or(pieces.first());
    match piece {
        Some(p) => p.trajectory.position.value(t_s - p.t_start_s),
        None => nalgebra::Vector3::zeros(),
    }
}

/// Writes the figure of `episode` to `path` (PNG or SVG by extension).
pub fn plot_flight(path: &Path, episode: &Episode, title: &str) -> Result<(), SimError> {
    let end_s = episode.pieces.last().map_or(0.0, |p| p.t_end_s).max(0.1);
    let flown = fit_long_path(|t| flown_position(&episode.pieces, t), end_s, 0.05)?;
    let yaw = BSpline::new(2, end_s, vec![Vector1::new(0.0); 9])
        .map_err(|e| SimError::Fit(e.to_string()))?;
    let mut trajectories = vec![Trajectory {
        position: flown,
        yaw,
    }];
    trajectories.extend(
        episode
            .pieces
            .iter()
            .skip(1)
            .step_by(10)
            .map(|p| p.trajectory.clone()),
    );
    let scenario = Scenario {
        start: episode.world.start,
        goal: episode.world.goal,
        obstacles: episode.world.obstacles.clone(),
        limits: episode.world.limits,
    };
    cgd_viz::plot_trajectories(path, &scenario, &trajectories, Some(0), title)
        .map_err(|e| SimError::Plot(e.to_string()))
}
