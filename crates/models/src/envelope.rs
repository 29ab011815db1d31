//! The training envelope of a checkpoint: the range of every observation value (and of the goal
//! distance) seen in its training data. A query outside it still plans, with a warning that
//! names the out-of-range field.

use serde::{Deserialize, Serialize};

use crate::layout::{
    OBSERVATION_DIM, OBS_ACCELERATION, OBS_BOX_SIZE, OBS_GOAL, OBS_OBSTACLE_POINTS, OBS_VELOCITY,
    OBS_YAW_RATE,
};

/// Per-value minimum and maximum over a training set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationEnvelope {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub goal_distance_m: [f64; 2],
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// The scenario field an observation index comes from.
pub fn observation_field(index: usize) -> String {
    match index {
        i if i < OBS_ACCELERATION => format!("start.velocity.{}", AXES[i - OBS_VELOCITY]),
        i if i < OBS_YAW_RATE => format!("start.acceleration.{}", AXES[i - OBS_ACCELERATION]),
        i if i < OBS_GOAL => "start.yaw_rate".into(),
        i if i < OBS_OBSTACLE_POINTS => format!("goal.{}", AXES[i - OBS_GOAL]),
        i if i < OBS_BOX_SIZE => {
            let k = i - OBS_OBSTACLE_POINTS;
            format!("obstacle.path.control_points[{}].{}", k / 3, AXES[k % 3])
        }
        i => format!("obstacle.inflated_size.{}", AXES[(i - OBS_BOX_SIZE) % 3]),
    }
}

impl ObservationEnvelope {
    /// The envelope of a set of observations (`None` for an empty set).
    pub fn from_observations<'a>(
        observations: impl IntoIterator<Item = &'a [f64]>,
    ) -> Option<Self> {
        let mut min = vec![f64::INFINITY; OBSERVATION_DIM];
        let mut max = vec![f64::NEG_INFINITY; OBSERVATION_DIM];
        let mut distance = [f64::INFINITY, f64::NEG_INFINITY];
        let mut any = false;
        for o in observations {
            any = true;
            for (i, &v) in o.iter().enumerate().take(OBSERVATION_DIM) {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
            let d =
                (o[OBS_GOAL].powi(2) + o[OBS_GOAL + 1].powi(2) + o[OBS_GOAL + 2].powi(2)).sqrt();
            distance[0] = distance[0].min(d);
            distance[1] = distance[1].max(d);
        }
        any.then_some(Self {
            min,
            max,
            goal_distance_m: distance,
        })
    }

    /// Warnings for every value outside the envelope by more than 10 % of its range (5 % for
    /// the goal distance).
    pub fn check(&self, observation: &[f64]) -> Vec<String> {
        let mut warnings = Vec::new();
        let g = &observation[OBS_GOAL..OBS_GOAL + 3];
        let d = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let [lo, hi] = self.goal_distance_m;
        let margin = 0.05 * (hi - lo).max(0.1);
        if d < lo - margin || d > hi + margin {
            warnings.push(format!(
                "goal: distance {d:.2} m is outside the checkpoint's training range [{lo:.2}, {hi:.2}] m"
            ));
        }
        for (i, &v) in observation.iter().enumerate().take(OBSERVATION_DIM) {
            if (OBS_GOAL..OBS_GOAL + 3).contains(&i) && !warnings.is_empty() {
                continue;
            }
            let (lo, hi) = (self.min[i], self.max[i]);
            let margin = 0.1 * (hi - lo).max(0.05);
            if v < lo - margin || v > hi + margin {
                warnings.push(format!(
                    "{}: {v:.3} is outside the checkpoint's training range [{lo:.3}, {hi:.3}]",
                    observation_field(i)
                ));
            }
        }
        warnings
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{observation, Distribution, DistributionConfig};

    #[test]
    fn ood_goal_is_named_and_id_is_quiet() {
        let config = DistributionConfig::default();
        let obs: Vec<[f64; 43]> = (0..300)
            .map(|s| observation(&config.sample(Distribution::Id, s).unwrap()))
            .collect();
        let envelope = ObservationEnvelope::from_observations(obs.iter().map(|o| &o[..])).unwrap();
        let quiet = observation(&config.sample(Distribution::Id, 1000).unwrap());
        assert!(
            envelope.check(&quiet).is_empty(),
            "{:?}",
            envelope.check(&quiet)
        );
        let far = observation(&config.sample(Distribution::OodGoal, 3).unwrap());
        let warnings = envelope.check(&far);
        assert!(
            warnings
                .iter()
                .any(|w| w.starts_with("goal: distance 6.00 m")),
            "{warnings:?}"
        );
        assert_eq!(observation_field(0), "start.velocity.x");
        assert_eq!(observation_field(6), "start.yaw_rate");
        assert_eq!(observation_field(13), "obstacle.path.control_points[1].x");
        assert_eq!(observation_field(42), "obstacle.inflated_size.z");
    }
}
