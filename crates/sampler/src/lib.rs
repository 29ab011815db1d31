//! The constraint-guided sampler (the paper's Algorithm 1): N rollouts of a student, the DDPM's
//! own denoising steps interleaved with goal conditioning, the t_f guide and the
//! collision-avoidance guide (each switchable and started at a chosen denoising step), then the
//! minimum-deviation QP — by default the safe QP, which also keeps every segment beyond a
//! separating plane from every obstacle and certifies the result — the metrics of every
//! rollout and best-of-N selection. The MLP student goes through the same modules without a
//! denoising loop.
//!
//! One file, though over 600 lines, for now: the config, the results and `plan()` share the
//! planner's private state; the restructuring issue (#13) splits them.
//!
//! Data flow: scenario → observation → student → guided sampler → trajectories → metrics.

pub mod envelope;
pub mod guides;
mod plan_file;
pub mod qp;

use std::time::Instant;

use cgd_metrics::{evaluate, select_best, CostConfig, Evaluation};
use cgd_models::{DdpmSchedulerConfig, ModelError, SchedulerKind, Student, ACTION_DIM};
use cgd_safety::{Certificate, PlaneFinder};
use cgd_scenario::{observation, Scenario};
use cgd_trajectory::{Action, Limits, Trajectory};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use envelope::ObservationEnvelope;
pub use guides::{CollisionGuideConfig, TfGuide, TfGuideConfig};
pub use qp::{MinimumDeviationQp, QpConfig, QpOutcome};

/// Errors of the sampler.
#[derive(Debug, thiserror::Error)]
pub enum SamplerError {
    #[error("student: {0}")]
    Model(#[from] ModelError),
    #[error("QP solver: {0}")]
    Qp(String),
    #[error("sampler config: field `{field}`: {reason}")]
    Config { field: String, reason: String },
    #[error("{0}")]
    Envelope(String),
}

/// A module's switch and the denoising step at which it starts. Steps are counted as in the
/// paper: `t = N, …, 1` (N = the student's inference steps); a module with `start_step = K`
/// acts on every step with `t <= K`. `None` means from the first step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModuleSwitch {
    pub enabled: bool,
    pub start_step: Option<usize>,
}

impl Default for ModuleSwitch {
    fn default() -> Self {
        Self {
            enabled: true,
            start_step: None,
        }
    }
}

impl ModuleSwitch {
    pub fn off() -> Self {
        Self {
            enabled: false,
            start_step: None,
        }
    }
    /// Whether the module acts at denoising step `t` (paper numbering) of `n_steps`.
    pub fn active_at(&self, t: usize, n_steps: usize) -> bool {
        self.enabled && t <= self.start_step.unwrap_or(n_steps)
    }
}

/// Which modules run, as written on the command line (`goal,tf,collision,qp`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModuleSet {
    pub goal: bool,
    pub tf: bool,
    pub collision: bool,
    pub qp: bool,
    /// The safe QP: the QP's rows also keep every segment beyond a separating plane from
    /// every obstacle, and a solved rollout carries those planes as its certificate. Acts
    /// only with `qp`.
    #[serde(default)]
    pub safe: bool,
}

impl ModuleSet {
    pub const ALL: ModuleSet = ModuleSet {
        goal: true,
        tf: true,
        collision: true,
        qp: true,
        safe: true,
    };
    pub const NONE: ModuleSet = ModuleSet {
        goal: false,
        tf: false,
        collision: false,
        qp: false,
        safe: false,
    };
    pub fn label(&self) -> String {
        let names: Vec<&str> = [
            (self.goal, "goal"),
            (self.tf, "tf"),
            (self.collision, "collision"),
            (self.qp, "qp"),
            (self.safe, "safe"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, n)| *n)
        .collect();
        if names.is_empty() {
            "none".into()
        } else {
            names.join(",")
        }
    }
}

