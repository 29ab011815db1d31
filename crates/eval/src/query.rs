//! Running queries: one student query (plan, time, score), one expert query, a whole row of
//! either over a table's scenarios (sequentially or one planner per worker), and the cache
//! that loads each checkpoint once.

use std::collections::HashMap;
use std::time::Instant;

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_metrics::{select_best, Evaluation, PlanJson};
use cgd_models::{CheckpointSource, StudentKind};
use cgd_sampler::{ModuleSet, PlanStatus, Planner, SamplerConfig};
use cgd_scenario::Scenario;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde_json::{json, Map, Value};

use crate::stats::{mode_count, QueryRecord, QueryStatus};
use crate::EvalError;

fn elapsed_ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn status_name(status: QueryStatus) -> Value {
    serde_json::to_value(status).unwrap_or(Value::Null)
}

/// One query's outcome: its record and, when it produced a trajectory, its plan object.
pub(crate) type QueryOutcome = (QueryRecord, Option<PlanJson>);

/// Looks at a student query's whole plan (every rollout) after it was timed; `compare` uses
/// it to match rollouts against demonstrations. Called with the query's index in the row.
pub(crate) type PlanInspector<'a> = &'a (dyn Fn(usize, &cgd_sampler::Plan) + Sync);

/// No inspection.
pub(crate) const IGNORE_PLANS: PlanInspector<'static> = &|_, _| {};

