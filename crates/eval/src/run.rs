//! `run_eval`: every row of a table over the same scenarios, then `table.md`, `table.csv`,
//! `summary.json` and `plans/<NN>-<label>.json`.
//!
//! One file, though over 600 lines, for now: it mixes rendering, execution and row
//! orchestration, and the restructuring issue (#13) splits it; until then the three share the
//! row and record types defined here.
//!
//! Timing mode (`timing = true`, the default) runs every query one after another inside a
//! one-thread rayon pool, so that neither the students' kernels nor anything else spreads a
//! query over several cores: the computation column is then the wall time of one whole
//! query on one thread (docs/evaluation.md#protocol). With `timing = false` the scenarios of a row run in
//! parallel (one planner per worker) and the computation column only shows what it cost.
//! Each checkpoint is loaded once; its planner is reused across rows with `set_config`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_metrics::{select_best, Evaluation, PlanJson};
use cgd_models::{CheckpointSource, StudentKind};
use cgd_sampler::{ModuleSet, PlanStatus, Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig, Scenario};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::config::{EvalConfig, RowConfig};
use crate::output::{csv_line, csv_number, fmt_ms, fmt_opt, markdown_table, slug};
use crate::stats::{mode_count, summarize, QueryRecord, QueryStatus, RowStats};
use crate::{write_file, EvalError};

/// One evaluated row.
#[derive(Clone, Debug, Serialize)]
pub struct RowReport {
    /// Position in the config (0-based).
    pub index: usize,
    pub label: String,
    /// `expert`, `ddpm` or `mlp`.
    pub kind: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<PathBuf>,
    /// Modules of a student row (`None` for the expert).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modules: Option<ModuleSet>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_step: Option<usize>,
    pub stats: RowStats,
    /// Plans file, relative to the output folder.
    pub plans_file: String,
    /// One record per scenario, in scenario order.
    pub queries: Vec<QueryRecord>,
}

/// The result of `run_eval` (also what `summary.json` holds).
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub title: String,
    pub distribution: Distribution,
    pub first_seed: u64,
    pub scenarios: usize,
    /// Whether queries ran one at a time on one thread (computation times are comparable).
    pub timing: bool,
    pub rows: Vec<RowReport>,
    /// The config the table came from.
    pub config: EvalConfig,
}