impl std::str::FromStr for ModuleSet {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut set = ModuleSet::NONE;
        for name in s.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "goal" => set.goal = true,
                "tf" => set.tf = true,
                "collision" => set.collision = true,
                "qp" => set.qp = true,
                "safe" => set.safe = true,
                "all" => set = ModuleSet::ALL,
                "none" => {}
                other => {
                    return Err(format!(
                        "unknown module `{other}` (expected goal, tf, collision, qp, safe, all or none)"
                    ))
                }
            }
        }
        if set.safe && !set.qp {
            return Err("module `safe` adds rows to the QP: list `qp` with it".into());
        }
        Ok(set)
    }
}

/// The safe QP's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafeConfig {
    pub enabled: bool,
    /// How far beyond its plane every Bézier point must stay inside the QP (m); it only has
    /// to exceed the solver's tolerance, the UAV's radius is already in the inflated box.
    pub margin_m: f64,
    /// Samples per segment of the swept box that chooses each plane's normal (the offset is
    /// then exact).
    pub sweep_samples_per_segment: usize,
}

impl Default for SafeConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            margin_m: 0.005,
            sweep_samples_per_segment: 4,
        }
    }
}

/// Most rollouts per query (each holds a trajectory, its metrics and QP work: a cap keeps a
/// mistyped count from eating the machine's memory).
pub const MAX_ROLLOUTS: usize = 1024;

/// Most denoising steps per query a config may ask for.
pub const MAX_INFERENCE_STEPS: usize = 1000;

/// Everything the sampler does, defaults in one place.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// N: trajectories per query (DDPM: independent noise; MLP: its heads, at most).
    pub rollouts: usize,
    /// Seed of the DDPM's noise (`cgd eval` offsets each query's scenario seed by it).
    pub seed: u64,
    pub goal_conditioning: ModuleSwitch,
    pub tf_guide: ModuleSwitch,
    pub collision_guide: ModuleSwitch,
    pub qp_enabled: bool,
    /// The safe QP (acts only with `qp_enabled`).
    pub safe: SafeConfig,
    pub tf: TfGuideConfig,
    pub collision: CollisionGuideConfig,
    pub qp: QpConfig,
    pub cost: CostConfig,
    /// DDPM students only (an MLP ignores it): denoising steps per query instead of the
    /// checkpoint's (at most its number of train timesteps).
    pub inference_steps: Option<usize>,
    /// DDPM students only: `ddpm` or `ddim` sampling instead of the checkpoint's.
    pub inference_scheduler: Option<SchedulerKind>,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            rollouts: 8,
            seed: 0,
            goal_conditioning: ModuleSwitch::default(),
            tf_guide: ModuleSwitch::default(),
            collision_guide: ModuleSwitch::default(),
            qp_enabled: true,
            safe: SafeConfig::default(),
            tf: TfGuideConfig::default(),
            collision: CollisionGuideConfig::default(),
            qp: QpConfig::default(),
            cost: CostConfig::default(),
            inference_steps: None,
            inference_scheduler: None,
        }
    }
}

/// The start step `cgd sample` and the Python planner guide a DDPM from when none is given:
/// the last step, the evaluation's best (EVALUATION.md: Table III's best start step).
pub const RECOMMENDED_START_STEP: usize = 1;

/// The guides' start step for a student of `kind`: `start_step` when given, none (every step,
/// the paper's setting) for `all_steps`, else [`RECOMMENDED_START_STEP`] for a DDPM and none
/// for an MLP. `Err` for `all_steps` asked of an MLP, which has no denoising steps.
pub fn start_step_for(
    kind: cgd_models::StudentKind,
    start_step: Option<usize>,
    all_steps: bool,
) -> Result<Option<usize>, &'static str> {
    let is_ddpm = kind == cgd_models::StudentKind::Ddpm;
    match (start_step, all_steps) {
        (Some(step), _) => Ok(Some(step)),
        (None, true) if !is_ddpm => Err("an MLP has no denoising steps"),
        (None, true) => Ok(None),
        (None, false) => Ok(is_ddpm.then_some(RECOMMENDED_START_STEP)),
    }
}

