//! The training loop of both students: a custom, resumable, deterministic loop (AdamW, linear
//! warm-up + cosine learning rate, EMA for the DDPM, the envelope, then a checkpoint and
//! `losses.csv` per epoch),
//! written as named steps: [`Trainer::start`] (fresh weights, or the checkpoint a resume
//! continues), [`Trainer::train_epoch`], [`Trainer::validate`], [`Trainer::save_epoch`].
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
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use cgd_models::checkpoint::{
    epoch_files, load_weights, read_checkpoint_meta, remove_stale_weights, write_checkpoint_json,
    write_envelope, write_losses_csv, write_weights, CheckpointFiles, CheckpointMeta,
    CHECKPOINT_FILE, CHECKPOINT_FORMAT_VERSION,
};
use cgd_models::parameters::read_parameters;
use cgd_models::{
    seeded_init, DdpmPolicy, DiffusionScheduler, EpochReport, FilmUnet, Mlp, MlpPolicy,
    ObservationEnvelope, StudentKind,
};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::data::{check_clip_coverage, prepare, split_indices, Example, Prepared};
use crate::ema::Ema;
use crate::error::TrainError;
use crate::loss::{ddpm_loss, mlp_loss, scalar};
use crate::record::{resume_meta, TrainingRecord};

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

/// The training device derived from an inference device (autodiff enabled).
pub fn training_device(device: &Device) -> Device {
    device.clone().autodiff()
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

/// The network being trained (on the autodiff device).
enum Net {
    Ddpm(FilmUnet),
    Mlp(Mlp),
}

/// The weights inference will load, and the validation loss measured with them.
struct Validated {
    valid_loss: Option<f64>,
    inference: Net,
}

/// The configuration checked, the examples normalised and checked, and the DDPM's clipping
/// coverage checked: what both [`check_training`] and [`train`] start from.
fn checked_data(
    kind: StudentKind,
    config: &TrainConfig,
    examples: &[Example],
) -> Result<Prepared, TrainError> {
    config.validate()?;
    let data = prepare(
        examples,
        &config.normalizer,
        config.max_demonstration_cost_ratio,
    )?;
    check_clip_coverage(kind, config, &data)?;
    Ok(data)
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
) -> Result<(), TrainError> {
    checked_data(kind, config, examples)?;
    if resume {
        resume_meta(kind, config, dataset_hash, out_dir)?;
    }
    Ok(())
}

/// One training run's state between epochs, but for the network itself, which each step
/// takes by value and gives back (Burn's optimiser consumes and returns the module).
struct Trainer<'a> {
    kind: StudentKind,
    config: &'a TrainConfig,
    data: Prepared,
    scheduler: DiffusionScheduler,
    train_device: Device,
    inference_device: Device,
    optim: ModuleOptimizer,
    ema: Option<Ema>,
    global_step: u64,
    reports: Vec<EpochReport>,
    start_epoch: usize,
    resumed_from_epoch: Option<usize>,
    /// The training envelope, written beside the first checkpoint this run saves (not
    /// before: until then the folder keeps the checkpoint it held, envelope included).
    envelope: Option<ObservationEnvelope>,
}

/// Epoch `epoch`'s weight file names, unless the `checkpoint.json` already in `out_dir` names
/// one of them (an `--overwrite` run replacing a checkpoint of the same epoch): then the same
/// names with the first suffix `-K` that none of them has, so that the checkpoint being
/// replaced keeps its own files until the new `checkpoint.json` takes over.
fn unclaimed_epoch_files(out_dir: &Path, epoch: usize) -> CheckpointFiles {
    let files = epoch_files(epoch);
    let Ok(current) = read_checkpoint_meta(&out_dir.join(CHECKPOINT_FILE)) else {
        return files;
    };
    let claimed = |f: &CheckpointFiles| {
        [&f.model_weights, &f.inference_weights, &f.optimizer_state]
            .iter()
            .any(|n| {
                [
                    &current.files.model_weights,
                    &current.files.inference_weights,
                    &current.files.optimizer_state,
                ]
                .contains(n)
            })
    };
    let mut suffix = 0;
    let mut candidate = files;
    while claimed(&candidate) {
        suffix += 1;
        let with = |name: &str| name.replace(".bpk", &format!("-{suffix}.bpk"));
        let base = epoch_files(epoch);
        candidate = CheckpointFiles::new(
            with(&base.model_weights),
            with(&base.inference_weights),
            with(&base.optimizer_state),
        );
    }
    candidate
}

