//! The plan file (docs/formats.md#plan): the scenario, the chosen trajectory as B-splines with their knots,
//! and its metrics. Reading is strict on the scenario and trajectory (they are what `cgd check`
//! recomputes from); the metrics a file claims are kept but never trusted, and a certificate
//! it carries is verified, never believed.

use std::path::Path;

use cgd_scenario::file::{check_knots, SplineJson};
use cgd_scenario::{Scenario, ScenarioError, ScenarioJson};
use cgd_trajectory::{
    BSpline, Trajectory, POSITION_CONTROL_POINTS, POSITION_DEGREE, YAW_CONTROL_POINTS, YAW_DEGREE,
};
use nalgebra::{Vector1, Vector3};
use serde::{Deserialize, Serialize};

use crate::Evaluation;

/// The longest plan a file may hold (s): a planning query's trajectory lasts seconds, and the
/// metrics' dense pass (10 ms samples) stays bounded.
pub const MAX_T_FINAL_S: f64 = 600.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryJson {
    pub t_final: f64,
    pub position: SplineJson<[f64; 3]>,
    pub yaw: SplineJson<f64>,
}

impl TrajectoryJson {
    pub fn from_trajectory(t: &Trajectory) -> Self {
        Self {
            t_final: t.t_final_s(),
            position: SplineJson::<[f64; 3]>::from_spline(&t.position),
            yaw: SplineJson::<f64>::from_spline(&t.yaw),
        }
    }

    /// Converts with validation; `source` names the file in errors.
    pub fn to_trajectory(&self, source: &str) -> Result<Trajectory, ScenarioError> {
        let invalid = |field: &str, reason: String| ScenarioError::Invalid {
            path: source.to_string(),
            field: field.to_string(),
            reason,
        };
        let t = self.t_final;
        if !(t.is_finite() && t > 0.0 && t <= MAX_T_FINAL_S) {
            return Err(invalid(
                "trajectory.t_final",
                format!("must be in (0, {MAX_T_FINAL_S}] s, got {t}"),
            ));
        }
        let check = |field: &str,
                     degree: usize,
                     expected_degree: usize,
                     n: usize,
                     expected_n: usize,
                     knots: &[f64]| {
            if degree != expected_degree {
                return Err(invalid(
                    &format!("{field}.degree"),
                    format!("must be {expected_degree}, got {degree}"),
                ));
            }
            if n != expected_n {
                return Err(invalid(
                    &format!("{field}.control_points"),
                    format!("must hold {expected_n} points, got {n}"),
                ));
            }
            check_knots(knots, degree, n, t).map_err(|r| invalid(&format!("{field}.knots"), r))
        };
        check(
            "trajectory.position",
            self.position.degree,
            POSITION_DEGREE,
            self.position.control_points.len(),
            POSITION_CONTROL_POINTS,
            &self.position.knots,
        )?;
        check(
            "trajectory.yaw",
            self.yaw.degree,
            YAW_DEGREE,
            self.yaw.control_points.len(),
            YAW_CONTROL_POINTS,
            &self.yaw.knots,
        )?;
        if self
            .position
            .control_points
            .iter()
            .flatten()
            .chain(self.yaw.control_points.iter())
            .any(|v| !v.is_finite())
        {
            return Err(invalid("trajectory", "non-finite control point".into()));
        }
        let position = BSpline::new(
            POSITION_DEGREE,
            t,
            self.position
                .control_points
                .iter()
                .map(|p| Vector3::new(p[0], p[1], p[2]))
                .collect(),
        )
        .map_err(|e| invalid("trajectory.position", e.to_string()))?;
        let yaw = BSpline::new(
            YAW_DEGREE,
            t,
            self.yaw
                .control_points
                .iter()
                .map(|&y| Vector1::new(y))
                .collect(),
        )
        .map_err(|e| invalid("trajectory.yaw", e.to_string()))?;
        Ok(Trajectory { position, yaw })
    }
}

/// The plan file's metric names (docs/formats.md#plan) plus the cost's terms and the limit usage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsJson {
    pub cost: f64,
    pub collision: bool,
    pub dynamic_violation: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub computation_ms: Option<f64>,
    #[serde(default)]
    pub cost_terms: Option<crate::CostTerms>,
    #[serde(default)]
    pub control_point_usage: Option<crate::LimitUsage>,
    #[serde(default)]
    pub dense_usage: Option<crate::LimitUsage>,
    /// The exact collision test's findings over every obstacle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<crate::CollisionReport>,
    /// Distance from the plan's end point to its goal (m); more than
    /// `verdict::GOAL_TOLERANCE_M` makes the plan infeasible.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_miss_m: Option<f64>,
}

