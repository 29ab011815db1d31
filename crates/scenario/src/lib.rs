//! A planning query ("scenario", SPEC §1): start state, goal, a box obstacle moving on a known
//! B-spline path, and the dynamic limits; its JSON file (SPEC §7) with validation; seeded
//! samplers for the `id`, `ood-goal` and `ood-tight` distributions; and the students'
//! 43-number observation (SPEC §3).

pub mod distribution;
pub mod file;
pub mod observation;

use cgd_trajectory::{BSpline, InitialState, Limits};
use nalgebra::Vector3;

pub use distribution::{Distribution, DistributionConfig, ObstacleMotion};
pub use file::{load_scenario, parse_scenario, save_scenario, ScenarioJson};
pub use observation::{observation, OBSERVATION_DIM};

/// Degree, control-point count and horizon of an obstacle's predicted path.
pub const OBSTACLE_PATH_DEGREE: usize = 3;
pub const OBSTACLE_PATH_CONTROL_POINTS: usize = 10;
pub const OBSTACLE_PATH_HORIZON_S: f64 = 10.0;

/// An axis-aligned box obstacle (already inflated by the UAV radius) whose centre follows a
/// clamped uniform cubic B-spline over `[0, 10] s` from planning time.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Side lengths of the inflated box (m).
    pub inflated_size: Vector3<f64>,
    pub path: BSpline<3>,
}

impl Obstacle {
    /// A static obstacle at `center`.
    pub fn fixed(center: Vector3<f64>, inflated_size: Vector3<f64>) -> Self {
        let path = BSpline::new(
            OBSTACLE_PATH_DEGREE,
            OBSTACLE_PATH_HORIZON_S,
            vec![center; OBSTACLE_PATH_CONTROL_POINTS],
        )
        .expect("10 control points and a 10 s horizon make a valid cubic spline");
        Self {
            inflated_size,
            path,
        }
    }

    /// Centre at `t_s` seconds after planning time (held at the path's end beyond 10 s).
    pub fn center_at(&self, t_s: f64) -> Vector3<f64> {
        self.path.value(t_s)
    }

    /// Whether `point` lies strictly inside the inflated box at time `t_s`.
    pub fn contains(&self, point: &Vector3<f64>, t_s: f64) -> bool {
        let d = point - self.center_at(t_s);
        (0..3).all(|i| d[i].abs() < 0.5 * self.inflated_size[i])
    }

    /// Whether the obstacle moves at all.
    pub fn is_static(&self) -> bool {
        let first = self.path.control_points()[0];
        self.path
            .control_points()
            .iter()
            .all(|p| (p - first).norm() < 1e-12)
    }
}

/// One planning query, in the agent frame (UAV at the origin, yaw 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub start: InitialState,
    pub goal: Vector3<f64>,
    pub obstacle: Obstacle,
    pub limits: Limits,
}

/// Errors of the scenario crate; each names the file (or source) and, where it applies, the field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: field `{field}`: {reason}")]
    Invalid {
        path: String,
        field: String,
        reason: String,
    },
    #[error("scenario sampler: {0}")]
    Sampler(String),
}

impl Scenario {
    /// Checks every rule of a valid query; `source` names the file in the error.
    pub fn validate(&self, source: &str) -> Result<(), ScenarioError> {
        let invalid = |field: &str, reason: String| ScenarioError::Invalid {
            path: source.to_string(),
            field: field.to_string(),
            reason,
        };
        let finite3 = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        for (field, v) in [
            ("start.position", &self.start.position),
            ("start.velocity", &self.start.velocity),
            ("start.acceleration", &self.start.acceleration),
            ("goal", &self.goal),
            ("obstacle.inflated_size", &self.obstacle.inflated_size),
        ] {
            if !finite3(v) {
                return Err(invalid(
                    field,
                    format!("non-finite value {:?}", v.as_slice()),
                ));
            }
        }
        for (field, v) in [
            ("start.yaw", self.start.yaw),
            ("start.yaw_rate", self.start.yaw_rate),
        ] {
            if !v.is_finite() {
                return Err(invalid(field, format!("non-finite value {v}")));
            }
        }
        if self.start.position.norm() > 1e-9 || self.start.yaw.abs() > 1e-9 {
            return Err(invalid(
                "start.position",
                "the scenario must be in the agent frame: start position [0, 0, 0] and yaw 0"
                    .into(),
            ));
        }
        for (field, v) in [
            ("limits.velocity", self.limits.velocity),
            ("limits.acceleration", self.limits.acceleration),
            ("limits.jerk", self.limits.jerk),
            ("limits.yaw_rate", self.limits.yaw_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    field,
                    format!("must be positive and finite, got {v}"),
                ));
            }
        }
        if self.obstacle.inflated_size.iter().any(|&s| s <= 0.0) {
            return Err(invalid(
                "obstacle.inflated_size",
                "every side must be positive".into(),
            ));
        }
        if self
            .obstacle
            .path
            .control_points()
            .iter()
            .any(|p| !finite3(p))
        {
            return Err(invalid(
                "obstacle.path.control_points",
                "non-finite value".into(),
            ));
        }
        let over = |v: &Vector3<f64>, limit: f64| v.iter().any(|x| x.abs() > limit * (1.0 + 1e-9));
        if over(&self.start.velocity, self.limits.velocity) {
            return Err(invalid(
                "start.velocity",
                format!(
                    "exceeds limits.velocity {} on an axis",
                    self.limits.velocity
                ),
            ));
        }
        if over(&self.start.acceleration, self.limits.acceleration) {
            return Err(invalid(
                "start.acceleration",
                format!(
                    "exceeds limits.acceleration {} on an axis",
                    self.limits.acceleration
                ),
            ));
        }
        if self.start.yaw_rate.abs() > self.limits.yaw_rate * (1.0 + 1e-9) {
            return Err(invalid(
                "start.yaw_rate",
                format!("exceeds limits.yaw_rate {}", self.limits.yaw_rate),
            ));
        }
        if self.obstacle.contains(&self.start.position, 0.0) {
            return Err(invalid(
                "start.position",
                "the start lies inside the obstacle's inflated box".into(),
            ));
        }
        if self.obstacle.contains(&self.goal, 0.0)
            || self.obstacle.contains(&self.goal, OBSTACLE_PATH_HORIZON_S)
        {
            return Err(invalid(
                "goal",
                "the goal lies inside the obstacle's inflated box".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_membership_on_both_sides_of_the_boundary() {
        let obstacle = Obstacle::fixed(Vector3::new(2.0, 0.0, 0.0), Vector3::new(1.0, 1.0, 1.0));
        assert!(obstacle.contains(&Vector3::new(2.49, 0.0, 0.0), 0.0));
        assert!(!obstacle.contains(&Vector3::new(2.51, 0.0, 0.0), 0.0));
        assert!(obstacle.contains(&Vector3::new(2.0, -0.49, 0.49), 3.0));
        assert!(!obstacle.contains(&Vector3::new(2.0, -0.51, 0.0), 3.0));
        assert!(obstacle.is_static());
    }
}
