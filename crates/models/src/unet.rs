//! FiLM-conditioned 1D temporal U-Net (diffusion_policy's `ConditionalUnet1D`) as Burn modules:
//! its config, the layers, and the action ↔ cell layout. The architecture itself is written
//! once, in `topology` ([`crate::topology::unet_run`]); [`FilmUnet::forward`] runs it over Burn
//! tensors, and the CPU inference hot path (`unet_host`) runs it over the host kernels with
//! weights copied out of these modules.
//!
//! # Tensor layout
//! The 22 action numbers live on a control-point axis of [`UNET_HORIZON`] = 8 slots with
//! [`UNET_CHANNELS`] = 4 channels `[x, y, z, yaw]`; slot `s` stands for control-point index
//! `s + 2` of both splines, so neighbouring slots are neighbouring control points:
//!
//! | action values | channel | slot |
//! |---|---|---|
//! | q3..q7 (x, y, z) — action 0..15, point-major | 0, 1, 2 | 1..=5 |
//! | y2..y7 — action 15..21 | 3 | 0..=5 |
//! | t_final — action 21 | 3 | 7 |
//!
//! The other 10 of the 32 cells (positions at slots 0, 6, 7; yaw at slot 6) are zero on the
//! way in and ignored on the way out ([`action_to_cell`] is the whole mapping). The Burn
//! forward takes `[batch, channel, slot]`.
//!
//! # Network
//! (The code of this arrangement is `topology`'s; what follows is its summary.)
//! Condition = `[step MLP(sinusoidal(t)), observation encoder(obs)]`; step MLP is
//! Linear(d, 4d) → Mish → Linear(4d, d), the observation encoder Linear(43, e) → Mish →
//! Linear(e, e). Each level holds two conditional residual blocks (Conv1d → GroupNorm → Mish,
//! twice, FiLM scale/bias from Mish → Linear on the condition after the first, 1×1 residual
//! conv when the channel count changes) and a Downsample Conv1d(k3, s2, p1) except at the
//! last level; two middle blocks; the up path concatenates the skip and upsamples with
//! ConvTranspose1d(k4, s2, p1) — exactly diffusion_policy's arrangement (whose up path uses
//! the skips of all levels but the first).

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::{Device, Tensor};

use crate::burn_ops::{BurnLayers, BurnOps};
use crate::error::ModelError;
use crate::layout::{ACTION_DIM, OBSERVATION_DIM};
use crate::topology::{
    unet_condition, unet_observation_encoding, unet_run, ConvBlockLayers, DownLevelLayers,
    ResBlockLayers, UnetLayers, UpLevelLayers,
};

/// Slots on the control-point axis.
pub const UNET_HORIZON: usize = 8;
/// Channels per slot: x, y, z, yaw.
pub const UNET_CHANNELS: usize = 4;

/// `(channel, slot)` of action value `index` (see the module doc).
pub const fn action_to_cell(index: usize) -> (usize, usize) {
    if index < 15 {
        (index % 3, 1 + index / 3)
    } else if index < 21 {
        (3, index - 15)
    } else {
        (3, 7)
    }
}

/// Writes `rows` normalised actions (`rows × 22`) into `[rows][channel][slot]` cells (zeros elsewhere).
pub fn actions_to_cells(actions: &[f32], rows: usize, cells: &mut [f32]) {
    let per = UNET_CHANNELS * UNET_HORIZON;
    cells[..rows * per].fill(0.0);
    for r in 0..rows {
        for i in 0..ACTION_DIM {
            let (c, s) = action_to_cell(i);
            cells[r * per + c * UNET_HORIZON + s] = actions[r * ACTION_DIM + i];
        }
    }
}

/// Sinusoidal embedding of a diffusion step (diffusion_policy's `SinusoidalPosEmb`): `[sin, cos]`.
pub fn sinusoidal_embedding(timestep: f32, dim: usize, out: &mut [f32]) {
    let half = dim / 2;
    let scale = (10000f32).ln() / (half.max(2) - 1) as f32;
    for i in 0..half {
        let arg = timestep * (-(i as f32) * scale).exp();
        out[i] = arg.sin();
        out[half + i] = arg.cos();
    }
}

