//! What the sampler does, defaults in one place: the module switches and their start steps,
//! the guides', QP's, safe QP's and cost's settings, the DDPM's inference schedule, and the
//! checks that refuse a config naming the field.

use cgd_metrics::CostConfig;
use cgd_models::SchedulerKind;
use serde::{Deserialize, Serialize};

use crate::{CollisionGuideConfig, QpConfig, SamplerError, TfGuideConfig};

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
        if s.split(',').all(|n| n.trim().is_empty()) {
            return Err("no module listed: write `none` for no module, `all` for every one".into());
        }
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
    /// Worker threads for one query's rollouts: the DDPM's denoising network, the QP and the
    /// metrics (1: all on the calling thread, as the tables are timed; at most 64). The plans
    /// are the same for any number.
    pub threads: usize,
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
            threads: 1,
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
        if let Err(e) = self.cost.validate() {
            return Err(SamplerError::Config {
                field: format!("cost.{}", e.field),
                reason: e.reason,
            });
        }
        if self.threads == 0 || self.threads > 64 {
            return bad("threads", "must be in 1..=64");
        }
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
        if self.qp.max_t_final_raises > 100
            || self.qp.safe_t_final_lowerings > 100
            || self.qp.t_final_shortenings > 100
        {
            return bad(
                "qp.max_t_final_raises",
                "max_t_final_raises, safe_t_final_lowerings and t_final_shortenings must be at \
                 most 100",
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
