//! `cgd simulate`: closed-loop replanning around moving obstacles. A world (start, goal,
//! limits, boxes whose centres follow one cubic B-spline each over the whole episode) is drawn
//! per episode from a config ([`config`], [`world`]); a perfect tracker flies the committed
//! plan and every period Δ the expert or a student plans again in the agent frame toward a
//! local goal with each obstacle's predicted path ([`episode`]; exact, constant velocity or a
//! Kalman filter's over noisy measurements: [`predict`]); a new plan is committed only if
//! it is reported feasible and the exact test finds it clear of every predicted obstacle. Each
//! episode ends in success, collision (decided exactly against the true paths), timeout,
//! stuck (the UAV stayed put, away from the goal, for `[loop] stuck_after_s`) or failure (a
//! planner error). [`run`] runs every row of a config over the same worlds, writes
//! `episodes/ROW/NNN.json` ([`flight`]) and `summary.md/.csv/.json`, and resumes a killed run.

pub mod config;
pub mod episode;
pub mod flight;
pub mod frame;
pub mod limit_use;
pub mod plot;
pub mod predict;
pub mod rows;
pub mod run;
pub mod summary;
pub mod world;

use std::path::PathBuf;

pub use config::{
    AgentBox, Clock, Family, ForestConfig, LoopConfig, ObstacleConfig, Prediction, SimConfig,
    TrackingConfig, TrackingModel, WorldConfig,
};
pub use episode::{
    run_episode, Episode, EpisodeRecord, ExpertPlanner, Fallback, LocalPlanner, Outcome, Piece,
    PlanningStages, Proposal,
};
pub use flight::{load_flight, FlightJson};
pub use predict::{ObstaclePrediction, Predictor};
pub use run::{run_simulation, RunOptions};
pub use summary::{RowSummary, SimReport};
pub use world::{draw_world, fit_long_path, World};

/// Errors of the simulation; each names the file and, where it applies, the field.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    /// A config that is not valid TOML for its fields: one line naming the file and the field.
    #[error("{0}")]
    Toml(String),
    #[error("{}: field `{field}`: {reason}", path.display())]
    Config {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("{source_name}: field `{field}`: {reason}")]
    World {
        source_name: String,
        field: String,
        reason: String,
    },
    #[error("obstacle path fit: {0}")]
    Fit(String),
    #[error("{context}: {reason}")]
    Planner { context: String, reason: String },
    #[error("--resume: {0}")]
    Resume(String),
    #[error("--rows: {0}")]
    Rows(String),
    #[error("plot: {0}")]
    Plot(String),
    #[error("{}: cannot serialise: {message}", path.display())]
    Serialize { path: PathBuf, message: String },
    /// Writing a file failed (the message names it).
    #[error(transparent)]
    File(#[from] cgd_io::IoError),
}

#[cfg(test)]
mod commit_tests;
#[cfg(test)]
mod config_tests;
#[cfg(test)]
mod stuck_tests;
#[cfg(test)]
mod tests;