/// Largest channel count of a U-Net level and largest embedding width (U-Net and MLP).
pub const MAX_WIDTH: usize = 4096;

/// Most levels of a U-Net (`down_dims` entries).
pub const MAX_LEVELS: usize = 8;

/// Largest convolution kernel of a U-Net.
pub const MAX_KERNEL_SIZE: usize = 15;

/// Most parameters (weights and biases) a network may have, U-Net or MLP: 50 million
/// (200 MB of f32; the shipped DDPM has under 0.3 million).
pub const MAX_PARAMETERS: u128 = 50_000_000;

/// Parameters of a `Linear(i, o)`.
fn linear_parameters(i: u128, o: u128) -> u128 {
    i * o + o
}

/// Parameters of a `Conv1d(i, o, k)` or `ConvTranspose1d(i, o, k)`.
fn conv_parameters(i: u128, o: u128, k: u128) -> u128 {
    i * o * k + o
}

/// Hyper-parameters of the U-Net. Ranges (checked by [`UnetConfig::validate`], so also when
/// a checkpoint's metadata is read): every width 1 to [`MAX_WIDTH`], 1 to [`MAX_LEVELS`]
/// levels, an odd kernel of at most [`MAX_KERNEL_SIZE`], and at most [`MAX_PARAMETERS`] in
/// all.
#[derive(Config, Debug, PartialEq)]
pub struct UnetConfig {
    /// Input/output channels (4 for the action layout).
    #[config(default = 4)]
    pub action_channels: usize,
    /// Observation length (43).
    #[config(default = 43)]
    pub observation_dim: usize,
    /// Width of the observation encoder output.
    #[config(default = 64)]
    pub observation_embedding_dim: usize,
    /// Width of the diffusion-step embedding (even).
    #[config(default = 32)]
    pub step_embedding_dim: usize,
    /// Channels per level.
    #[config(default = "vec![32, 64]")]
    pub down_dims: Vec<usize>,
    /// Convolution kernel size (odd).
    #[config(default = 3)]
    pub kernel_size: usize,
    /// GroupNorm groups (must divide every level's channels).
    #[config(default = 8)]
    pub group_norm_groups: usize,
}

