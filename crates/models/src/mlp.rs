//! The Deep-PANTHER-style MLP student: observation → `heads × ACTION_DIM` (tanh, normalised).
//! The Burn module and the inference policy; both run the one architecture,
//! [`crate::topology::mlp_run`], the module over Burn tensors and the policy over the host
//! kernels with the layers' weights copied out once.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use crate::burn_ops::BurnOps;
use crate::error::ModelError;
use crate::host_ops::{HostOps, HostWorkspace};
use crate::layout::{ACTION_DIM, OBSERVATION_DIM};
use crate::native::NativeLinear;
use crate::normalizer::Normalizer;
use crate::topology::mlp_run;
use crate::unet::{MAX_PARAMETERS, MAX_WIDTH};

/// Most heads (output trajectories) of an MLP: the sampler's most rollouts.
pub const MAX_HEADS: usize = 1024;

/// Most hidden layers of an MLP.
pub const MAX_HIDDEN_LAYERS: usize = 16;

/// Hyper-parameters of the MLP student. Ranges (checked by [`MlpConfig::validate`], so also
/// when a checkpoint's metadata is read): 1 to [`MAX_HEADS`] heads, at most
/// [`MAX_HIDDEN_LAYERS`] hidden layers each 1 to [`MAX_WIDTH`] wide, at most
/// [`MAX_PARAMETERS`] in all.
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
        if self.heads > MAX_HEADS {
            return Err(ModelError::config(
                "mlp.heads",
                format!("must be at most {MAX_HEADS}, got {}", self.heads),
            ));
        }
        if self.hidden_sizes.len() > MAX_HIDDEN_LAYERS {
            return Err(ModelError::config(
                "mlp.hidden_sizes",
                format!(
                    "must list at most {MAX_HIDDEN_LAYERS} layers, got {}",
                    self.hidden_sizes.len()
                ),
            ));
        }
        if let Some(i) = self
            .hidden_sizes
            .iter()
            .position(|h| *h == 0 || *h > MAX_WIDTH)
        {
            return Err(ModelError::config(
                format!("mlp.hidden_sizes[{i}]"),
                format!("must be in 1..={MAX_WIDTH}, got {}", self.hidden_sizes[i]),
            ));
        }
        let parameters = self.parameter_count();
        if parameters > MAX_PARAMETERS {
            return Err(ModelError::config(
                "mlp.hidden_sizes",
                format!("the network would have {parameters} parameters, more than the {MAX_PARAMETERS} allowed"),
            ));
        }
        Ok(())
    }

    /// The number of weights and biases of the network [`MlpConfig::init`] builds (exact).
    pub fn parameter_count(&self) -> u128 {
        let mut dims = vec![self.observation_dim as u128];
        dims.extend(self.hidden_sizes.iter().map(|&h| h as u128));
        dims.push(self.heads as u128 * ACTION_DIM as u128);
        dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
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
        let layers: Vec<&Linear> = self.layers.iter().collect();
        mlp_run(&mut BurnOps::new(), &layers, observation)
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
        let mut workspace = HostWorkspace::default();
        let mut ops = HostOps::new(&mut workspace, 1, &[]);
        let a = mlp_run(&mut ops, &self.layers, observation_normalized.to_vec());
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
    use std::path::Path;

    use super::*;
    use burn::tensor::TensorData;

    /// Largest |host − Burn| of the heads for a few observations.
    fn max_host_burn_difference(policy: &MlpPolicy) -> f32 {
        let device = crate::default_device();
        let mut worst = 0.0f32;
        for k in 0..3 {
            let obs: Vec<f32> = (0..OBSERVATION_DIM)
                .map(|i| (i as f32 * 0.7 + k as f32).sin())
                .collect();
            let burn_out = policy
                .model()
                .forward(Tensor::<2>::from_data(
                    TensorData::new(obs.clone(), [1, OBSERVATION_DIM]),
                    &device,
                ))
                .try_into_vec_as::<f32>()
                .unwrap();
            let out = policy.predict(&obs).unwrap();
            assert_eq!(out.len(), policy.heads() * ACTION_DIM);
            assert_eq!(out.len(), burn_out.len());
            for (a, b) in out.iter().zip(&burn_out) {
                worst = worst.max((a - b).abs());
            }
        }
        worst
    }

    #[test]
    fn host_predict_matches_burn() {
        let device = crate::default_device();
        for cfg in [
            MlpConfig::new(),
            MlpConfig::new()
                .with_hidden_sizes(vec![16, 12])
                .with_heads(3),
            MlpConfig::new().with_hidden_sizes(vec![]).with_heads(1),
        ] {
            let model = crate::seeded_init(&device, 5, |d| cfg.init(d));
            let p = MlpPolicy::new(model, cfg.clone(), Normalizer::default()).unwrap();
            let worst = max_host_burn_difference(&p);
            assert!(
                worst < 1e-5,
                "{:?}: host and Burn differ by {worst}",
                cfg.hidden_sizes
            );
            assert!(p.predict(&[0.0; 40]).is_err());
        }
    }

    #[test]
    fn host_predict_matches_burn_for_the_shipped_checkpoint() {
        let source = crate::CheckpointSource::resolve(Path::new("embedded:mlp")).unwrap();
        let (student, _) = source
            .load_student_with_meta(&crate::default_device())
            .unwrap();
        let crate::Student::Mlp(policy) = student else {
            panic!("the shipped mlp checkpoint holds an MLP student");
        };
        assert_eq!(policy.config(), &MlpConfig::new());
        let worst = max_host_burn_difference(&policy);
        assert!(worst < 1e-5, "shipped MLP: host and Burn differ by {worst}");
    }
}