impl MetricsJson {
    pub fn from_evaluation(e: &Evaluation, computation_ms: Option<f64>) -> Self {
        Self {
            cost: e.cost.total,
            collision: e.collision,
            dynamic_violation: e.dynamic_violation,
            computation_ms,
            cost_terms: Some(e.cost),
            control_point_usage: Some(e.control_point_usage),
            dense_usage: Some(e.dense_usage),
            safety: Some(e.safety),
            goal_miss_m: Some(e.goal_miss_m),
        }
    }
}

/// A plan file. `extra` keeps any further fields a producer adds (per-module timing, all
/// rollouts, warnings): a plan keeps them (docs/formats.md#plan).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanJson {
    pub scenario: ScenarioJson,
    pub trajectory: TrajectoryJson,
    /// What the producer measured; optional on reading (a plan from another tool has none):
    /// `cgd check` recomputes the metrics and compares them when present.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<MetricsJson>,
    /// Separating planes proving the trajectory clear of every obstacle of the scenario
    /// (`cgd check` verifies them); absent when the plan was not certified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<cgd_safety::Certificate>,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl PlanJson {
    /// The plan object of a chosen trajectory (its metrics from `evaluation`), with a
    /// producer's extra fields.
    pub fn new(
        scenario: &Scenario,
        trajectory: &Trajectory,
        evaluation: &Evaluation,
        computation_ms: Option<f64>,
        certificate: Option<cgd_safety::Certificate>,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Self {
        Self {
            scenario: ScenarioJson::from_scenario(scenario),
            trajectory: TrajectoryJson::from_trajectory(trajectory),
            metrics: Some(MetricsJson::from_evaluation(evaluation, computation_ms)),
            certificate,
            extra,
        }
    }
}

/// Parses a plan, validating its scenario and trajectory; `source` names the file.
pub fn parse_plan(
    text: &str,
    source: &str,
) -> Result<(PlanJson, Scenario, Trajectory), ScenarioError> {
    let plan: PlanJson = cgd_scenario::file::parse_json(text, source)?;
    let scenario = plan.scenario.to_scenario(source).map_err(|e| match e {
        ScenarioError::Invalid {
            path,
            field,
            reason,
        } => ScenarioError::Invalid {
            path,
            field: format!("scenario.{field}"),
            reason,
        },
        other => other,
    })?;
    let trajectory = plan.trajectory.to_trajectory(source)?;
    Ok((plan, scenario, trajectory))
}

pub fn load_plan(path: &Path) -> Result<(PlanJson, Scenario, Trajectory), ScenarioError> {
    let source = path.display().to_string();
    let text = cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES).map_err(|e| {
        ScenarioError::Io {
            path: source.clone(),
            source: e,
        }
    })?;
    parse_plan(&text, &source)
}

