//! `--plot`: one figure per episode (`episodes/ROW/NNN.png`, top and side views, drawn by
//! `cgd_viz::plot_trajectories`): the flown path (thick; a cubic spline fitted every 0.05 s
//! through the exact flown positions, for display only), every tenth committed plan in full
//! (thin), the start, the goal and each box with its true centre path; `--mcap`: the same as a
//! Foxglove scene over time ([`write_flight_mcap`]).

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

/// `--mcap`: the episode as a Foxglove scene (`episodes/ROW/NNN.mcap`, zstd): `/scene`
/// (`foxglove.SceneUpdate`, built by `cgd_viz::foxglove::scene_update_at`) every 0.1 s of
/// world time — each box where its true path has it, the goal, the flown path (the display
/// fit of [`plot_flight`]) with the UAV on it, and the plan committed at that instant. World
/// coordinates, in the frame the viz crate names `agent`.
pub fn write_flight_mcap(path: &Path, episode: &Episode) -> Result<(), SimError> {
    use std::collections::BTreeMap;
    let end_s = episode.pieces.last().map_or(0.0, |p| p.t_end_s).max(0.1);
    let flown = fit_long_path(|t| flown_position(&episode.pieces, t), end_s, 0.05)?;
    let yaw = BSpline::new(2, end_s, vec![Vector1::new(0.0); 9])
        .map_err(|e| SimError::Fit(e.to_string()))?;
    let flown = Trajectory {
        position: flown,
        yaw,
    };
    let scenario = Scenario {
        start: episode.world.start,
        goal: episode.world.goal,
        obstacles: episode.world.obstacles.clone(),
        limits: episode.world.limits,
    };
    let err = |e: mcap::McapError| SimError::Plot(format!("{}: {e}", path.display()));
    let mut buffer = std::io::Cursor::new(Vec::new());
    {
        let mut writer = mcap::Writer::with_options(
            &mut buffer,
            mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .profile(""),
        )
        .map_err(err)?;
        let schema = cgd_viz::foxglove::add_scene_update_schema(&mut writer).map_err(err)?;
        let channel = writer
            .add_channel(schema, "/scene", "json", &BTreeMap::new())
            .map_err(err)?;
        let frames = (end_s / cgd_viz::foxglove::SCENE_PERIOD_S).ceil() as usize;
        for k in 0..=frames {
            let t_s = (k as f64 * cgd_viz::foxglove::SCENE_PERIOD_S).min(end_s);
            let mut trajectories = vec![flown.clone()];
            if let Some(p) = episode.pieces.iter().rev().find(|p| p.t_start_s <= t_s) {
                trajectories.push(p.trajectory.clone());
            }
            let update =
                cgd_viz::foxglove::scene_update_at(&scenario, &trajectories, Some(0), t_s, t_s);
            let nanos = (t_s * 1e9).round() as u64;
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence: k as u32,
                        log_time: nanos,
                        publish_time: nanos,
                    },
                    update.to_string().as_bytes(),
                )
                .map_err(err)?;
        }
        writer.finish().map_err(err)?;
    }
    cgd_scenario::file::write_atomically(path, &buffer.into_inner()).map_err(|source| {
        SimError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}
