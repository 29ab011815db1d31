//! The simulation config (one TOML file per world, e.g. `configs/sim/single.toml`): the world
//! (start, goal, limits and the obstacles' motion families with the ranges each episode draws
//! from), the replanning loop's settings, the run (episodes, seed, output folder) and one
//! `[[rows]]` entry per planner, exactly as `cgd eval`'s rows. Parsing is strict (unknown keys
//! are errors) and every error names the file and the field. Every default is in the
//! `Default` impls below.
//!
//! Every number has a range (the comments below; docs/formats.md, "Valid ranges"), checked at
//! load before anything is allocated: an episode is bounded in time ([`MAX_TIMEOUT_S`]) and in
//! work ([`MAX_REPLANS`], [`MAX_SAMPLES`], [`MAX_PATH_SEGMENTS`], [`MAX_BACKOFF_STEPS`]), and
//! every position, size and amplitude is within [`MAX_WORLD_M`], so what a run writes reads back.
//!
//! ```toml
//! title = "Single moving obstacle"
//! episodes = 20                   # 1..=100000
//! seed = 0                        # episode i uses seed + i (seed + episodes < 2^64)
//! output = "results/sim/single"
//!
//! [loop]
//! period_s = 0.1                  # Δ, (0, timeout_s]; timeout_s / period_s <= 100000
//! timeout_s = 40.0                # (0, 3600] s
//! local_goal_m = 3.0              # (0, 1000] m
//! prediction = "exact"            # exact | constant-velocity | tracked
//! hover_horizon_s = 10.0          # (0, 10] s: a commit's plan and hover clear this long
//! clock = "frozen"                # frozen | wall
//! goal_tolerance_m = 0.1          # (0, 10000] m
//! goal_speed_m_s = 0.1            # (0, 100] m/s
//! goal_backoff_step_m = 0.05      # (0, 10000] m; local_goal_m / it <= 10000
//! detour_angles_deg = [35.0, 70.0] # each (0, 180], at most 8; [] hovers when blocked
//! path_segment_s = 0.25           # (0, timeout_s + 11] s; (timeout_s + 11) / it <= 2000
//! sample_period_s = 0.01          # (0, timeout_s]; timeout_s / it <= 1000000
//! stuck_after_s = 10.0            # (0, 3600] s within stuck_radius_m of one point: `stuck`
//! stuck_radius_m = 0.2            # [0, 10000] m
//!
//! [loop.tracking]                 # prediction = "tracked"
//! sensor_rate_hz = 20.0           # no default: tracked needs it
//! noise_sigma_m = 0.05
//! model = "constant-velocity"     # constant-velocity | constant-acceleration
//! process_noise = 1.0             # m²/s³ (constant velocity), m²/s⁵ (constant acceleration)
//!
//! [loop.growth]                   # optional: predicted boxes grow with the prediction's age
//! speed_m_s = 0.0                 # [0, 100] m/s per axis (a bound on straying from the path)
//! acceleration_m_s2 = 0.0         # [0, 1000] m/s² per axis
//! n_sigma = 0.0                   # [0, 10]; tracked only: n × the filter's forecast 1σ
//!
//! [world]
//! start = [0.0, 0.0, 0.0]         # each |x| <= 10000 m
//! start_yaw_rad = 0.0             # |ψ| <= 2π
//! goal = [10.0, 0.0, 0.0]         # each |x| <= 10000 m
//! # limits: positive, at most 100 m/s, 1000 m/s², 100000 m/s³, 100 rad/s (as a scenario's)
//! [[world.obstacles]]             # 0 to 100 obstacles (at least one box in all)
//! families = ["trefoil", "figure-eight", "square", "epitrochoid", "static"]
//! side_m = [0.8, 0.8]             # ranges [lo, hi], lo <= hi: (0, 10000] m
//! uav_radius_m = 0.1              # [0, 10000] m
//! crossing_fraction = [0.35, 0.65]   # [0, 1]
//! crossing_offset_m = [0.0, 0.0]  # [0, 10000] m
//! crossing_time_s = [2.0, 4.0]    # [0, 3600] s
//! amplitude_m = [0.6, 1.2]        # [0, 10000] m
//! period_s = [6.0, 10.0]          # (0, 1000000] s
//!
//! [world.forest]                  # optional: boxes drawn per episode, after the listed ones
//! count = 100                     # 0..=2000
//! moving_share = 0.65             # [0, 1]: that share on trefoils, the rest static pillars
//! lateral_half_width_m = 5.0      # (0, 10000] m across the start→goal line
//! vertical_half_width_m = 1.5     # [0, 10000] m (0: every centre at the line's height)
//! along_before_m = 2.0            # [0, 10000] m before the start along the line
//! along_after_m = 2.0             # [0, 10000] m past the goal
//! cube_side_m = 0.8               # (0, 10000] m, the moving cubes
//! pillar_size_m = [0.8, 0.8, 4.0] # (0, 10000] m each, world x, y, z
//! uav_radius_m = 0.1              # [0, 10000] m
//! amplitude_m = [0.5, 1.0]        # [0, 10000] m, trefoil scale
//! period_s = [8.0, 12.0]          # (0, 1000000] s, one trefoil loop
//!
//! [[rows]]
//! kind = "expert"
//! ```

