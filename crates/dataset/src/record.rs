//! One scenario's message on `/demonstrations` (JSON, described by a JSON schema named
//! [`SCHEMA_NAME`]): what is written, its schema, and the typed record the reader returns.

use cgd_expert::{ExpertOutcome, SolveStats};
use cgd_metrics::{CostTerms, TrajectoryJson};
use cgd_scenario::{Distribution, Scenario, ScenarioJson, OBSERVATION_DIM};
use cgd_trajectory::{Trajectory, ACTION_DIM};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::DatasetError;

/// Channel-metadata key holding the generating config's identity (see
/// [`crate::DatasetConfig::identity_toml`]); a partial file is resumed only when it matches.
pub const CONFIG_KEY: &str = "config_toml";

/// Name of the `/demonstrations` schema.
pub const SCHEMA_NAME: &str = "cgd.ScenarioDemonstrations";
/// Version of the message layout; readers refuse newer versions.
pub const SCHEMA_VERSION: u32 = 1;
/// Topic of the scenario messages.
pub const DEMONSTRATIONS_TOPIC: &str = "/demonstrations";
/// Topic of the Foxglove scenes (one per scenario).
pub const SCENE_TOPIC: &str = "/scene";

/// Whether the expert found at least one demonstration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    Solved,
    Infeasible,
}

/// The expert's counters for one scenario. Its wall times are not stored, so that a data set is
/// byte-for-byte the same for a seed (the run's total expert time is in the generation
/// summary).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SolverStatsRecord {
    pub qp_solves: usize,
    pub solver_failures: usize,
    pub infeasible_qps: usize,
    pub rejected_candidates: usize,
    /// Interior-point iterations summed over every QP solve.
    #[serde(default)]
    pub qp_iterations: usize,
}

impl From<&SolveStats> for SolverStatsRecord {
    fn from(s: &SolveStats) -> Self {
        Self {
            qp_solves: s.qp_solves,
            solver_failures: s.solver_failures,
            infeasible_qps: s.infeasible_qps,
            rejected_candidates: s.rejected_candidates,
            qp_iterations: s.qp_iterations,
        }
    }
}

/// One demonstration as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemonstrationJson {
    /// The initial guess it came from ("left", "over", …).
    pub mode: String,
    /// The 22-number action (`Action::to_flat`): free position points, free yaw, t_final_s.
    pub action: Vec<f64>,
    pub trajectory: TrajectoryJson,
    /// Total cost J.
    pub cost: f64,
    pub cost_terms: CostTerms,
    pub collision: bool,
    pub dynamic_violation: bool,
}

/// One scenario's message as written on `/demonstrations`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioMessage {
    pub schema_version: u32,
    /// Position of the scenario in the data set (0-based).
    pub index: u64,
    /// Seed given to the scenario sampler.
    pub scenario_seed: u64,
    pub distribution: Distribution,
    /// The 43 observation numbers (docs/problem.md#the-students-interface), before normalisation.
    pub observation: Vec<f64>,
    pub scenario: ScenarioJson,
    pub status: Status,
    /// Why the expert found nothing (when `status` is infeasible).
    pub infeasible_reason: Option<String>,
    pub solver_stats: SolverStatsRecord,
    /// Cheapest first.
    pub demonstrations: Vec<DemonstrationJson>,
}

