//! Exponential moving average of a module's weights (diffusion_policy's `EMAModel`): decay
//! `1 - (1 + step / inv_gamma)^(-power)` clamped to `[min_decay, max_decay]`, zero on the
//! first update. Burn has no EMA helper: the weights are read and the averages written
//! through [`cgd_models::parameters`].

use burn::module::Module;
use burn::tensor::Device;
use cgd_models::parameters::{read_parameters, write_parameters};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// EMA hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmaConfig {
    /// Whether the DDPM student keeps and ships an EMA of its weights.
    pub enabled: bool,
    /// Warm-up power (0.75 in diffusion_policy).
    pub power: f64,
    /// Warm-up inverse gamma.
    pub inv_gamma: f64,
    /// Lower bound of the decay.
    pub min_decay: f64,
    /// Upper bound of the decay.
    pub max_decay: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            power: 0.75,
            inv_gamma: 1.0,
            min_decay: 0.0,
            max_decay: 0.9999,
        }
    }
}

impl EmaConfig {
    /// Decay used by the update after optimisation step `optimization_step` (0-based count
    /// of updates already made).
    pub fn decay(&self, optimization_step: u64) -> f64 {
        let step = optimization_step.saturating_sub(1);
        if step == 0 {
            return 0.0;
        }
        let value = 1.0 - (1.0 + step as f64 / self.inv_gamma).powf(-self.power);
        value.clamp(self.min_decay, self.max_decay)
    }
}

/// The running average.
#[derive(Debug, Clone)]
pub struct Ema {
    config: EmaConfig,
    values: Vec<Vec<f32>>,
    updates: u64,
}

impl Ema {
    /// Starts from the module's current weights.
    pub fn new<M: Module>(config: EmaConfig, module: &M) -> Result<Self, TrainError> {
        Ok(Self {
            config,
            values: read_parameters(module)?,
            updates: 0,
        })
    }

    /// Restores a saved average (`updates` = number of updates already made).
    pub fn from_parts(config: EmaConfig, values: Vec<Vec<f32>>, updates: u64) -> Self {
        Self {
            config,
            values,
            updates,
        }
    }

    /// Number of updates made.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Folds the module's current weights into the average.
    pub fn update<M: Module>(&mut self, module: &M) -> Result<(), TrainError> {
        let decay = self.config.decay(self.updates) as f32;
        let current = read_parameters(module)?;
        if current.len() != self.values.len() {
            return Err(TrainError::Data {
                reason: "ema update: the parameter count changed".into(),
            });
        }
        for (avg, cur) in self.values.iter_mut().zip(current) {
            for (a, c) in avg.iter_mut().zip(cur) {
                *a = decay * *a + (1.0 - decay) * c;
            }
        }
        self.updates += 1;
        Ok(())
    }

    /// A copy of `module` holding the averaged weights, on `device`.
    pub fn apply<M: Module>(&self, module: M, device: &Device) -> Result<M, TrainError> {
        Ok(write_parameters(module, &self.values, device)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_models::MlpConfig;

    #[test]
    fn decay_warm_up_and_average() {
        let c = EmaConfig::default();
        assert_eq!(c.decay(0), 0.0);
        assert_eq!(c.decay(1), 0.0);
        assert!((c.decay(2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert!(c.decay(10_000_000) <= 0.9999);

        let device = cgd_models::default_device();
        let cfg = MlpConfig::new().with_hidden_sizes(vec![4]).with_heads(1);
        let a = cgd_models::locked_init(&device, |d| cfg.init(d));
        let b = cgd_models::locked_init(&device, |d| cfg.init(d));
        let mut ema = Ema::new(c.clone(), &a).unwrap();
        ema.update(&b).unwrap(); // decay 0: copy of b
        let vb = read_parameters(&b).unwrap();
        let avg = read_parameters(&ema.apply(a.clone(), &device).unwrap()).unwrap();
        assert_eq!(avg, vb);
        ema.update(&a).unwrap(); // decay 0 again (step 1)
        ema.update(&b).unwrap(); // decay d2
        let d = c.decay(2) as f32;
        let va = read_parameters(&a).unwrap();
        let avg = read_parameters(&ema.apply(a, &device).unwrap()).unwrap();
        let want = d * va[0][0] + (1.0 - d) * vb[0][0];
        assert!((avg[0][0] - want).abs() < 1e-6);
    }
}