impl SamplerConfig {
    /// Switches modules on and off; `start_step` (paper numbering) applies to the three guides.
    pub fn with_modules(mut self, modules: ModuleSet, start_step: Option<usize>) -> Self {
        let switch = |on: bool| ModuleSwitch {
            enabled: on,
            start_step,
        };
        self.goal_conditioning = switch(modules.goal);
        self.tf_guide = switch(modules.tf);
        self.collision_guide = switch(modules.collision);
        self.qp_enabled = modules.qp;
        self.safe.enabled = modules.safe;
        self
    }

    pub fn modules(&self) -> ModuleSet {
        ModuleSet {
            goal: self.goal_conditioning.enabled,
            tf: self.tf_guide.enabled,
            collision: self.collision_guide.enabled,
            qp: self.qp_enabled,
            safe: self.safe.enabled,
        }
    }

    pub fn validate(&self) -> Result<(), SamplerError> {
        let bad = |field: &str, reason: &str| {
            Err(SamplerError::Config {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if self.rollouts == 0 || self.rollouts > MAX_ROLLOUTS {
            return Err(SamplerError::Config {
                field: "rollouts".into(),
                reason: format!("must be in 1..={MAX_ROLLOUTS}, got {}", self.rollouts),
            });
        }
        if let Some(steps) = self.inference_steps {
            if steps == 0 || steps > MAX_INFERENCE_STEPS {
                return Err(SamplerError::Config {
                    field: "inference_steps".into(),
                    reason: format!("must be in 1..={MAX_INFERENCE_STEPS}, got {steps}"),
                });
            }
        }
        if !(self.tf.step_size_s >= 0.0 && self.tf.step_size_s <= 1e3) {
            return bad("tf.step_size_s", "must be in [0, 1000] s");
        }
        if self.tf.iterations > 1000 {
            return bad("tf.iterations", "must be at most 1000");
        }
        if !(self.tf.min_t_final_s > 0.0
            && self.tf.max_t_final_s > self.tf.min_t_final_s
            && self.tf.max_t_final_s <= cgd_metrics::plan::MAX_T_FINAL_S)
        {
            return bad(
                "tf.min_t_final_s",
                "need 0 < min_t_final_s < max_t_final_s <= 600 s",
            );
        }
        if !(self.collision.alpha_obst >= 0.0 && self.collision.alpha_obst <= 1e3) {
            return bad("collision.alpha_obst", "must be in [0, 1000] m²");
        }
        if !(self.collision.max_push_m > 0.0 && self.collision.max_push_m <= 100.0) {
            return bad("collision.max_push_m", "must be in (0, 100] m");
        }
        let radius = self.collision.influence_radius_m;
        if radius.is_nan() || radius <= 0.0 {
            return bad(
                "collision.influence_radius_m",
                "must be positive (inf pushes every point)",
            );
        }
        if !(self.qp.limit_margin >= 0.0 && self.qp.limit_margin < 1.0) {
            return bad("qp.limit_margin", "must be in [0, 1)");
        }
        if self.qp.max_t_final_raises > 100 || self.qp.safe_t_final_lowerings > 100 {
            return bad(
                "qp.max_t_final_raises",
                "max_t_final_raises and safe_t_final_lowerings must be at most 100",
            );
        }
        if self.safe.sweep_samples_per_segment > 10_000 {
            return bad("safe.sweep_samples_per_segment", "must be at most 10000");
        }
        if !(self.safe.margin_m.is_finite() && self.safe.margin_m > 0.0 && self.safe.margin_m < 1.0)
        {
            return bad("safe.margin_m", "must be in (0, 1) m");
        }
        if self.safe.sweep_samples_per_segment == 0 {
            return bad("safe.sweep_samples_per_segment", "must be at least 1");
        }
        if self.safe.enabled && !self.qp_enabled {
            return bad(
                "safe.enabled",
                "the safe QP adds rows to the QP: enable qp too",
            );
        }
        if !(self.qp.t_final_raise_factor > 1.0 && self.qp.t_final_raise_factor <= 10.0) {
            return bad("qp.t_final_raise_factor", "must be in (1, 10]");
        }
        let weights = [
            ("qp.position_weight", self.qp.position_weight),
            ("qp.final_position_weight", self.qp.final_position_weight),
            ("qp.yaw_weight", self.qp.yaw_weight),
        ];
        if let Some((field, _)) = weights.iter().find(|(_, w)| !(*w > 0.0 && *w <= 1e12)) {
            return bad(
                field,
                "Q must be positive definite: every weight in (0, 1e12]",
            );
        }
        for (field, switch) in [
            ("goal_conditioning.start_step", self.goal_conditioning),
            ("tf_guide.start_step", self.tf_guide),
            ("collision_guide.start_step", self.collision_guide),
        ] {
            if switch.start_step == Some(0) {
                return bad(field, "denoising steps are numbered from 1");
            }
        }
        Ok(())
    }
}

/// What happened to one rollout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "detail")]
pub enum RolloutStatus {
    Ok,
    /// The network produced NaN or infinity.
    NonFinite(String),
    /// No t_f within the allowed raises made the QP feasible, or the solver failed.
    QpFailed(String),
    /// The safe QP found no plan beyond separating planes (the dynamic-limits QP's answer is
    /// kept, judged by the exact collision test, and carries no certificate).
    Uncertified(String),
}

/// One of the N trajectories of a query.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub action: Action,
    pub trajectory: Option<Trajectory>,
    pub evaluation: Option<Evaluation>,
    pub status: RolloutStatus,
    /// How often the QP raised t_f for this rollout.
    pub t_final_raises: usize,
    /// The safe QP's planes, when it solved: the rollout is collision-free by construction
    /// relative to the scenario's (predicted) obstacle paths.
    pub certificate: Option<Certificate>,
}

/// Wall time of each module over one whole query (ms).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModuleTiming {
    pub network_ms: f64,
    pub goal_ms: f64,
    pub tf_guide_ms: f64,
    pub collision_guide_ms: f64,
    pub qp_ms: f64,
    pub metrics_ms: f64,
    pub total_ms: f64,
}

/// The outcome of a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    /// The chosen rollout is collision-free and within every limit.
    Feasible,
    /// No rollout is both: the chosen one is the best infeasible, kept apart and marked.
    NoFeasibleRollout,
    /// Every rollout was non-finite: there is no trajectory at all.
    NetworkFailure,
}