impl ScenarioMessage {
    /// The message of one scenario from the expert's answer.
    pub fn new(
        index: u64,
        scenario_seed: u64,
        distribution: Distribution,
        scenario: &Scenario,
        outcome: &Result<ExpertOutcome, (String, SolveStats)>,
    ) -> Result<Self, DatasetError> {
        let observation = cgd_scenario::observation(scenario).to_vec();
        let (status, infeasible_reason, solver_stats, demonstrations) = match outcome {
            Ok(outcome) => {
                let mut demonstrations = Vec::with_capacity(outcome.demonstrations.len());
                for demo in &outcome.demonstrations {
                    let action = demo.trajectory.action().map_err(|e| DatasetError::Expert {
                        index,
                        message: format!("demonstration `{}`: {e}", demo.mode),
                    })?;
                    demonstrations.push(DemonstrationJson {
                        mode: demo.mode.clone(),
                        action: action.to_flat().to_vec(),
                        trajectory: TrajectoryJson::from_trajectory(&demo.trajectory),
                        cost: demo.evaluation.cost.total,
                        cost_terms: demo.evaluation.cost,
                        collision: demo.evaluation.collision,
                        dynamic_violation: demo.evaluation.dynamic_violation,
                    });
                }
                if demonstrations.is_empty() {
                    (
                        Status::Infeasible,
                        Some("the expert returned no demonstration".to_string()),
                        SolverStatsRecord::from(&outcome.stats),
                        demonstrations,
                    )
                } else {
                    (
                        Status::Solved,
                        None,
                        SolverStatsRecord::from(&outcome.stats),
                        demonstrations,
                    )
                }
            }
            Err((reason, stats)) => (
                Status::Infeasible,
                Some(reason.clone()),
                SolverStatsRecord::from(stats),
                Vec::new(),
            ),
        };
        Ok(Self {
            schema_version: SCHEMA_VERSION,
            index,
            scenario_seed,
            distribution,
            observation,
            scenario: ScenarioJson::from_scenario(scenario),
            status,
            infeasible_reason,
            solver_stats,
            demonstrations,
        })
    }

    /// Parses one message, refusing newer schema versions; `source` names the file.
    pub fn parse(bytes: &[u8], source: &str) -> Result<Self, DatasetError> {
        let value: Value = serde_json::from_slice(bytes).map_err(|e| DatasetError::Record {
            path: source.to_string(),
            field: "<message>".into(),
            reason: e.to_string(),
        })?;
        let version = value
            .get("schema_version")
            .and_then(Value::as_u64)
            .ok_or_else(|| DatasetError::Record {
                path: source.to_string(),
                field: "schema_version".into(),
                reason: "missing or not an unsigned integer".into(),
            })?;
        if version > SCHEMA_VERSION as u64 {
            return Err(DatasetError::NewerSchema {
                path: source.to_string(),
                found: version,
                supported: SCHEMA_VERSION,
            });
        }
        serde_json::from_value(value).map_err(|e| DatasetError::Record {
            path: source.to_string(),
            field: "<message>".into(),
            reason: e.to_string(),
        })
    }

    /// The typed record, with every spline and the scenario validated; `source` names the file.
    pub fn to_record(&self, source: &str) -> Result<ScenarioRecord, DatasetError> {
        let at = format!("{source} (scenario {})", self.index);
        let bad = |field: &str, reason: String| DatasetError::Record {
            path: at.clone(),
            field: field.to_string(),
            reason,
        };
        if self.observation.len() != OBSERVATION_DIM {
            return Err(bad(
                "observation",
                format!(
                    "expected {OBSERVATION_DIM} numbers, got {}",
                    self.observation.len()
                ),
            ));
        }
        let scenario = self
            .scenario
            .to_scenario(&at)
            .map_err(|e| bad("scenario", e.to_string()))?;
        let mut demonstrations = Vec::with_capacity(self.demonstrations.len());
        for (k, demo) in self.demonstrations.iter().enumerate() {
            if demo.action.len() != ACTION_DIM {
                return Err(bad(
                    &format!("demonstrations[{k}].action"),
                    format!("expected {ACTION_DIM} numbers, got {}", demo.action.len()),
                ));
            }
            let trajectory = demo
                .trajectory
                .to_trajectory(&at)
                .map_err(|e| bad(&format!("demonstrations[{k}].trajectory"), e.to_string()))?;
            demonstrations.push(DemoRecord {
                action: demo.action.clone(),
                trajectory,
                cost: demo.cost,
                cost_terms: demo.cost_terms,
                mode: demo.mode.clone(),
                collision: demo.collision,
                dynamic_violation: demo.dynamic_violation,
            });
        }
        Ok(ScenarioRecord {
            index: self.index,
            seed: self.scenario_seed,
            distribution: self.distribution,
            observation: self.observation.clone(),
            scenario,
            demonstrations,
            infeasible_reason: match self.status {
                Status::Solved => None,
                Status::Infeasible => Some(
                    self.infeasible_reason
                        .clone()
                        .unwrap_or_else(|| "unknown".to_string()),
                ),
            },
            solver_stats: self.solver_stats,
        })
    }
}

