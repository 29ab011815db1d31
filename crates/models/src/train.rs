//! Training both students: a custom, resumable, deterministic loop (AdamW, linear warm-up +
//! cosine learning rate, EMA for the DDPM, a checkpoint and `losses.csv` per epoch).
//!
//! One file, though over 600 lines, for now: the config, the data preparation and the epoch
//! loop share private types; the restructuring issue (#13) moves training into its own crate
//! and splits it there.
//!
//! Determinism: weights are initialised from `seed` under a crate-wide lock; the
//! train/validation split comes from `seed`; epoch `e`'s shuffling, noise and timesteps come
//! from a ChaCha8 stream derived from `(seed, e)`; validation uses fixed draws. So a run
//! resumed from the checkpoint of epoch `e` continues exactly as the uninterrupted run.
//!
//! The demonstrations trained on are every one given, or with `max_demonstration_cost_ratio`
//! those within that multiple of their scenario's best expert cost.
//! DDPM: every (scenario, demonstration) pair is one training item (diffusion handles the
//! multimodality); loss = MSE between the network output and its target (the noise, or the
//! clean action, as `scheduler.prediction_type` says) on the 22 used cells.
//! MLP: each scenario is one item; loss = Deep-PANTHER's assignment loss (see
//! [`crate::assignment`]). Validation loss: the DDPM's EMA weights on fixed noise and steps;
//! the MLP's weights on the same assignment loss.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::assignment::match_demonstrations;
use crate::checkpoint::{
    load_weights, read_checkpoint_meta, write_atomic, CheckpointFiles, CheckpointMeta,
    CHECKPOINT_FILE, CHECKPOINT_FORMAT_VERSION,
};
use crate::ddpm::DdpmPolicy;
use crate::ema::{read_parameters, Ema, EmaConfig};
use crate::error::ModelError;
use crate::layout::{
    observation_goal_m, ACTION_DIM, ACT_T_FINAL, ACT_YAW, FREE_YAW_POINTS, OBSERVATION_DIM,
    POSITION_VALUES,
};
use crate::mlp::{Mlp, MlpConfig, MlpPolicy};
use crate::normalizer::Normalizer;
use crate::scheduler::{DdpmSchedulerConfig, DiffusionScheduler};
use crate::unet::{
    action_to_cell, sinusoidal_embedding, FilmUnet, UnetConfig, UNET_CHANNELS, UNET_HORIZON,
};

/// Most demonstrations a scenario may carry.
pub const MAX_DEMONSTRATIONS: usize = 6;

/// One training scenario, in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    /// The observation (43 values).
    pub observation: Vec<f32>,
    /// Expert demonstrations (each 22 values), sorted by expert cost, best first, 1..=6.
    pub demonstrations: Vec<Vec<f32>>,
    /// The expert's cost J of each demonstration (docs/cost.md#cost), in the same order.
    pub costs: Vec<f64>,
}

/// Which student.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StudentKind {
    /// FiLM U-Net diffusion policy.
    Ddpm,
    /// Multi-head MLP (Deep-PANTHER).
    Mlp,
}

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

/// Everything training needs; every default lives here.
///
/// The `unet` and `mlp` sections are Burn `Config`s: when given, they must list every field.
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
    pub fn validate(&self) -> Result<(), ModelError> {
        self.unet.validate()?;
        crate::unet::check_observation_dim(&self.unet)?;
        self.mlp.validate()?;
        self.scheduler.validate()?;
        self.normalizer.validate()?;
        if self.epochs == 0 {
            return Err(ModelError::config("epochs", "must be >= 1"));
        }
        if self.batch_size == 0 {
            return Err(ModelError::config("batch_size", "must be >= 1"));
        }
        if let Some(ratio) = self.max_demonstration_cost_ratio {
            if !(ratio >= 1.0 && ratio.is_finite()) {
                return Err(ModelError::config(
                    "max_demonstration_cost_ratio",
                    format!("must be a finite number >= 1 (1 keeps only the best), got {ratio}"),
                ));
            }
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return Err(ModelError::config(
                "validation_fraction",
                "must be in [0, 1)",
            ));
        }
        let o = &self.optimizer;
        if !(o.learning_rate > 0.0 && o.learning_rate.is_finite()) {
            return Err(ModelError::config("optimizer.learning_rate", "must be > 0"));
        }
        if !(0.0..1.0).contains(&o.beta_1) || !(0.0..1.0).contains(&o.beta_2) {
            return Err(ModelError::config(
                "optimizer.beta_1/beta_2",
                "must be in [0, 1)",
            ));
        }
        if !(o.epsilon > 0.0) || !(o.weight_decay >= 0.0) {
            return Err(ModelError::config(
                "optimizer.epsilon/weight_decay",
                "epsilon > 0, weight_decay >= 0",
            ));
        }
        Ok(())
    }

    /// The same configuration with a different epoch count (what a resume may change).
    fn without_epochs(&self) -> Self {
        Self {
            epochs: 0,
            progress_bar: true,
            ..self.clone()
        }
    }
}