use std::path::{Path, PathBuf};

use cgd_eval::RowConfig;
use cgd_expert::ExpertConfig;
use cgd_sampler::{ModuleSet, SamplerConfig, MAX_ROLLOUTS};
use cgd_scenario::file::{MAX_GOAL_DISTANCE_M, MAX_LIMITS};
use cgd_trajectory::Limits;
use serde::{Deserialize, Serialize};

use crate::world::PREDICTION_HORIZON_S;
use crate::SimError;

/// How an obstacle's centre moves (a closed curve of unit size, scaled by the amplitude and
/// run once per period), or not at all.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    Trefoil,
    FigureEight,
    Square,
    Epitrochoid,
    Static,
}

impl Family {
    pub fn name(&self) -> &'static str {
        match self {
            Family::Trefoil => "trefoil",
            Family::FigureEight => "figure-eight",
            Family::Square => "square",
            Family::Epitrochoid => "epitrochoid",
            Family::Static => "static",
        }
    }
}

/// Where the predicted obstacle paths come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prediction {
    /// The true path over the next 10 s.
    Exact,
    /// The centre and velocity observed at the replanning instant, extrapolated on a line.
    ConstantVelocity,
    /// The centre measured at `[loop.tracking] sensor_rate_hz` with Gaussian noise, a Kalman
    /// filter per obstacle, its mean extrapolated with its model (`crate::predict::tracked`).
    Tracked,
}

/// The motion model of the tracked prediction's Kalman filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrackingModel {
    /// Position and velocity, driven by white acceleration.
    ConstantVelocity,
    /// Position, velocity and acceleration, driven by white jerk.
    ConstantAcceleration,
}

/// The sensor and filter of `prediction = "tracked"` (`[loop.tracking]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackingConfig {
    /// Measurements of each obstacle's centre per second (Hz), at world times k / rate; no
    /// default: a tracked run must give it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_rate_hz: Option<f64>,
    /// 1σ of the Gaussian noise on each axis of a measured centre (m).
    pub noise_sigma_m: f64,
    pub model: TrackingModel,
    /// Spectral density of the white noise driving the model's highest derivative:
    /// acceleration for `constant-velocity` (m²/s³), jerk for `constant-acceleration` (m²/s⁵).
    pub process_noise: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            sensor_rate_hz: None,
            noise_sigma_m: 0.05,
            model: TrackingModel::ConstantVelocity,
            process_noise: 1.0,
        }
    }
}

/// The fastest sensor a tracked run may ask for (Hz).
pub const MAX_SENSOR_RATE_HZ: f64 = 1000.0;
/// The largest measurement noise (m) and process noise a tracked run may ask for.
pub const MAX_NOISE_SIGMA_M: f64 = 100.0;
pub const MAX_PROCESS_NOISE: f64 = 1e6;

impl TrackingConfig {
    /// The tracking settings' one-line error, as `(field, reason)`; `tracked` says whether the
    /// run predicts with them (then the sensor rate must be given).
    pub fn check(&self, tracked: bool) -> Result<(), (&'static str, String)> {
        match self.sensor_rate_hz {
            None if tracked => {
                return Err((
                    "loop.tracking.sensor_rate_hz",
                    "prediction = \"tracked\" needs a sensor rate (Hz)".into(),
                ))
            }
            Some(r) if !(r.is_finite() && r > 0.0 && r <= MAX_SENSOR_RATE_HZ) => {
                return Err((
                    "loop.tracking.sensor_rate_hz",
                    format!("must be in (0, {MAX_SENSOR_RATE_HZ}] Hz, got {r}"),
                ))
            }
            _ => {}
        }
        for (field, v, most) in [
            (
                "loop.tracking.noise_sigma_m",
                self.noise_sigma_m,
                MAX_NOISE_SIGMA_M,
            ),
            (
                "loop.tracking.process_noise",
                self.process_noise,
                MAX_PROCESS_NOISE,
            ),
        ] {
            if !(v.is_finite() && (0.0..=most).contains(&v)) {
                return Err((field, format!("must be in [0, {most}], got {v}")));
            }
        }
        Ok(())
    }
}