impl UnetConfig {
    /// Checks the hyper-parameters, the size of the network included (before anything is
    /// allocated for it).
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.down_dims.is_empty() || self.down_dims.len() > MAX_LEVELS {
            return Err(ModelError::config(
                "unet.down_dims",
                format!(
                    "must list 1 to {MAX_LEVELS} levels, got {}",
                    self.down_dims.len()
                ),
            ));
        }
        if self.kernel_size.is_multiple_of(2) || self.kernel_size > MAX_KERNEL_SIZE {
            return Err(ModelError::config(
                "unet.kernel_size",
                format!(
                    "must be odd and at most {MAX_KERNEL_SIZE}, got {}",
                    self.kernel_size
                ),
            ));
        }
        let widths = [
            ("unet.action_channels".to_string(), self.action_channels),
            ("unet.observation_dim".to_string(), self.observation_dim),
            (
                "unet.observation_embedding_dim".to_string(),
                self.observation_embedding_dim,
            ),
            (
                "unet.step_embedding_dim".to_string(),
                self.step_embedding_dim,
            ),
            ("unet.group_norm_groups".to_string(), self.group_norm_groups),
        ];
        let levels = self
            .down_dims
            .iter()
            .enumerate()
            .map(|(i, &d)| (format!("unet.down_dims[{i}]"), d));
        if let Some((field, width)) = widths
            .into_iter()
            .chain(levels)
            .find(|(_, w)| *w > MAX_WIDTH)
        {
            return Err(ModelError::config(
                field,
                format!("must be at most {MAX_WIDTH}, got {width}"),
            ));
        }
        if self.step_embedding_dim < 4 || !self.step_embedding_dim.is_multiple_of(2) {
            return Err(ModelError::config(
                "unet.step_embedding_dim",
                "must be even and >= 4",
            ));
        }
        for (i, &d) in self.down_dims.iter().enumerate() {
            if d == 0 || self.group_norm_groups == 0 || d % self.group_norm_groups != 0 {
                return Err(ModelError::config(
                    format!("unet.down_dims[{i}]"),
                    format!(
                        "{d} is not a multiple of group_norm_groups = {}",
                        self.group_norm_groups
                    ),
                ));
            }
        }
        if self.action_channels == 0
            || self.observation_dim == 0
            || self.observation_embedding_dim == 0
        {
            return Err(ModelError::config(
                "unet",
                "channel and embedding sizes must be > 0",
            ));
        }
        let parameters = self.parameter_count();
        if parameters > MAX_PARAMETERS {
            return Err(ModelError::config(
                "unet.down_dims",
                format!("the network would have {parameters} parameters, more than the {MAX_PARAMETERS} allowed"),
            ));
        }
        Ok(())
    }

    /// The number of weights and biases of the network [`UnetConfig::init`] builds (exact;
    /// u128, so that no size this config can hold overflows it).
    pub fn parameter_count(&self) -> u128 {
        let k = self.kernel_size as u128;
        let cond = self.condition_dim() as u128;
        let conv_block = |i: u128, o: u128| conv_parameters(i, o, k) + 2 * o;
        let res_block = |i: u128, o: u128| {
            conv_block(i, o)
                + conv_block(o, o)
                + linear_parameters(cond, 2 * o)
                + if i != o { conv_parameters(i, o, 1) } else { 0 }
        };
        let d = self.step_embedding_dim as u128;
        let e = self.observation_embedding_dim as u128;
        let mut dims = vec![self.action_channels as u128];
        dims.extend(self.down_dims.iter().map(|&x| x as u128));
        let levels = dims.len() - 1;
        let mut total = linear_parameters(d, 4 * d)
            + linear_parameters(4 * d, d)
            + linear_parameters(self.observation_dim as u128, e)
            + linear_parameters(e, e);
        for (i, w) in dims.windows(2).enumerate() {
            total += res_block(w[0], w[1]) + res_block(w[1], w[1]);
            if i + 1 < levels {
                total += conv_parameters(w[1], w[1], 3);
            }
        }
        let mid = *dims.last().unwrap_or(&0);
        total += 2 * res_block(mid, mid);
        for (i, w) in dims.windows(2).skip(1).rev().enumerate() {
            total += res_block(2 * w[1], w[0]) + res_block(w[0], w[0]);
            if i + 1 < levels {
                total += conv_parameters(w[0], w[0], 4);
            }
        }
        let start = dims.get(1).copied().unwrap_or(0);
        total + conv_block(start, start) + conv_parameters(start, self.action_channels as u128, 1)
    }

    /// Width of the FiLM condition.
    pub fn condition_dim(&self) -> usize {
        self.step_embedding_dim + self.observation_embedding_dim
    }

    /// Builds the network on `device` (random weights).
    pub fn init(&self, device: &Device) -> FilmUnet {
        let k = self.kernel_size;
        let g = self.group_norm_groups;
        let cond = self.condition_dim();
        let mut all_dims = vec![self.action_channels];
        all_dims.extend_from_slice(&self.down_dims);
        let in_out: Vec<(usize, usize)> = all_dims.windows(2).map(|w| (w[0], w[1])).collect();
        let levels = in_out.len();
        let down = in_out
            .iter()
            .enumerate()
            .map(|(i, &(din, dout))| DownLevel {
                res0: ResBlock::new(din, dout, cond, k, g, device),
                res1: ResBlock::new(dout, dout, cond, k, g, device),
                downsample: (i + 1 < levels).then(|| {
                    Conv1dConfig::new(dout, dout, 3)
                        .with_stride(2)
                        .with_padding(PaddingConfig1d::Explicit(1, 1))
                        .init(device)
                }),
            })
            .collect();
        let mid_dim = *self.down_dims.last().unwrap_or(&self.action_channels);
        let up = in_out[1..]
            .iter()
            .rev()
            .enumerate()
            .map(|(i, &(din, dout))| UpLevel {
                res0: ResBlock::new(dout * 2, din, cond, k, g, device),
                res1: ResBlock::new(din, din, cond, k, g, device),
                upsample: (i + 1 < levels).then(|| {
                    ConvTranspose1dConfig::new([din, din], 4)
                        .with_stride(2)
                        .with_padding(1)
                        .init(device)
                }),
            })
            .collect();
        let start = self.down_dims[0];
        let d = self.step_embedding_dim;
        FilmUnet {
            step_mlp0: LinearConfig::new(d, 4 * d).init(device),
            step_mlp1: LinearConfig::new(4 * d, d).init(device),
            obs_mlp0: LinearConfig::new(self.observation_dim, self.observation_embedding_dim)
                .init(device),
            obs_mlp1: LinearConfig::new(
                self.observation_embedding_dim,
                self.observation_embedding_dim,
            )
            .init(device),
            down,
            mid0: ResBlock::new(mid_dim, mid_dim, cond, k, g, device),
            mid1: ResBlock::new(mid_dim, mid_dim, cond, k, g, device),
            up,
            final_block: ConvBlock::new(start, start, k, g, device),
            final_conv: Conv1dConfig::new(start, self.action_channels, 1).init(device),
            step_embedding_dim: d,
            kernel_size: k,
        }
    }
}

