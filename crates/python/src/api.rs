//! The Python package's functions in plain Rust, JSON text in and `serde_json` values out, so
//! that `cargo test` checks them without an interpreter: a scenario drawn by seed, the
//! planner, the expert, `check` and `simulate`. Every value in and out has the format of
//! docs/formats.md (the crates' own serde types parse and write it), and every error is one line,
//! the CLI's message with the Python argument's name where the CLI names a flag.

use std::path::{Path, PathBuf};

use cgd_models::{CheckpointSource, SchedulerKind};
use cgd_sampler::{ModuleSet, Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig, Scenario, ScenarioJson};
use serde::Deserialize;
use serde_json::{json, Value};

/// What can go wrong; each message is one line.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// Bad input (a value, a file, a field, a checkpoint): Python's `ValueError`.
    #[error("{0}")]
    Input(String),
    /// The job ran and has no acceptable answer (an infeasible scenario, no rollout with a
    /// trajectory): Python's `RuntimeError`.
    #[error("{0}")]
    Outcome(String),
}

impl ApiError {
    /// Bad input, from any error: its causes on one line, each once.
    fn input(e: &(dyn std::error::Error + 'static)) -> Self {
        Self::Input(cgd_io::error_line(e))
    }
}

/// Prefixes an error's line with the argument it concerns.
fn named(argument: &str) -> impl Fn(String) -> ApiError + '_ {
    move |message| ApiError::Input(format!("{argument}: {message}"))
}

/// The distributions `cgd scenario`, `generate` and `eval` draw from by seed.
pub const DISTRIBUTIONS: [&str; 6] = [
    "id",
    "ood-goal",
    "ood-tight",
    "id-multi-3",
    "id-multi-5",
    "id-forest",
];

/// Scenario `seed` of `distribution`, as `cgd scenario --dist D --seed S` writes it.
pub fn scenario(distribution: &str, seed: u64) -> Result<Value, ApiError> {
    let d: Distribution = distribution.parse().map_err(named("distribution"))?;
    let s = DistributionConfig::default()
        .sample(d, seed)
        .map_err(|e| ApiError::input(&e))?;
    to_value(&ScenarioJson::from_scenario(&s))
}

/// Parses and validates a scenario from its JSON text; `source` names it in errors.
pub fn parse_scenario(text: &str, source: &str) -> Result<Scenario, ApiError> {
    cgd_scenario::file::parse_scenario(text, source).map_err(|e| ApiError::input(&e))
}

fn to_value<T: serde::Serialize>(value: &T) -> Result<Value, ApiError> {
    serde_json::to_value(value).map_err(|e| ApiError::Outcome(format!("cannot serialise: {e}")))
}

/// The planner's options: `cgd sample`'s flags, by their Python names.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerOptions {
    /// Trajectories per query (N), 1 to 1024 (default 8).
    pub rollouts: Option<usize>,
    /// Modules: goal,tf,collision,qp,safe, all or none (default all).
    pub modules: Option<String>,
    /// DDPM only: the denoising step the guides start at (default 1, the evaluation's best).
    pub start_step: Option<usize>,
    /// DDPM only: guide every denoising step, as the paper does.
    #[serde(default)]
    pub all_steps: bool,
    /// DDPM only: denoising steps per query instead of the checkpoint's.
    pub inference_steps: Option<usize>,
    /// DDPM only: `ddpm` or `ddim` instead of the checkpoint's scheduler.
    pub scheduler: Option<SchedulerKind>,
    /// Seed of the sampler's noise (default 0); `plan(…, seed=…)` overrides it per query.
    pub seed: Option<u64>,
    /// A sampler config (TOML) with module parameters; the options above override it.
    pub config: Option<PathBuf>,
}

/// A loaded planner and where its checkpoint came from.
pub struct PlannerHandle {
    planner: Planner,
    source: CheckpointSource,
    seed: u64,
}