/// The noise seed of one query: the scenario's seed, offset by the row's `sampler.seed`
/// (default 0: the scenario's seed itself), so that a row with another sampler seed draws other
/// noise on the same scenarios.
pub(crate) fn query_noise_seed(sampler_seed: u64, scenario_seed: u64) -> u64 {
    scenario_seed.wrapping_add(sampler_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// One student query: plan with the noise seeded by [`query_noise_seed`], time it, show the
/// plan to `inspect`, score it.
pub(crate) fn student_query(
    planner: &mut Planner,
    scenario: &Scenario,
    seed: u64,
    row_label: &str,
    inspect: impl FnOnce(&cgd_sampler::Plan),
) -> QueryOutcome {
    let t0 = Instant::now();
    let noise_seed = query_noise_seed(planner.config().seed, seed);
    let result = planner.plan_seeded(scenario, noise_seed);
    let computation_ms = elapsed_ms(t0);
    if let Ok(plan) = &result {
        inspect(plan);
    }
    let plan = match result {
        Ok(plan) => plan,
        Err(e) => {
            let record = QueryRecord {
                seed,
                status: QueryStatus::Error,
                cost: None,
                collision: false,
                dynamic_violation: false,
                computation_ms,
                rollouts: 0,
                feasible_rollouts: 0,
                modes: 0,
                note: Some(e.to_string()),
                certified: false,
                min_clearance_m: None,
                max_penetration_m: None,
            };
            return (record, None);
        }
    };
    let feasible: Vec<&cgd_trajectory::Trajectory> = plan
        .rollouts
        .iter()
        .filter(|r| r.evaluation.is_some_and(|e| e.is_feasible()))
        .filter_map(|r| r.trajectory.as_ref())
        .collect();
    let modes = mode_count(feasible.iter().copied(), scenario);
    let status = match plan.status {
        PlanStatus::Feasible => QueryStatus::Feasible,
        PlanStatus::NoFeasibleRollout => QueryStatus::NoFeasibleRollout,
        PlanStatus::NetworkFailure => QueryStatus::NetworkFailure,
    };
    let chosen = plan
        .best_rollout()
        .and_then(|r| Some((r.trajectory.as_ref()?, r.evaluation?)));
    let note = (!plan.warnings.is_empty()).then(|| plan.warnings.join("; "));
    let Some((trajectory, evaluation)) = chosen else {
        let record = QueryRecord {
            seed,
            status: if status == QueryStatus::Feasible {
                QueryStatus::Error
            } else {
                status
            },
            cost: None,
            collision: false,
            dynamic_violation: false,
            computation_ms,
            rollouts: plan.rollouts.len(),
            feasible_rollouts: feasible.len(),
            modes,
            note,
            certified: false,
            min_clearance_m: None,
            max_penetration_m: None,
        };
        return (record, None);
    };
    let certificate = plan.best_rollout().and_then(|r| r.certificate.clone());
    let record = QueryRecord {
        seed,
        status,
        cost: Some(evaluation.cost.total),
        collision: evaluation.collision,
        dynamic_violation: evaluation.dynamic_violation,
        computation_ms,
        rollouts: plan.rollouts.len(),
        feasible_rollouts: feasible.len(),
        modes,
        note: note.clone(),
        // the safe QP grants a certificate only after verifying it on this trajectory
        certified: certificate.is_some(),
        min_clearance_m: Some(evaluation.safety.min_clearance_m),
        max_penetration_m: Some(evaluation.safety.max_penetration_m),
    };
    let mut extra = Map::new();
    extra.insert("row".into(), json!(row_label));
    extra.insert("seed".into(), json!(seed));
    extra.insert("status".into(), status_name(status));
    extra.insert("best_rollout".into(), json!(plan.best));
    extra.insert(
        "rollout_costs".into(),
        json!(plan
            .rollouts
            .iter()
            .map(|r| r.evaluation.map(|e| e.cost.total))
            .collect::<Vec<_>>()),
    );
    extra.insert(
        "rollout_feasible".into(),
        json!(plan
            .rollouts
            .iter()
            .map(|r| r.evaluation.is_some_and(|e| e.is_feasible()))
            .collect::<Vec<_>>()),
    );
    extra.insert("modes".into(), json!(modes));
    extra.insert(
        "timing".into(),
        serde_json::to_value(plan.timing).unwrap_or(Value::Null),
    );
    if !plan.warnings.is_empty() {
        extra.insert("warnings".into(), json!(plan.warnings));
    }
    extra.insert("certified".into(), json!(certificate.is_some()));
    let plan_json = PlanJson::new(
        scenario,
        trajectory,
        &evaluation,
        Some(computation_ms),
        certificate,
        extra,
    );
    (record, Some(plan_json))
}

/// One expert query: its cheapest feasible demonstration (docs/cost.md#feasible-and-best-of-n, the same selection over them).
pub(crate) fn expert_query(
    config: &ExpertConfig,
    scenario: &Scenario,
    seed: u64,
    row_label: &str,
) -> Result<QueryOutcome, EvalError> {
    let t0 = Instant::now();
    let result = cgd_expert::plan(scenario, config);
    let computation_ms = elapsed_ms(t0);
    let infeasible = |reason: String| QueryRecord {
        seed,
        status: QueryStatus::ExpertInfeasible,
        cost: None,
        collision: false,
        dynamic_violation: false,
        computation_ms,
        rollouts: 0,
        feasible_rollouts: 0,
        modes: 0,
        note: Some(reason),
        certified: false,
        min_clearance_m: None,
        max_penetration_m: None,
    };
    let outcome = match result {
        Ok(outcome) => outcome,
        Err(ExpertError::Infeasible { reason, .. }) => return Ok((infeasible(reason), None)),
        Err(e @ ExpertError::Config { .. }) => return Err(EvalError::Expert(e.to_string())),
    };
    let evaluations: Vec<Evaluation> = outcome
        .demonstrations
        .iter()
        .map(|d| d.evaluation)
        .collect();
    let Some(best) = select_best(&evaluations) else {
        return Ok((
            infeasible("the expert returned no demonstration".into()),
            None,
        ));
    };
    let demo = &outcome.demonstrations[best];
    let feasible: Vec<&cgd_trajectory::Trajectory> = outcome
        .demonstrations
        .iter()
        .filter(|d| d.evaluation.is_feasible())
        .map(|d| &d.trajectory)
        .collect();
    let modes = mode_count(feasible.iter().copied(), scenario);
    let status = if demo.evaluation.is_feasible() {
        QueryStatus::Feasible
    } else {
        QueryStatus::NoFeasibleRollout
    };
    let certificate = cgd_safety::certify(
        &demo.trajectory.position,
        &scenario.obstacles,
        config.sweep_samples_per_segment,
    );
    let record = QueryRecord {
        seed,
        status,
        cost: Some(demo.evaluation.cost.total),
        collision: demo.evaluation.collision,
        dynamic_violation: demo.evaluation.dynamic_violation,
        computation_ms,
        rollouts: outcome.demonstrations.len(),
        feasible_rollouts: feasible.len(),
        modes,
        note: None,
        certified: certificate.is_some(),
        min_clearance_m: Some(demo.evaluation.safety.min_clearance_m),
        max_penetration_m: Some(demo.evaluation.safety.max_penetration_m),
    };
    let mut extra = Map::new();
    extra.insert("row".into(), json!(row_label));
    extra.insert("seed".into(), json!(seed));
    extra.insert("status".into(), status_name(status));
    extra.insert("mode".into(), json!(demo.mode));
    extra.insert(
        "demonstration_costs".into(),
        json!(evaluations.iter().map(|e| e.cost.total).collect::<Vec<_>>()),
    );
    extra.insert(
        "demonstration_modes".into(),
        json!(outcome
            .demonstrations
            .iter()
            .map(|d| d.mode.clone())
            .collect::<Vec<_>>()),
    );
    extra.insert("modes".into(), json!(modes));
    extra.insert(
        "expert_stats".into(),
        serde_json::to_value(&outcome.stats).unwrap_or(Value::Null),
    );

    extra.insert("certified".into(), json!(certificate.is_some()));
    let plan = PlanJson::new(
        scenario,
        &demo.trajectory,
        &demo.evaluation,
        Some(computation_ms),
        certificate,
        extra,
    );
    Ok((record, Some(plan)))
}

/// Planners keyed by resolved checkpoint: each checkpoint is loaded once.
pub(crate) struct PlannerCache {
    device: cgd_models::Device,
    planners: HashMap<CheckpointSource, Planner>,
}

impl PlannerCache {
    pub(crate) fn new() -> Self {
        Self {
            device: cgd_models::default_device(),
            planners: HashMap::new(),
        }
    }

    /// The planner of `checkpoint`, switched to `config`.
    pub(crate) fn get(
        &mut self,
        checkpoint: &CheckpointSource,
        config: SamplerConfig,
    ) -> Result<&mut Planner, EvalError> {
        let context = || format!("checkpoint {}", checkpoint.label());
        if !self.planners.contains_key(checkpoint) {
            let planner = Planner::from_source(checkpoint, config.clone(), &self.device).map_err(
                |source| EvalError::Sampler {
                    context: context(),
                    source,
                },
            )?;
            self.planners.insert(checkpoint.clone(), planner);
        }
        let planner = self
            .planners
            .get_mut(checkpoint)
            .ok_or_else(|| EvalError::Other(format!("{}: planner vanished", context())))?;
        planner
            .set_config(config)
            .map_err(|source| EvalError::Sampler {
                context: context(),
                source,
            })?;
        Ok(planner)
    }
}

/// Runs `planner`'s configuration over `scenarios`: sequentially, or in parallel with one
/// planner per worker built from the same student and envelope.
pub(crate) fn run_student_row(
    planner: &mut Planner,
    checkpoint: &CheckpointSource,
    scenarios: &[(u64, Scenario)],
    parallel: bool,
    label: &str,
    bar: &ProgressBar,
    inspect: PlanInspector,
) -> Result<Vec<QueryOutcome>, EvalError> {
    if !parallel {
        return Ok(scenarios
            .iter()
            .enumerate()
            .map(|(i, (seed, s))| {
                let outcome = student_query(planner, s, *seed, label, |plan| inspect(i, plan));
                bar.inc(1);
                outcome
            })
            .collect());
    }
    let envelope = cgd_models::read_envelope(checkpoint)
        .map_err(|e| EvalError::Other(format!("checkpoint {}: {e}", checkpoint.label())))?;
    let student = planner.student().clone();
    let config = planner.config().clone();
    let outcomes: Result<Vec<QueryOutcome>, cgd_sampler::SamplerError> = scenarios
        .par_iter()
        .enumerate()
        .map_init(
            || {
                Planner::new(student.clone(), config.clone())
                    .map(|p| p.with_envelope(envelope.clone()))
            },
            |worker, (i, (seed, s))| {
                let worker = worker
                    .as_mut()
                    .map_err(|e| cgd_sampler::SamplerError::Config {
                        field: "sampler".into(),
                        reason: e.to_string(),
                    })?;
                let outcome = student_query(worker, s, *seed, label, |plan| inspect(i, plan));
                bar.inc(1);
                Ok(outcome)
            },
        )
        .collect();
    outcomes.map_err(|source| EvalError::Sampler {
        context: format!("checkpoint {}", checkpoint.label()),
        source,
    })
}

/// Runs the expert over `scenarios`, sequentially or in parallel.
pub(crate) fn run_expert_row(
    config: &ExpertConfig,
    scenarios: &[(u64, Scenario)],
    parallel: bool,
    label: &str,
    bar: &ProgressBar,
) -> Result<Vec<QueryOutcome>, EvalError> {
    let one = |(seed, s): &(u64, Scenario)| {
        let outcome = expert_query(config, s, *seed, label);
        bar.inc(1);
        outcome
    };
    if parallel {
        scenarios.par_iter().map(one).collect()
    } else {
        scenarios.iter().map(one).collect()
    }
}

/// Default label of a student row: `DDPM`/`MLP`, the modules, and the start step if any.
pub(crate) fn student_label(
    kind: StudentKind,
    modules: ModuleSet,
    start_step: Option<usize>,
) -> String {
    let name = match kind {
        StudentKind::Ddpm => "DDPM",
        StudentKind::Mlp => "MLP",
    };
    let mut label = format!("{name} [{}]", modules.label());
    if let Some(k) = start_step {
        label.push_str(&format!(" t≤{k}"));
    }
    label
}

pub(crate) fn kind_name(kind: StudentKind) -> &'static str {
    match kind {
        StudentKind::Ddpm => "ddpm",
        StudentKind::Mlp => "mlp",
    }
}
