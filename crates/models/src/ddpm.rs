//! The DDPM student at inference: a trained [`FilmUnet`], its scheduler and normaliser, with
//! the denoising loop exposed one step at a time so the sampler can interleave its guides.
//!
//! Two engines compute the network, both running `topology`'s one U-Net: [`Engine::Native`]
//! (default; the host kernels, fastest on one CPU thread) and [`Engine::Burn`] (the Burn
//! module on the policy's device, the path to a GPU backend). Both give the same numbers to
//! about 1e-5.

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::error::ModelError;
use crate::host_ops::{FilmTable, HostWorkspace};
use crate::layout::{ACTION_DIM, OBSERVATION_DIM};
use crate::normalizer::Normalizer;
use crate::scheduler::{DdpmSchedulerConfig, DiffusionScheduler, Scheduler};
use crate::unet::{
    action_to_cell, actions_to_cells, sinusoidal_embedding, FilmUnet, UnetConfig, UNET_CHANNELS,
    UNET_HORIZON,
};
use crate::unet_host::HostUnet;

/// How the network is evaluated at inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Engine {
    /// Plain-Rust forward on the host CPU.
    #[default]
    Native,
    /// The Burn module on the policy's device.
    Burn,
}

/// A denoising run in progress.
#[derive(Debug, Clone)]
pub struct DenoiseState {
    /// Current samples, `rollouts × ACTION_DIM`, normalised, row-major.
    pub x: Vec<f32>,
    /// Number of samples.
    pub rollouts: usize,
    observation: Vec<f32>,
    film: Vec<FilmTable>,
    workspace: HostWorkspace,
    eps: Vec<f32>,
    noise: Vec<f32>,
    invalid: Option<String>,
    /// Where the native network of each step runs when there are several threads: the
    /// rollouts split into one contiguous chunk per thread, each with its own workspace.
    workers: Option<Arc<rayon::ThreadPool>>,
    chunk_workspaces: Vec<HostWorkspace>,
}

impl DenoiseState {
    /// Runs the native network of every later step on `pool`'s threads. The numbers are the
    /// same as on one thread, to the last bit: each rollout's values are computed on their
    /// own (no sum runs across rollouts), and the noise is still drawn in one sequence.
    pub fn run_on(&mut self, pool: Arc<rayon::ThreadPool>) {
        self.workers = Some(pool);
    }
}

/// The inference-time DDPM student.
#[derive(Debug, Clone)]
pub struct DdpmPolicy {
    model: FilmUnet,
    native: HostUnet,
    unet_config: UnetConfig,
    scheduler: DiffusionScheduler,
    normalizer: Normalizer,
    device: Device,
    engine: Engine,
}

impl DdpmPolicy {
    /// Wraps an (inference, non-autodiff) U-Net.
    pub fn new(
        model: FilmUnet,
        unet_config: UnetConfig,
        scheduler_config: &DdpmSchedulerConfig,
        normalizer: Normalizer,
        device: &Device,
    ) -> Result<Self, ModelError> {
        unet_config.validate()?;
        crate::unet::check_observation_dim(&unet_config)?;
        normalizer.validate()?;
        let scheduler = scheduler_config.build()?;
        let native = HostUnet::from_burn(&model)?;
        Ok(Self {
            model,
            native,
            unet_config,
            scheduler,
            normalizer,
            device: device.clone(),
            engine: Engine::Native,
        })
    }

    /// Chooses the engine (see [`Engine`]).
    pub fn with_engine(mut self, engine: Engine) -> Self {
        self.engine = engine;
        self
    }

    /// The engine in use.
    pub fn engine(&self) -> Engine {
        self.engine
    }

    /// The same network with another inference schedule: only `kind`, `num_inference_steps`,
    /// `ddim_eta` and `clip_sample_range` may differ from the checkpoint's scheduler; the
    /// training part (betas, number of train timesteps, what the network predicts) is what
    /// the network learned.
    pub fn with_scheduler(
        mut self,
        scheduler_config: &DdpmSchedulerConfig,
    ) -> Result<Self, ModelError> {
        let trained = self.scheduler.config();
        if scheduler_config.num_train_timesteps != trained.num_train_timesteps
            || scheduler_config.beta_schedule != trained.beta_schedule
            || scheduler_config.beta_start != trained.beta_start
            || scheduler_config.beta_end != trained.beta_end
            || scheduler_config.prediction_type != trained.prediction_type
        {
            return Err(ModelError::config(
                "scheduler",
                "only kind, num_inference_steps, ddim_eta and clip_sample_range may differ \
                 from the checkpoint's scheduler",
            ));
        }
        self.scheduler = scheduler_config.build()?;
        Ok(self)
    }