/// Conv1d → GroupNorm → Mish.
#[derive(Module, Debug)]
pub struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    fn new(c_in: usize, c_out: usize, k: usize, groups: usize, device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(c_in, c_out, k)
                .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
                .init(device),
            norm: GroupNormConfig::new(groups, c_out).init(device),
        }
    }

    fn layers(&self) -> ConvBlockLayers<BurnLayers<'_>> {
        ConvBlockLayers {
            conv: &self.conv,
            norm: &self.norm,
        }
    }
}

/// Conditional residual block with FiLM.
#[derive(Module, Debug)]
pub struct ResBlock {
    block0: ConvBlock,
    block1: ConvBlock,
    film: Linear,
    residual: Option<Conv1d>,
    out_channels: usize,
}

impl ResBlock {
    fn new(
        c_in: usize,
        c_out: usize,
        cond: usize,
        k: usize,
        groups: usize,
        device: &Device,
    ) -> Self {
        Self {
            block0: ConvBlock::new(c_in, c_out, k, groups, device),
            block1: ConvBlock::new(c_out, c_out, k, groups, device),
            film: LinearConfig::new(cond, 2 * c_out).init(device),
            residual: (c_in != c_out).then(|| Conv1dConfig::new(c_in, c_out, 1).init(device)),
            out_channels: c_out,
        }
    }

    fn layers(&self) -> ResBlockLayers<BurnLayers<'_>> {
        ResBlockLayers {
            block0: self.block0.layers(),
            block1: self.block1.layers(),
            film: &self.film,
            residual: self.residual.as_ref(),
        }
    }
}

/// One level of the contracting path.
#[derive(Module, Debug)]
pub struct DownLevel {
    res0: ResBlock,
    res1: ResBlock,
    downsample: Option<Conv1d>,
}

/// One level of the expanding path.
#[derive(Module, Debug)]
pub struct UpLevel {
    res0: ResBlock,
    res1: ResBlock,
    upsample: Option<ConvTranspose1d>,
}

/// The FiLM U-Net.
#[derive(Module, Debug)]
pub struct FilmUnet {
    step_mlp0: Linear,
    step_mlp1: Linear,
    obs_mlp0: Linear,
    obs_mlp1: Linear,
    down: Vec<DownLevel>,
    mid0: ResBlock,
    mid1: ResBlock,
    up: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv1d,
    step_embedding_dim: usize,
    kernel_size: usize,
}

