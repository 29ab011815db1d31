//! The training configuration: everything `cgd train` reads from a run config's `[train]`
//! table, with every default in one place, and its checks.

// `!(x >= y)` on floats is how these checks refuse NaN as well as the wrong side.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cgd_models::{DdpmSchedulerConfig, MlpConfig, Normalizer, UnetConfig};
use serde::{Deserialize, Serialize};

use crate::ema::EmaConfig;
use crate::error::TrainError;

/// AdamW and learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// Peak learning rate.
    pub learning_rate: f64,
    /// AdamW β1.
    pub beta_1: f32,
    /// AdamW β2.
    pub beta_2: f32,
    /// AdamW weight decay.
    pub weight_decay: f32,
    /// AdamW ε.
    pub epsilon: f32,
    /// Linear warm-up steps, then cosine decay to zero at the last step.
    pub warmup_steps: u64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-4,
            beta_1: 0.95,
            beta_2: 0.999,
            weight_decay: 1e-6,
            epsilon: 1e-8,
            warmup_steps: 500,
        }
    }
}

impl OptimizerConfig {
    /// Learning rate at optimisation step `step` of `total` (diffusers' cosine schedule with warm-up).
    pub fn learning_rate_at(&self, step: u64, total: u64) -> f64 {
        if step < self.warmup_steps {
            return self.learning_rate * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1);
        let progress = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        self.learning_rate * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

/// Weights of the MLP's assignment loss terms (each term is a mean over its block).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MlpLossWeights {
    /// Position control points.
    pub position: f32,
    /// Yaw control points.
    pub yaw: f32,
    /// Total time.
    pub t_final: f32,
}

impl Default for MlpLossWeights {
    fn default() -> Self {
        Self {
            position: 1.0,
            yaw: 1.0,
            t_final: 1.0,
        }
    }
}

/// Most epochs a run may ask for.
pub const MAX_EPOCHS: usize = 100_000;

/// Largest batch (items per optimisation step).
pub const MAX_BATCH_SIZE: usize = 65_536;

/// Most warm-up steps of the learning rate.
pub const MAX_WARMUP_STEPS: u64 = 1_000_000_000;

/// Everything training needs; every default lives here.
///
/// The `unet` and `mlp` sections are Burn `Config`s: when given, they must list every field.
///
/// Ranges: `epochs` 1 to [`MAX_EPOCHS`], `batch_size` 1 to [`MAX_BATCH_SIZE`],
/// `optimizer.warmup_steps` at most [`MAX_WARMUP_STEPS`], `validation_fraction` in [0, 1),
/// `seed` 0 to 2^63 − 1 (a TOML integer), the networks' sizes and the scheduler's timesteps as
/// `UnetConfig`, `MlpConfig` and `DdpmSchedulerConfig` say (at most 50 million parameters,
/// 10000 train timesteps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// U-Net hyper-parameters (DDPM).
    pub unet: UnetConfig,
    /// MLP hyper-parameters.
    pub mlp: MlpConfig,
    /// Diffusion scheduler.
    pub scheduler: DdpmSchedulerConfig,
    /// Normalisation constants.
    pub normalizer: Normalizer,
    /// Epochs.
    pub epochs: usize,
    /// Items per optimisation step.
    pub batch_size: usize,
    /// Optimiser and schedule.
    pub optimizer: OptimizerConfig,
    /// EMA (DDPM).
    pub ema: EmaConfig,
    /// Fraction of scenarios held out for validation.
    pub validation_fraction: f64,
    /// Seed of everything random.
    pub seed: u64,
    /// MLP loss weights.
    pub mlp_loss: MlpLossWeights,
    /// Train only on the demonstrations whose expert cost is at most this multiple of the
    /// scenario's best (which is always kept); every demonstration when absent.
    pub max_demonstration_cost_ratio: Option<f64>,
    /// Show a progress bar on a terminal.
    pub progress_bar: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            unet: UnetConfig::new(),
            mlp: MlpConfig::new(),
            scheduler: DdpmSchedulerConfig::default(),
            normalizer: Normalizer::default(),
            epochs: 100,
            batch_size: 256,
            optimizer: OptimizerConfig::default(),
            ema: EmaConfig::default(),
            validation_fraction: 0.1,
            seed: 42,
            mlp_loss: MlpLossWeights::default(),
            max_demonstration_cost_ratio: None,
            progress_bar: true,
        }
    }
}