impl<'a> Trainer<'a> {
    /// Fresh weights from the seed, or, with `resume` and a checkpoint in `out_dir`, the
    /// weights, optimiser state, EMA and reports of the checkpoint the run continues.
    #[allow(clippy::too_many_arguments)]
    fn start(
        kind: StudentKind,
        config: &'a TrainConfig,
        data: Prepared,
        dataset_hash: &str,
        out_dir: &Path,
        resume: bool,
        envelope: ObservationEnvelope,
        device: &Device,
    ) -> Result<(Self, Net), TrainError> {
        let train_device = training_device(device);
        let mut net = match kind {
            StudentKind::Ddpm => Net::Ddpm(seeded_init(&train_device, config.seed, |d| {
                config.unet.init(d)
            })),
            StudentKind::Mlp => Net::Mlp(seeded_init(&train_device, config.seed, |d| {
                config.mlp.init(d)
            })),
        };
        let mut optim = AdamWConfig::new()
            .with_beta_1(config.optimizer.beta_1)
            .with_beta_2(config.optimizer.beta_2)
            .with_epsilon(config.optimizer.epsilon)
            .with_weight_decay(config.optimizer.weight_decay)
            .init();
        let mut ema = match &net {
            Net::Ddpm(m) if config.ema.enabled => Some(Ema::new(config.ema.clone(), m)?),
            _ => None,
        };
        let mut global_step = 0;
        let mut reports = Vec::new();
        let mut start_epoch = 0;
        let mut resumed_from_epoch = None;
        let continued = match resume {
            true => resume_meta(kind, config, dataset_hash, out_dir)?,
            false => None,
        };
        if let Some((meta, record)) = continued {
            // the state the checkpoint recorded
            let model_path = out_dir.join(&meta.files.model_weights);
            net = match net {
                Net::Ddpm(m) => Net::Ddpm(load_weights(m, &model_path)?),
                Net::Mlp(m) => Net::Mlp(load_weights(m, &model_path)?),
            };
            let optim_path = out_dir.join(&meta.files.optimizer_state);
            optim =
                optim
                    .load(&optim_path)
                    .map_err(|e| cgd_models::ModelError::WeightsMismatch {
                        path: optim_path.clone(),
                        reason: e.to_string(),
                    })?;
            if let (Some(_), Net::Ddpm(m)) = (&ema, &net) {
                let ema_path = out_dir.join(&meta.files.inference_weights);
                let averaged = load_weights(m.valid(), &ema_path)?;
                ema = Some(Ema::from_parts(
                    config.ema.clone(),
                    read_parameters(&averaged)?,
                    record.ema_updates,
                ));
            }
            start_epoch = meta.epoch;
            global_step = record.global_step;
            reports = record.losses;
            reports.truncate(start_epoch);
            resumed_from_epoch = Some(start_epoch);
        }
        let trainer = Self {
            kind,
            config,
            data,
            scheduler: config.scheduler.build()?,
            train_device,
            inference_device: device.clone(),
            optim,
            ema,
            global_step,
            reports,
            start_epoch,
            resumed_from_epoch,
            envelope: Some(envelope),
        };
        Ok((trainer, net))
    }

    /// One pass over `items` in the epoch's shuffled order; returns the trained network, the
    /// mean training loss and the learning rate of the last step.
    fn train_epoch(
        &mut self,
        mut net: Net,
        epoch: usize,
        items: &[(usize, usize)],
        total_steps: u64,
        progress: &indicatif::ProgressBar,
    ) -> Result<(Net, f64, f64), TrainError> {
        let config = self.config;
        let mut rng = epoch_rng(config.seed, epoch);
        let mut order = items.to_vec();
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        let mut lr = config
            .optimizer
            .learning_rate_at(self.global_step, total_steps);
        for batch in order.chunks(config.batch_size) {
            lr = config
                .optimizer
                .learning_rate_at(self.global_step, total_steps);
            let observations: Vec<&[f32]> = batch
                .iter()
                .map(|&(s, _)| self.data.observations[s].as_slice())
                .collect();
            net = match net {
                Net::Ddpm(model) => {
                    let actions: Vec<&[f32]> = batch
                        .iter()
                        .map(|&(s, d)| self.data.demonstrations[s][d].as_slice())
                        .collect();
                    let loss = ddpm_loss(
                        &model,
                        &self.scheduler,
                        &observations,
                        &actions,
                        &mut rng,
                        &self.train_device,
                    );
                    loss_sum +=
                        scalar(loss.clone().detach(), "ddpm training loss")? * batch.len() as f64;
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    let model = self.optim.step(lr, model, grads);
                    if let Some(e) = self.ema.as_mut() {
                        e.update(&model)?;
                    }
                    Net::Ddpm(model)
                }
                Net::Mlp(model) => {
                    let demos: Vec<&Vec<Vec<f32>>> = batch
                        .iter()
                        .map(|&(s, _)| &self.data.demonstrations[s])
                        .collect();
                    let loss = mlp_loss(
                        &model,
                        &config.mlp_loss,
                        &observations,
                        &demos,
                        &self.train_device,
                    )?;
                    loss_sum +=
                        scalar(loss.clone().detach(), "mlp training loss")? * batch.len() as f64;
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    Net::Mlp(self.optim.step(lr, model, grads))
                }
            };
            self.global_step += 1;
            progress.inc(1);
        }
        Ok((net, loss_sum / items.len() as f64, lr))
    }