/// One demonstration of a scenario, as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoRecord {
    /// The 22-number action (free position points, free yaw, t_final_s).
    pub action: Vec<f64>,
    pub trajectory: Trajectory,
    /// Total cost J.
    pub cost: f64,
    pub cost_terms: CostTerms,
    pub mode: String,
    pub collision: bool,
    pub dynamic_violation: bool,
}

/// One scenario of a data set, as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioRecord {
    pub index: u64,
    /// Seed given to the scenario sampler.
    pub seed: u64,
    pub distribution: Distribution,
    /// The 43 observation numbers (docs/problem.md#the-students-interface), before normalisation.
    pub observation: Vec<f64>,
    pub scenario: Scenario,
    /// Cheapest first; empty when the scenario was infeasible for the expert.
    pub demonstrations: Vec<DemoRecord>,
    /// Set when the expert found no demonstration.
    pub infeasible_reason: Option<String>,
    pub solver_stats: SolverStatsRecord,
}

/// The JSON schema (draft 2020-12) of [`ScenarioMessage`].
pub fn message_schema() -> Value {
    let number = json!({"type": "number"});
    let count = json!({"type": "integer", "minimum": 0});
    let point3 = json!({"type": "array", "items": number, "minItems": 3, "maxItems": 3});
    let spline = |point: &Value| {
        json!({
            "type": "object",
            "properties": {
                "degree": count,
                "knots": {"type": "array", "items": number},
                "control_points": {"type": "array", "items": point}
            },
            "required": ["degree", "knots", "control_points"]
        })
    };
    let trajectory = json!({
        "type": "object",
        "description": "a plan's trajectory (docs/formats.md#plan): t_final (s), cubic position and quadratic yaw splines",
        "properties": {
            "t_final": number,
            "position": spline(&point3),
            "yaw": spline(&number)
        },
        "required": ["t_final", "position", "yaw"]
    });
    let cost_terms = json!({
        "type": "object",
        "properties": {
            "jerk": number, "yaw": number, "time": number, "goal": number, "fov": number,
            "total": number
        }
    });
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "description": "One scenario of a cgd data set and every demonstration the expert found for it",
        "type": "object",
        "properties": {
            "schema_version": {"type": "integer", "const": SCHEMA_VERSION},
            "index": count,
            "scenario_seed": count,
            "distribution": {"type": "string", "enum": ["id", "ood-goal", "ood-tight", "id-multi-3", "id-multi-5", "id-forest", "flight"]},
            "observation": {"type": "array", "items": number,
                            "minItems": OBSERVATION_DIM, "maxItems": OBSERVATION_DIM,
                            "description": "v0 (3), a0 (3), yaw_dot0 (1), goal (3), obstacle path control points (30), inflated box size (3); SI units, not normalised"},
            "scenario": {"type": "object", "description": "a scenario object (docs/formats.md#scenario)"},
            "status": {"type": "string", "enum": ["solved", "infeasible"]},
            "infeasible_reason": {"type": ["string", "null"]},
            "solver_stats": {
                "type": "object",
                "properties": {
                    "qp_solves": count, "solver_failures": count, "infeasible_qps": count,
                    "rejected_candidates": count, "qp_iterations": count
                }
            },
            "demonstrations": {
                "type": "array",
                "description": "cheapest first",
                "items": {
                    "type": "object",
                    "properties": {
                        "mode": {"type": "string"},
                        "action": {"type": "array", "items": number,
                                   "minItems": ACTION_DIM, "maxItems": ACTION_DIM,
                                   "description": "free position control points q3..q7 (point-major), free yaw y2..y7, t_final (s)"},
                        "trajectory": trajectory,
                        "cost": number,
                        "cost_terms": cost_terms,
                        "collision": {"type": "boolean"},
                        "dynamic_violation": {"type": "boolean"}
                    },
                    "required": ["mode", "action", "trajectory", "cost", "cost_terms"]
                }
            }
        },
        "required": ["schema_version", "index", "scenario_seed", "distribution", "observation",
                     "scenario", "status", "demonstrations"]
    })
}
