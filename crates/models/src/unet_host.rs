//! The FiLM U-Net on the host engine: its weights gathered once from a [`FilmUnet`], run by
//! [`crate::topology`]'s U-Net functions over [`HostOps`], with the work split the way the
//! denoising loop needs it (the observation encoded once per run, the FiLM projections once
//! per diffusion step, the trunk once per denoising step).

use crate::error::ModelError;
use crate::host_ops::{FilmTable, FromBurn, HostLayers, HostOps, HostWorkspace};
use crate::layout::ACTION_DIM;
use crate::native::NativeLinear;
use crate::topology::{
    unet_condition, unet_film, unet_observation_encoding, unet_trunk, UnetLayers,
};
use crate::unet::{action_to_cell, sinusoidal_embedding, FilmUnet, UNET_HORIZON};

/// A [`FilmUnet`]'s weights on the host (inference only, one condition per call).
#[derive(Debug, Clone)]
pub(crate) struct HostUnet {
    layers: UnetLayers<HostLayers>,
    films: Vec<NativeLinear>,
    step_embedding_dim: usize,
    action_channels: usize,
}

impl HostUnet {
    /// Copies the weights out of a Burn U-Net.
    pub fn from_burn(net: &FilmUnet) -> Result<Self, ModelError> {
        let mut gather = FromBurn::default();
        let layers = net.layers().try_map(&mut gather)?;
        Ok(Self {
            action_channels: layers.final_conv.c_out,
            layers,
            films: gather.films,
            step_embedding_dim: net.step_embedding_dim(),
        })
    }

    /// The observation encoder output for one normalised observation.
    pub fn encode_observation(&self, observation: &[f32], ws: &mut HostWorkspace) -> Vec<f32> {
        let mut ops = HostOps::new(ws, 1, &self.films);
        unet_observation_encoding(&self.layers, &mut ops, observation.to_vec())
    }

    /// Every FiLM projection for diffusion step `timestep` and an encoded observation.
    pub fn film_table(
        &self,
        timestep: f32,
        observation_encoding: &[f32],
        ws: &mut HostWorkspace,
    ) -> FilmTable {
        let mut embedding = vec![0.0; self.step_embedding_dim];
        sinusoidal_embedding(timestep, self.step_embedding_dim, &mut embedding);
        let mut ops = HostOps::new(ws, 1, &self.films);
        let condition = unet_condition(
            &self.layers,
            &mut ops,
            embedding,
            observation_encoding.to_vec(),
        );
        unet_film(&mut ops, condition)
    }