impl FilmUnet {
    /// The layers, borrowed, in the form [`crate::topology`] runs.
    pub fn layers(&self) -> UnetLayers<BurnLayers<'_>> {
        UnetLayers {
            step_mlp: [&self.step_mlp0, &self.step_mlp1],
            observation_mlp: [&self.obs_mlp0, &self.obs_mlp1],
            down: self
                .down
                .iter()
                .map(|level| DownLevelLayers {
                    res0: level.res0.layers(),
                    res1: level.res1.layers(),
                    downsample: level.downsample.as_ref(),
                })
                .collect(),
            mid: [self.mid0.layers(), self.mid1.layers()],
            up: self
                .up
                .iter()
                .map(|level| UpLevelLayers {
                    res0: level.res0.layers(),
                    res1: level.res1.layers(),
                    upsample: level.upsample.as_ref(),
                })
                .collect(),
            final_block: self.final_block.layers(),
            final_conv: &self.final_conv,
        }
    }

    /// The FiLM condition `[step MLP(step embedding), observation encoder(obs)]`, `[batch, cond]`.
    pub fn condition(&self, step_embedding: Tensor<2>, observation: Tensor<2>) -> Tensor<2> {
        let layers = self.layers();
        let mut ops = BurnOps::new();
        let encoding = unet_observation_encoding(&layers, &mut ops, observation);
        unet_condition(&layers, &mut ops, step_embedding, encoding)
    }

    /// Predicts the noise. `x`: `[batch, channels, horizon]`; `step_embedding`: sinusoidal
    /// embedding of each sample's step, `[batch, step_embedding_dim]`; `observation`: `[batch, 43]`.
    pub fn forward(
        &self,
        x: Tensor<3>,
        step_embedding: Tensor<2>,
        observation: Tensor<2>,
    ) -> Tensor<3> {
        unet_run(
            &self.layers(),
            &mut BurnOps::new(),
            x,
            step_embedding,
            observation,
        )
    }

    /// Width of the step embedding this network expects.
    pub fn step_embedding_dim(&self) -> usize {
        self.step_embedding_dim
    }
}

/// Checks the observation length the network was built for.
pub fn check_observation_dim(config: &UnetConfig) -> Result<(), ModelError> {
    if config.observation_dim != OBSERVATION_DIM || config.action_channels != UNET_CHANNELS {
        return Err(ModelError::config(
            "unet.observation_dim / unet.action_channels",
            format!(
                "the policy needs {OBSERVATION_DIM} and {UNET_CHANNELS}, got {} and {}",
                config.observation_dim, config.action_channels
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn tiny() -> UnetConfig {
        UnetConfig::new()
            .with_down_dims(vec![8, 16])
            .with_step_embedding_dim(8)
            .with_observation_embedding_dim(8)
    }

    #[test]
    fn mapping_is_injective_and_covers_the_action() {
        let mut seen = std::collections::HashSet::new();
        for i in 0..ACTION_DIM {
            let (c, s) = action_to_cell(i);
            assert!(c < UNET_CHANNELS && s < UNET_HORIZON);
            assert!(seen.insert((c, s)), "cell used twice");
        }
    }

    #[test]
    fn output_shape_for_several_horizons_and_batches() {
        let device = crate::default_device();
        for cfg in [
            tiny(),
            tiny().with_down_dims(vec![8, 16, 16]).with_kernel_size(5),
        ] {
            let net = crate::locked_init(&device, |d| cfg.init(d));
            for (batch, horizon) in [(1, 8), (3, 16), (8, 4)] {
                if horizon % (1 << (cfg.down_dims.len() - 1)) != 0 {
                    continue;
                }
                let data: Vec<f32> = (0..batch * 4 * horizon)
                    .map(|i| ((i % 7) as f32 - 3.0) / 3.0)
                    .collect();
                let x = Tensor::<3>::from_data(TensorData::new(data, [batch, 4, horizon]), &device);
                let e = Tensor::<2>::zeros([batch, cfg.step_embedding_dim], &device);
                let o = Tensor::<2>::zeros([batch, 43], &device);
                let y = net.forward(x, e, o);
                assert_eq!(y.dims(), [batch, 4, horizon]);
            }
        }
    }
}
