//! The students' observation (as Deep-PANTHER): 43 numbers in the agent frame, SI units,
//! before normalisation. In a scene with several obstacles it holds the one
//! [`Scenario::observed_obstacle`] picks.

use crate::Scenario;

/// v0 (3), a0 (3), yaw_dot0 (1), goal (3), obstacle-path control points (10×3), box size (3).
pub const OBSERVATION_DIM: usize = 43;
/// Offsets of each block in the observation.
pub const VELOCITY_AT: usize = 0;
pub const ACCELERATION_AT: usize = 3;
pub const YAW_RATE_AT: usize = 6;
pub const GOAL_AT: usize = 7;
pub const OBSTACLE_PATH_AT: usize = 10;
pub const OBSTACLE_SIZE_AT: usize = 40;

/// The observation of a scenario.
pub fn observation(scenario: &Scenario) -> [f64; OBSERVATION_DIM] {
    let mut out = [0.0; OBSERVATION_DIM];
    out[VELOCITY_AT..VELOCITY_AT + 3].copy_from_slice(scenario.start.velocity.as_slice());
    out[ACCELERATION_AT..ACCELERATION_AT + 3]
        .copy_from_slice(scenario.start.acceleration.as_slice());
    out[YAW_RATE_AT] = scenario.start.yaw_rate;
    out[GOAL_AT..GOAL_AT + 3].copy_from_slice(scenario.goal.as_slice());
    let obstacle = scenario.observed_obstacle();
    for (i, p) in obstacle.path.control_points().iter().enumerate() {
        let at = OBSTACLE_PATH_AT + 3 * i;
        out[at..at + 3].copy_from_slice(p.as_slice());
    }
    out[OBSTACLE_SIZE_AT..OBSTACLE_SIZE_AT + 3].copy_from_slice(obstacle.inflated_size.as_slice());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Distribution, DistributionConfig};

    #[test]
    fn blocks_land_where_documented() {
        let s = DistributionConfig::default()
            .sample(Distribution::Id, 11)
            .unwrap();
        let o = observation(&s);
        assert_eq!(o[GOAL_AT..GOAL_AT + 3], *s.goal.as_slice());
        assert_eq!(o[YAW_RATE_AT], s.start.yaw_rate);
        assert_eq!(
            o[OBSTACLE_PATH_AT + 27..OBSTACLE_PATH_AT + 30],
            *s.obstacles[0].path.control_points()[9].as_slice()
        );
        assert_eq!(o[42], s.obstacles[0].inflated_size.z);
    }
}