/// Whether planning time is charged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// Not charged: deterministic, episodes in parallel.
    Frozen,
    /// Charged: a new plan starts at t + max(Δ, planning time); one episode at a time.
    Wall,
}

/// How a world box (axis-aligned in the world) is given to the planner in the agent frame,
/// which is turned by the multiple of 90° nearest the UAV's yaw (the world-aligned frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AgentBox {
    /// The axis-aligned bounding box of the turned box: in the world-aligned frame exactly the
    /// same box, its x and y sides swapped at an odd quarter turn (no inflation).
    Bounding,
    /// The world's side lengths in the world's order, ignoring the turn (the same as
    /// `bounding` except at an odd quarter turn for a box whose x and y sides differ, where it
    /// is not conservative).
    Same,
}

/// The replanning loop's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Δ: time between replanning instants, and the time a new plan takes over after its
    /// instant (s).
    pub period_s: f64,
    /// An episode that has neither succeeded nor collided by then is a timeout (s).
    pub timeout_s: f64,
    /// The local goal is the global goal within this distance, else the point this far along
    /// the straight line to it (m).
    pub local_goal_m: f64,
    pub prediction: Prediction,
    /// The sensor and filter of `prediction = "tracked"` (`[loop.tracking]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingConfig>,
    /// How the predicted boxes grow with the prediction's age (`[loop.growth]`; absent: not).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub growth: Option<GrowthConfig>,
    /// A plan is committed only if it and the hover at its end stay clear of every judged
    /// obstacle until this long after its switch time (s, in (0, 10]: the prediction horizon
    /// by default). Shorter proves less of a kept plan but lets a drone among growing boxes
    /// commit at all.
    pub hover_horizon_s: f64,
    pub clock: Clock,
    pub agent_box: AgentBox,
    /// Success: within this distance of the goal ...
    pub goal_tolerance_m: f64,
    /// ... at under this speed.
    pub goal_speed_m_s: f64,
    /// A local goal inside a predicted box is moved back toward the UAV by this step (m).
    pub goal_backoff_step_m: f64,
    /// Routing around: when the straight local goal is blocked, or no plan to it can be
    /// committed, local goals turned by each of these angles from the goal's direction are
    /// tried in turn (deg, in (0, 180], at most 8; each to the left, the right, up and down,
    /// smallest angle first), as PANTHER and MADER pick among goals on a cone. Empty: hover
    /// on the kept plan instead.
    pub detour_angles_deg: Vec<f64>,
    /// Knot spacing of the obstacles' whole-episode paths (s).
    pub path_segment_s: f64,
    /// Sampling period of the non-safety metrics (path length, FOV, limit use) (s).
    pub sample_period_s: f64,
    /// An episode whose UAV, away from the goal, stays within `stuck_radius_m` of one point
    /// for this long ends as `stuck` (s; at least `timeout_s`: never).
    pub stuck_after_s: f64,
    /// How far the UAV must move to count as moving (m).
    pub stuck_radius_m: f64,
    /// Keep every agent-frame query of every episode (`cgd simulate --record-queries`): the
    /// states the planner visits, for the expert to label (DAgger, `cgd generate` with
    /// `distribution = "flight"`).
    pub record_queries: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period_s: 0.1,
            timeout_s: 40.0,
            local_goal_m: 3.0,
            prediction: Prediction::Exact,
            tracking: None,
            growth: None,
            hover_horizon_s: PREDICTION_HORIZON_S,
            clock: Clock::Frozen,
            agent_box: AgentBox::Bounding,
            goal_tolerance_m: 0.1,
            goal_speed_m_s: 0.1,
            goal_backoff_step_m: 0.05,
            detour_angles_deg: vec![35.0, 70.0],
            path_segment_s: 0.25,
            sample_period_s: 0.01,
            stuck_after_s: 10.0,
            stuck_radius_m: 0.2,
            record_queries: false,
        }
    }
}