/// What one epoch reports (also one row of `losses.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochReport {
    /// 0-based epoch.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Validation loss (none without validation data).
    pub valid_loss: Option<f64>,
    /// Learning rate of the epoch's last step.
    pub lr: f64,
    /// Wall time of the epoch (s).
    pub wall_s: f64,
}

/// The result of [`train`].
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Completed epochs.
    pub epochs_completed: usize,
    /// Epoch the run resumed after (none for a fresh run).
    pub resumed_from_epoch: Option<usize>,
    /// One report per completed epoch (including those before a resume).
    pub reports: Vec<EpochReport>,
    /// The `checkpoint.json` written last.
    pub checkpoint: PathBuf,
    /// Demonstrations trained on (after `max_demonstration_cost_ratio`).
    pub demonstrations_used: usize,
    /// Demonstrations given (every example's).
    pub demonstrations_given: usize,
}

static INIT_LOCK: Mutex<()> = Mutex::new(());

/// Builds a module with weights drawn from `seed` (Burn's initialiser RNG is global, so the
/// seeding and the drawing happen under one lock).
pub fn seeded_init<M: Module>(device: &Device, seed: u64, init: impl FnOnce(&Device) -> M) -> M {
    locked_init(device, |d| {
        d.seed(seed);
        init(d)
    })
}

/// Builds a module without seeding, under the same lock, with its parameters drawn at once.
/// Burn initialises parameters lazily from its global generator, so any model built another
/// way (a template about to receive loaded weights, a test's network) could draw numbers in
/// the middle of a [`seeded_init`] elsewhere in the process and change that model.
pub fn locked_init<M: Module>(device: &Device, init: impl FnOnce(&Device) -> M) -> M {
    let _guard = INIT_LOCK
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let module = init(device).materialize();
    // `materialize` leaves lazy parameters undrawn; clones share their initialisation, so
    // recording a clone makes every parameter of `module` draw its values now.
    drop(module.clone().into_record());
    module
}

struct Prepared {
    observations: Vec<Vec<f32>>,
    demonstrations: Vec<Vec<Vec<f32>>>,
}

