//! Training the students of cgd-models: the training configuration (every default in one
//! place), expert data sets → examples, the losses (DDPM noise MSE, Deep-PANTHER's
//! assignment loss), the EMA, the resumable epoch loop, and the whole job `cgd train` runs
//! (checks, envelope, checkpoints, loss curve). Burn's autodiff and optimisers are used here
//! only: the sampler and everything downstream of a checkpoint never depend on this crate.

pub mod assignment;
pub mod config;
pub mod data;
pub mod datasets;
pub mod ema;
pub mod error;
pub mod job;
pub mod loss;
pub mod record;
pub mod run;

#[cfg(test)]
mod tests;

pub use config::{MlpLossWeights, OptimizerConfig, TrainConfig};
pub use data::{split_indices, Example, MAX_DEMONSTRATIONS};
pub use datasets::examples_from_datasets;
pub use ema::{Ema, EmaConfig};
pub use error::TrainError;
pub use job::{run_job, JobOptions, JobStart, TrainRunConfig};
pub use record::{check_output_folder, TrainingRecord};
pub use run::{
    check_training, ddpm_policy_from, mlp_policy_from, train, training_device, TrainSummary,
};