impl TrainConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), TrainError> {
        self.unet.validate()?;
        cgd_models::unet::check_observation_dim(&self.unet)?;
        self.mlp.validate()?;
        self.scheduler.validate()?;
        self.normalizer.validate()?;
        if self.epochs == 0 || self.epochs > MAX_EPOCHS {
            return Err(TrainError::config(
                "epochs",
                format!("must be in 1..={MAX_EPOCHS}, got {}", self.epochs),
            ));
        }
        if self.batch_size == 0 || self.batch_size > MAX_BATCH_SIZE {
            return Err(TrainError::config(
                "batch_size",
                format!("must be in 1..={MAX_BATCH_SIZE}, got {}", self.batch_size),
            ));
        }
        if self.optimizer.warmup_steps > MAX_WARMUP_STEPS {
            return Err(TrainError::config(
                "optimizer.warmup_steps",
                format!(
                    "must be at most {MAX_WARMUP_STEPS}, got {}",
                    self.optimizer.warmup_steps
                ),
            ));
        }
        if let Some(ratio) = self.max_demonstration_cost_ratio {
            if !(ratio >= 1.0 && ratio.is_finite()) {
                return Err(TrainError::config(
                    "max_demonstration_cost_ratio",
                    format!("must be a finite number >= 1 (1 keeps only the best), got {ratio}"),
                ));
            }
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return Err(TrainError::config(
                "validation_fraction",
                "must be in [0, 1)",
            ));
        }
        let o = &self.optimizer;
        if !(o.learning_rate > 0.0 && o.learning_rate.is_finite()) {
            return Err(TrainError::config("optimizer.learning_rate", "must be > 0"));
        }
        if !(0.0..1.0).contains(&o.beta_1) || !(0.0..1.0).contains(&o.beta_2) {
            return Err(TrainError::config(
                "optimizer.beta_1/beta_2",
                "must be in [0, 1)",
            ));
        }
        if !(o.epsilon > 0.0) || !(o.weight_decay >= 0.0) {
            return Err(TrainError::config(
                "optimizer.epsilon/weight_decay",
                "epsilon > 0, weight_decay >= 0",
            ));
        }
        Ok(())
    }

    /// The same configuration with a different epoch count (what a resume may change).
    pub(crate) fn without_epochs(&self) -> Self {
        Self {
            epochs: 0,
            progress_bar: true,
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config::with_cases(128))]
        /// Random mutations of the shipped training config (its `[train]` table) never panic:
        /// each is accepted (and checked) or refused in one line naming the file.
        #[test]
        fn mutated_train_configs_are_accepted_or_refused(
            operations in proptest::collection::vec((proptest::prelude::any::<usize>(), 0u8..6, proptest::prelude::any::<u8>()), 1..6),
        ) {
            #[derive(Deserialize)]
            #[allow(dead_code)]
            struct Run {
                #[serde(default)]
                train: TrainConfig,
            }
            let text = include_str!("../../../configs/ddpm.toml");
            let mutated = cgd_io::mutate(text, &operations);
            match cgd_io::parse_toml::<Run>(&mutated, "m.toml") {
                Ok(run) => {
                    let _ = run.train.validate();
                }
                Err(e) => {
                    let e = e.to_string();
                    proptest::prop_assert!(e.starts_with("m.toml"), "{}", e);
                    proptest::prop_assert_eq!(e.lines().count(), 1, "{}", e);
                }
            }
        }
    }
}
