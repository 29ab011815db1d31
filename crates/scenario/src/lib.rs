//! A planning query ("scenario"): start state, goal, one or more box obstacles each moving on a
//! known B-spline path, and the dynamic limits; its JSON file (docs/formats.md#scenario) with validation;
//! seeded samplers for the `id`, `ood-goal`, `ood-tight` and `id-multi-N` distributions; the
//! rule that picks the one obstacle the students observe; and their 43-number observation.

pub mod distribution;
pub mod file;
pub mod growth;
pub mod observation;
pub mod reach;

use cgd_trajectory::{BSpline, InitialState, Limits};
use nalgebra::Vector3;

pub use distribution::{Distribution, DistributionConfig, ObstacleMotion};
pub use file::{load_scenario, parse_scenario, save_scenario, ScenarioJson};
pub use growth::Growth;
pub use observation::{observation, OBSERVATION_DIM};
pub use reach::{reach_t_final_s, uav_reach, Aabb, LocalScene};

/// Degree, control-point count and horizon of an obstacle's predicted path.
pub const OBSTACLE_PATH_DEGREE: usize = 3;
pub use cgd_trajectory::layout::OBSTACLE_PATH_CONTROL_POINTS;
pub const OBSTACLE_PATH_HORIZON_S: f64 = 10.0;

/// An axis-aligned box obstacle (already inflated by the UAV radius) whose centre follows a
/// clamped uniform cubic B-spline over `[0, 10] s` from planning time, and whose box may grow
/// with the prediction's age ([`Growth`]; none for a known path).
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Side lengths of the inflated box at planning time (m).
    pub inflated_size: Vector3<f64>,
    pub path: BSpline<3>,
    /// How the half sides grow after planning time ([`Growth::NONE`]: they do not).
    pub growth: Growth,
}

impl Obstacle {
    /// An obstacle of a known path (its box does not grow).
    pub fn new(inflated_size: Vector3<f64>, path: BSpline<3>) -> Self {
        Self {
            inflated_size,
            path,
            growth: Growth::NONE,
        }
    }

    /// The same obstacle with its box growing by `growth`.
    pub fn with_growth(mut self, growth: Growth) -> Self {
        self.growth = growth;
        self
    }

    /// A static obstacle at `center`.
    pub fn fixed(center: Vector3<f64>, inflated_size: Vector3<f64>) -> Self {
        let path = BSpline::new(
            OBSTACLE_PATH_DEGREE,
            OBSTACLE_PATH_HORIZON_S,
            vec![center; OBSTACLE_PATH_CONTROL_POINTS],
        )
        .expect("10 control points and a 10 s horizon make a valid cubic spline");
        Self::new(inflated_size, path)
    }

    /// Centre at `t_s` seconds after planning time (held at the path's end beyond 10 s).
    pub fn center_at(&self, t_s: f64) -> Vector3<f64> {
        self.path.value(t_s)
    }

    /// Half sides of the box at `t_s` seconds after planning time (m): the inflated size's
    /// halves plus the growth ([`Growth`]).
    pub fn half_size_at(&self, t_s: f64) -> Vector3<f64> {
        self.inflated_size * 0.5 + self.growth.extra_half_m(t_s)
    }

    /// Side lengths of the box at `t_s` seconds after planning time (m).
    pub fn size_at(&self, t_s: f64) -> Vector3<f64> {
        self.half_size_at(t_s) * 2.0
    }

