//! The evaluation config (one TOML file per table): title, scenario distribution and seeds,
//! rollouts, output folder, timing mode, and one `[[rows]]` entry per table row — the expert,
//! or a student checkpoint with its modules, start step and sampler overrides. Parsing is
//! strict (unknown keys are errors) and every error names the file and the field.
//!
//! ```toml
//! title = "Table I — in distribution"
//! distribution = "id"          # id | ood-goal | ood-tight
//! first_seed = 0               # scenario i uses seed first_seed + i (also the noise seed,
//!                              # offset when a row sets sampler.seed)
//! scenarios = 100
//! rollouts = 8                 # N per query (the MLP gives at most its head count)
//! output = "results/table1_id"
//! timing = true                # true: one query at a time on one thread (default)
//! best_known = true            # optional: the "best known" columns and best_known.csv
//!                              # (or a [best_known] table with an `expert` override)
//!
//! [[rows]]
//! kind = "expert"
//!
//! [[rows]]
//! kind = "student"
//! label = "DDPM + QP"          # optional
//! checkpoint = "checkpoints/ddpm"
//! modules = "qp"               # goal,tf,collision,qp | all | none
//! start_step = 3               # optional, paper numbering t = N..1
//! [rows.sampler]               # optional SamplerConfig overrides (strict)
//! qp.t_final_raise_factor = 1.2
//! ```
//! A row's `checkpoint` is resolved by `cgd_models::CheckpointSource::resolve`: a path that
//! exists, relative ones from the working directory, else a shipped name (`checkpoints/ddpm`,
//! `ddpm`, …) from `./checkpoints/` or the copy compiled into the binary; so the shipped configs
//! run from the repository root and from anywhere else. `output` is relative to the working
//! directory.

use std::path::{Path, PathBuf};

use cgd_expert::{ExpertConfig, ExpertError};
use cgd_sampler::{ModuleSet, SamplerConfig, SamplerError};
use cgd_scenario::Distribution;
use serde::{Deserialize, Serialize};

use crate::best_known::BestKnownConfig;
use crate::EvalError;

fn default_scenarios() -> usize {
    100
}
fn default_rollouts() -> usize {
    8
}
fn default_true() -> bool {
    true
}

/// Most scenarios an evaluation or a comparison may run.
pub const MAX_SCENARIOS: usize = 100_000;

/// One evaluation (one table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Heading of the table.
    #[serde(default)]
    pub title: String,
    /// Scenario distribution: `id`, `ood-goal` or `ood-tight`.
    pub distribution: Distribution,
    /// Seed of scenario 0; scenario `i` uses `first_seed + i`.
    #[serde(default)]
    pub first_seed: u64,
    /// Number of scenarios (the paper: 100).
    #[serde(default = "default_scenarios")]
    pub scenarios: usize,
    /// Rollouts N per query (the paper: 8); a row may override it.
    #[serde(default = "default_rollouts")]
    pub rollouts: usize,
    /// Output folder (the CLI's `--out` replaces it).
    pub output: PathBuf,
    /// `true`: queries run one at a time on one thread, so computation times are comparable.
    /// `false`: scenarios run in parallel (rayon); the times are then not meaningful.
    #[serde(default = "default_true")]
    pub timing: bool,
    /// Base sampler configuration of every student row (defaults when absent).
    #[serde(default)]
    pub sampler: Option<SamplerConfig>,
    /// Expert configuration of every expert row (defaults when absent).
    #[serde(default)]
    pub expert: Option<ExpertConfig>,
    /// The "best known" reference (docs/evaluation.md#best-known): `best_known = true`, or a
    /// `[best_known]` table whose `expert` replaces the high-effort expert's base config. Off
    /// when absent or `false`.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "crate::best_known::deserialize_option"
    )]
    pub best_known: Option<BestKnownConfig>,
    /// The table's rows, in order.
    pub rows: Vec<RowConfig>,
}

/// One row of a table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum RowConfig {
    /// The optimisation-based expert; its result is its cheapest demonstration.
    Expert {
        #[serde(default)]
        label: Option<String>,
        /// Replaces the config's `[expert]` table for this row.
        #[serde(default)]
        expert: Option<ExpertConfig>,
    },
    /// A student checkpoint through the guided sampler.
    Student {
        #[serde(default)]
        label: Option<String>,
        /// Checkpoint directory (or its `checkpoint.json`).
        checkpoint: PathBuf,
        /// Modules, comma-separated: `goal,tf,collision,qp`, `all` or `none`.
        modules: String,
        /// Denoising step (paper numbering t = N..1) at which the guides start.
        #[serde(default)]
        start_step: Option<usize>,
        /// Replaces the config's `rollouts` for this row.
        #[serde(default)]
        rollouts: Option<usize>,
        /// Replaces the config's `[sampler]` table for this row (modules, start step,
        /// rollouts and seed are then set from the row).
        #[serde(default)]
        sampler: Option<SamplerConfig>,
    },
}