    /// The inference weights (the DDPM's EMA, the MLP's own) and their loss on the
    /// validation scenarios with fixed draws.
    fn validate(&self, net: &Net, valid_idx: &[usize]) -> Result<Validated, TrainError> {
        let config = self.config;
        let mut vrng = validation_rng(config.seed);
        let device = &self.inference_device;
        let (sum, count, inference) = match net {
            Net::Ddpm(model) => {
                let inference = match &self.ema {
                    Some(e) => e.apply(model.valid(), device)?,
                    None => model.valid(),
                };
                let (mut sum, mut count) = (0.0, 0usize);
                let valid_items: Vec<(usize, usize)> = valid_idx
                    .iter()
                    .flat_map(|&s| (0..self.data.demonstrations[s].len()).map(move |d| (s, d)))
                    .collect();
                for chunk in valid_items.chunks(config.batch_size) {
                    let obs: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&(s, _)| self.data.observations[s].as_slice())
                        .collect();
                    let act: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&(s, d)| self.data.demonstrations[s][d].as_slice())
                        .collect();
                    let l = ddpm_loss(&inference, &self.scheduler, &obs, &act, &mut vrng, device);
                    sum += scalar(l, "ddpm validation loss")? * chunk.len() as f64;
                    count += chunk.len();
                }
                (sum, count, Net::Ddpm(inference))
            }
            Net::Mlp(model) => {
                let inference = model.valid();
                let (mut sum, mut count) = (0.0, 0usize);
                for chunk in valid_idx.chunks(config.batch_size) {
                    let obs: Vec<&[f32]> = chunk
                        .iter()
                        .map(|&s| self.data.observations[s].as_slice())
                        .collect();
                    let demos: Vec<&Vec<Vec<f32>>> = chunk
                        .iter()
                        .map(|&s| &self.data.demonstrations[s])
                        .collect();
                    let l = mlp_loss(&inference, &config.mlp_loss, &obs, &demos, device)?;
                    sum += scalar(l, "mlp validation loss")? * chunk.len() as f64;
                    count += chunk.len();
                }
                (sum, count, Net::Mlp(inference))
            }
        };
        Ok(Validated {
            valid_loss: (count > 0).then(|| sum / count as f64),
            inference,
        })
    }

    /// Writes epoch `report.epoch`'s checkpoint: the three weight files (under names the
    /// checkpoint in the folder does not use), the envelope on this run's first save, then
    /// `checkpoint.json` (the commit marker), then removes the older weights and rewrites
    /// `losses.csv`. Returns the `checkpoint.json` path.
    fn save_epoch(
        &mut self,
        net: &Net,
        report: EpochReport,
        inference: Net,
        dataset_hash: &str,
        out_dir: &Path,
    ) -> Result<PathBuf, TrainError> {
        let done = report.epoch + 1;
        let mut files = unclaimed_epoch_files(out_dir, done);
        match net {
            Net::Ddpm(m) => write_weights(m.clone(), &out_dir.join(&files.model_weights))?,
            Net::Mlp(m) => write_weights(m.clone(), &out_dir.join(&files.model_weights))?,
        }
        let inference_path = out_dir.join(&files.inference_weights);
        match inference {
            Net::Ddpm(m) => write_weights(m, &inference_path)?,
            Net::Mlp(m) => write_weights(m, &inference_path)?,
        }
        let optim_path = out_dir.join(&files.optimizer_state);
        self.optim
            .save(&optim_path)
            .map_err(|e| TrainError::io(&optim_path, std::io::Error::other(e.to_string())))?;
        files.record_hashes(out_dir)?;
        self.reports.push(report);
        let kind = self.kind;
        let config = self.config;
        let meta = CheckpointMeta {
            format_version: CHECKPOINT_FORMAT_VERSION,
            student_kind: kind,
            unet: (kind == StudentKind::Ddpm).then(|| config.unet.clone()),
            mlp: (kind == StudentKind::Mlp).then(|| config.mlp.clone()),
            scheduler: config.scheduler.clone(),
            normalizer: config.normalizer.clone(),
            dataset_hash: dataset_hash.to_string(),
            epoch: done,
            files: files.clone(),
        };
        let record = TrainingRecord {
            train_config: config.clone(),
            global_step: self.global_step,
            ema_updates: self.ema.as_ref().map(Ema::updates).unwrap_or(0),
            losses: self.reports.clone(),
        };
        if let Some(envelope) = self.envelope.take() {
            write_envelope(out_dir, &envelope)?;
        }
        let json_path = write_checkpoint_json(out_dir, &meta, &record)?;
        remove_stale_weights(out_dir, &files);
        write_losses_csv(out_dir, &self.reports)?;
        Ok(json_path)
    }
}