    /// Whether `point` lies strictly inside the (grown) box at time `t_s`.
    pub fn contains(&self, point: &Vector3<f64>, t_s: f64) -> bool {
        let d = point - self.center_at(t_s);
        let half = self.half_size_at(t_s);
        (0..3).all(|i| d[i].abs() < half[i])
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

/// Largest |start yaw| of a scenario (rad): the agent frame is turned by the multiple of 90°
/// nearest the UAV's yaw (so that per-axis limits and axis-aligned boxes carry over from the
/// world exactly), and the start yaw is the UAV's relative to it, within ±45°.
pub const MAX_START_YAW_RAD: f64 = std::f64::consts::FRAC_PI_4;

/// One planning query, in the agent frame (UAV at the origin, yaw within ±45°:
/// [`MAX_START_YAW_RAD`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub start: InitialState,
    pub goal: Vector3<f64>,
    /// Every obstacle of the scene (at least one). Metrics, the expert, the collision guide
    /// and the safe QP act on all of them (the planners through the broad phase,
    /// [`Scenario::local`], which leaves out only obstacles the plan cannot reach); the
    /// students observe [`Scenario::observed_obstacle`].
    pub obstacles: Vec<Obstacle>,
    pub limits: Limits,
}

/// The window over which the observed-obstacle rule looks: twice the time a straight flight
/// to the goal takes at the velocity limit (≈ the expert's t_f), within these bounds (s).
pub const OBSERVED_WINDOW_BOUNDS_S: [f64; 2] = [1.0, OBSTACLE_PATH_HORIZON_S];
/// Sampling period of the observed-obstacle rule (s).
pub const OBSERVED_RULE_PERIOD_S: f64 = 0.05;

/// Distance from `point` to the segment from `a` to `b` (m).
pub fn distance_to_segment(point: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let length_sq = ab.norm_squared();
    let s = if length_sq > 0.0 {
        ((point - a).dot(&ab) / length_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (point - (a + ab * s)).norm()
}

impl Scenario {
    /// A scenario with a single obstacle.
    pub fn single(
        start: InitialState,
        goal: Vector3<f64>,
        obstacle: Obstacle,
        limits: Limits,
    ) -> Self {
        Self {
            start,
            goal,
            obstacles: vec![obstacle],
            limits,
        }
    }

    /// The time window `[0, T]` of the observed-obstacle rule: `T = 2 |g − p0| / v_max`,
    /// clamped to [`OBSERVED_WINDOW_BOUNDS_S`].
    pub fn observed_window_s(&self) -> f64 {
        let distance = (self.goal - self.start.position).norm();
        let t = 2.0 * distance / self.limits.velocity;
        if t.is_finite() {
            t.clamp(OBSERVED_WINDOW_BOUNDS_S[0], OBSERVED_WINDOW_BOUNDS_S[1])
        } else {
            OBSERVED_WINDOW_BOUNDS_S[1]
        }
    }

    /// Index of the obstacle the students observe: the one whose predicted centre comes
    /// closest to the straight start–goal segment over [`Scenario::observed_window_s`]
    /// (sampled every [`OBSERVED_RULE_PERIOD_S`]); the lowest index wins a tie.
    pub fn observed_obstacle_index(&self) -> usize {
        if self.obstacles.len() < 2 {
            return 0;
        }
        let window = self.observed_window_s();
        let steps = (window / OBSERVED_RULE_PERIOD_S).ceil().max(1.0) as usize;
        let closest = |o: &Obstacle| {
            (0..=steps)
                .map(|k| {
                    let t = window * k as f64 / steps as f64;
                    distance_to_segment(&o.center_at(t), &self.start.position, &self.goal)
                })
                .fold(f64::INFINITY, f64::min)
        };
        // The broad phase: the centre stays in its path's control-point box, so that box's
        // distance to the segment's box bounds the rule's distance from below; an obstacle
        // whose bound is already beyond the best cannot win (`d < best` is strict).
        let segment = reach::Aabb::of_points([&self.start.position, &self.goal]);
        let mut best = (0, f64::INFINITY);
        for (i, o) in self.obstacles.iter().enumerate() {
            let path = reach::Aabb::of_points(o.path.control_points());
            let lower_bound_m = path.distance_m(&segment);
            // rounding of both distances scales with the coordinates involved
            let scale_m = [path.lo, path.hi, segment.lo, segment.hi]
                .iter()
                .map(|v| v.amax())
                .fold(1.0, f64::max);
            if lower_bound_m > best.1 + 1e-12 * (scale_m + best.1) {
                continue;
            }
            let d = closest(o);
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// The obstacle the students observe (see [`Scenario::observed_obstacle_index`]).
    pub fn observed_obstacle(&self) -> &Obstacle {
        &self.obstacles[self
            .observed_obstacle_index()
            .min(self.obstacles.len().saturating_sub(1))]
    }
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
    /// Writing a file failed (the message names it).
    #[error(transparent)]
    File(#[from] cgd_io::IoError),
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
        if self.start.position.norm() > 1e-9 {
            return Err(invalid(
                "start.position",
                "the scenario must be in the agent frame: start position [0, 0, 0]".into(),
            ));
        }
        if self.start.yaw.abs() > MAX_START_YAW_RAD + 1e-9 {
            return Err(invalid(
                "start.yaw",
                format!(
                    "the scenario must be in the agent frame: start yaw within ±45° ({MAX_START_YAW_RAD} rad), got {}",
                    self.start.yaw
                ),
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
        if self.obstacles.is_empty() {
            return Err(invalid(
                "obstacles",
                "the list is empty: give at least one obstacle".into(),
            ));
        }
        let name = |i: usize| {
            if self.obstacles.len() == 1 {
                "obstacle".to_string()
            } else {
                format!("obstacles[{i}]")
            }
        };
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            if !finite3(&obstacle.inflated_size) {
                return Err(invalid(
                    &format!("{}.inflated_size", name(i)),
                    format!("non-finite value {:?}", obstacle.inflated_size.as_slice()),
                ));
            }
            if obstacle.inflated_size.iter().any(|&s| s <= 0.0) {
                return Err(invalid(
                    &format!("{}.inflated_size", name(i)),
                    "every side must be positive".into(),
                ));
            }
            if obstacle.path.control_points().iter().any(|p| !finite3(p)) {
                return Err(invalid(
                    &format!("{}.path.control_points", name(i)),
                    "non-finite value".into(),
                ));
            }
            if let Some(field) = obstacle.growth.invalid_field() {
                return Err(invalid(
                    &format!("{}.growth.{field}", name(i)),
                    "every coefficient must be finite and non-negative".into(),
                ));
            }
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
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            if obstacle.contains(&self.start.position, 0.0) {
                return Err(invalid(
                    "start.position",
                    format!(
                        "the start lies inside the inflated box of {} at t = 0 s",
                        name(i)
                    ),
                ));
            }
            // the goal rule looks at the box as planned (its growth is what the plan must
            // keep clear of on the way, not where a goal may be)
            let known = Obstacle::new(obstacle.inflated_size, obstacle.path.clone());
            if known.contains(&self.goal, 0.0)
                || known.contains(&self.goal, OBSTACLE_PATH_HORIZON_S)
            {
                return Err(invalid(
                    "goal",
                    format!("the goal lies inside the inflated box of {}", name(i)),
                ));
            }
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

    fn three_obstacles() -> Scenario {
        let size = Vector3::repeat(1.0);
        Scenario {
            start: InitialState::at_rest(),
            goal: Vector3::new(4.0, 0.0, 0.0),
            obstacles: vec![
                Obstacle::fixed(Vector3::new(2.0, 2.5, 0.0), size),
                Obstacle::fixed(Vector3::new(2.0, -0.8, 0.0), size),
                Obstacle::fixed(Vector3::new(1.0, 1.5, 1.0), size),
            ],
            limits: Limits::TRAINING,
        }
    }

    #[test]
    fn observed_obstacle_is_the_one_closest_to_the_segment() {
        let mut s = three_obstacles();
        assert_eq!(s.observed_obstacle_index(), 1);
        // the distance is to the segment, not the line: 1 m beyond the goal is still the
        // closest (obstacle 2 is 1.80 m away), 2 m beyond it is not
        s.obstacles[1] = Obstacle::fixed(Vector3::new(5.0, 0.0, 0.0), Vector3::repeat(1.0));
        assert_eq!(s.observed_obstacle_index(), 1);
        s.obstacles[1] = Obstacle::fixed(Vector3::new(6.0, 0.0, 0.0), Vector3::repeat(1.0));
        assert_eq!(s.observed_obstacle_index(), 2);
        // a moving one that crosses the line inside the window wins; after it, it does not
        let crossing = |t_cross: f64| {
            Obstacle::new(
                Vector3::repeat(1.0),
                crate::distribution::fit_path(move |t| {
                    Vector3::new(2.0, 3.0 - 3.0 * t / t_cross, 0.0)
                })
                .unwrap(),
            )
        };
        s.obstacles[0] = crossing(1.5);
        assert!(s.observed_window_s() > 1.5);
        assert_eq!(s.observed_obstacle_index(), 0);
        s.obstacles[0] = crossing(9.0);
        assert_eq!(s.observed_obstacle_index(), 2);
        // ties go to the lowest index
        let mut tie = three_obstacles();
        tie.obstacles[2] = tie.obstacles[1].clone();
        assert_eq!(tie.observed_obstacle_index(), 1);
    }

    #[test]
    fn every_obstacle_is_validated_by_name() {
        let mut s = three_obstacles();
        assert!(s.validate("x").is_ok());
        s.obstacles[2].inflated_size.y = 0.0;
        let e = s.validate("x").unwrap_err().to_string();
        assert!(e.contains("obstacles[2].inflated_size"), "{e}");
        let mut s = three_obstacles();
        s.obstacles[1] = Obstacle::fixed(Vector3::new(0.2, 0.0, 0.0), Vector3::repeat(1.0));
        let e = s.validate("x").unwrap_err().to_string();
        assert!(
            e.contains("start.position") && e.contains("obstacles[1]"),
            "{e}"
        );
        let mut s = three_obstacles();
        s.obstacles[0] = Obstacle::fixed(Vector3::new(4.2, 0.0, 0.0), Vector3::repeat(1.0));
        assert!(s.validate("x").unwrap_err().to_string().contains("goal"));
        let mut s = three_obstacles();
        s.obstacles.clear();
        assert!(s
            .validate("x")
            .unwrap_err()
            .to_string()
            .contains("`obstacles`"));
    }
}
