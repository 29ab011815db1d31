//! DDPM / DDIM noise schedulers on plain `f32` slices (candle's style, diffusers' arithmetic).
//!
//! squaredcos_cap_v2 (or linear) betas, the network predicting the noise (`epsilon`) or the
//! clean sample (`sample`, as Janner et al.'s Diffuser does for trajectories), x̂0 clipped to
//! `[-clip_sample_range, clip_sample_range]`, DDPM "fixed_small" variance, and strided
//! inference timesteps `(0..n).map(|i| i * (T / n)).rev()` ("leading" spacing) when the
//! inference steps are fewer than the training steps: T = 100, n = 5 → [80, 60, 40, 20, 0].

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Which sampler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SchedulerKind {
    /// Ancestral DDPM sampling.
    #[default]
    Ddpm,
    /// Deterministic (eta = 0) or stochastic DDIM sampling.
    Ddim,
}

/// The beta schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BetaSchedule {
    /// Nichol & Dhariwal's cosine schedule, betas capped at 0.999.
    #[default]
    SquaredcosCapV2,
    /// Linear betas from `beta_start` to `beta_end`.
    Linear,
}

/// What the network predicts (diffusers' `prediction_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PredictionType {
    /// The noise ε that was added (DDPM's original parametrisation).
    #[default]
    Epsilon,
    /// The clean sample x0 itself: a dimension every demonstration shares (q7 in the
    /// `goal_line` frame is always 0) is then a constant for the network to output, where ε
    /// prediction must reproduce `x_t / sqrt(1 - ᾱ_t)` through the network.
    Sample,
}

/// Most diffusion steps in training (the schedule's tables hold one entry per step).
pub const MAX_TRAIN_TIMESTEPS: usize = 10_000;

/// Scheduler hyper-parameters (stored in the checkpoint). Ranges: `num_train_timesteps` 2 to
/// [`MAX_TRAIN_TIMESTEPS`], `num_inference_steps` 1 to it, `clip_sample_range` positive,
/// `ddim_eta` in [0, 1], a linear schedule's betas `0 < beta_start <= beta_end < 1`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpmSchedulerConfig {
    /// `"ddpm"` or `"ddim"`.
    pub kind: SchedulerKind,
    /// Diffusion steps in training.
    pub num_train_timesteps: usize,
    /// Denoising steps at inference.
    pub num_inference_steps: usize,
    /// Beta schedule.
    pub beta_schedule: BetaSchedule,
    /// First beta of the linear schedule.
    pub beta_start: f64,
    /// Last beta of the linear schedule.
    pub beta_end: f64,
    /// Clip x̂0 to ± this range (`None` disables clipping).
    pub clip_sample_range: Option<f32>,
    /// DDIM's eta (0 = deterministic).
    pub ddim_eta: f32,
    /// What the network predicts (checkpoints written before this field existed read as
    /// `epsilon`).
    pub prediction_type: PredictionType,
}

impl Default for DdpmSchedulerConfig {
    fn default() -> Self {
        Self {
            kind: SchedulerKind::Ddpm,
            num_train_timesteps: 100,
            num_inference_steps: 5,
            beta_schedule: BetaSchedule::SquaredcosCapV2,
            beta_start: 1e-4,
            beta_end: 0.02,
            clip_sample_range: Some(1.0),
            ddim_eta: 0.0,
            prediction_type: PredictionType::Epsilon,
        }
    }
}

impl DdpmSchedulerConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.num_train_timesteps < 2 || self.num_train_timesteps > MAX_TRAIN_TIMESTEPS {
            return Err(ModelError::config(
                "scheduler.num_train_timesteps",
                format!(
                    "must be in 2..={MAX_TRAIN_TIMESTEPS}, got {}",
                    self.num_train_timesteps
                ),
            ));
        }
        if self.num_inference_steps == 0 || self.num_inference_steps > self.num_train_timesteps {
            return Err(ModelError::config(
                "scheduler.num_inference_steps",
                format!("must be in 1..={}", self.num_train_timesteps),
            ));
        }
        if let Some(r) = self.clip_sample_range {
            if !(r.is_finite() && r > 0.0) {
                return Err(ModelError::config(
                    "scheduler.clip_sample_range",
                    "must be > 0",
                ));
            }
        }
        if self.beta_schedule == BetaSchedule::Linear
            && !(self.beta_start > 0.0 && self.beta_end < 1.0 && self.beta_start <= self.beta_end)
        {
            return Err(ModelError::config(
                "scheduler.beta_start/beta_end",
                "need 0 < start <= end < 1",
            ));
        }
        if !(self.ddim_eta.is_finite() && self.ddim_eta >= 0.0 && self.ddim_eta <= 1.0) {
            return Err(ModelError::config(
                "scheduler.ddim_eta",
                "must be in [0, 1]",
            ));
        }
        Ok(())
    }

    /// Builds the scheduler.
    pub fn build(&self) -> Result<DiffusionScheduler, ModelError> {
        self.validate()?;
        DiffusionScheduler::new(self.clone())
    }
}