/// Trains a student on `examples`, writing to `out_dir` a checkpoint per epoch and, with the
/// first, the training envelope (the range of every observation value trained on); with
/// `resume`, continues from the last complete checkpoint there (a fresh start when there is
/// none). A checkpoint already in `out_dir` that the run does not continue stays whole, files
/// and envelope, until the run's first epoch is saved over it. `device` is
/// the inference device; training runs on its autodiff twin. `on_epoch` sees each report
/// after its checkpoint is written.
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
) -> Result<TrainSummary, TrainError> {
    let data = checked_data(kind, config, examples)?;
    std::fs::create_dir_all(out_dir).map_err(|e| TrainError::io(out_dir, e))?;
    // the training envelope, saved with the first checkpoint: every folder this writes is
    // complete
    let observations: Vec<Vec<f64>> = examples
        .iter()
        .map(|e| e.observation.iter().map(|&v| f64::from(v)).collect())
        .collect();
    let envelope = ObservationEnvelope::from_observations(observations.iter().map(|o| &o[..]))
        .ok_or_else(|| TrainError::Data {
            reason: "no examples".into(),
        })?;
    let (train_idx, valid_idx) =
        split_indices(examples.len(), config.validation_fraction, config.seed);
    let demonstrations_used = data.demonstrations.iter().map(Vec::len).sum();
    // Training items: (scenario, demonstration) pairs for the DDPM, scenarios for the MLP.
    let items: Vec<(usize, usize)> = match kind {
        StudentKind::Ddpm => train_idx
            .iter()
            .flat_map(|&s| (0..data.demonstrations[s].len()).map(move |d| (s, d)))
            .collect(),
        StudentKind::Mlp => train_idx.iter().map(|&s| (s, 0)).collect(),
    };
    if items.is_empty() {
        return Err(TrainError::Data {
            reason: "no training items after the validation split".into(),
        });
    }
    let (mut trainer, mut net) = Trainer::start(
        kind,
        config,
        data,
        dataset_hash,
        out_dir,
        resume,
        envelope,
        device,
    )?;
    let steps_per_epoch = items.len().div_ceil(config.batch_size) as u64;
    let total_steps = steps_per_epoch * config.epochs as u64;
    let progress = if config.progress_bar && std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(total_steps)
    } else {
        indicatif::ProgressBar::hidden()
    };
    progress.set_position(trainer.global_step.min(total_steps));

    let mut last_checkpoint = out_dir.join(CHECKPOINT_FILE);
    for epoch in trainer.start_epoch..config.epochs {
        let started = Instant::now();
        let trained = trainer.train_epoch(net, epoch, &items, total_steps, &progress)?;
        let (train_loss, lr);
        (net, train_loss, lr) = trained;
        let validated = trainer.validate(&net, &valid_idx)?;
        let report = EpochReport {
            epoch,
            train_loss,
            valid_loss: validated.valid_loss,
            lr,
            wall_s: started.elapsed().as_secs_f64(),
        };
        last_checkpoint = trainer.save_epoch(
            &net,
            report.clone(),
            validated.inference,
            dataset_hash,
            out_dir,
        )?;
        progress.set_message(format!("epoch {}: train {train_loss:.4}", epoch + 1));
        on_epoch(&report);
    }
    progress.finish_and_clear();
    Ok(TrainSummary {
        epochs_completed: trainer.reports.len(),
        resumed_from_epoch: trainer.resumed_from_epoch,
        reports: trainer.reports,
        checkpoint: last_checkpoint,
        demonstrations_used,
        demonstrations_given: examples.iter().map(|e| e.demonstrations.len()).sum(),
    })
}

/// Builds inference policies straight from training-side modules (used by tests and tools).
pub fn ddpm_policy_from(
    model: &FilmUnet,
    config: &TrainConfig,
    device: &Device,
) -> Result<DdpmPolicy, TrainError> {
    Ok(DdpmPolicy::new(
        model.valid(),
        config.unet.clone(),
        &config.scheduler,
        config.normalizer.clone(),
        device,
    )?)
}

/// See [`ddpm_policy_from`].
pub fn mlp_policy_from(model: &Mlp, config: &TrainConfig) -> Result<MlpPolicy, TrainError> {
    Ok(MlpPolicy::new(
        model.valid(),
        config.mlp.clone(),
        config.normalizer.clone(),
    )?)
}
