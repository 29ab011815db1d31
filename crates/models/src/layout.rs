//! Interface constants shared by both students (docs/problem.md#the-students-interface): observation and action layouts.
//!
//! Observation (43 numbers, agent frame, SI units):
//! `[v0 (3), a0 (3), yaw_dot0 (1), goal (3), obstacle path control points (10×3, point-major
//! x,y,z), inflated box size (3)]`.
//!
//! Action (22 numbers): `[free position control points q3..q7 (5×3, point-major x,y,z;
//! indices 12..15 are q7, the final position), free yaw control points y2..y7 (6, rad),
//! t_final_s (1)]`.

/// Number of observation values.
pub const OBSERVATION_DIM: usize = 43;
/// Number of action values per trajectory.
pub const ACTION_DIM: usize = 22;

/// Observation: initial velocity block start (3 values, m/s).
pub const OBS_VELOCITY: usize = 0;
/// Observation: initial acceleration block start (3 values, m/s²).
pub const OBS_ACCELERATION: usize = 3;
/// Observation: initial yaw rate (1 value, rad/s).
pub const OBS_YAW_RATE: usize = 6;
/// Observation: goal position block start (3 values, m).
pub const OBS_GOAL: usize = 7;
/// Observation: obstacle path control points block start (30 values, m).
pub const OBS_OBSTACLE_POINTS: usize = 10;
/// Number of obstacle path control points.
pub const OBSTACLE_POINT_COUNT: usize = 10;
/// Observation: inflated box size block start (3 values, m).
pub const OBS_BOX_SIZE: usize = 40;

/// Action: first position value (q3.x).
pub const ACT_POSITION: usize = 0;
/// Number of free position control points (q3..q7).
pub const POSITION_POINT_COUNT: usize = 5;
/// Number of position values in an action.
pub const POSITION_VALUES: usize = POSITION_POINT_COUNT * 3;
/// Action: index of the final position control point q7 (3 values).
pub const ACT_FINAL_POSITION: usize = 12;
/// Action: first yaw control point (y2).
pub const ACT_YAW: usize = 15;
/// Number of free yaw control points (y2..y7).
pub const YAW_POINT_COUNT: usize = 6;
/// Action: total time t_final (s).
pub const ACT_T_FINAL: usize = 21;

/// The goal (m, agent frame) of an observation of [`OBSERVATION_DIM`] values (callers check the
/// length first): the reference the `goal_line` action frame is measured from, in training and
/// at deployment alike.
pub fn observation_goal_m(observation: &[f32]) -> [f32; 3] {
    [
        observation[OBS_GOAL],
        observation[OBS_GOAL + 1],
        observation[OBS_GOAL + 2],
    ]
}