fn prepare(
    examples: &[Example],
    normalizer: &Normalizer,
    max_cost_ratio: Option<f64>,
) -> Result<Prepared, ModelError> {
    if examples.is_empty() {
        return Err(ModelError::Data {
            reason: "no examples".into(),
        });
    }
    let mut observations = Vec::with_capacity(examples.len());
    let mut demonstrations = Vec::with_capacity(examples.len());
    for (i, e) in examples.iter().enumerate() {
        if e.observation.len() != OBSERVATION_DIM {
            return Err(ModelError::Data {
                reason: format!(
                    "example {i}: observation has {} values",
                    e.observation.len()
                ),
            });
        }
        if e.demonstrations.is_empty() || e.demonstrations.len() > MAX_DEMONSTRATIONS {
            return Err(ModelError::Data {
                reason: format!(
                    "example {i}: {} demonstrations (need 1..={MAX_DEMONSTRATIONS})",
                    e.demonstrations.len()
                ),
            });
        }
        if e.costs.len() != e.demonstrations.len() {
            return Err(ModelError::Data {
                reason: format!(
                    "example {i}: {} costs for {} demonstrations",
                    e.costs.len(),
                    e.demonstrations.len()
                ),
            });
        }
        let finite = e
            .observation
            .iter()
            .chain(e.demonstrations.iter().flatten())
            .all(|v| v.is_finite())
            && e.costs.iter().all(|c| c.is_finite());
        if !finite {
            return Err(ModelError::Data {
                reason: format!("example {i}: NaN or infinity"),
            });
        }
        observations.push(normalizer.normalize_observation(&e.observation)?);
        let goal_m = observation_goal_m(&e.observation);
        let best_cost = e.costs.iter().copied().fold(f64::INFINITY, f64::min);
        if max_cost_ratio.is_some() && best_cost <= 0.0 {
            return Err(ModelError::Data {
                reason: format!(
                    "example {i}: best cost {best_cost} (a cost ratio needs positive costs)"
                ),
            });
        }
        let mut demos = Vec::new();
        for (j, (d, &cost)) in e.demonstrations.iter().zip(&e.costs).enumerate() {
            if d.len() != ACTION_DIM {
                return Err(ModelError::Data {
                    reason: format!("example {i} demonstration {j}: {} values", d.len()),
                });
            }
            let kept = max_cost_ratio.is_none_or(|ratio| cost <= ratio * best_cost);
            if kept {
                demos.push(normalizer.normalize_action(d, goal_m)?);
            }
        }
        demonstrations.push(demos);
    }
    Ok(Prepared {
        observations,
        demonstrations,
    })
}

/// Largest fraction of a block's normalised demonstration values that may lie outside the
/// DDPM's x̂0 clipping range (a handful of outliers is tolerated, a mis-sized range is not).
pub const CLIP_COVERAGE_TOLERANCE: f64 = 1e-3;

/// For a DDPM whose scheduler clips x̂0 to ±r: the normalised demonstration values must lie
/// inside ±r (all but [`CLIP_COVERAGE_TOLERANCE`] of each block), or the sampler can never
/// produce them (a yaw clipped at ±π where the expert turned to 3.8 rad is 38° off, the whole
/// camera half-angle). The error names the normaliser field of the offending block and the
/// half range that would cover the data.
fn check_clip_coverage(
    kind: StudentKind,
    config: &TrainConfig,
    data: &Prepared,
) -> Result<(), ModelError> {
    let Some(clip) = config.scheduler.clip_sample_range else {
        return Ok(());
    };
    if kind != StudentKind::Ddpm {
        return Ok(());
    }
    for block in config.normalizer.action_blocks() {
        let values = data
            .demonstrations
            .iter()
            .flatten()
            .flat_map(|d| d[block.indices.clone()].iter().map(|v| v.abs()));
        let (mut outside, mut total, mut largest) = (0usize, 0usize, 0.0f32);
        for v in values {
            total += 1;
            largest = largest.max(v);
            if v > clip {
                outside += 1;
            }
        }
        let fraction = outside as f64 / total.max(1) as f64;
        if fraction > CLIP_COVERAGE_TOLERANCE {
            let (half_range, unit) = (block.half_range, block.unit);
            return Err(ModelError::InvalidConfig {
                field: block.half_range_field.into(),
                reason: format!(
                    "{half_range} {unit} puts {outside} of {total} demonstration values \
                     ({:.2} %) outside ±{clip} after normalisation, where the DDPM's x̂0 \
                     clipping (scheduler.clip_sample_range = {clip}) can never reach them; \
                     raise it to at least {:.3} {unit}",
                    100.0 * fraction,
                    half_range * largest / clip,
                ),
            });
        }
    }
    Ok(())
}

/// Deterministic train/validation split of scenario indices.
pub fn split_indices(
    count: usize,
    validation_fraction: f64,
    seed: u64,
) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..count).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    order.shuffle(&mut rng);
    let mut n_valid = (count as f64 * validation_fraction).round() as usize;
    if validation_fraction > 0.0 && count >= 2 {
        n_valid = n_valid.clamp(1, count - 1);
    } else {
        n_valid = n_valid.min(count.saturating_sub(1));
    }
    let valid = order[count - n_valid..].to_vec();
    let train = order[..count - n_valid].to_vec();
    (train, valid)
}