/// The scheduler interface the denoiser uses.
pub trait Scheduler {
    /// Inference timesteps, noisiest first.
    fn timesteps(&self) -> &[usize];
    /// `x_t = sqrt(ᾱ_t) x0 + sqrt(1 - ᾱ_t) noise`.
    fn add_noise(&self, x0: &[f32], noise: &[f32], t: usize) -> Vec<f32>;
    /// One reverse step from `x_t` given the network's output (noise or clean sample, as the
    /// config's `prediction_type` says); `noise` is a standard normal draw of the same length
    /// (used only by stochastic steps).
    fn step(&self, model_output: &[f32], t: usize, x_t: &[f32], noise: &[f32]) -> Vec<f32>;
}

/// DDPM or DDIM scheduler.
#[derive(Debug, Clone)]
pub struct DiffusionScheduler {
    config: DdpmSchedulerConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
    timesteps: Vec<usize>,
}

fn alpha_bar(t: f64) -> f64 {
    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
        .cos()
        .powi(2)
}

impl DiffusionScheduler {
    fn new(config: DdpmSchedulerConfig) -> Result<Self, ModelError> {
        let n = config.num_train_timesteps;
        let betas: Vec<f64> = match config.beta_schedule {
            BetaSchedule::SquaredcosCapV2 => (0..n)
                .map(|i| {
                    let t1 = i as f64 / n as f64;
                    let t2 = (i + 1) as f64 / n as f64;
                    (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
                })
                .collect(),
            BetaSchedule::Linear => (0..n)
                .map(|i| {
                    config.beta_start
                        + (config.beta_end - config.beta_start) * i as f64 / (n - 1) as f64
                })
                .collect(),
        };
        let mut alphas_cumprod = Vec::with_capacity(n);
        let mut acc = 1.0;
        for b in &betas {
            acc *= 1.0 - b;
            alphas_cumprod.push(acc);
        }
        let ratio = n / config.num_inference_steps;
        let timesteps = (0..config.num_inference_steps)
            .rev()
            .map(|i| i * ratio)
            .collect();
        Ok(Self {
            config,
            betas,
            alphas_cumprod,
            timesteps,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DdpmSchedulerConfig {
        &self.config
    }

    /// β_t for every training step.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    /// ᾱ_t for every training step.
    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    /// The step after `t` on the inference grid (negative = past the end).
    pub fn previous_timestep(&self, t: usize) -> isize {
        t as isize - (self.config.num_train_timesteps / self.config.num_inference_steps) as isize
    }

    /// Whether step `t` draws noise (so the caller can skip drawing it).
    pub fn needs_noise(&self, t: usize) -> bool {
        match self.config.kind {
            SchedulerKind::Ddpm => t > 0,
            SchedulerKind::Ddim => self.config.ddim_eta > 0.0 && t > 0,
        }
    }

    /// In-place variant of [`Scheduler::add_noise`].
    pub fn add_noise_into(&self, x0: &[f32], noise: &[f32], t: usize, out: &mut [f32]) {
        let a = self.alphas_cumprod[t.min(self.alphas_cumprod.len() - 1)];
        let (sa, sb) = (a.sqrt() as f32, (1.0 - a).sqrt() as f32);
        for ((o, x), e) in out.iter_mut().zip(x0).zip(noise) {
            *o = sa * x + sb * e;
        }
    }

    /// The training target for a clean sample `x0` noised with `noise`: what the network
    /// learns to predict.
    pub fn training_target(&self, x0: f32, noise: f32) -> f32 {
        match self.config.prediction_type {
            PredictionType::Epsilon => noise,
            PredictionType::Sample => x0,
        }
    }

    /// In-place variant of [`Scheduler::step`]: `x` holds `x_t` on entry and `x_{prev}` on exit.
    pub fn step_in_place(&self, model_output: &[f32], t: usize, x: &mut [f32], noise: &[f32]) {
        let t = t.min(self.alphas_cumprod.len() - 1);
        let prev = self.previous_timestep(t);
        let a_t = self.alphas_cumprod[t];
        let a_prev = if prev >= 0 {
            self.alphas_cumprod[prev as usize]
        } else {
            1.0
        };
        let beta_prod_t = 1.0 - a_t;
        let beta_prod_prev = 1.0 - a_prev;
        let clip = self.config.clip_sample_range;
        let prediction = self.config.prediction_type;
        // (x̂0 clipped, ε̂) from x_t and the network's output, as diffusers computes them:
        // ε̂ comes from the unclipped x̂0.
        let x0_eps_of = |xt: f32, out: f32| -> (f32, f32) {
            let (x0, eps) = match prediction {
                PredictionType::Epsilon => (
                    ((xt as f64 - beta_prod_t.sqrt() * out as f64) / a_t.sqrt()) as f32,
                    out,
                ),
                PredictionType::Sample => (
                    out,
                    ((xt as f64 - a_t.sqrt() * out as f64) / beta_prod_t.sqrt()) as f32,
                ),
            };
            match clip {
                Some(r) => (x0.clamp(-r, r), eps),
                None => (x0, eps),
            }
        };
        match self.config.kind {
            SchedulerKind::Ddpm => {
                let current_alpha = a_t / a_prev;
                let current_beta = 1.0 - current_alpha;
                let coef_x0 = (a_prev.sqrt() * current_beta / beta_prod_t) as f32;
                let coef_xt = (current_alpha.sqrt() * beta_prod_prev / beta_prod_t) as f32;
                let variance = (beta_prod_prev / beta_prod_t * current_beta).max(1e-20);
                let sigma = if t > 0 { variance.sqrt() as f32 } else { 0.0 };
                for (i, xi) in x.iter_mut().enumerate() {
                    let (x0, _) = x0_eps_of(*xi, model_output[i]);
                    let mean = coef_x0 * x0 + coef_xt * *xi;
                    *xi = if sigma > 0.0 {
                        mean + sigma * noise[i]
                    } else {
                        mean
                    };
                }
            }
            SchedulerKind::Ddim => {
                let variance = (beta_prod_prev / beta_prod_t) * (1.0 - a_t / a_prev);
                let std_dev = self.config.ddim_eta as f64 * variance.sqrt();
                let dir = (1.0 - a_prev - std_dev * std_dev).max(0.0).sqrt() as f32;
                let sa = a_prev.sqrt() as f32;
                let sd = std_dev as f32;
                for (i, xi) in x.iter_mut().enumerate() {
                    let (x0, eps) = x0_eps_of(*xi, model_output[i]);
                    let mut v = sa * x0 + dir * eps;
                    if sd > 0.0 && t > 0 {
                        v += sd * noise[i];
                    }
                    *xi = v;
                }
            }
        }
    }
}

impl Scheduler for DiffusionScheduler {
    fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    fn add_noise(&self, x0: &[f32], noise: &[f32], t: usize) -> Vec<f32> {
        let mut out = vec![0.0; x0.len()];
        self.add_noise_into(x0, noise, t, &mut out);
        out
    }

    fn step(&self, model_output: &[f32], t: usize, x_t: &[f32], noise: &[f32]) -> Vec<f32> {
        let mut out = x_t.to_vec();
        self.step_in_place(model_output, t, &mut out, noise);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn strided_timesteps() {
        let s = DdpmSchedulerConfig::default().build().unwrap();
        assert_eq!(s.timesteps(), &[80, 60, 40, 20, 0]);
        let full = DdpmSchedulerConfig {
            num_inference_steps: 100,
            ..Default::default()
        }
        .build()
        .unwrap();
        assert_eq!(full.timesteps().len(), 100);
        assert_eq!(full.timesteps()[0], 99);
        assert!(s.betas().iter().all(|b| *b > 0.0 && *b <= 0.999));
    }

    #[test]
    fn ddpm_step_matches_posterior_mean_closed_form() {
        // Hand computation of the DDPM posterior q(x_{t'} | x_t, x̂0) with t' = t - 20.
        let s = DdpmSchedulerConfig::default().build().unwrap();
        let n = 100.0f64;
        let ab = |t: usize| -> f64 {
            let mut acc = 1.0;
            for i in 0..=t {
                let b = (1.0 - alpha_bar((i + 1) as f64 / n) / alpha_bar(i as f64 / n)).min(0.999);
                acc *= 1.0 - b;
            }
            acc
        };
        let t = 60;
        let (a_t, a_p) = (ab(t), ab(40));
        let x_t = [0.3f32, -0.8, 0.05, 2.5];
        let eps = [0.1f32, -0.4, 0.9, -0.2];
        let noise = [0.5f32, -1.0, 0.25, 0.0];
        let got = s.step(&eps, t, &x_t, &noise);
        for i in 0..4 {
            let x0 = ((x_t[i] as f64 - (1.0 - a_t).sqrt() * eps[i] as f64) / a_t.sqrt())
                .clamp(-1.0, 1.0);
            let alpha = a_t / a_p;
            let beta = 1.0 - alpha;
            let mean = a_p.sqrt() * beta / (1.0 - a_t) * x0
                + alpha.sqrt() * (1.0 - a_p) / (1.0 - a_t) * x_t[i] as f64;
            let var = (1.0 - a_p) / (1.0 - a_t) * beta;
            let want = mean + var.sqrt() * noise[i] as f64;
            assert!(
                (got[i] as f64 - want).abs() < 1e-5,
                "{i}: {} vs {want}",
                got[i]
            );
        }
        // Last step (t = 0): no noise, the clipped x̂0 comes out.
        let last = s.step(&eps, 0, &x_t, &noise);
        for i in 0..4 {
            let a0 = ab(0);
            let x0 =
                ((x_t[i] as f64 - (1.0 - a0).sqrt() * eps[i] as f64) / a0.sqrt()).clamp(-1.0, 1.0);
            assert!((last[i] as f64 - x0).abs() < 1e-5);
        }
    }

    #[test]
    fn ddim_deterministic_step_closed_form() {
        let s = DdpmSchedulerConfig {
            kind: SchedulerKind::Ddim,
            ..Default::default()
        }
        .build()
        .unwrap();
        let (a_t, a_p) = (s.alphas_cumprod()[80], s.alphas_cumprod()[60]);
        let got = s.step(&[0.2], 80, &[0.4], &[9.0]);
        let x0 = ((0.4 - (1.0 - a_t).sqrt() * 0.2) / a_t.sqrt()).clamp(-1.0, 1.0);
        let want = a_p.sqrt() * x0 + (1.0 - a_p).sqrt() * 0.2;
        assert!((got[0] as f64 - want).abs() < 1e-5);
    }

    proptest::proptest! {
        /// A network that predicts x0 and one that predicts the matching noise make the same
        /// step, for both samplers and with or without clipping.
        #[test]
        fn sample_and_epsilon_prediction_make_the_same_step(
            x0 in -0.9f32..0.9,
            eps in -2.0f32..2.0,
            noise in -2.0f32..2.0,
            t_index in 0usize..5,
            ddim in proptest::bool::ANY,
        ) {
            let kind = if ddim { SchedulerKind::Ddim } else { SchedulerKind::Ddpm };
            let config = |prediction_type| DdpmSchedulerConfig {
                kind,
                prediction_type,
                ddim_eta: 0.5,
                ..Default::default()
            };
            let by_eps = config(PredictionType::Epsilon).build().unwrap();
            let by_x0 = config(PredictionType::Sample).build().unwrap();
            let t = by_eps.timesteps()[t_index];
            let x_t = by_eps.add_noise(&[x0], &[eps], t);
            let a = by_eps.step(&[eps], t, &x_t, &[noise])[0];
            let b = by_x0.step(&[x0], t, &x_t, &[noise])[0];
            proptest::prop_assert!((a - b).abs() < 1e-3, "t {t}: {a} vs {b}");
            proptest::prop_assert_eq!(by_x0.training_target(x0, eps), x0);
            proptest::prop_assert_eq!(by_eps.training_target(x0, eps), eps);
        }
    }

    #[test]
    fn sample_prediction_last_step_returns_the_clipped_prediction() {
        let s = DdpmSchedulerConfig {
            prediction_type: PredictionType::Sample,
            ..Default::default()
        }
        .build()
        .unwrap();
        let out = s.step(&[0.25, 1.7], 0, &[0.9, -0.3], &[3.0, 3.0]);
        assert!(
            (out[0] - 0.25).abs() < 1e-6 && (out[1] - 1.0).abs() < 1e-6,
            "{out:?}"
        );
    }

    #[test]
    fn add_noise_matches_its_marginal() {
        let s = DdpmSchedulerConfig::default().build().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for t in [0usize, 30, 99] {
            let x0 = 0.6f32;
            let count = 40_000;
            let samples: Vec<f32> = (0..count)
                .map(|_| {
                    let e: f32 = StandardNormal.sample(&mut rng);
                    s.add_noise(&[x0], &[e], t)[0]
                })
                .collect();
            let mean = samples.iter().map(|v| *v as f64).sum::<f64>() / count as f64;
            let var = samples
                .iter()
                .map(|v| (*v as f64 - mean).powi(2))
                .sum::<f64>()
                / count as f64;
            let a = s.alphas_cumprod()[t];
            assert!(
                (mean - a.sqrt() * x0 as f64).abs() < 0.02,
                "t {t} mean {mean}"
            );
            assert!(
                (var - (1.0 - a)).abs() < 0.02 * (1.0 - a).max(0.05),
                "t {t} var {var}"
            );
        }
    }
}
