//! The training losses: the DDPM's noise (or sample) MSE on the 22 used cells, and
//! Deep-PANTHER's assignment loss for the MLP.

use burn::tensor::{Device, Tensor, TensorData};
use cgd_models::layout::{
    ACTION_DIM, ACT_T_FINAL, ACT_YAW, FREE_YAW_POINTS, OBSERVATION_DIM, POSITION_VALUES,
};
use cgd_models::unet::{action_to_cell, sinusoidal_embedding, UNET_CHANNELS, UNET_HORIZON};
use cgd_models::{DiffusionScheduler, FilmUnet, Mlp};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::assignment::match_demonstrations;
use crate::config::MlpLossWeights;
use crate::error::TrainError;

/// The value of a one-element loss tensor; NaN or infinity is refused naming `stage`.
pub(crate) fn scalar(t: Tensor<1>, stage: &str) -> Result<f64, TrainError> {
    let v = t
        .try_into_vec_as::<f32>()
        .map_err(|e| cgd_models::ModelError::TensorRead {
            stage: stage.into(),
            reason: format!("{e:?}"),
        })?;
    let x = v.first().copied().unwrap_or(f32::NAN) as f64;
    if !x.is_finite() {
        return Err(cgd_models::ModelError::NonFinite {
            stage: stage.into(),
        }
        .into());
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
) -> Result<Tensor<1>, TrainError> {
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
        .map_err(|e| cgd_models::ModelError::TensorRead {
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