fn epoch_rng(seed: u64, epoch: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(1 + epoch as u64);
    rng
}

fn validation_rng(seed: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::MAX);
    rng
}

fn scalar(t: Tensor<1>, stage: &str) -> Result<f64, ModelError> {
    let v = t
        .try_into_vec_as::<f32>()
        .map_err(|e| ModelError::TensorRead {
            stage: stage.into(),
            reason: format!("{e:?}"),
        })?;
    let x = v.first().copied().unwrap_or(f32::NAN) as f64;
    if !x.is_finite() {
        return Err(ModelError::NonFinite {
            stage: stage.into(),
        });
    }
    Ok(x)
}

/// The DDPM loss on a batch of normalised (observation, action) items: random steps and noise
/// from `rng`, MSE between the network's output and its target (the noise, or the clean
/// action with `prediction_type = "sample"`) on the 22 used cells.
pub fn ddpm_loss(
    model: &FilmUnet,
    scheduler: &DiffusionScheduler,
    observations: &[&[f32]],
    actions: &[&[f32]],
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Tensor<1> {
    let b = actions.len();
    let per = UNET_CHANNELS * UNET_HORIZON;
    let d = model.step_embedding_dim();
    let t_count = scheduler.alphas_cumprod().len();
    let mut x_cells = vec![0.0f32; b * per];
    let mut target_cells = vec![0.0f32; b * per];
    let mut mask = vec![0.0f32; b * per];
    let mut emb = vec![0.0f32; b * d];
    let mut obs = Vec::with_capacity(b * OBSERVATION_DIM);
    let mut noise = [0.0f32; ACTION_DIM];
    let mut noisy = [0.0f32; ACTION_DIM];
    for (r, (o, a)) in observations.iter().zip(actions).enumerate() {
        let t = rng.random_range(0..t_count);
        for v in noise.iter_mut() {
            *v = rng.sample(StandardNormal);
        }
        scheduler.add_noise_into(a, &noise, t, &mut noisy);
        for i in 0..ACTION_DIM {
            let (c, s) = action_to_cell(i);
            let cell = r * per + c * UNET_HORIZON + s;
            x_cells[cell] = noisy[i];
            target_cells[cell] = scheduler.training_target(a[i], noise[i]);
            mask[cell] = 1.0;
        }
        sinusoidal_embedding(t as f32, d, &mut emb[r * d..(r + 1) * d]);
        obs.extend_from_slice(o);
    }
    let shape = [b, UNET_CHANNELS, UNET_HORIZON];
    let x = Tensor::<3>::from_data(TensorData::new(x_cells, shape), device);
    let target = Tensor::<3>::from_data(TensorData::new(target_cells, shape), device);
    let mask = Tensor::<3>::from_data(TensorData::new(mask, shape), device);
    let e = Tensor::<2>::from_data(TensorData::new(emb, [b, d]), device);
    let o = Tensor::<2>::from_data(TensorData::new(obs, [b, OBSERVATION_DIM]), device);
    let pred = model.forward(x, e, o);
    let diff = (pred - target) * mask;
    (diff.clone() * diff)
        .sum()
        .div_scalar((b * ACTION_DIM) as f32)
}

/// Deep-PANTHER's assignment loss on a batch of normalised scenarios (see [`crate::assignment`]).
pub fn mlp_loss(
    model: &Mlp,
    weights: &MlpLossWeights,
    observations: &[&[f32]],
    demonstrations: &[&Vec<Vec<f32>>],
    device: &Device,
) -> Result<Tensor<1>, ModelError> {
    let b = observations.len();
    let heads = model.heads();
    let width = heads * ACTION_DIM;
    let obs: Vec<f32> = observations
        .iter()
        .flat_map(|o| o.iter().copied())
        .collect();
    let o = Tensor::<2>::from_data(TensorData::new(obs, [b, OBSERVATION_DIM]), device);
    let pred = model.forward(o);
    let host = pred
        .clone()
        .detach()
        .try_into_vec_as::<f32>()
        .map_err(|e| ModelError::TensorRead {
            stage: "mlp forward".into(),
            reason: format!("{e:?}"),
        })?;
    let mut target = vec![0.0f32; b * width];
    let mut w = vec![0.0f32; b * width];
    let mut matched = 0usize;
    let block_weight = |i: usize| -> f32 {
        if i < POSITION_VALUES {
            weights.position / POSITION_VALUES as f32
        } else if i < ACT_T_FINAL {
            weights.yaw / FREE_YAW_POINTS as f32
        } else {
            weights.t_final
        }
    };
    debug_assert_eq!(ACT_YAW, POSITION_VALUES);
    for r in 0..b {
        let pairs =
            match_demonstrations(demonstrations[r], &host[r * width..(r + 1) * width], heads)?;
        for (d, h) in pairs {
            matched += 1;
            for i in 0..ACTION_DIM {
                let k = r * width + h * ACTION_DIM + i;
                target[k] = demonstrations[r][d][i];
                w[k] = block_weight(i);
            }
        }
    }
    let scale = 1.0 / matched.max(1) as f32;
    w.iter_mut().for_each(|v| *v *= scale);
    let target = Tensor::<2>::from_data(TensorData::new(target, [b, width]), device);
    let w = Tensor::<2>::from_data(TensorData::new(w, [b, width]), device);
    let diff = pred - target;
    Ok((diff.clone() * diff * w).sum())
}

enum Net {
    Ddpm(FilmUnet),
    Mlp(Mlp),
}

fn weight_name(prefix: &str, epoch: usize) -> String {
    format!("{prefix}-e{epoch:04}.bpk")
}

fn write_losses_csv(dir: &Path, reports: &[EpochReport]) -> Result<(), ModelError> {
    let mut text = String::from("epoch,train_loss,valid_loss,lr,wall_s\n");
    for r in reports {
        let valid = r.valid_loss.map(|v| format!("{v:.9}")).unwrap_or_default();
        text.push_str(&format!(
            "{},{:.9},{},{:e},{:.3}\n",
            r.epoch, r.train_loss, valid, r.lr, r.wall_s
        ));
    }
    write_atomic(&dir.join("losses.csv"), text.as_bytes())
}

fn remove_stale(dir: &Path, keep: &CheckpointFiles) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let ours = ["model-e", "inference-e", "optimizer-e"]
            .iter()
            .any(|p| name.starts_with(p))
            && name.ends_with(".bpk");
        if ours
            && name != keep.model_weights
            && name != keep.inference_weights
            && name != keep.optimizer_state
        {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

fn save_module<M: Module>(module: M, path: &Path) -> Result<(), ModelError> {
    module
        .save_file(path)
        .map_err(|e| ModelError::io(path, std::io::Error::other(e.to_string())))
}

/// The checkpoint in `out_dir` a resumed run continues (none when there is none): refused
/// unless it holds the same student, data set and configuration (only `epochs` may change)
/// and its training weights and optimiser state are intact.
fn resume_meta(
    kind: StudentKind,
    config: &TrainConfig,
    dataset_hash: &str,
    out_dir: &Path,
) -> Result<Option<CheckpointMeta>, ModelError> {
    let json_path = out_dir.join(CHECKPOINT_FILE);
    if !json_path.exists() {
        return Ok(None);
    }
    let meta = read_checkpoint_meta(&json_path)?;
    let bad = |reason: String| ModelError::Checkpoint {
        path: json_path.clone(),
        reason,
    };
    if meta.student_kind != kind {
        return Err(bad(format!(
            "holds a {:?} student, asked to train {kind:?}",
            meta.student_kind
        )));
    }
    if meta.dataset_hash != dataset_hash {
        return Err(bad(format!(
            "data set hash {} differs from {dataset_hash}",
            meta.dataset_hash
        )));
    }
    if meta.train_config.without_epochs() != config.without_epochs() {
        return Err(bad(
            "training configuration differs (only `epochs` may change on resume)".into(),
        ));
    }
    for name in [
        &meta.files.model_weights,
        &meta.files.inference_weights,
        &meta.files.optimizer_state,
    ] {
        meta.files.verify(out_dir, name)?;
    }
    Ok(Some(meta))
}

/// Everything [`train`] checks before it writes anything: the configuration, the examples,
/// the DDPM's clipping coverage and, with `resume`, that the checkpoint in `out_dir` (if any)
/// is one this run can continue. A caller that writes files of its own beside the
/// checkpoint calls this first, so that a refused run changes nothing.
pub fn check_training(
    kind: StudentKind,
    config: &TrainConfig,
    examples: &[Example],
    dataset_hash: &str,
    out_dir: &Path,
    resume: bool,
) -> Result<(), ModelError> {
    config.validate()?;
    let data = prepare(
        examples,
        &config.normalizer,
        config.max_demonstration_cost_ratio,
    )?;
    check_clip_coverage(kind, config, &data)?;
    if resume {
        resume_meta(kind, config, dataset_hash, out_dir)?;
    }
    Ok(())
}

/// Trains a student on `examples`, writing checkpoints to `out_dir`; with `resume`, continues
/// from the last complete checkpoint there (a fresh start when there is none).
#[allow(clippy::too_many_arguments)]
pub fn train(
    kind: StudentKind,
    config: &TrainConfig,
    examples: &[Example],
    dataset_hash: &str,
    out_dir: &Path,
    resume: bool,
    device: &Device,
    on_epoch: &mut dyn FnMut(&EpochReport),
) -> Result<TrainSummary, ModelError> {
    config.validate()?;
    let data = prepare(
        examples,
        &config.normalizer,
        config.max_demonstration_cost_ratio,
    )?;
    check_clip_coverage(kind, config, &data)?;
    std::fs::create_dir_all(out_dir).map_err(|e| ModelError::io(out_dir, e))?;
    let scheduler = config.scheduler.build()?;
    let (train_idx, valid_idx) =
        split_indices(examples.len(), config.validation_fraction, config.seed);
    let train_device = device.clone().autodiff();
    let inference_device = device.clone();

    let mut net = match kind {
        StudentKind::Ddpm => Net::Ddpm(seeded_init(&train_device, config.seed, |d| {
            config.unet.init(d)
        })),
        StudentKind::Mlp => Net::Mlp(seeded_init(&train_device, config.seed, |d| {
            config.mlp.init(d)
        })),
    };
    let adam = AdamWConfig::new()
        .with_beta_1(config.optimizer.beta_1)
        .with_beta_2(config.optimizer.beta_2)
        .with_epsilon(config.optimizer.epsilon)
        .with_weight_decay(config.optimizer.weight_decay);
    let mut optim = adam.init();
    let use_ema = kind == StudentKind::Ddpm && config.ema.enabled;
    let mut ema = match &net {
        Net::Ddpm(m) if use_ema => Some(Ema::new(config.ema.clone(), m)?),
        _ => None,
    };

    let mut start_epoch = 0usize;
    let mut global_step = 0u64;
    let mut reports: Vec<EpochReport> = Vec::new();
    let mut resumed_from_epoch = None;
    let json_path = out_dir.join(CHECKPOINT_FILE);
    let resumable = if resume {
        resume_meta(kind, config, dataset_hash, out_dir)?
    } else {
        None
    };
    if let Some(meta) = resumable {
        let model_path = out_dir.join(&meta.files.model_weights);
        net = match net {
            Net::Ddpm(m) => Net::Ddpm(load_weights(m, &model_path)?),
            Net::Mlp(m) => Net::Mlp(load_weights(m, &model_path)?),
        };
        let optim_path = out_dir.join(&meta.files.optimizer_state);
        optim = optim
            .load(&optim_path)
            .map_err(|e| ModelError::WeightsMismatch {
                path: optim_path.clone(),
                reason: e.to_string(),
            })?;
        if let (Some(_), Net::Ddpm(m)) = (&ema, &net) {
            let ema_path = out_dir.join(&meta.files.inference_weights);
            let averaged = load_weights(m.valid(), &ema_path)?;
            ema = Some(Ema::from_parts(
                config.ema.clone(),
                read_parameters(&averaged)?,
                meta.ema_updates,
            ));
        }
        start_epoch = meta.epoch;
        global_step = meta.global_step;
        reports = meta.losses;
        reports.truncate(start_epoch);
        resumed_from_epoch = Some(start_epoch);
    }

    // Training items: (scenario, demonstration) pairs for the DDPM, scenarios for the MLP.
    let items: Vec<(usize, usize)> = match kind {
        StudentKind::Ddpm => train_idx
            .iter()
            .flat_map(|&s| (0..data.demonstrations[s].len()).map(move |d| (s, d)))
            .collect(),
        StudentKind::Mlp => train_idx.iter().map(|&s| (s, 0)).collect(),
    };
    if items.is_empty() {
        return Err(ModelError::Data {
            reason: "no training items after the validation split".into(),
        });
    }
    let steps_per_epoch = items.len().div_ceil(config.batch_size) as u64;
    let total_steps = steps_per_epoch * config.epochs as u64;

    let progress = if config.progress_bar && std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(total_steps)
    } else {
        indicatif::ProgressBar::hidden()
    };
    progress.set_position(global_step.min(total_steps));

    let mut last_checkpoint = json_path.clone();
    for epoch in start_epoch..config.epochs {
        let started = Instant::now();
        let mut rng = epoch_rng(config.seed, epoch);
        let mut order = items.clone();
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        let mut lr = config.optimizer.learning_rate_at(global_step, total_steps);
        for batch in order.chunks(config.batch_size) {
            lr = config.optimizer.learning_rate_at(global_step, total_steps);
            let observations: Vec<&[f32]> = batch
                .iter()
                .map(|&(s, _)| data.observations[s].as_slice())
                .collect();
            net = match net {
                Net::Ddpm(model) => {
                    let actions: Vec<&[f32]> = batch
                        .iter()
                        .map(|&(s, d)| data.demonstrations[s][d].as_slice())
                        .collect();
                    let loss = ddpm_loss(
                        &model,
                        &scheduler,
                        &observations,
                        &actions,
                        &mut rng,
                        &train_device,
                    );
                    loss_sum +=
                        scalar(loss.clone().detach(), "ddpm training loss")? * batch.len() as f64;
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    let model = optim.step(lr, model, grads);
                    if let Some(e) = ema.as_mut() {
                        e.update(&model)?;
                    }
                    Net::Ddpm(model)
                }
                Net::Mlp(model) => {
                    let demos: Vec<&Vec<Vec<f32>>> = batch
                        .iter()
                        .map(|&(s, _)| &data.demonstrations[s])
                        .collect();
                    let loss = mlp_loss(
                        &model,
                        &config.mlp_loss,
                        &observations,
                        &demos,
                        &train_device,
                    )?;
                    loss_sum +=
                        scalar(loss.clone().detach(), "mlp training loss")? * batch.len() as f64;
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    Net::Mlp(optim.step(lr, model, grads))
                }
            };
            global_step += 1;
            progress.inc(1);
        }
        let train_loss = loss_sum / items.len() as f64;

        // Inference weights and validation.
        let mut vrng = validation_rng(config.seed);
        let (valid_loss, inference_module_saver): (
            Option<f64>,
            Box<dyn FnOnce(&Path) -> Result<(), ModelError>>,
        ) = match &net {
            Net::Ddpm(model) => {
                let inference = match &ema {
                    Some(e) => e.apply(model.valid(), &inference_device)?,
                    None => model.valid(),
                };
                let mut sum = 0.0;
                let mut count = 0usize;
                let valid_items: Vec<(usize, usize)> = valid_idx
                    .iter()
                    .flat_map(|&s| (0..data.demonstrations[s].len()).map(move |d| (s, d)))
                    .collect();
                for chunk in valid_items.chunks(config.batch_size) {
                    let obs: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&(s, _)| data.observations[s].as_slice())
                        .collect();
                    let act: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&(s, d)| data.demonstrations[s][d].as_slice())
                        .collect();
                    let l = ddpm_loss(
                        &inference,
                        &scheduler,
                        &obs,
                        &act,
                        &mut vrng,
                        &inference_device,
                    );
                    sum += scalar(l, "ddpm validation loss")? * chunk.len() as f64;
                    count += chunk.len();
                }
                let valid = (count > 0).then(|| sum / count as f64);
                (valid, Box::new(move |p: &Path| save_module(inference, p)))
            }
            Net::Mlp(model) => {
                let inference = model.valid();
                let mut sum = 0.0;
                let mut count = 0usize;
                for chunk in valid_idx.chunks(config.batch_size) {
                    let obs: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&s| data.observations[s].as_slice())
                        .collect();
                    let demos: Vec<&Vec<Vec<f32>>> =
                        chunk.iter().map(|&s| &data.demonstrations[s]).collect();
                    let l = mlp_loss(
                        &inference,
                        &config.mlp_loss,
                        &obs,
                        &demos,
                        &inference_device,
                    )?;
                    sum += scalar(l, "mlp validation loss")? * chunk.len() as f64;
                    count += chunk.len();
                }
                let valid = (count > 0).then(|| sum / count as f64);
                (valid, Box::new(move |p: &Path| save_module(inference, p)))
            }
        };

        let done = epoch + 1;
        let mut files = CheckpointFiles::new(
            weight_name("model", done),
            weight_name("inference", done),
            weight_name("optimizer", done),
        );
        match &net {
            Net::Ddpm(m) => save_module(m.clone(), &out_dir.join(&files.model_weights))?,
            Net::Mlp(m) => save_module(m.clone(), &out_dir.join(&files.model_weights))?,
        }
        inference_module_saver(&out_dir.join(&files.inference_weights))?;
        let optim_path = out_dir.join(&files.optimizer_state);
        optim
            .save(&optim_path)
            .map_err(|e| ModelError::io(&optim_path, std::io::Error::other(e.to_string())))?;
        files.record_hashes(out_dir)?;

        let report = EpochReport {
            epoch,
            train_loss,
            valid_loss,
            lr,
            wall_s: started.elapsed().as_secs_f64(),
        };
        reports.push(report.clone());
        let meta = CheckpointMeta {
            format_version: CHECKPOINT_FORMAT_VERSION,
            student_kind: kind,
            unet: (kind == StudentKind::Ddpm).then(|| config.unet.clone()),
            mlp: (kind == StudentKind::Mlp).then(|| config.mlp.clone()),
            scheduler: config.scheduler.clone(),
            normalizer: config.normalizer.clone(),
            train_config: config.clone(),
            dataset_hash: dataset_hash.to_string(),
            epoch: done,
            global_step,
            ema_updates: ema.as_ref().map(Ema::updates).unwrap_or(0),
            losses: reports.clone(),
            files: files.clone(),
        };
        let json = serde_json::to_vec_pretty(&meta).map_err(|source| ModelError::Json {
            path: json_path.clone(),
            source,
        })?;
        write_atomic(&json_path, &json)?;
        remove_stale(out_dir, &files);
        write_losses_csv(out_dir, &reports)?;
        last_checkpoint = json_path.clone();
        progress.set_message(format!("epoch {done}: train {train_loss:.4}"));
        on_epoch(&report);
    }
    progress.finish_and_clear();
    Ok(TrainSummary {
        epochs_completed: reports.len(),
        resumed_from_epoch,
        reports,
        checkpoint: last_checkpoint,
        demonstrations_used: data.demonstrations.iter().map(Vec::len).sum(),
        demonstrations_given: examples.iter().map(|e| e.demonstrations.len()).sum(),
    })
}

/// Builds inference policies straight from training-side modules (used by tests and tools).
pub fn ddpm_policy_from(
    model: &FilmUnet,
    config: &TrainConfig,
    device: &Device,
) -> Result<DdpmPolicy, ModelError> {
    DdpmPolicy::new(
        model.valid(),
        config.unet.clone(),
        &config.scheduler,
        config.normalizer.clone(),
        device,
    )
}

/// See [`ddpm_policy_from`].
pub fn mlp_policy_from(model: &Mlp, config: &TrainConfig) -> Result<MlpPolicy, ModelError> {
    MlpPolicy::new(model.valid(), config.mlp.clone(), config.normalizer.clone())
}

#[cfg(test)]
#[path = "train_tests.rs"]
mod tests;
