//! The students' observation (as Deep-PANTHER), filled in the layout of
//! [`cgd_trajectory::layout`]: agent frame, SI units, before normalisation. In a scene with
//! several obstacles it holds the one [`Scenario::observed_obstacle`] picks; an observed box that
//! grows with the prediction's age is given at its size half the observed window ahead.

pub use cgd_trajectory::layout::{
    OBSERVATION_DIM, OBS_ACCELERATION, OBS_BOX_SIZE, OBS_GOAL, OBS_OBSTACLE_POINTS, OBS_VELOCITY,
    OBS_YAW_RATE,
};

use crate::Scenario;

/// The observation of a scenario.
pub fn observation(scenario: &Scenario) -> [f64; OBSERVATION_DIM] {
    let mut out = [0.0; OBSERVATION_DIM];
    out[OBS_VELOCITY..OBS_VELOCITY + 3].copy_from_slice(scenario.start.velocity.as_slice());
    out[OBS_ACCELERATION..OBS_ACCELERATION + 3]
        .copy_from_slice(scenario.start.acceleration.as_slice());
    out[OBS_YAW_RATE] = scenario.start.yaw_rate;
    out[OBS_GOAL..OBS_GOAL + 3].copy_from_slice(scenario.goal.as_slice());
    let obstacle = scenario.observed_obstacle();
    for (i, p) in obstacle.path.control_points().iter().enumerate() {
        let at = OBS_OBSTACLE_POINTS + 3 * i;
        out[at..at + 3].copy_from_slice(p.as_slice());
    }
    // a box that grows is seen at half the observed window (about when a straight flight at
    // the velocity limit reaches the goal): the size the plan passes it at
    let size = if obstacle.growth.is_none() {
        obstacle.inflated_size
    } else {
        obstacle.size_at(0.5 * scenario.observed_window_s())
    };
    out[OBS_BOX_SIZE..OBS_BOX_SIZE + 3].copy_from_slice(size.as_slice());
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
        assert_eq!(o[OBS_GOAL..OBS_GOAL + 3], *s.goal.as_slice());
        assert_eq!(o[OBS_YAW_RATE], s.start.yaw_rate);
        assert_eq!(
            o[OBS_OBSTACLE_POINTS + 27..OBS_OBSTACLE_POINTS + 30],
            *s.obstacles[0].path.control_points()[9].as_slice()
        );
        assert_eq!(o[42], s.obstacles[0].inflated_size.z);
    }

    #[test]
    fn a_growing_box_is_observed_at_half_the_window() {
        let mut s = DistributionConfig::default()
            .sample(Distribution::Id, 11)
            .unwrap();
        let size = s.obstacles[0].inflated_size;
        s.obstacles[0].growth = crate::Growth::uniform(0.2, 0.0);
        let o = observation(&s);
        let tau = 0.5 * s.observed_window_s();
        for axis in 0..3 {
            let expected = size[axis] + 2.0 * 0.2 * tau;
            assert!((o[OBS_BOX_SIZE + axis] - expected).abs() < 1e-12);
        }
    }
}