impl EvalReport {
    /// The table in Markdown (what `table.md` holds).
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        if !self.title.is_empty() {
            out.push_str(&format!("## {}\n\n", self.title));
        }
        let last_seed = self.first_seed + self.scenarios.saturating_sub(1) as u64;
        out.push_str(&format!(
            "Distribution `{}`, {} scenarios (seeds {}..={}); cost = best of N per query (docs/cost.md#feasible-and-best-of-n); \
             collisions and violations in % of the queries that produced a trajectory; computation = \
             median wall time of one whole query{}.\n\n",
            self.distribution,
            self.scenarios,
            self.first_seed,
            last_seed,
            if self.timing {
                ", one query at a time on one thread"
            } else {
                " (queries ran in parallel: times are not comparable)"
            }
        ));
        let header = [
            "Row",
            "N",
            "Goal cond.",
            "Coll. guide",
            "Guided t_f",
            "QP",
            "Safe",
            "Cost mean",
            "Cost median",
            "Cost IQR",
            "Colls. [%]",
            "Dyn. viol. [%]",
            "Certified [%]",
            "Deepest pen. [mm]",
            "Failures",
            "Comp. median [ms]",
        ];
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| {
                let module = |on: fn(&ModuleSet) -> bool, guided: bool| match r.modules {
                    None => "–".to_string(),
                    Some(m) if on(&m) => match (guided, r.start_step) {
                        (true, Some(k)) => format!("✓ (t≤{k})"),
                        _ => "✓".to_string(),
                    },
                    Some(_) => "✗".to_string(),
                };
                vec![
                    r.label.clone(),
                    r.stats.rollouts_max.to_string(),
                    module(|m| m.goal, true),
                    module(|m| m.collision, true),
                    module(|m| m.tf, true),
                    module(|m| m.qp, false),
                    module(|m| m.safe && m.qp, false),
                    fmt_opt(r.stats.cost_mean, 1),
                    fmt_opt(r.stats.cost_median, 1),
                    fmt_opt(r.stats.cost_iqr, 1),
                    fmt_opt(r.stats.collision_percent, 1),
                    fmt_opt(r.stats.violation_percent, 1),
                    fmt_opt(r.stats.certified_percent, 0),
                    fmt_opt(r.stats.max_penetration_m.map(|m| 1e3 * m), 2),
                    format!("{}/{}", r.stats.failures, r.stats.scenarios),
                    fmt_ms(r.stats.computation_median_ms),
                ]
            })
            .collect();
        out.push_str(&markdown_table(&header, &rows));
        out
    }

    /// The table as CSV (what `table.csv` holds), full precision, empty cells for "no sample".
    pub fn csv(&self) -> String {
        let header = [
            "row",
            "label",
            "kind",
            "checkpoint",
            "modules",
            "start_step",
            "rollouts",
            "scenarios",
            "planned",
            "cost_mean",
            "cost_median",
            "cost_std",
            "cost_q1",
            "cost_q3",
            "cost_iqr",
            "collision_percent",
            "violation_percent",
            "failures",
            "failure_percent",
            "computation_median_ms",
            "computation_mean_ms",
            "modes_mean",
            "certified_percent",
            "min_clearance_m",
            "max_penetration_m",
        ];
        let mut out = csv_line(&header);
        out.push('\n');
        for r in &self.rows {
            let s = &r.stats;
            let fields = vec![
                r.index.to_string(),
                r.label.clone(),
                r.kind.clone(),
                r.checkpoint
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
                r.modules.map(|m| m.label()).unwrap_or_default(),
                r.start_step.map(|k| k.to_string()).unwrap_or_default(),
                s.rollouts_max.to_string(),
                s.scenarios.to_string(),
                s.planned.to_string(),
                csv_number(s.cost_mean),
                csv_number(s.cost_median),
                csv_number(s.cost_std),
                csv_number(s.cost_q1),
                csv_number(s.cost_q3),
                csv_number(s.cost_iqr),
                csv_number(s.collision_percent),
                csv_number(s.violation_percent),
                s.failures.to_string(),
                csv_number(s.failure_percent),
                csv_number(s.computation_median_ms),
                csv_number(s.computation_mean_ms),
                csv_number(s.modes_mean),
                csv_number(s.certified_percent),
                csv_number(s.min_clearance_m),
                csv_number(s.max_penetration_m),
            ];
            out.push_str(&csv_line(&fields));
            out.push('\n');
        }
        out
    }
}

/// One query's outcome: its record and, when it produced a trajectory, its plan object.
pub(crate) type QueryOutcome = (QueryRecord, Option<PlanJson>);

/// The scenarios of a table: `(seed, scenario)` for `first_seed .. first_seed + count`.
pub(crate) fn sample_scenarios(
    distribution: Distribution,
    first_seed: u64,
    count: usize,
) -> Result<Vec<(u64, Scenario)>, EvalError> {
    let sampler = DistributionConfig::default();
    (0..count as u64)
        .map(|i| {
            let seed = first_seed + i;
            sampler
                .sample(distribution, seed)
                .map(|s| (seed, s))
                .map_err(|source| EvalError::Scenario { seed, source })
        })
        .collect()
}

