//! The flight file of one episode, `episodes/ROW/NNN.json` (docs/formats.md#flights):
//!
//! ```json
//! {"world": {"start": {"position": [0,0,0], "velocity": [0,0,0], "acceleration": [0,0,0],
//!            "yaw": 0.0, "yaw_rate": 0.0},
//!            "goal": [10,0,0], "limits": {"velocity": 2.5, ...},
//!            "obstacles": [{"inflated_size": [1,1,1],
//!                           "path": {"degree": 3, "knots": [...], "control_points": [...]}}]},
//!  "pieces": [{"t_start": 0.0, "t_end": 0.1,
//!              "trajectory": {"t_final": ..., "position": {...}, "yaw": {...}}}],
//!  "result": {"outcome": "success", "flight_time_s": 7.9, "collision": false},
//!  "tracking": [{"t": 0.1, "obstacles": [{"measurements": [{"t": 0.05, "center": [..]}],
//!                "center": [..], "velocity": [..], "position_sigma": [..],
//!                "velocity_sigma": [..]}]}],
//!  "fallbacks": [{"t": 2.3, "reason": "infeasible", "kept_plan_clear": true}]}
//! ```
//!
//! Everything is in world coordinates and world time (s, m, rad). An obstacle's `path` is its
//! centre over the whole episode (clamped uniform cubic, knots over `[0, T]`; held at its end
//! beyond `T`). Piece `k` is flown from `t_start` to `t_end` (= the next piece's `t_start`):
//! the UAV is at `trajectory.position(t − t_start)`, held at the trajectory's end point when
//! `t − t_start` exceeds `t_final` (hovering). `outcome` is `success`, `collision`, `timeout`,
//! `failure` or `stuck` (away from the goal, within `[loop] stuck_radius_m` of one point for
//! `stuck_after_s`); a failure adds `reason`. `tracking` (only with `prediction = "tracked"`) holds
//! one entry per replanning instant `t`: per obstacle, the noisy centres measured since the
//! previous instant (world time, m) and the Kalman filter's estimate at `t` — centre,
//! velocity (absent from a single measurement), acceleration (constant-acceleration model),
//! 1σ per axis of the centre and of the velocity. `fallbacks` (absent without one) lists every
//! replanning instant `t` whose plan was not committed, why, and whether the plan the UAV kept
//! was, by the exact test, clear of the judged obstacles (the true paths under `exact`
//! prediction, the predicted ones otherwise) from the switch time `t + Δ` to the prediction
//! horizon 10 s later, its hover at the end point included. Written atomically.

use std::path::Path;

use cgd_metrics::TrajectoryJson;
use cgd_scenario::file::{ObstacleJson, StartJson};
use cgd_trajectory::Limits;
use serde::{Deserialize, Serialize};

use crate::episode::{Episode, Fallback, Outcome};
use crate::predict::TrackInstant;
use crate::SimError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldJson {
    pub start: StartJson,
    pub goal: [f64; 3],
    pub limits: Limits,
    pub obstacles: Vec<ObstacleJson>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PieceJson {
    pub t_start: f64,
    pub t_end: f64,
    pub trajectory: TrajectoryJson,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResultJson {
    pub outcome: Outcome,
    pub flight_time_s: f64,
    pub collision: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// One measured centre (world time, m).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementJson {
    pub t: f64,
    pub center: [f64; 3],
}

/// One obstacle's measurements since the previous instant and its estimate at this one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleTrackJson {
    pub measurements: Vec<MeasurementJson>,
    pub center: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acceleration: Option<[f64; 3]>,
    pub position_sigma: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_sigma: Option<[f64; 3]>,
}

/// What the tracked prediction measured and estimated at one replanning instant `t`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingJson {
    pub t: f64,
    pub obstacles: Vec<ObstacleTrackJson>,
}

impl TrackingJson {
    pub fn from_instant(instant: &TrackInstant) -> Self {
        let v = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
        Self {
            t: instant.t_s,
            obstacles: instant
                .obstacles
                .iter()
                .map(|step| {
                    let e = &step.estimate;
                    ObstacleTrackJson {
                        measurements: step
                            .measurements
                            .iter()
                            .map(|m| MeasurementJson {
                                t: m.t_s,
                                center: v(&m.center_m),
                            })
                            .collect(),
                        center: v(&e.center_m),
                        velocity: e.velocity_m_s.as_ref().map(v),
                        acceleration: e.acceleration_m_s2.as_ref().map(v),
                        position_sigma: v(&e.position_sigma_m),
                        velocity_sigma: e.velocity_sigma_m_s.as_ref().map(v),
                    }
                })
                .collect(),
        }
    }
}

/// One flight file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightJson {
    pub world: WorldJson,
    pub pieces: Vec<PieceJson>,
    pub result: ResultJson,
    /// `prediction = "tracked"` only: one entry per replanning instant.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tracking: Vec<TrackingJson>,
    /// Every replanning instant whose plan was not committed, in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fallbacks: Vec<Fallback>,
}

impl FlightJson {
    pub fn from_episode(e: &Episode) -> Self {
        let s = &e.world.start;
        let v = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
        Self {
            world: WorldJson {
                start: StartJson {
                    position: v(&s.position),
                    velocity: v(&s.velocity),
                    acceleration: v(&s.acceleration),
                    yaw: s.yaw,
                    yaw_rate: s.yaw_rate,
                },
                goal: v(&e.world.goal),
                limits: e.world.limits,
                obstacles: e
                    .world
                    .obstacles
                    .iter()
                    .map(ObstacleJson::from_obstacle)
                    .collect(),
            },
            pieces: e
                .pieces
                .iter()
                .map(|p| PieceJson {
                    t_start: p.t_start_s,
                    t_end: p.t_end_s,
                    trajectory: TrajectoryJson::from_trajectory(&p.trajectory),
                })
                .collect(),
            result: ResultJson {
                outcome: e.record.outcome,
                flight_time_s: e.record.flight_time_s,
                collision: e.record.collision,
                reason: e.record.reason.clone(),
            },
            tracking: e.tracking.iter().map(TrackingJson::from_instant).collect(),
            fallbacks: e.fallbacks.clone(),
        }
    }
}

/// Writes `value` as pretty JSON, atomically.
pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SimError> {
    Ok(cgd_io::write_json_atomically(
        path,
        value,
        cgd_io::JsonLayout::Pretty,
    )?)
}

/// Reads a flight file strictly.
pub fn load_flight(path: &Path) -> Result<FlightJson, SimError> {
    let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_DATA_BYTES).map_err(|source| {
        SimError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    serde_json::from_str(&text).map_err(|e| SimError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
