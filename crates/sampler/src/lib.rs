//! The constraint-guided sampler (the paper's Algorithm 1): N rollouts of a student, the DDPM's
//! own denoising steps interleaved with goal conditioning, the t_f guide and the
//! collision-avoidance guide (each switchable and started at a chosen denoising step), then the
//! minimum-deviation QP — by default the safe QP, which also keeps every segment beyond a
//! separating plane from every obstacle and certifies the result — the metrics of every
//! rollout and best-of-N selection. The MLP student goes through the same modules without a
//! denoising loop.
//!
//! Data flow: scenario → observation → student → guided sampler → trajectories → metrics.
//! Files: `config` (what the sampler does, defaults in one place), `broad` (the broad phase:
//! which obstacles a query plans against), `planner` (the planner and its one query), `results` (what a query returns), `guides`, `qp` (the training envelope lives with the checkpoint, in cgd-models).

mod broad;
pub mod config;
pub mod guides;
mod plan_file;
pub mod planner;
pub mod qp;
pub mod results;

pub use broad::MAX_WIDENINGS;
pub use cgd_models::ObservationEnvelope;
pub use config::{
    start_step_for, ModuleSet, ModuleSwitch, SafeConfig, SamplerConfig, MAX_INFERENCE_STEPS,
    MAX_ROLLOUTS, RECOMMENDED_START_STEP,
};
pub use guides::{CollisionGuideConfig, TfGuide, TfGuideConfig};
pub use planner::Planner;
pub use qp::{MinimumDeviationQp, QpConfig, QpOutcome};
pub use results::{ModuleTiming, Plan, PlanStatus, Rollout, RolloutStatus};

use cgd_models::ModelError;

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

#[cfg(test)]
mod tests;