/// The result of one query.
#[derive(Clone, Debug)]
pub struct Plan {
    pub rollouts: Vec<Rollout>,
    /// Index of the chosen rollout (best of N), if any rollout has a trajectory.
    pub best: Option<usize>,
    pub status: PlanStatus,
    pub timing: ModuleTiming,
    /// Out-of-training-range fields and other notes.
    pub warnings: Vec<String>,
}

impl Plan {
    pub fn best_rollout(&self) -> Option<&Rollout> {
        self.best.map(|i| &self.rollouts[i])
    }
    pub fn best_evaluation(&self) -> Option<&Evaluation> {
        self.best_rollout().and_then(|r| r.evaluation.as_ref())
    }
}

/// The planner a robot's code keeps: built once from a student, then `plan` per query.
pub struct Planner {
    student: Student,
    config: SamplerConfig,
    envelope: Option<ObservationEnvelope>,
    rng: ChaCha8Rng,
    qp: Option<MinimumDeviationQp>,
    /// The safe QP, laid out for one limit set and obstacle count.
    safe_qp: Option<MinimumDeviationQp>,
    tf_guide: Option<(Limits, TfGuide)>,
    physical: Vec<f32>,
    actions: Vec<Action>,
    /// The DDPM checkpoint's own scheduler, which `inference_*` overrides start from.
    trained_scheduler: Option<DdpmSchedulerConfig>,
    /// What loading the checkpoint found lacking (no envelope, no weight hashes).
    load_warnings: Vec<String>,
}