    /// Number of denoising steps of one run.
    pub fn inference_steps(&self) -> usize {
        self.scheduler.timesteps().len()
    }

    /// The scheduler.
    pub fn scheduler(&self) -> &DiffusionScheduler {
        &self.scheduler
    }

    /// The normaliser the network was trained with.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The U-Net hyper-parameters.
    pub fn unet_config(&self) -> &UnetConfig {
        &self.unet_config
    }

    /// The Burn module.
    pub fn model(&self) -> &FilmUnet {
        &self.model
    }

    /// Starts a denoising run: caches the observation conditioning, draws x_T ~ N(0, I) for
    /// `rollouts` samples. A wrong observation length is reported by the first [`Self::step`].
    pub fn begin(
        &self,
        observation_normalized: &[f32],
        rollouts: usize,
        rng: &mut impl Rng,
    ) -> DenoiseState {
        let x: Vec<f32> = (0..rollouts * ACTION_DIM)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let mut state = DenoiseState {
            x,
            rollouts,
            observation: observation_normalized.to_vec(),
            film: Vec::new(),
            workspace: HostWorkspace::default(),
            eps: vec![0.0; rollouts * ACTION_DIM],
            noise: vec![0.0; rollouts * ACTION_DIM],
            invalid: None,
            workers: None,
            chunk_workspaces: Vec::new(),
        };
        if observation_normalized.len() != OBSERVATION_DIM {
            state.invalid = Some(format!(
                "expected {OBSERVATION_DIM} values, got {}",
                observation_normalized.len()
            ));
            return state;
        }
        if observation_normalized.iter().any(|v| !v.is_finite()) {
            state.invalid = Some("contains NaN or infinity".into());
            return state;
        }
        if self.engine == Engine::Native {
            let encoding = self
                .native
                .encode_observation(observation_normalized, &mut state.workspace);
            state.film = self
                .scheduler
                .timesteps()
                .iter()
                .map(|&t| {
                    self.native
                        .film_table(t as f32, &encoding, &mut state.workspace)
                })
                .collect();
        }
        state
    }

    fn predict_noise_burn(&self, state: &mut DenoiseState, t: usize) -> Result<(), ModelError> {
        let r = state.rollouts;
        let per = UNET_CHANNELS * UNET_HORIZON;
        let mut cells = vec![0.0; r * per];
        actions_to_cells(&state.x, r, &mut cells);
        let d = self.model.step_embedding_dim();
        let mut emb = vec![0.0; d];
        sinusoidal_embedding(t as f32, d, &mut emb);
        let x = Tensor::<3>::from_data(
            TensorData::new(cells, [r, UNET_CHANNELS, UNET_HORIZON]),
            &self.device,
        );
        let e = Tensor::<2>::from_data(TensorData::new(emb.repeat(r), [r, d]), &self.device);
        let o = Tensor::<2>::from_data(
            TensorData::new(state.observation.repeat(r), [r, OBSERVATION_DIM]),
            &self.device,
        );
        let y = self
            .model
            .forward(x, e, o)
            .try_into_vec_as::<f32>()
            .map_err(|e| ModelError::TensorRead {
                stage: "ddpm forward".into(),
                reason: format!("{e:?}"),
            })?;
        for b in 0..r {
            for i in 0..ACTION_DIM {
                let (c, s) = action_to_cell(i);
                state.eps[b * ACTION_DIM + i] = y[b * per + c * UNET_HORIZON + s];
            }
        }
        Ok(())
    }

