//! The students of CGD for inference: a FiLM U-Net DDPM and a Deep-PANTHER multi-head MLP, in
//! Burn, with their normaliser, scheduler, fast CPU inference, the checkpoint folder (its one
//! reader and writer), and the shipped checkpoints compiled in (`shipped`, resolved by
//! `location`). Training lives in cgd-train, which builds on this crate.

pub mod burn_ops;
pub mod checkpoint;
pub mod ddpm;
pub mod device;
pub mod envelope;
pub mod error;
mod host_ops;
pub mod init;
pub mod layout;
pub mod location;
pub mod mlp;
mod native;
pub mod normalizer;
pub mod parameters;
pub mod scheduler;
pub mod shipped;
pub mod topology;
pub mod unet;
mod unet_host;

#[cfg(test)]
mod backend_tests;
#[cfg(test)]
mod checkpoint_tests;

pub use burn::tensor::Device;
pub use checkpoint::{
    parse_checkpoint_meta, read_checkpoint_meta, CheckpointFiles, CheckpointMeta, EpochReport,
    Student, StudentKind,
};
pub use ddpm::{DdpmPolicy, DenoiseState, Engine};
pub use device::{default_device, BackendChoice};
pub use envelope::ObservationEnvelope;
pub use error::ModelError;
pub use init::{locked_init, seeded_init};
pub use layout::{ACTION_DIM, OBSERVATION_DIM};
pub use location::{load_student, load_student_with_meta, read_envelope, CheckpointSource};
pub use mlp::{Mlp, MlpConfig, MlpPolicy};
pub use normalizer::{ActionBlock, ActionPositionFrame, Normalizer};
pub use scheduler::{
    BetaSchedule, DdpmSchedulerConfig, DiffusionScheduler, PredictionType, Scheduler, SchedulerKind,
};
pub use unet::{FilmUnet, UnetConfig};
