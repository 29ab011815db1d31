//! The scenario file (docs/formats.md#scenario): JSON with stable field names, read strictly (unknown or missing
//! fields, wrong path shapes and invalid values are refused with the file and the field) and
//! written atomically.

// `!(x >= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::path::Path;

use cgd_trajectory::{clamped_uniform_knots, BSpline, InitialState, Limits};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::{
    Growth, Obstacle, Scenario, ScenarioError, OBSTACLE_PATH_CONTROL_POINTS, OBSTACLE_PATH_DEGREE,
    OBSTACLE_PATH_HORIZON_S,
};

/// Nearest a file's goal may be to the start (m).
pub const MIN_GOAL_DISTANCE_M: f64 = 0.01;
/// Farthest a file's goal may be from the start (m).
pub const MAX_GOAL_DISTANCE_M: f64 = 1000.0;
/// Largest obstacle side or path coordinate a file may give (m).
pub const MAX_COORDINATE_M: f64 = 10_000.0;
/// Largest limits a file may give (m/s, m/s², m/s³, rad/s).
pub const MAX_LIMITS: Limits = Limits {
    velocity: 100.0,
    acceleration: 1000.0,
    jerk: 100_000.0,
    yaw_rate: 100.0,
};

/// A B-spline as written in files: degree, full knot vector and control points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplineJson<P> {
    pub degree: usize,
    pub knots: Vec<f64>,
    pub control_points: Vec<P>,
}

impl SplineJson<[f64; 3]> {
    pub fn from_spline(spline: &BSpline<3>) -> Self {
        Self {
            degree: spline.degree(),
            knots: spline.knots(),
            control_points: spline
                .control_points()
                .iter()
                .map(|p| [p.x, p.y, p.z])
                .collect(),
        }
    }
}

impl SplineJson<f64> {
    pub fn from_spline(spline: &BSpline<1>) -> Self {
        Self {
            degree: spline.degree(),
            knots: spline.knots(),
            control_points: spline.control_points().iter().map(|p| p[0]).collect(),
        }
    }
}

/// Checks that `knots` is the clamped uniform knot vector of a spline of `degree` with
/// `n_control` points over `[0, t_final_s]`.
pub fn check_knots(
    knots: &[f64],
    degree: usize,
    n_control: usize,
    t_final_s: f64,
) -> Result<(), String> {
    let expected = clamped_uniform_knots(degree, n_control, t_final_s);
    if knots.len() != expected.len() {
        return Err(format!(
            "expected {} knots (clamped uniform, degree {degree}, {n_control} control points), got {}",
            expected.len(),
            knots.len()
        ));
    }
    if let Some((i, (k, e))) = knots
        .iter()
        .zip(&expected)
        .enumerate()
        .find(|(_, (k, e))| !((*k - *e).abs() <= 1e-6 * (1.0 + e.abs())))
    {
        return Err(format!(
            "knot {i} is {k}, a clamped uniform vector over [0, {t_final_s}] has {e}"
        ));
    }
    Ok(())
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartJson {
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub acceleration: [f64; 3],
    pub yaw: f64,
    pub yaw_rate: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleJson {
    pub inflated_size: [f64; 3],
    pub path: SplineJson<[f64; 3]>,
    /// How the box grows with the prediction's age (docs/formats.md#growth); absent: it does
    /// not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub growth: Option<GrowthJson>,
}

/// An obstacle's [`Growth`] as written in files: per-axis coefficients of the half sides.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrowthJson {
    /// m/s per axis.
    pub speed_m_s: [f64; 3],
    /// m/s² per axis.
    pub acceleration_m_s2: [f64; 3],
}

impl GrowthJson {
    pub fn from_growth(g: &Growth) -> Self {
        let v = |v: &Vector3<f64>| [v.x, v.y, v.z];
        Self {
            speed_m_s: v(&g.speed_m_s),
            acceleration_m_s2: v(&g.acceleration_m_s2),
        }
    }

    pub fn to_growth(&self) -> Growth {
        let v = |a: &[f64; 3]| Vector3::new(a[0], a[1], a[2]);
        Growth {
            speed_m_s: v(&self.speed_m_s),
            acceleration_m_s2: v(&self.acceleration_m_s2),
        }
    }
}

/// The scenario object as it appears in a file (docs/formats.md#scenario). A scene with one obstacle writes
/// `obstacle`; a scene with several writes every one in `obstacles` and, for readers that know
/// only `obstacle`, the observed one there too. Reading accepts either or both (then
/// `obstacle` must be one of `obstacles`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioJson {
    pub start: StartJson,
    pub goal: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<ObstacleJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacles: Option<Vec<ObstacleJson>>,
    pub limits: Limits,
}