/// A progress bar over `total` queries, hidden when `show` is false.
pub(crate) fn progress_bar(total: u64, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:40}] {pos}/{len} queries, eta {eta} — {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Runs `work` on a one-thread rayon pool when `single_thread`, else directly.
pub(crate) fn on_one_thread<R: Send>(
    single_thread: bool,
    work: impl FnOnce() -> R + Send,
) -> Result<R, EvalError> {
    if !single_thread {
        return Ok(work());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .thread_name(|_| "cgd-eval-timing".into())
        .build()
        .map_err(|e| EvalError::Other(format!("cannot build the one-thread pool: {e}")))?;
    Ok(pool.install(work))
}

fn elapsed_ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn status_name(status: QueryStatus) -> Value {
    serde_json::to_value(status).unwrap_or(Value::Null)
}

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
    let envelope = cgd_sampler::envelope::read_envelope(checkpoint).map_err(|reason| {
        EvalError::Other(format!("checkpoint {}: {reason}", checkpoint.label()))
    })?;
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

fn kind_name(kind: StudentKind) -> &'static str {
    match kind {
        StudentKind::Ddpm => "ddpm",
        StudentKind::Mlp => "mlp",
    }
}

/// Writes `value` as JSON (pretty when `pretty`) atomically.
pub(crate) fn write_json<T: Serialize>(
    path: &Path,
    value: &T,
    pretty: bool,
) -> Result<(), EvalError> {
    let layout = if pretty {
        cgd_io::JsonLayout::Pretty
    } else {
        cgd_io::JsonLayout::Compact
    };
    Ok(cgd_io::write_json_atomically(path, value, layout)?)
}

/// Runs every row of `config` over the same scenarios and writes the table into `out_dir`.
pub fn run_eval(
    config: &EvalConfig,
    out_dir: &Path,
    progress: bool,
) -> Result<EvalReport, EvalError> {
    let source = Path::new("<eval config>");
    config.validate(source)?;
    std::fs::create_dir_all(out_dir.join("plans")).map_err(|e| EvalError::Io {
        path: out_dir.join("plans"),
        source: e,
    })?;
    let scenarios = sample_scenarios(config.distribution, config.first_seed, config.scenarios)?;
    let bar = progress_bar((config.rows.len() * scenarios.len()) as u64, progress);
    let rows = on_one_thread(config.timing, || {
        run_rows(config, &scenarios, out_dir, &bar)
    })??;
    bar.finish_and_clear();
    let report = EvalReport {
        title: config.title.clone(),
        distribution: config.distribution,
        first_seed: config.first_seed,
        scenarios: config.scenarios,
        timing: config.timing,
        rows,
        config: config.clone(),
    };
    write_file(&out_dir.join("table.md"), report.markdown().as_bytes())?;
    write_file(&out_dir.join("table.csv"), report.csv().as_bytes())?;
    write_json(&out_dir.join("summary.json"), &report, true)?;
    Ok(report)
}

fn run_rows(
    config: &EvalConfig,
    scenarios: &[(u64, Scenario)],
    out_dir: &Path,
    bar: &ProgressBar,
) -> Result<Vec<RowReport>, EvalError> {
    let parallel = !config.timing;
    let mut cache = PlannerCache::new();
    let mut reports = Vec::with_capacity(config.rows.len());
    for (index, row) in config.rows.iter().enumerate() {
        let (label, kind, checkpoint, modules, start_step, outcomes) = match row {
            RowConfig::Expert { label, .. } => {
                let expert = config.expert_config(index).unwrap_or_default();
                let label = label.clone().unwrap_or_else(|| "Expert".into());
                bar.set_message(label.clone());
                let outcomes = run_expert_row(&expert, scenarios, parallel, &label, bar)?;
                (label, "expert".to_string(), None, None, None, outcomes)
            }
            RowConfig::Student {
                label,
                checkpoint,
                start_step,
                ..
            } => {
                let sampler = config
                    .sampler_config(index)
                    .ok_or_else(|| EvalError::Config {
                        path: PathBuf::from("<eval config>"),
                        field: format!("rows[{index}].modules"),
                        reason: "not a valid module list".into(),
                    })?;
                let modules = sampler.modules();
                let source =
                    CheckpointSource::resolve(checkpoint).map_err(|e| EvalError::Config {
                        path: PathBuf::from("<eval config>"),
                        field: format!("rows[{index}].checkpoint"),
                        reason: e.to_string(),
                    })?;
                let planner = cache.get(&source, sampler)?;
                let kind = planner.student().kind();
                let label = label
                    .clone()
                    .unwrap_or_else(|| student_label(kind, modules, *start_step));
                bar.set_message(label.clone());
                let outcomes = run_student_row(
                    planner,
                    &source,
                    scenarios,
                    parallel,
                    &label,
                    bar,
                    IGNORE_PLANS,
                )?;
                (
                    label,
                    kind_name(kind).to_string(),
                    Some(PathBuf::from(source.label())),
                    Some(modules),
                    *start_step,
                    outcomes,
                )
            }
        };
        let plans_file = format!("plans/{index:02}-{}.json", slug(&label));
        let (queries, plans): (Vec<QueryRecord>, Vec<Option<PlanJson>>) =
            outcomes.into_iter().unzip();
        let plans: Vec<PlanJson> = plans.into_iter().flatten().collect();
        write_json(&out_dir.join(&plans_file), &plans, false)?;
        reports.push(RowReport {
            index,
            label,
            kind,
            checkpoint,
            modules,
            start_step,
            stats: summarize(&queries),
            plans_file,
            queries,
        });
    }
    Ok(reports)
}