impl PlannerHandle {
    /// Loads the checkpoint `checkpoint` names (a directory, or a shipped name; `ddpm` when
    /// `None`), found as `cgd sample --checkpoint` finds it, with `options` (a JSON object).
    pub fn new(checkpoint: Option<&str>, options: &str) -> Result<Self, ApiError> {
        let options: PlannerOptions =
            cgd_io::parse_json(options, "Planner options").map_err(|e| ApiError::input(&e))?;
        let source = CheckpointSource::resolve(Path::new(checkpoint.unwrap_or("ddpm")))
            .map_err(|e| ApiError::Input(format!("checkpoint: {e}")))?;
        let kind = source
            .meta()
            .map_err(|e| ApiError::Input(format!("checkpoint: {e}")))?
            .student_kind;
        let start_step = cgd_sampler::start_step_for(kind, options.start_step, options.all_steps)
            .map_err(|e| {
            ApiError::Input(format!("all_steps: {} is an MLP: {e}", source.label()))
        })?;
        let mut sampler = match &options.config {
            Some(path) => {
                cgd_io::read_toml::<SamplerConfig>(path).map_err(|e| ApiError::input(&e))?
            }
            None => SamplerConfig::default(),
        };
        let modules: ModuleSet = options
            .modules
            .as_deref()
            .unwrap_or("all")
            .parse()
            .map_err(named("modules"))?;
        sampler = sampler.with_modules(modules, start_step);
        if let Some(n) = options.rollouts {
            sampler.rollouts = n;
        }
        let seed = options.seed.unwrap_or(0);
        sampler.seed = seed;
        if options.inference_steps.is_some() {
            sampler.inference_steps = options.inference_steps;
        }
        if options.scheduler.is_some() {
            sampler.inference_scheduler = options.scheduler;
        }
        let planner = Planner::from_source(&source, sampler, &cgd_models::default_device())
            .map_err(|e| match e {
                // the options name these fields (the CLI's flags override the config's too)
                cgd_sampler::SamplerError::Config { field, reason }
                    if field.ends_with("start_step") || field == "rollouts" =>
                {
                    let name = if field == "rollouts" {
                        "rollouts"
                    } else {
                        "start_step"
                    };
                    ApiError::Input(format!("{name}: {reason}"))
                }
                // the checkpoint's own files (weights missing or changed)
                cgd_sampler::SamplerError::Model(e) => {
                    ApiError::Input(format!("checkpoint: {}", cgd_io::error_line(&e)))
                }
                e => ApiError::input(&e),
            })?;
        Ok(Self {
            planner,
            source,
            seed,
        })
    }

    /// How plan files name its checkpoint: a path, or `embedded:NAME`.
    pub fn checkpoint(&self) -> String {
        self.source.label()
    }

    /// `ddpm` or `mlp`.
    pub fn student(&self) -> &'static str {
        match self.planner.student().kind() {
            cgd_models::StudentKind::Ddpm => "ddpm",
            cgd_models::StudentKind::Mlp => "mlp",
        }
    }

    /// What loading the checkpoint found lacking (no envelope, no weight hashes).
    pub fn load_warnings(&self) -> Vec<String> {
        self.planner.load_warnings().to_vec()
    }

    /// Plans the scenario whose JSON text is `scenario_json` with the noise seeded by `seed`
    /// (the options' seed when `None`): the plan file `cgd sample` writes, as a value.
    pub fn plan(&mut self, scenario_json: &str, seed: Option<u64>) -> Result<Value, ApiError> {
        let scenario = parse_scenario(scenario_json, "scenario")?;
        let plan = self
            .planner
            .plan_seeded(&scenario, seed.unwrap_or(self.seed))
            .map_err(|e| ApiError::input(&e))?;
        let file = self
            .planner
            .plan_file(&plan, &scenario, &self.source.label())
            .ok_or_else(|| {
                ApiError::Outcome(format!(
                    "no trajectory: every rollout failed ({})",
                    plan.warnings.join("; ")
                ))
            })?;
        to_value(&file)
    }
}