impl ObstacleJson {
    pub fn from_obstacle(o: &Obstacle) -> Self {
        let v = |v: &Vector3<f64>| [v.x, v.y, v.z];
        Self {
            inflated_size: v(&o.inflated_size),
            path: SplineJson::<[f64; 3]>::from_spline(&o.path),
            growth: (!o.growth.is_none()).then(|| GrowthJson::from_growth(&o.growth)),
        }
    }

    /// Converts with shape checks; `field` (`obstacle` or `obstacles[i]`) prefixes the field.
    pub fn to_obstacle(&self, source: &str, field: &str) -> Result<Obstacle, ScenarioError> {
        let invalid = |sub: &str, reason: String| ScenarioError::Invalid {
            path: source.to_string(),
            field: format!("{field}.{sub}"),
            reason,
        };
        let path = &self.path;
        if path.degree != OBSTACLE_PATH_DEGREE {
            return Err(invalid(
                "path.degree",
                format!("must be {OBSTACLE_PATH_DEGREE}, got {}", path.degree),
            ));
        }
        if path.control_points.len() != OBSTACLE_PATH_CONTROL_POINTS {
            return Err(invalid(
                "path.control_points",
                format!(
                    "must hold {OBSTACLE_PATH_CONTROL_POINTS} points, got {}",
                    path.control_points.len()
                ),
            ));
        }
        check_knots(
            &path.knots,
            OBSTACLE_PATH_DEGREE,
            OBSTACLE_PATH_CONTROL_POINTS,
            OBSTACLE_PATH_HORIZON_S,
        )
        .map_err(|reason| invalid("path.knots", reason))?;
        let v = |a: &[f64; 3]| Vector3::new(a[0], a[1], a[2]);
        let spline = BSpline::new(
            OBSTACLE_PATH_DEGREE,
            OBSTACLE_PATH_HORIZON_S,
            path.control_points.iter().map(v).collect(),
        )
        .map_err(|e| invalid("path", e.to_string()))?;
        Ok(Obstacle::new(v(&self.inflated_size), spline)
            .with_growth(self.growth.map_or(Growth::NONE, |g| g.to_growth())))
    }
}

impl ScenarioJson {
    pub fn from_scenario(s: &Scenario) -> Self {
        let v = |v: &Vector3<f64>| [v.x, v.y, v.z];
        Self {
            start: StartJson {
                position: v(&s.start.position),
                velocity: v(&s.start.velocity),
                acceleration: v(&s.start.acceleration),
                yaw: s.start.yaw,
                yaw_rate: s.start.yaw_rate,
            },
            goal: v(&s.goal),
            obstacle: Some(ObstacleJson::from_obstacle(s.observed_obstacle())),
            obstacles: (s.obstacles.len() > 1).then(|| {
                s.obstacles
                    .iter()
                    .map(ObstacleJson::from_obstacle)
                    .collect()
            }),
            limits: s.limits,
        }
    }