/// Writes a plan file (pretty JSON) atomically.
pub fn save_plan(path: &Path, plan: &PlanJson) -> Result<(), ScenarioError> {
    Ok(cgd_io::write_json_atomically(
        path,
        plan,
        cgd_io::JsonLayout::Pretty,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{evaluate, CostConfig};
    use cgd_scenario::{Distribution, DistributionConfig};
    use cgd_trajectory::{Action, Trajectory};

    fn plan() -> PlanJson {
        let s = DistributionConfig::default()
            .sample(Distribution::Id, 5)
            .unwrap();
        let g = s.goal;
        let action = Action {
            free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| g * f),
            free_yaw: [0.0; 6],
            t_final_s: 2.0,
        };
        let t = Trajectory::from_action(&s.start, &action).unwrap();
        let e = evaluate(&t, &s, &CostConfig::default());
        PlanJson {
            scenario: ScenarioJson::from_scenario(&s),
            trajectory: TrajectoryJson::from_trajectory(&t),
            metrics: Some(MetricsJson::from_evaluation(&e, Some(1.0))),
            certificate: None,
            extra: Default::default(),
        }
    }

    #[test]
    fn plan_round_trip() {
        let p = plan();
        let text = serde_json::to_string(&p).unwrap();
        let (back, _, traj) = parse_plan(&text, "p.json").unwrap();
        assert_eq!(back, p);
        assert_eq!(TrajectoryJson::from_trajectory(&traj), p.trajectory);
    }

    /// A change to a plan file's JSON, and the field its refusal must name.
    type Corruption = (Box<dyn Fn(&mut serde_json::Value)>, &'static str);

    #[test]
    fn bad_trajectories_name_the_field() {
        let cases: Vec<Corruption> = vec![
            (
                Box::new(|v| v["trajectory"]["t_final"] = serde_json::json!(-1.0)),
                "trajectory.t_final",
            ),
            (
                Box::new(|v| v["trajectory"]["t_final"] = serde_json::json!(1e308)),
                "trajectory.t_final",
            ),
            (
                Box::new(|v| {
                    v["trajectory"]["position"]["control_points"]
                        .as_array_mut()
                        .unwrap()
                        .pop();
                }),
                "trajectory.position.control_points",
            ),
            (
                Box::new(|v| v["trajectory"]["yaw"]["knots"][4] = serde_json::json!(0.5)),
                "trajectory.yaw.knots",
            ),
            (
                Box::new(|v| v["trajectory"]["yaw"]["degree"] = serde_json::json!(3)),
                "trajectory.yaw.degree",
            ),
            (
                Box::new(|v| v["scenario"]["limits"]["acceleration"] = serde_json::json!(0.0)),
                "scenario.limits.acceleration",
            ),
        ];
        for (mutate, field) in cases {
            let mut v = serde_json::to_value(plan()).unwrap();
            mutate(&mut v);
            match parse_plan(&v.to_string(), "p.json") {
                Err(ScenarioError::Invalid { field: f, path, .. }) => {
                    assert_eq!(f, field);
                    assert_eq!(path, "p.json");
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        let mut v = serde_json::to_value(plan()).unwrap();
        v["trajectory"]["extra"] = serde_json::json!(1);
        assert!(matches!(
            parse_plan(&v.to_string(), "p.json"),
            Err(ScenarioError::Parse { .. })
        ));
        let text = serde_json::to_string(&plan()).unwrap();
        assert!(matches!(
            parse_plan(&text[..100], "p.json"),
            Err(ScenarioError::Parse { .. })
        ));
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(64))]
        /// A plan or scenario followed by white space is read; followed by a second value
        /// (another plan, a colliding one, any JSON, or stray text) after any white space it is
        /// refused naming the file, never read as its first value alone.
        #[test]
        fn concatenated_values_are_refused(
            gap in "[ \t\r\n]{0,4}",
            second in proptest::prop_oneof![
                proptest::strategy::Just(0usize),
                proptest::strategy::Just(1),
                proptest::strategy::Just(2),
                proptest::strategy::Just(3),
            ],
            pretty in proptest::prelude::any::<bool>(),
        ) {
            let p = plan();
            let text = if pretty { serde_json::to_string_pretty(&p) } else { serde_json::to_string(&p) }.unwrap();
            let spaced = format!("{}{}", text, gap);
            proptest::prop_assert!(parse_plan(&spaced, "c.json").is_ok());
            let mut colliding = serde_json::to_value(&p).unwrap();
            colliding["scenario"]["obstacle"]["path"]["control_points"][0] = serde_json::json!([1.0, 0.0, 0.0]);
            let tail = match second {
                0 => text.clone(),
                1 => colliding.to_string(),
                2 => "{}".to_string(),
                _ => "x".to_string(),
            };
            match parse_plan(&format!("{}{}{}", text, gap, tail), "c.json") {
                Err(ScenarioError::Parse { path, message }) => {
                    proptest::prop_assert_eq!(path, "c.json");
                    proptest::prop_assert!(message.contains("trailing characters"), "{}", message);
                }
                other => proptest::prop_assert!(false, "{:?}", other.map(|_| ())),
            }
            let scenario = serde_json::to_string(&p.scenario).unwrap();
            let spaced = format!("{}{}", scenario, gap);
            proptest::prop_assert!(cgd_scenario::parse_scenario(&spaced, "s.json").is_ok());
            let twice = format!("{}{}{}", scenario, gap, scenario);
            proptest::prop_assert!(cgd_scenario::parse_scenario(&twice, "s.json").is_err());
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(128))]
        /// Random mutations of a valid plan file never panic, and what `check` would then run
        /// on an accepted one (the exact evaluation) finishes within a second.
        #[test]
        fn mutated_plan_files_are_accepted_or_refused_quickly(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            let text = serde_json::to_string_pretty(&plan()).unwrap();
            let mutated = cgd_io::mutate(&text, &operations);
            match parse_plan(&mutated, "m.json") {
                Ok((_, scenario, trajectory)) => {
                    let started = std::time::Instant::now();
                    let _ = evaluate(&trajectory, &scenario, &CostConfig::default());
                    proptest::prop_assert!(started.elapsed().as_secs_f64() < 1.0);
                }
                Err(e) => proptest::prop_assert!(e.to_string().starts_with("m.json"), "{}", e),
            }
        }
    }
}