/// The expert's plan of the scenario whose JSON text is `scenario_json`, as `cgd expert`
/// writes it (every mode in `modes` with `all_modes`); `config` is an expert config (TOML).
pub fn expert(
    scenario_json: &str,
    all_modes: bool,
    config: Option<&Path>,
) -> Result<Value, ApiError> {
    let scenario = parse_scenario(scenario_json, "scenario")?;
    let config = match config {
        Some(path) => {
            cgd_io::read_toml::<cgd_expert::ExpertConfig>(path).map_err(|e| ApiError::input(&e))?
        }
        None => cgd_expert::ExpertConfig::default(),
    };
    let outcome = match cgd_expert::plan(&scenario, &config) {
        Ok(outcome) => outcome,
        Err(cgd_expert::ExpertError::Infeasible { reason, stats }) => {
            return Err(ApiError::Outcome(format!(
                "scenario: infeasible: {reason} ({} QP solves, {} solver failures)",
                stats.qp_solves, stats.solver_failures
            )))
        }
        Err(e) => return Err(ApiError::input(&e)),
    };
    let file = cgd_expert::plan_file(&scenario, &outcome, &config, all_modes).ok_or_else(|| {
        ApiError::Outcome("scenario: the expert returned no demonstration".into())
    })?;
    to_value(&file)
}

/// Checks the plan whose JSON text is `plan_json` (`source` names it in errors): the object
/// `cgd check --json` prints, plus `passed`, `failures` and `warnings`. A JSON array of plans
/// (a table's `plans/ROW.json`) gives an array of them.
pub fn check(plan_json: &str, source: &str) -> Result<Value, ApiError> {
    if plan_json.trim_start().starts_with('[') {
        let plans: Vec<Value> = serde_json::from_str(plan_json)
            .map_err(|e| ApiError::Input(format!("{source}: {e}")))?;
        return plans
            .iter()
            .enumerate()
            .map(|(i, p)| check(&p.to_string(), &format!("{source}[{i}]")))
            .collect::<Result<Vec<_>, _>>()
            .map(Value::Array);
    }
    let (plan, scenario, trajectory) =
        cgd_metrics::parse_plan(plan_json, source).map_err(|e| ApiError::input(&e))?;
    let report = cgd_metrics::check_plan(&plan, &scenario, &trajectory);
    let mut out = report.json();
    out["passed"] = json!(report.passed());
    out["failures"] = json!(report.failures);
    out["warnings"] = json!(report.warnings);
    Ok(out)
}

/// What `simulate` may change in its config (as `cgd simulate`'s flags).
#[derive(Clone, Debug, Default)]
pub struct SimulateOptions {
    /// Run only these rows: indices, slugs or labels.
    pub rows: Vec<String>,
    /// Episodes per row instead of the config's.
    pub episodes: Option<usize>,
    /// Seed of episode 0 instead of the config's.
    pub seed: Option<u64>,
    /// Output folder instead of the config's.
    pub out: Option<PathBuf>,
}