    /// Converts and validates; `source` names the file in errors.
    pub fn to_scenario(&self, source: &str) -> Result<Scenario, ScenarioError> {
        let invalid = |field: &str, reason: String| ScenarioError::Invalid {
            path: source.to_string(),
            field: field.to_string(),
            reason,
        };
        let obstacles = match (&self.obstacle, &self.obstacles) {
            (None, None) => {
                return Err(invalid(
                    "obstacles",
                    "missing: give `obstacle` or a non-empty `obstacles` list".into(),
                ))
            }
            (Some(single), None) => vec![single.to_obstacle(source, "obstacle")?],
            (single, Some(list)) => {
                if list.is_empty() {
                    return Err(invalid(
                        "obstacles",
                        "the list is empty: give at least one obstacle".into(),
                    ));
                }
                let obstacles = list
                    .iter()
                    .enumerate()
                    .map(|(i, o)| o.to_obstacle(source, &format!("obstacles[{i}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                if let Some(single) = single {
                    if !list.contains(single) {
                        return Err(invalid(
                            "obstacle",
                            "given beside `obstacles`, it must be one of them".into(),
                        ));
                    }
                }
                obstacles
            }
        };
        let v = |a: &[f64; 3]| Vector3::new(a[0], a[1], a[2]);
        let scenario = Scenario {
            start: InitialState {
                position: v(&self.start.position),
                velocity: v(&self.start.velocity),
                acceleration: v(&self.start.acceleration),
                yaw: self.start.yaw,
                yaw_rate: self.start.yaw_rate,
            },
            goal: v(&self.goal),
            obstacles,
            limits: self.limits,
        };
        scenario.validate(source)?;
        check_file_bounds(&scenario, source)?;
        Ok(scenario)
    }
}

/// Valid ranges of a scenario read from a file, beyond [`Scenario::validate`]'s: a goal at
/// least [`MIN_GOAL_DISTANCE_M`] from the start (else there is nothing to plan) and at most
/// [`MAX_GOAL_DISTANCE_M`]; obstacle sizes and path points within [`MAX_COORDINATE_M`]; each
/// limit at most its entry of [`MAX_LIMITS`]. Values such as 1e308 are refused here, by
/// name, instead of failing later with a misleading message.
fn check_file_bounds(scenario: &Scenario, source: &str) -> Result<(), ScenarioError> {
    let invalid = |field: String, reason: String| ScenarioError::Invalid {
        path: source.to_string(),
        field,
        reason,
    };
    let goal = scenario.goal.norm();
    if goal < MIN_GOAL_DISTANCE_M {
        return Err(invalid(
            "goal".into(),
            format!(
                "{goal:.3e} m from the start: must be at least {MIN_GOAL_DISTANCE_M} m away (nothing to plan)"
            ),
        ));
    }
    if goal > MAX_GOAL_DISTANCE_M {
        return Err(invalid(
            "goal".into(),
            format!("{goal:.3e} m from the start: must be at most {MAX_GOAL_DISTANCE_M} m"),
        ));
    }
    let l = &scenario.limits;
    for (field, v, max) in [
        ("limits.velocity", l.velocity, MAX_LIMITS.velocity),
        (
            "limits.acceleration",
            l.acceleration,
            MAX_LIMITS.acceleration,
        ),
        ("limits.jerk", l.jerk, MAX_LIMITS.jerk),
        ("limits.yaw_rate", l.yaw_rate, MAX_LIMITS.yaw_rate),
    ] {
        if v > max {
            return Err(invalid(
                field.into(),
                format!("{v:.3e}: must be at most {max}"),
            ));
        }
    }
    let several = scenario.obstacles.len() > 1;
    for (i, o) in scenario.obstacles.iter().enumerate() {
        let name = if several {
            format!("obstacles[{i}]")
        } else {
            "obstacle".to_string()
        };
        if o.inflated_size.iter().any(|s| s.abs() > MAX_COORDINATE_M) {
            return Err(invalid(
                format!("{name}.inflated_size"),
                format!("every side must be at most {MAX_COORDINATE_M} m"),
            ));
        }
        if o.path
            .control_points()
            .iter()
            .any(|p| p.iter().any(|x| x.abs() > MAX_COORDINATE_M))
        {
            return Err(invalid(
                format!("{name}.path.control_points"),
                format!("every coordinate must be within ±{MAX_COORDINATE_M} m"),
            ));
        }
        let growth = [o.growth.speed_m_s, o.growth.acceleration_m_s2];
        if growth
            .iter()
            .flat_map(|v| v.iter())
            .any(|c| c.abs() > MAX_COORDINATE_M)
        {
            return Err(invalid(
                format!("{name}.growth"),
                format!("every coefficient must be at most {MAX_COORDINATE_M}"),
            ));
        }
    }
    Ok(())
}

/// Deserialises JSON text holding exactly one value (a plan, a scenario, one line of a JSON
/// lines file): anything but white space after it is refused, so a second value is never
/// silently ignored. An error names the field where it happened (`obstacles[2].path`) as
/// well as the line and column.
pub fn parse_json<T: serde::de::DeserializeOwned>(
    text: &str,
    source: &str,
) -> Result<T, ScenarioError> {
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut deserializer).map_err(|e| {
        let field = e.path().to_string();
        let message = if field.is_empty() || field == "." {
            e.inner().to_string()
        } else {
            format!("field `{field}`: {}", e.inner())
        };
        ScenarioError::Parse {
            path: source.to_string(),
            message,
        }
    })?;
    deserializer.end().map_err(|e| ScenarioError::Parse {
        path: source.to_string(),
        message: cgd_io::one_value_only(&e),
    })?;
    Ok(value)
}

/// Parses and validates a scenario from JSON text; `source` names it in errors.
pub fn parse_scenario(text: &str, source: &str) -> Result<Scenario, ScenarioError> {
    let json: ScenarioJson = parse_json(text, source)?;
    json.to_scenario(source)
}

/// Reads and validates a scenario file.
pub fn load_scenario(path: &Path) -> Result<Scenario, ScenarioError> {
    let source = path.display().to_string();
    let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES).map_err(|e| {
        ScenarioError::Io {
            path: source.clone(),
            source: e,
        }
    })?;
    parse_scenario(&text, &source)
}

/// The workspace's one atomic writer (a temporary beside the target, synced, then renamed),
/// re-exported here for the crates that already call it through this module.
pub use cgd_io::write_atomically;

/// Writes a scenario file (pretty JSON) atomically.
pub fn save_scenario(path: &Path, scenario: &Scenario) -> Result<(), ScenarioError> {
    let json = ScenarioJson::from_scenario(scenario);
    Ok(cgd_io::write_json_atomically(
        path,
        &json,
        cgd_io::JsonLayout::Pretty,
    )?)
}

#[cfg(test)]
mod tests;
