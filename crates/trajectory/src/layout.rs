//! The students' interface, written once (docs/problem.md#the-students-interface): where each
//! number sits in the observation a student reads and in the action it writes. The scenario
//! crate fills observations with these offsets, the trajectory's `Action` flattens with them,
//! the models size their networks and normalisers by them and the sampler reads them back;
//! each block's length follows from the spline shapes, so changing one changes them all.
//!
//! Observation (agent frame, SI units): `[v0 (3), a0 (3), yaw_dot0 (1), goal (3), obstacle
//! path control points (10×3, point-major x,y,z), inflated box size (3)]` = 43 numbers.
//!
//! Action: `[free position control points q3..q7 (5×3, point-major x,y,z; q7 is the final
//! position), free yaw control points y2..y7 (6, rad), t_final_s (1)]` = 22 numbers.

use crate::trajectory::{FREE_POSITION_POINTS, FREE_YAW_POINTS};

pub use crate::trajectory::ACTION_DIM;

/// Control points of an obstacle's predicted path (a clamped uniform cubic over 10 s).
pub const OBSTACLE_PATH_CONTROL_POINTS: usize = 10;

/// Observation: initial velocity block start (3 values, m/s).
pub const OBS_VELOCITY: usize = 0;
/// Observation: initial acceleration block start (3 values, m/s²).
pub const OBS_ACCELERATION: usize = OBS_VELOCITY + 3;
/// Observation: initial yaw rate (1 value, rad/s).
pub const OBS_YAW_RATE: usize = OBS_ACCELERATION + 3;
/// Observation: goal position block start (3 values, m).
pub const OBS_GOAL: usize = OBS_YAW_RATE + 1;
/// Observation: obstacle path control points block start (3 per point, m).
pub const OBS_OBSTACLE_POINTS: usize = OBS_GOAL + 3;
/// Observation: inflated box size block start (3 values, m).
pub const OBS_BOX_SIZE: usize = OBS_OBSTACLE_POINTS + 3 * OBSTACLE_PATH_CONTROL_POINTS;
/// Number of observation values.
pub const OBSERVATION_DIM: usize = OBS_BOX_SIZE + 3;

/// Action: first position value (q3.x).
pub const ACT_POSITION: usize = 0;
/// Number of position values in an action.
pub const POSITION_VALUES: usize = 3 * FREE_POSITION_POINTS;
/// Action: index of the final position control point q7 (3 values).
pub const ACT_FINAL_POSITION: usize = ACT_POSITION + 3 * (FREE_POSITION_POINTS - 1);
/// Action: first yaw control point (y2).
pub const ACT_YAW: usize = ACT_POSITION + POSITION_VALUES;
/// Action: total time t_final (s).
pub const ACT_T_FINAL: usize = ACT_YAW + FREE_YAW_POINTS;

// The shipped checkpoints were trained on exactly these sizes.
const _: () = assert!(
    OBSERVATION_DIM == 43
        && ACTION_DIM == 22
        && ACT_T_FINAL == ACTION_DIM - 1
        && ACT_T_FINAL == crate::trajectory::Action::T_FINAL_INDEX
);