/// One obstacle of the world and the ranges its motion is drawn from, per episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleConfig {
    /// Episode i uses `families[i mod len]`.
    pub families: Vec<Family>,
    /// Side of the box before inflation (m), drawn.
    pub side_m: [f64; 2],
    /// UAV radius added on every side (m).
    pub uav_radius_m: f64,
    /// Where along start→goal the centre meets the straight line (fraction), drawn.
    pub crossing_fraction: [f64; 2],
    /// Sideways distance of that meeting point from the line (m, random direction), drawn.
    pub crossing_offset_m: [f64; 2],
    /// When the centre is at the meeting point (s), drawn.
    pub crossing_time_s: [f64; 2],
    /// Scale of the unit curve (m), drawn.
    pub amplitude_m: [f64; 2],
    /// One loop of the curve per period (s), drawn: the speed.
    pub period_s: [f64; 2],
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        Self {
            families: vec![
                Family::Trefoil,
                Family::FigureEight,
                Family::Square,
                Family::Epitrochoid,
                Family::Static,
            ],
            side_m: [0.8, 0.8],
            uav_radius_m: 0.1,
            crossing_fraction: [0.35, 0.65],
            crossing_offset_m: [0.0, 0.0],
            crossing_time_s: [2.0, 4.0],
            amplitude_m: [0.6, 1.2],
            period_s: [6.0, 10.0],
        }
    }
}

/// The world, in world coordinates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Start position (m); the UAV starts at rest.
    pub start: [f64; 3],
    /// Start yaw (rad).
    pub start_yaw_rad: f64,
    pub goal: [f64; 3],
    pub limits: Limits,
    /// The listed obstacles (none allowed with a forest).
    pub obstacles: Vec<ObstacleConfig>,
    /// `[world.forest]`: boxes drawn per episode over a region around the flight, after the
    /// listed obstacles (both apply).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub forest: Option<ForestConfig>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            start: [0.0; 3],
            start_yaw_rad: 0.0,
            goal: [10.0, 0.0, 0.0],
            limits: Limits::TRAINING,
            obstacles: vec![ObstacleConfig::default()],
            forest: None,
        }
    }
}

fn default_episodes() -> usize {
    20
}

pub mod forest;
pub mod growth;
mod ranges;
pub use forest::{ForestConfig, MAX_FOREST_OBSTACLES};
pub use growth::GrowthConfig;
pub use ranges::*;

fn default_output() -> PathBuf {
    PathBuf::from("results/sim")
}

/// One simulation run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    #[serde(default)]
    pub title: String,
    /// Episodes per row.
    #[serde(default = "default_episodes")]
    pub episodes: usize,
    /// Episode i uses seed `seed + i` (world draw and the students' noise).
    #[serde(default)]
    pub seed: u64,
    /// Output folder (the CLI's `--out` replaces it).
    #[serde(default = "default_output")]
    pub output: PathBuf,
    #[serde(default)]
    pub world: WorldConfig,
    #[serde(default, rename = "loop")]
    pub loop_: LoopConfig,
    /// Base sampler configuration of every student row.
    #[serde(default)]
    pub sampler: Option<SamplerConfig>,
    /// Expert configuration of every expert row.
    #[serde(default)]
    pub expert: Option<ExpertConfig>,
    pub rows: Vec<RowConfig>,
}

/// The goal distances the shipped checkpoints were trained on (m).
pub const TRAINED_GOAL_DISTANCE_M: [f64; 2] = [2.0, 4.0];

impl SimConfig {
    /// Reads, parses and validates a config; errors name `path` and the field.
    pub fn load(path: &Path) -> Result<SimConfig, SimError> {
        let text =
            cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES).map_err(|source| {
                SimError::Io {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `path` names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<SimConfig, SimError> {
        let config: SimConfig = cgd_io::parse_toml(text, &path.display().to_string())
            .map_err(|e| SimError::Toml(e.to_string()))?;
        config.validate(path)?;
        Ok(config)
    }

    /// Warnings that do not stop a run: a local goal farther than the students were trained
    /// for, or a wall clock run (one episode at a time).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let has_student = self
            .rows
            .iter()
            .any(|r| matches!(r, RowConfig::Student { .. }));
        let [lo, hi] = TRAINED_GOAL_DISTANCE_M;
        if has_student && self.loop_.local_goal_m > hi {
            out.push(format!(
                "loop.local_goal_m = {} m is beyond the goal distances the checkpoints were trained on ({lo}–{hi} m): the students plan out of distribution",
                self.loop_.local_goal_m
            ));
        }
        if has_student && self.loop_.local_goal_m < lo {
            out.push(format!(
                "loop.local_goal_m = {} m is below the goal distances the checkpoints were trained on ({lo}–{hi} m)",
                self.loop_.local_goal_m
            ));
        }
        out
    }
}