    /// Predicts the noise for `batch` rows of normalised actions (`batch × 22`) that share one
    /// condition; writes `batch × 22` values into `eps`.
    pub fn forward(
        &self,
        actions: &[f32],
        batch: usize,
        film: &FilmTable,
        ws: &mut HostWorkspace,
        eps: &mut [f32],
    ) {
        let mut ops = HostOps::new(ws, batch, &self.films);
        let x = ops.activation(self.action_channels, UNET_HORIZON, |cells| {
            for b in 0..batch {
                for i in 0..ACTION_DIM {
                    let (c, s) = action_to_cell(i);
                    cells[(c * batch + b) * UNET_HORIZON + s] = actions[b * ACTION_DIM + i];
                }
            }
        });
        let y = unet_trunk(&self.layers, &mut ops, x, film);
        let h = y.positions();
        let values = ops.values(&y);
        for b in 0..batch {
            for i in 0..ACTION_DIM {
                let (c, s) = action_to_cell(i);
                eps[b * ACTION_DIM + i] = values[(c * batch + b) * h + s];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    //! The whole U-Net on the host against its Burn forward: the shipped checkpoint, random
    //! weights at the shipped size, three levels, kernel 5.

    use std::path::Path;

    use burn::tensor::{Tensor, TensorData};

    use super::*;
    use crate::layout::OBSERVATION_DIM;
    use crate::unet::{actions_to_cells, UnetConfig, UNET_CHANNELS};

    /// Largest |host − Burn| of the predicted noise over a few steps and `batch` rows.
    fn max_host_burn_difference(net: &FilmUnet, batch: usize) -> f32 {
        let device = crate::default_device();
        let host = HostUnet::from_burn(net).unwrap();
        let d = net.step_embedding_dim();
        let actions: Vec<f32> = (0..batch * ACTION_DIM)
            .map(|i| ((i * 7919) % 97) as f32 / 48.0 - 1.0)
            .collect();
        let observation: Vec<f32> = (0..OBSERVATION_DIM)
            .map(|i| (i as f32 * 0.3).sin())
            .collect();
        let mut ws = HostWorkspace::default();
        let encoding = host.encode_observation(&observation, &mut ws);
        let mut worst = 0.0f32;
        for t in [0.0, 37.0, 99.0] {
            let film = host.film_table(t, &encoding, &mut ws);
            let mut eps = vec![0.0; batch * ACTION_DIM];
            host.forward(&actions, batch, &film, &mut ws, &mut eps);

            let per = UNET_CHANNELS * UNET_HORIZON;
            let mut cells = vec![0.0; batch * per];
            actions_to_cells(&actions, batch, &mut cells);
            let x = Tensor::<3>::from_data(
                TensorData::new(cells, [batch, UNET_CHANNELS, UNET_HORIZON]),
                &device,
            );
            let mut embedding = vec![0.0; d];
            sinusoidal_embedding(t, d, &mut embedding);
            let e = Tensor::<2>::from_data(
                TensorData::new(embedding.repeat(batch), [batch, d]),
                &device,
            );
            let o = Tensor::<2>::from_data(
                TensorData::new(observation.repeat(batch), [batch, OBSERVATION_DIM]),
                &device,
            );
            let y = net.forward(x, e, o).try_into_vec_as::<f32>().unwrap();
            for b in 0..batch {
                for i in 0..ACTION_DIM {
                    let (c, s) = action_to_cell(i);
                    let want = y[b * per + c * UNET_HORIZON + s];
                    let got = eps[b * ACTION_DIM + i];
                    assert!(got.is_finite(), "t {t} b {b} i {i}: {got}");
                    worst = worst.max((want - got).abs());
                }
            }
        }
        worst
    }

    fn random(config: &UnetConfig) -> FilmUnet {
        crate::seeded_init(&crate::default_device(), 7, |d| config.init(d))
    }

    #[test]
    fn host_matches_burn_for_the_shipped_checkpoint() {
        let source = crate::CheckpointSource::resolve(Path::new("embedded:ddpm")).unwrap();
        let (student, _) = source
            .load_student_with_meta(&crate::default_device())
            .unwrap();
        let crate::Student::Ddpm(policy) = student else {
            panic!("the shipped ddpm checkpoint holds a DDPM student");
        };
        assert_eq!(policy.unet_config(), &UnetConfig::new());
        let worst = max_host_burn_difference(policy.model(), 8);
        assert!(
            worst < 1e-4,
            "shipped checkpoint: host and Burn differ by {worst}"
        );
    }

    #[test]
    fn host_matches_burn_at_the_shipped_size_three_levels_and_kernel_5() {
        let configs = [
            UnetConfig::new(),
            UnetConfig::new()
                .with_down_dims(vec![8, 16, 32])
                .with_step_embedding_dim(8)
                .with_observation_embedding_dim(8),
            UnetConfig::new()
                .with_down_dims(vec![16, 32])
                .with_kernel_size(5)
                .with_step_embedding_dim(16)
                .with_observation_embedding_dim(16),
            UnetConfig::new()
                .with_down_dims(vec![8])
                .with_step_embedding_dim(8)
                .with_observation_embedding_dim(8),
        ];
        for config in configs {
            for batch in [1, 3] {
                let worst = max_host_burn_difference(&random(&config), batch);
                assert!(
                    worst < 1e-4,
                    "{:?} k {} batch {batch}: host and Burn differ by {worst}",
                    config.down_dims,
                    config.kernel_size
                );
            }
        }
    }

    #[test]
    fn a_warm_workspace_gives_the_same_numbers() {
        let net = random(&UnetConfig::new().with_down_dims(vec![8, 16, 32]));
        let host = HostUnet::from_burn(&net).unwrap();
        let observation = vec![0.25; OBSERVATION_DIM];
        let actions: Vec<f32> = (0..4 * ACTION_DIM)
            .map(|i| (i as f32 * 0.1).cos())
            .collect();
        let mut ws = HostWorkspace::default();
        let encoding = host.encode_observation(&observation, &mut ws);
        let film = host.film_table(12.0, &encoding, &mut ws);
        let mut first = vec![0.0; 4 * ACTION_DIM];
        host.forward(&actions, 4, &film, &mut ws, &mut first);
        let mut small = vec![0.0; ACTION_DIM];
        host.forward(&actions[..ACTION_DIM], 1, &film, &mut ws, &mut small);
        let mut again = vec![0.0; 4 * ACTION_DIM];
        host.forward(&actions, 4, &film, &mut ws, &mut again);
        assert_eq!(first, again);
        assert_eq!(&first[..ACTION_DIM], &small[..]);
    }
}