/// `cgd simulate --config CONFIG` with `options`: the summary it writes to `summary.json`.
pub fn simulate(config_path: &Path, options: SimulateOptions) -> Result<Value, ApiError> {
    let mut config = cgd_sim::SimConfig::load(config_path).map_err(|e| ApiError::input(&e))?;
    if let Some(n) = options.episodes {
        config.episodes = cgd_sim::config::checked_episodes(n).map_err(named("episodes"))?;
    }
    if let Some(s) = options.seed {
        config.seed = s;
    }
    config
        .validate(config_path)
        .map_err(|e| ApiError::input(&e))?;
    let out = options.out.unwrap_or_else(|| config.output.clone());
    let _lock = cgd_io::OutputLock::for_dir(&out).map_err(|e| ApiError::input(&e))?;
    let report = cgd_sim::run_simulation(
        &config,
        &out,
        &cgd_sim::RunOptions {
            resume: false,
            progress: false,
            rows: options.rows,
            plot: false,
            mcap: false,
            config_name: config_path.display().to_string(),
        },
    )
    .map_err(|e| ApiError::input(&e))?;
    to_value(&report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drawn_scenario_plans_and_checks_clean_and_reads_back_as_itself() {
        let s = scenario("id", 0).unwrap();
        let text = s.to_string();
        assert_eq!(
            serde_json::to_value(ScenarioJson::from_scenario(
                &parse_scenario(&text, "s").unwrap()
            ))
            .unwrap(),
            s
        );
        let mut planner = PlannerHandle::new(None, "{}").unwrap();
        assert_eq!(planner.student(), "ddpm");
        assert!(
            planner.checkpoint().ends_with("ddpm"),
            "{}",
            planner.checkpoint()
        );
        let plan = planner.plan(&text, None).unwrap();
        assert_eq!(plan["status"], "feasible", "{plan}");
        assert_eq!(plan["start_step"], 1);
        assert_eq!(plan["rollouts"].as_array().map(Vec::len), Some(8));
        assert!(plan["timing"]["total_ms"].as_f64().unwrap() > 0.0);
        // the same seed gives the same plan; check recomputes what it claims
        assert_eq!(
            planner.plan(&text, None).unwrap()["trajectory"],
            plan["trajectory"]
        );
        let report = check(&plan.to_string(), "plan").unwrap();
        assert_eq!(report["passed"], true, "{report}");
        assert_eq!(report["certificate"], "valid");
        let expert_plan = expert(&text, true, None).unwrap();
        assert!(expert_plan["modes"].as_array().map_or(0, Vec::len) >= 1);
        let both = check(&format!("[{plan}, {expert_plan}]"), "plans").unwrap();
        assert_eq!(both.as_array().map(Vec::len), Some(2));
    }

    #[test]
    fn bad_input_is_one_line_naming_the_argument_and_the_field() {
        let cases: Vec<(Result<Value, ApiError>, &str)> = vec![
            (
                scenario("nope", 0),
                "distribution: unknown distribution `nope`",
            ),
            (check("{}", "plan"), "plan: missing field `scenario`"),
            (check("[1]", "plans"), "plans[0]"),
            (
                expert(r#"{"start": 1}"#, false, None),
                "scenario: field `start`: invalid type",
            ),
        ];
        for (result, wanted) in cases {
            let e = result.unwrap_err();
            assert!(matches!(e, ApiError::Input(_)), "{e}");
            let e = e.to_string();
            assert!(e.starts_with(wanted), "{e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
        let planner = |checkpoint: Option<&str>, options: &str| {
            PlannerHandle::new(checkpoint, options)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        for (checkpoint, options, wanted) in [
            (
                None,
                r#"{"rolouts": 3}"#,
                "Planner options: field `rolouts`: unknown field `rolouts`",
            ),
            (None, r#"{"rollouts": 0}"#, "rollouts: "),
            (
                None,
                r#"{"start_step": 9}"#,
                "start_step: 9 is beyond the student's 5 denoising steps",
            ),
            (
                Some("mlp"),
                r#"{"all_steps": true}"#,
                "all_steps: embedded:mlp is an MLP",
            ),
            (
                Some("mlp"),
                r#"{"start_step": 1}"#,
                "start_step: applies to a DDPM student only",
            ),
            (None, r#"{"modules": "fast"}"#, "modules: "),
            (
                Some("/nonexistent/x"),
                "{}",
                "checkpoint: /nonexistent/x: no checkpoint",
            ),
        ] {
            let e = planner(checkpoint, options);
            assert!(e.starts_with(wanted), "{checkpoint:?} {options}: {e}");
        }
        let e = simulate(Path::new("/nonexistent.toml"), SimulateOptions::default()).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent.toml"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(64))]
        /// Random mutations of a plan never panic the checker: each is checked or refused on
        /// one line naming the plan.
        #[test]
        fn mutated_plans_are_checked_or_refused(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            let text = PLAN.with(|p| p.clone());
            let mutated = cgd_io::mutate(&text, &operations);
            if let Err(e) = check(&mutated, "m.json") {
                let e = e.to_string();
                proptest::prop_assert!(e.starts_with("m.json"), "{}", e);
                proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
            }
        }
    }

    thread_local! {
        /// An expert plan of scenario 1, to mutate.
        static PLAN: String = scenario("id", 1)
            .and_then(|s| expert(&s.to_string(), false, None))
            .map(|p| p.to_string())
            .unwrap_or_default();
    }
}