    /// Applies denoising step `k` (0 = the noisiest, `inference_steps() - 1` = the last) in
    /// place on `state.x`.
    pub fn step(
        &self,
        state: &mut DenoiseState,
        k: usize,
        rng: &mut impl Rng,
    ) -> Result<(), ModelError> {
        if let Some(reason) = &state.invalid {
            return Err(ModelError::input("observation_normalized", reason.clone()));
        }
        let steps = self.inference_steps();
        if k >= steps {
            return Err(ModelError::input(
                "denoising step",
                format!("k = {k} but the run has {steps} steps"),
            ));
        }
        let n = state.rollouts * ACTION_DIM;
        if state.x.len() != n {
            return Err(ModelError::input(
                "state.x",
                format!("expected {n} values, got {}", state.x.len()),
            ));
        }
        state.eps.resize(n, 0.0);
        state.noise.resize(n, 0.0);
        let t = self.scheduler.timesteps()[k];
        match self.engine {
            Engine::Native => {
                if state.film.len() != steps {
                    return Err(ModelError::input(
                        "state",
                        "not started by this policy's begin() with the native engine",
                    ));
                }
                let DenoiseState {
                    x,
                    rollouts,
                    film,
                    workspace,
                    eps,
                    workers,
                    chunk_workspaces,
                    ..
                } = state;
                let parts = workers
                    .as_ref()
                    .map_or(1, |pool| pool.current_num_threads().min(*rollouts));
                match workers {
                    Some(pool) if parts > 1 => {
                        let per = rollouts.div_ceil(parts) * ACTION_DIM;
                        chunk_workspaces.resize_with(parts, HostWorkspace::default);
                        let (native, film) = (&self.native, &film[k]);
                        pool.install(|| {
                            x.par_chunks(per)
                                .zip(eps.par_chunks_mut(per))
                                .zip(chunk_workspaces.par_iter_mut())
                                .for_each(|((x, eps), ws)| {
                                    native.forward(x, x.len() / ACTION_DIM, film, ws, eps)
                                });
                        });
                    }
                    _ => self.native.forward(x, *rollouts, &film[k], workspace, eps),
                }
            }
            Engine::Burn => self.predict_noise_burn(state, t)?,
        }
        if state.eps.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                stage: format!("ddpm denoising step {k} (t = {t})"),
            });
        }
        if self.scheduler.needs_noise(t) {
            for v in state.noise.iter_mut() {
                *v = rng.sample(StandardNormal);
            }
        }
        let DenoiseState { x, eps, noise, .. } = state;
        self.scheduler.step_in_place(eps, t, x, noise);
        Ok(())
    }

    /// Runs all steps without guidance; returns `rollouts × ACTION_DIM` normalised actions.
    pub fn sample(
        &self,
        observation_normalized: &[f32],
        rollouts: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<f32>, ModelError> {
        let mut state = self.begin(observation_normalized, rollouts, rng);
        for k in 0..self.inference_steps() {
            self.step(&mut state, k, rng)?;
        }
        Ok(state.x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn policy() -> DdpmPolicy {
        let device = crate::default_device();
        let cfg = UnetConfig::new()
            .with_down_dims(vec![8, 16])
            .with_step_embedding_dim(8)
            .with_observation_embedding_dim(8);
        let model = crate::locked_init(&device, |d| cfg.init(d));
        DdpmPolicy::new(
            model,
            cfg,
            &DdpmSchedulerConfig::default(),
            Normalizer::default(),
            &device,
        )
        .unwrap()
    }

    #[test]
    fn step_equals_network_plus_scheduler_and_engines_agree() {
        let p = policy();
        let obs: Vec<f32> = (0..43).map(|i| (i as f32 * 0.1).cos() * 0.5).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut s_native = p.begin(&obs, 4, &mut rng);
        let pb = p.clone().with_engine(Engine::Burn);
        let mut s_burn = s_native.clone();
        let x_before = s_native.x.clone();
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        p.step(&mut s_native, 1, &mut r1).unwrap();
        pb.step(&mut s_burn, 1, &mut r2).unwrap();
        for (a, b) in s_native.x.iter().zip(&s_burn.x) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
        // The same step by hand: eps from the network, then the scheduler's update with the same noise.
        let mut r3 = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let noise: Vec<f32> = (0..x_before.len())
            .map(|_| r3.sample(StandardNormal))
            .collect();
        let want = p.scheduler().step(&s_native.eps, 60, &x_before, &noise);
        for (a, b) in s_native.x.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn steps_on_several_threads_give_the_same_numbers() {
        let p = policy();
        let obs: Vec<f32> = (0..43).map(|i| (i as f32 * 0.3).sin() * 0.5).collect();
        // 7 rollouts: uneven chunks on 2 and 3 threads
        for threads in [2, 3] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut one = p.begin(&obs, 7, &mut rng);
            let mut many = one.clone();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            many.run_on(Arc::new(pool));
            let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            for k in 0..p.inference_steps() {
                p.step(&mut one, k, &mut r1).unwrap();
                p.step(&mut many, k, &mut r2).unwrap();
                assert_eq!(one.x, many.x, "{threads} threads, step {k}");
            }
        }
    }

    #[test]
    fn sample_shape_and_errors() {
        let p = policy();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let out = p.sample(&[0.0; 43], 8, &mut rng).unwrap();
        assert_eq!(out.len(), 8 * ACTION_DIM);
        assert!(
            out.iter().all(|v| v.abs() <= 1.0 + 1e-5),
            "last step returns the clipped x̂0"
        );
        assert!(p.sample(&[0.0; 42], 8, &mut rng).is_err());
        let mut s = p.begin(&[0.0; 43], 2, &mut rng);
        assert!(p.step(&mut s, 5, &mut rng).is_err());
    }
}
