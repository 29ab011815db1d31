//! The students of CGD: a FiLM U-Net DDPM and a Deep-PANTHER multi-head MLP, in Burn, with
//! their normaliser, scheduler, training loop, checkpoints and fast CPU inference, and the
//! shipped checkpoints compiled in (`shipped`, resolved by `location`).

pub mod assignment;
pub mod burn_ops;
pub mod checkpoint;
pub mod ddpm;
pub mod device;
pub mod ema;
pub mod error;
mod host_ops;
pub mod layout;
pub mod location;
pub mod mlp;
mod native;
pub mod normalizer;
pub mod scheduler;
pub mod shipped;
pub mod topology;
pub mod train;
pub mod unet;
mod unet_host;

#[cfg(test)]
mod backend_tests;

pub use burn::tensor::Device;
pub use checkpoint::{
    load_student, load_student_with_meta, parse_checkpoint_meta, read_checkpoint_meta,
    CheckpointFiles, CheckpointMeta, Student,
};
pub use ddpm::{DdpmPolicy, DenoiseState, Engine};
pub use device::{default_device, training_device, BackendChoice};
pub use ema::{Ema, EmaConfig};
pub use error::ModelError;
pub use layout::{ACTION_DIM, OBSERVATION_DIM};
pub use location::CheckpointSource;
pub use mlp::{Mlp, MlpConfig, MlpPolicy};
pub use normalizer::{ActionBlock, ActionPositionFrame, Normalizer};
pub use scheduler::{
    BetaSchedule, DdpmSchedulerConfig, DiffusionScheduler, PredictionType, Scheduler, SchedulerKind,
};
pub use train::{
    check_training, locked_init, seeded_init, train, EpochReport, Example, MlpLossWeights,
    OptimizerConfig, StudentKind, TrainConfig, TrainSummary,
};
pub use unet::{FilmUnet, UnetConfig};