impl RowConfig {
    /// The label given in the config, if any.
    pub fn label(&self) -> Option<&str> {
        match self {
            RowConfig::Expert { label, .. } | RowConfig::Student { label, .. } => label.as_deref(),
        }
    }
}

impl EvalConfig {
    /// Reads, parses and validates a config; errors name `path` and the field.
    pub fn load(path: &Path) -> Result<EvalConfig, EvalError> {
        let text =
            cgd_io::read_to_string_limited(path, cgd_io::MAX_INPUT_BYTES).map_err(|source| {
                EvalError::Io {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `path` names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<EvalConfig, EvalError> {
        let config: EvalConfig = match cgd_io::parse_toml(text, &path.display().to_string()) {
            Ok(config) => config,
            Err(e) => {
                return Err(row_error(text, path).unwrap_or_else(|| EvalError::Toml(e.to_string())))
            }
        };
        config.validate(path)?;
        Ok(config)
    }

    /// Checks every value, including that each student checkpoint exists.
    pub fn validate(&self, path: &Path) -> Result<(), EvalError> {
        let bad = |field: String, reason: String| EvalError::Config {
            path: path.to_path_buf(),
            field,
            reason,
        };
        if self.scenarios == 0 || self.scenarios > MAX_SCENARIOS {
            return Err(bad(
                "scenarios".into(),
                format!("must be in 1..={MAX_SCENARIOS}, got {}", self.scenarios),
            ));
        }
        if self.rollouts == 0 {
            return Err(bad("rollouts".into(), "must be at least 1".into()));
        }
        if self.first_seed.checked_add(self.scenarios as u64).is_none() {
            return Err(bad(
                "first_seed".into(),
                "first_seed + scenarios overflows".into(),
            ));
        }
        if self.rows.is_empty() {
            return Err(bad(
                "rows".into(),
                "at least one [[rows]] entry is needed".into(),
            ));
        }
        if let Some(sampler) = &self.sampler {
            sampler
                .validate()
                .map_err(|e| bad(sampler_field("sampler", &e), sampler_reason(&e)))?;
        }
        if let Some(expert) = &self.expert {
            expert
                .validate()
                .map_err(|e| bad(expert_field("expert", &e), e.to_string()))?;
        }
        if let Some(expert) = self.best_known.as_ref().and_then(|b| b.expert.as_ref()) {
            expert
                .validate()
                .map_err(|e| bad(expert_field("best_known.expert", &e), e.to_string()))?;
        }
        // the best known compares costs: every row must price a plan as the reference does
        if let Some(reference) = self.best_known_expert() {
            for i in 0..self.rows.len() {
                let (field, cost) = match (self.expert_config(i), self.sampler_config(i)) {
                    (Some(expert), _) => (format!("rows[{i}].expert.cost"), expert.cost),
                    (None, Some(sampler)) => (format!("rows[{i}].sampler.cost"), sampler.cost),
                    (None, None) => continue,
                };
                if cost != reference.cost {
                    return Err(bad(
                        field,
                        "differs from the best known's cost (best_known needs one cost for \
                         every row and its high-effort expert)"
                            .into(),
                    ));
                }
            }
        }
        for (i, row) in self.rows.iter().enumerate() {
            let prefix = format!("rows[{i}]");
            match row {
                RowConfig::Expert { expert, .. } => {
                    if let Some(expert) = expert {
                        expert.validate().map_err(|e| {
                            bad(expert_field(&format!("{prefix}.expert"), &e), e.to_string())
                        })?;
                    }
                }
                RowConfig::Student {
                    checkpoint,
                    modules,
                    start_step,
                    rollouts,
                    ..
                } => {
                    modules
                        .parse::<ModuleSet>()
                        .map_err(|reason| bad(format!("{prefix}.modules"), reason))?;
                    if *start_step == Some(0) {
                        return Err(bad(
                            format!("{prefix}.start_step"),
                            "denoising steps are numbered from 1 (t = N..1)".into(),
                        ));
                    }
                    if *rollouts == Some(0) {
                        return Err(bad(
                            format!("{prefix}.rollouts"),
                            "must be at least 1".into(),
                        ));
                    }
                    let source = cgd_models::CheckpointSource::resolve(checkpoint)
                        .map_err(|e| bad(format!("{prefix}.checkpoint"), e.to_string()))?;
                    let sampler = self
                        .sampler_config(i)
                        .ok_or_else(|| bad(format!("{prefix}.kind"), "not a student row".into()))?;
                    sampler.validate().map_err(|e| {
                        let field = if row_has_sampler(row) {
                            sampler_field(&format!("{prefix}.sampler"), &e)
                        } else {
                            format!("{prefix}.{}", sampler_field_name(&e))
                        };
                        bad(field, sampler_reason(&e))
                    })?;
                    check_row_against_checkpoint(&source, &sampler)
                        .map_err(|(field, reason)| bad(format!("{prefix}.{field}"), reason))?;
                }
            }
        }
        Ok(())
    }

    /// The sampler configuration of student row `index` (without the per-query seed), or
    /// `None` for an expert row, an out-of-range index or an unparsable module list.
    pub fn sampler_config(&self, index: usize) -> Option<SamplerConfig> {
        match self.rows.get(index)? {
            RowConfig::Expert { .. } => None,
            RowConfig::Student {
                modules,
                start_step,
                rollouts,
                sampler,
                ..
            } => {
                let modules: ModuleSet = modules.parse().ok()?;
                let base = sampler
                    .clone()
                    .or_else(|| self.sampler.clone())
                    .unwrap_or_default();
                let mut config = base.with_modules(modules, *start_step);
                config.rollouts = rollouts.unwrap_or(self.rollouts);
                Some(config)
            }
        }
    }

    /// The expert configuration of expert row `index` (`None` for a student row).
    pub fn expert_config(&self, index: usize) -> Option<ExpertConfig> {
        match self.rows.get(index)? {
            RowConfig::Expert { expert, .. } => Some(
                expert
                    .clone()
                    .or_else(|| self.expert.clone())
                    .unwrap_or_default(),
            ),
            RowConfig::Student { .. } => None,
        }
    }

    /// The high-effort expert's base config when the best known reference is on: the
    /// `[best_known]` table's `expert`, else the config's `[expert]`, else the defaults.
    pub fn best_known_expert(&self) -> Option<ExpertConfig> {
        let best_known = self.best_known.as_ref()?;
        Some(
            best_known
                .expert
                .clone()
                .or_else(|| self.expert.clone())
                .unwrap_or_default(),
        )
    }

    /// Seed of scenario `index` (also the sampler's noise seed for that query).
    pub fn scenario_seed(&self, index: usize) -> u64 {
        self.first_seed + index as u64
    }
}

/// When the whole file fails to parse, the first `[[rows]]` entry that fails on its own, as
/// an error naming `rows[i]` (the TOML parser only points at the array of rows).
fn row_error(text: &str, path: &Path) -> Option<EvalError> {
    let table: toml::Table = toml::from_str(text).ok()?;
    let rows = table.get("rows")?.as_array()?;
    rows.iter().enumerate().find_map(|(i, row)| {
        RowConfig::deserialize(row.clone())
            .err()
            .map(|e| EvalError::Config {
                path: path.to_path_buf(),
                field: format!("rows[{i}]"),
                reason: e.message().trim_end().to_string(),
            })
    })
}

/// What a row asks of its student that the checkpoint (read from its `checkpoint.json`, the
/// weights are not loaded here) cannot do: DDPM-only settings for an MLP, a start step
/// beyond the DDPM's denoising steps. The error is the row's field and the reason.
fn check_row_against_checkpoint(
    source: &cgd_models::CheckpointSource,
    sampler: &SamplerConfig,
) -> Result<(), (String, String)> {
    let meta = source
        .meta()
        .map_err(|e| ("checkpoint".to_string(), e.to_string()))?;
    let start = [
        sampler.goal_conditioning.start_step,
        sampler.tf_guide.start_step,
        sampler.collision_guide.start_step,
    ]
    .into_iter()
    .flatten()
    .max();
    match meta.student_kind {
        cgd_models::StudentKind::Mlp => {
            let given = [
                ("start_step", start.is_some()),
                ("sampler.inference_steps", sampler.inference_steps.is_some()),
                (
                    "sampler.inference_scheduler",
                    sampler.inference_scheduler.is_some(),
                ),
            ];
            if let Some((field, _)) = given.iter().find(|(_, g)| *g) {
                return Err((
                    field.to_string(),
                    "applies to a DDPM student only; this checkpoint is an MLP".into(),
                ));
            }
        }
        cgd_models::StudentKind::Ddpm => {
            let steps = sampler
                .inference_steps
                .unwrap_or(meta.scheduler.num_inference_steps);
            if let Some(k) = start.filter(|&k| k > steps) {
                return Err((
                    "start_step".into(),
                    format!("{k} is beyond the student's {steps} denoising steps (t = {steps}..1)"),
                ));
            }
        }
    }
    Ok(())
}

fn row_has_sampler(row: &RowConfig) -> bool {
    matches!(
        row,
        RowConfig::Student {
            sampler: Some(_),
            ..
        }
    )
}

fn sampler_field_name(e: &SamplerError) -> String {
    match e {
        SamplerError::Config { field, .. } => field.clone(),
        _ => "sampler".into(),
    }
}

fn sampler_field(prefix: &str, e: &SamplerError) -> String {
    match e {
        SamplerError::Config { field, .. } => format!("{prefix}.{field}"),
        _ => prefix.to_string(),
    }
}

fn sampler_reason(e: &SamplerError) -> String {
    match e {
        SamplerError::Config { reason, .. } => reason.clone(),
        other => other.to_string(),
    }
}

fn expert_field(prefix: &str, e: &ExpertError) -> String {
    match e {
        ExpertError::Config { field, .. } => format!("{prefix}.{field}"),
        ExpertError::Infeasible { .. } => prefix.to_string(),
    }
}
