//! The Deep-PANTHER-style MLP student: observation → `heads × ACTION_DIM` (tanh, normalised),
//! with a plain-Rust forward for inference.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::error::ModelError;
use crate::layout::{ACTION_DIM, OBSERVATION_DIM};
use crate::native::NativeLinear;
use crate::normalizer::Normalizer;

/// Hyper-parameters of the MLP student.
#[derive(Config, Debug, PartialEq)]
pub struct MlpConfig {
    /// Observation length (43).
    #[config(default = 43)]
    pub observation_dim: usize,
    /// Hidden layer widths (ReLU after each).
    #[config(default = "vec![128, 128]")]
    pub hidden_sizes: Vec<usize>,
    /// Number of output trajectories (heads).
    #[config(default = 8)]
    pub heads: usize,
}

impl MlpConfig {
    /// Checks the hyper-parameters.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.observation_dim != OBSERVATION_DIM {
            return Err(ModelError::config(
                "mlp.observation_dim",
                format!("must be {OBSERVATION_DIM}"),
            ));
        }
        if self.heads == 0 {
            return Err(ModelError::config("mlp.heads", "must be >= 1"));
        }
        if let Some(i) = self.hidden_sizes.iter().position(|h| *h == 0) {
            return Err(ModelError::config(
                format!("mlp.hidden_sizes[{i}]"),
                "must be > 0",
            ));
        }
        Ok(())
    }

    /// Builds the network on `device` (random weights).
    pub fn init(&self, device: &Device) -> Mlp {
        let mut dims = vec![self.observation_dim];
        dims.extend_from_slice(&self.hidden_sizes);
        dims.push(self.heads * ACTION_DIM);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp {
            layers,
            heads: self.heads,
        }
    }
}

/// The MLP.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    heads: usize,
}

impl Mlp {
    /// `[batch, 43]` → `[batch, heads · 22]` in (-1, 1).
    pub fn forward(&self, observation: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len().saturating_sub(1);
        let mut x = observation;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            x = if i < last { relu(x) } else { x.tanh() };
        }
        x
    }

    /// Number of heads.
    pub fn heads(&self) -> usize {
        self.heads
    }
}

/// The inference-time MLP student.
#[derive(Debug, Clone)]
pub struct MlpPolicy {
    model: Mlp,
    layers: Vec<NativeLinear>,
    config: MlpConfig,
    normalizer: Normalizer,
}

impl MlpPolicy {
    /// Wraps an (inference, non-autodiff) MLP.
    pub fn new(model: Mlp, config: MlpConfig, normalizer: Normalizer) -> Result<Self, ModelError> {
        config.validate()?;
        normalizer.validate()?;
        let layers = model
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| NativeLinear::from_burn(l, &format!("mlp.layers[{i}]")))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            model,
            layers,
            config,
            normalizer,
        })
    }

    /// Number of heads (trajectories per query).
    pub fn heads(&self) -> usize {
        self.config.heads
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// The normaliser the network was trained with.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The Burn module.
    pub fn model(&self) -> &Mlp {
        &self.model
    }

    /// `heads × ACTION_DIM` normalised actions for one normalised observation.
    pub fn predict(&self, observation_normalized: &[f32]) -> Result<Vec<f32>, ModelError> {
        if observation_normalized.len() != OBSERVATION_DIM {
            return Err(ModelError::input(
                "observation_normalized",
                format!(
                    "expected {OBSERVATION_DIM} values, got {}",
                    observation_normalized.len()
                ),
            ));
        }
        let mut a = observation_normalized.to_vec();
        let mut b = Vec::new();
        let last = self.layers.len().saturating_sub(1);
        for (i, layer) in self.layers.iter().enumerate() {
            layer.forward(&a, 1, &mut b);
            if i < last {
                b.iter_mut().for_each(|v| *v = v.max(0.0));
            } else {
                b.iter_mut().for_each(|v| *v = v.tanh());
            }
            std::mem::swap(&mut a, &mut b);
        }
        if a.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                stage: "mlp forward".into(),
            });
        }
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn native_predict_matches_burn() {
        let device = crate::default_device();
        let cfg = MlpConfig::new()
            .with_hidden_sizes(vec![16, 12])
            .with_heads(3);
        let model = crate::locked_init(&device, |d| cfg.init(d));
        let obs: Vec<f32> = (0..43).map(|i| (i as f32 * 0.7).sin()).collect();
        let burn_out = model
            .forward(Tensor::<2>::from_data(
                TensorData::new(obs.clone(), [1, 43]),
                &device,
            ))
            .try_into_vec_as::<f32>()
            .unwrap();
        let p = MlpPolicy::new(model, cfg, Normalizer::default()).unwrap();
        let out = p.predict(&obs).unwrap();
        assert_eq!(out.len(), 3 * ACTION_DIM);
        for (a, b) in out.iter().zip(&burn_out) {
            assert!((a - b).abs() < 1e-5);
        }
        assert!(p.predict(&obs[..40]).is_err());
    }
}