impl Planner {
    pub fn new(student: Student, config: SamplerConfig) -> Result<Self, SamplerError> {
        config.validate()?;
        let trained_scheduler = match &student {
            Student::Ddpm(policy) => Some(policy.scheduler().config().clone()),
            Student::Mlp(_) => None,
        };
        let mut planner = Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            student,
            config,
            envelope: None,
            qp: None,
            safe_qp: None,
            tf_guide: None,
            physical: Vec::new(),
            actions: Vec::new(),
            trained_scheduler,
            load_warnings: Vec::new(),
        };
        planner.apply_inference_schedule()?;
        planner.check_against_student()?;
        Ok(planner)
    }

    /// Refuses what the student cannot do: DDPM-only settings (inference steps or scheduler,
    /// a guide's start step) for an MLP, and a start step beyond the DDPM's denoising steps.
    fn check_against_student(&self) -> Result<(), SamplerError> {
        let switches = [
            (
                "goal_conditioning.start_step",
                self.config.goal_conditioning,
            ),
            ("tf_guide.start_step", self.config.tf_guide),
            ("collision_guide.start_step", self.config.collision_guide),
        ];
        match &self.student {
            Student::Mlp(_) => {
                let ddpm_only = [
                    ("inference_steps", self.config.inference_steps.is_some()),
                    (
                        "inference_scheduler",
                        self.config.inference_scheduler.is_some(),
                    ),
                ]
                .into_iter()
                .chain(switches.iter().map(|(f, s)| (*f, s.start_step.is_some())));
                for (field, given) in ddpm_only {
                    if given {
                        return Err(SamplerError::Config {
                            field: field.into(),
                            reason: "applies to a DDPM student only; this checkpoint is an MLP \
                                     (one network pass, no denoising steps)"
                                .into(),
                        });
                    }
                }
            }
            Student::Ddpm(policy) => {
                let n = policy.inference_steps();
                for (field, switch) in switches {
                    if let Some(k) = switch.start_step.filter(|&k| k > n) {
                        return Err(SamplerError::Config {
                            field: field.into(),
                            reason: format!(
                                "{k} is beyond the student's {n} denoising steps (t = {n}..1)"
                            ),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Gives a DDPM student the inference schedule the config asks for (the checkpoint's
    /// where it asks for nothing).
    fn apply_inference_schedule(&mut self) -> Result<(), SamplerError> {
        let (Student::Ddpm(policy), Some(trained)) = (&self.student, &self.trained_scheduler)
        else {
            return Ok(());
        };
        let mut wanted = trained.clone();
        if let Some(steps) = self.config.inference_steps {
            wanted.num_inference_steps = steps;
        }
        if let Some(kind) = self.config.inference_scheduler {
            wanted.kind = kind;
        }
        if &wanted != policy.scheduler().config() {
            let policy =
                policy
                    .clone()
                    .with_scheduler(&wanted)
                    .map_err(|e| SamplerError::Config {
                        field: "inference_steps".into(),
                        reason: e.to_string(),
                    })?;
            self.student = Student::Ddpm(policy);
        }
        Ok(())
    }

    /// Loads the student of a checkpoint reference (a directory, its checkpoint.json, or a
    /// shipped name: [`cgd_models::CheckpointSource::resolve`]) and its training envelope.
    pub fn from_checkpoint(
        checkpoint: &std::path::Path,
        config: SamplerConfig,
        device: &cgd_models::Device,
    ) -> Result<Self, SamplerError> {
        let source = cgd_models::CheckpointSource::resolve(checkpoint)?;
        Self::from_source(&source, config, device)
    }

    /// Loads the student of a resolved checkpoint and the training envelope recorded beside it.
    pub fn from_source(
        source: &cgd_models::CheckpointSource,
        config: SamplerConfig,
        device: &cgd_models::Device,
    ) -> Result<Self, SamplerError> {
        let (student, meta) = source.load_student_with_meta(device)?;
        let envelope = envelope::read_envelope(source).map_err(SamplerError::Envelope)?;
        let mut load_warnings = Vec::new();
        if envelope.is_none() {
            load_warnings.push(format!(
                "{}: missing: out-of-distribution warnings are off for this checkpoint",
                source.file_path(envelope::ENVELOPE_FILE).display()
            ));
        }
        if meta.files.unhashed() {
            load_warnings.push(format!(
                "{}: records no SHA-256 of its weight files (an older checkpoint): their \
                 integrity is not checked",
                source.json_path().display()
            ));
        }
        let mut planner = Self::new(student, config)?.with_envelope(envelope);
        planner.load_warnings = load_warnings;
        Ok(planner)
    }

    /// What loading the checkpoint found lacking: no training envelope (out-of-distribution
    /// warnings are off), no recorded weight hashes (integrity unchecked).
    pub fn load_warnings(&self) -> &[String] {
        &self.load_warnings
    }

    /// Attaches the checkpoint's training envelope (for out-of-range warnings).
    pub fn with_envelope(mut self, envelope: Option<ObservationEnvelope>) -> Self {
        self.envelope = envelope;
        self
    }

    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }
    pub fn student(&self) -> &Student {
        &self.student
    }

    /// Replaces the configuration (modules, start steps, rollouts); the student is kept.
    pub fn set_config(&mut self, config: SamplerConfig) -> Result<(), SamplerError> {
        config.validate()?;
        if config.qp != self.config.qp {
            self.qp = None;
            self.safe_qp = None;
        }
        if config.tf != self.config.tf {
            self.tf_guide = None;
        }
        self.config = config;
        self.apply_inference_schedule()?;
        self.check_against_student()
    }

    /// Plans with the noise stream reset to `seed` (reproducible per query).
    pub fn plan_seeded(&mut self, scenario: &Scenario, seed: u64) -> Result<Plan, SamplerError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.plan(scenario)
    }

    /// One whole query: every rollout, every module, metrics and selection.
    pub fn plan(&mut self, scenario: &Scenario) -> Result<Plan, SamplerError> {
        let started = Instant::now();
        let mut timing = ModuleTiming::default();
        let observation = observation(scenario);
        let mut warnings = self
            .envelope
            .as_ref()
            .map(|e| e.check(&observation))
            .unwrap_or_default();
        let observation_f32: Vec<f32> = observation.iter().map(|&v| v as f32).collect();
        let normalizer = self.student.normalizer().clone();
        let observation_normalized = normalizer.normalize_observation(&observation_f32)?;
        let goal_m = cgd_models::layout::observation_goal_m(&observation_f32);
        self.ensure_modules(&scenario.limits, scenario.obstacles.len());

        let config = self.config.clone();
        let mut non_finite = Vec::new();
        match &self.student {
            Student::Ddpm(policy) => {
                let n_steps = policy.inference_steps();
                let t0 = Instant::now();
                let mut state =
                    policy.begin(&observation_normalized, config.rollouts, &mut self.rng);
                timing.network_ms += ms(t0);
                for k in 0..n_steps {
                    let t_paper = n_steps - k;
                    let t0 = Instant::now();
                    let stepped = policy.step(&mut state, k, &mut self.rng);
                    timing.network_ms += ms(t0);
                    if let Err(e) = stepped {
                        // Never continue from a step the network could not make: every
                        // rollout of this query is marked non-finite.
                        warnings.push(format!("denoising step {t_paper}: {e}"));
                        state.x.fill(f32::NAN);
                        break;
                    }
                    let goal_on = config.goal_conditioning.active_at(t_paper, n_steps);
                    let tf_on = config.tf_guide.active_at(t_paper, n_steps);
                    let collision_on = config.collision_guide.active_at(t_paper, n_steps);
                    if goal_on || tf_on || collision_on {
                        to_actions(
                            &normalizer,
                            goal_m,
                            &state.x,
                            &mut self.physical,
                            &mut self.actions,
                        )?;
                        let last = k + 1 == n_steps;
                        apply_guides(
                            &mut self.actions,
                            self.tf_guide.as_mut().map(|(_, g)| g),
                            &config,
                            scenario,
                            goal_on,
                            tf_on,
                            collision_on,
                            last,
                            &mut timing,
                        );
                        from_actions(&normalizer, goal_m, &self.actions, &mut state.x)?;
                    }
                }
                to_actions(
                    &normalizer,
                    goal_m,
                    &state.x,
                    &mut self.physical,
                    &mut self.actions,
                )?;
            }
            Student::Mlp(policy) => {
                let t0 = Instant::now();
                let heads = policy.predict(&observation_normalized)?;
                timing.network_ms += ms(t0);
                let keep = config.rollouts.min(policy.heads()) * ACTION_DIM;
                to_actions(
                    &normalizer,
                    goal_m,
                    &heads[..keep],
                    &mut self.physical,
                    &mut self.actions,
                )?;
                let modules = config.modules();
                apply_guides(
                    &mut self.actions,
                    self.tf_guide.as_mut().map(|(_, g)| g),
                    &config,
                    scenario,
                    modules.goal,
                    modules.tf,
                    modules.collision,
                    false,
                    &mut timing,
                );
            }
        }
        for (i, a) in self.actions.iter().enumerate() {
            if !action_is_finite(a) {
                non_finite.push(i);
            }
        }

        // QP (safe, then the dynamic limits alone where it finds nothing), metrics.
        let plane_finder = (config.qp_enabled && config.safe.enabled).then(|| {
            PlaneFinder::new(
                &scenario.obstacles,
                config.safe.sweep_samples_per_segment,
                config.safe.margin_m,
            )
        });
        let mut rollouts = Vec::with_capacity(self.actions.len());
        for (i, action) in self.actions.iter().enumerate() {
            if non_finite.contains(&i) {
                rollouts.push(Rollout {
                    action: *action,
                    trajectory: None,
                    evaluation: None,
                    status: RolloutStatus::NonFinite(
                        "the network produced a non-finite value".into(),
                    ),
                    t_final_raises: 0,
                    certificate: None,
                });
                continue;
            }
            let mut action = *action;
            action.t_final_s = action
                .t_final_s
                .clamp(config.tf.min_t_final_s, config.tf.max_t_final_s);
            let mut status = RolloutStatus::Ok;
            let mut raises = 0;
            let mut certificate = None;
            if config.qp_enabled {
                let t0 = Instant::now();
                let mut uncertified = None;
                if let (Some(qp), Some(finder)) = (self.safe_qp.as_mut(), plane_finder.as_ref()) {
                    let outcome = qp.project_safe(&scenario.start, &action, finder)?;
                    if outcome.feasible {
                        raises = outcome.t_final_raises;
                        action = outcome.action;
                        certificate = outcome.certificate;
                    } else {
                        uncertified = Some(format!(
                            "no plan beyond separating planes after {} t_f raises (last status {}); \
                             the dynamic-limits QP's answer is kept, uncertified",
                            outcome.t_final_raises, outcome.solver_status
                        ));
                    }
                }
                let needs_plain_qp = certificate.is_none();
                if let (true, Some(qp)) = (needs_plain_qp, self.qp.as_mut()) {
                    let outcome = qp.project(&scenario.start, &action)?;
                    raises = outcome.t_final_raises;
                    if outcome.feasible {
                        action = outcome.action;
                        if let Some(reason) = uncertified {
                            status = RolloutStatus::Uncertified(reason);
                        }
                    } else {
                        status = RolloutStatus::QpFailed(format!(
                            "no feasible QP after {} t_f raises (last status {})",
                            outcome.t_final_raises, outcome.solver_status
                        ));
                    }
                }
                timing.qp_ms += ms(t0);
            }
            let t0 = Instant::now();
            let trajectory = Trajectory::from_action(&scenario.start, &action).ok();
            let evaluation = trajectory
                .as_ref()
                .map(|t| evaluate(t, scenario, &config.cost));
            timing.metrics_ms += ms(t0);
            rollouts.push(Rollout {
                action,
                trajectory,
                evaluation,
                status,
                t_final_raises: raises,
                certificate,
            });
        }
        let evaluated: Vec<(usize, Evaluation)> = rollouts
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.evaluation.map(|e| (i, e)))
            .collect();
        let evaluations: Vec<Evaluation> = evaluated.iter().map(|(_, e)| *e).collect();
        let best = select_best(&evaluations).map(|k| evaluated[k].0);
        let status = match best.and_then(|i| rollouts[i].evaluation) {
            None => PlanStatus::NetworkFailure,
            Some(e) if e.is_feasible() => PlanStatus::Feasible,
            Some(_) => PlanStatus::NoFeasibleRollout,
        };
        if !non_finite.is_empty() {
            warnings.push(format!(
                "{} of {} rollouts were non-finite (NaN or infinity from the network)",
                non_finite.len(),
                rollouts.len()
            ));
        }
        timing.total_ms = ms(started);
        Ok(Plan {
            rollouts,
            best,
            status,
            timing,
            warnings,
        })
    }

    fn ensure_modules(&mut self, limits: &Limits, obstacles: usize) {
        if self.qp.as_ref().map(|q| q.limits()) != Some(limits) {
            self.qp = Some(MinimumDeviationQp::new(self.config.qp.clone(), limits));
        }
        let safe_layout = self.safe_qp.as_ref().map(|q| (*q.limits(), q.obstacles()));
        if safe_layout != Some((*limits, obstacles)) {
            self.safe_qp = Some(MinimumDeviationQp::with_planes(
                self.config.qp.clone(),
                limits,
                obstacles,
            ));
        }
        if self.tf_guide.as_ref().map(|(l, _)| l) != Some(limits) {
            self.tf_guide = Some((*limits, TfGuide::new(self.config.tf.clone(), limits)));
        }
    }
}

/// Goal → t_f guide → collision guide → goal again (except after the last step).
#[allow(clippy::too_many_arguments)]
fn apply_guides(
    actions: &mut [Action],
    tf_guide: Option<&mut TfGuide>,
    config: &SamplerConfig,
    scenario: &Scenario,
    goal_on: bool,
    tf_on: bool,
    collision_on: bool,
    last_step: bool,
    timing: &mut ModuleTiming,
) {
    if goal_on {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::condition_on_goal(a, &scenario.goal);
        }
        timing.goal_ms += ms(t0);
    }
    if tf_on {
        let t0 = Instant::now();
        if let Some(guide) = tf_guide {
            for a in actions.iter_mut().filter(|a| action_is_finite(a)) {
                a.t_final_s = a
                    .t_final_s
                    .clamp(config.tf.min_t_final_s, config.tf.max_t_final_s);
                guide.apply(&scenario.start, a);
            }
        }
        timing.tf_guide_ms += ms(t0);
    }
    if collision_on {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::push_from_obstacle(a, scenario, &config.collision);
        }
        timing.collision_guide_ms += ms(t0);
    }
    if goal_on && !last_step {
        let t0 = Instant::now();
        for a in actions.iter_mut() {
            guides::condition_on_goal(a, &scenario.goal);
        }
        timing.goal_ms += ms(t0);
    }
}

fn ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn action_is_finite(a: &Action) -> bool {
    a.to_flat().iter().all(|v| v.is_finite())
}

/// Normalised rows (f32) of one query (goal in m) → physical actions, reusing buffers.
fn to_actions(
    normalizer: &cgd_models::Normalizer,
    goal_m: [f32; 3],
    normalized: &[f32],
    physical: &mut Vec<f32>,
    actions: &mut Vec<Action>,
) -> Result<(), SamplerError> {
    physical.clear();
    physical.extend_from_slice(normalized);
    normalizer.denormalize_action_in_place(physical, goal_m)?;
    actions.clear();
    for row in physical.chunks_exact(ACTION_DIM) {
        let flat: Vec<f64> = row.iter().map(|&v| v as f64).collect();
        actions.push(Action::from_flat(&flat).map_err(|e| SamplerError::Qp(e.to_string()))?);
    }
    Ok(())
}

/// Physical actions of one query (goal in m) → normalised rows (f32), in place.
fn from_actions(
    normalizer: &cgd_models::Normalizer,
    goal_m: [f32; 3],
    actions: &[Action],
    normalized: &mut [f32],
) -> Result<(), SamplerError> {
    for (row, a) in normalized.chunks_exact_mut(ACTION_DIM).zip(actions) {
        for (dst, src) in row.iter_mut().zip(a.to_flat()) {
            *dst = src as f32;
        }
    }
    normalizer.normalize_action_in_place(normalized, goal_m)?;
    Ok(())
}

#[cfg(test)]
mod tests;
