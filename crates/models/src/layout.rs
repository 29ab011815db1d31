//! The students' interface (docs/problem.md#the-students-interface): the observation and action
//! layouts, defined once in [`cgd_trajectory::layout`] and re-exported here for the networks,
//! the normaliser and training.

pub use cgd_trajectory::layout::*;
pub use cgd_trajectory::{FREE_POSITION_POINTS, FREE_YAW_POINTS};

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
