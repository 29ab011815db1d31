//! FiLM-conditioned 1D temporal U-Net (diffusion_policy's `ConditionalUnet1D`), in Burn, plus
//! a plain-Rust mirror of its forward pass for the CPU inference hot path. One file, though
//! over 600 lines: the mirror must match the modules layer for layer; the restructuring issue
//! (#13, branch `topology`) replaces the mirror with one topology run by both engines.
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
use burn::tensor::activation::mish;
use burn::tensor::{Device, Tensor};

use crate::error::ModelError;
use crate::layout::{ACTION_DIM, OBSERVATION_DIM};
use crate::native::{
    mish_in_place, NativeConv1d, NativeConvTranspose1d, NativeGroupNorm, NativeLinear,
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

/// Hyper-parameters of the U-Net.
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
    /// Checks the hyper-parameters.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.down_dims.is_empty() {
            return Err(ModelError::config("unet.down_dims", "must not be empty"));
        }
        if self.kernel_size % 2 == 0 || self.kernel_size == 0 {
            return Err(ModelError::config("unet.kernel_size", "must be odd"));
        }
        if self.step_embedding_dim < 4 || self.step_embedding_dim % 2 != 0 {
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
        Ok(())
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

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(self.conv.forward(x)))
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

    fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let c = self.out_channels;
        let out = self.block0.forward(x.clone());
        let embed = self.film.forward(mish(cond));
        let scale = embed.clone().narrow(1, 0, c).unsqueeze_dim::<3>(2);
        let bias = embed.narrow(1, c, c).unsqueeze_dim::<3>(2);
        let out = self.block1.forward(out * scale + bias);
        let res = match &self.residual {
            Some(conv) => conv.forward(x),
            None => x,
        };
        out + res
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
    /// The FiLM condition `[step MLP(step embedding), observation encoder(obs)]`, `[batch, cond]`.
    pub fn condition(&self, step_embedding: Tensor<2>, observation: Tensor<2>) -> Tensor<2> {
        let s = self
            .step_mlp1
            .forward(mish(self.step_mlp0.forward(step_embedding)));
        let o = self
            .obs_mlp1
            .forward(mish(self.obs_mlp0.forward(observation)));
        Tensor::cat(vec![s, o], 1)
    }

    /// Predicts the noise. `x`: `[batch, channels, horizon]`; `step_embedding`: sinusoidal
    /// embedding of each sample's step, `[batch, step_embedding_dim]`; `observation`: `[batch, 43]`.
    pub fn forward(
        &self,
        x: Tensor<3>,
        step_embedding: Tensor<2>,
        observation: Tensor<2>,
    ) -> Tensor<3> {
        let cond = self.condition(step_embedding, observation);
        let mut x = x;
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.res0.forward(x, cond.clone());
            x = level.res1.forward(x, cond.clone());
            skips.push(x.clone());
            if let Some(down) = &level.downsample {
                x = down.forward(x);
            }
        }
        x = self.mid0.forward(x, cond.clone());
        x = self.mid1.forward(x, cond.clone());
        for level in &self.up {
            if let Some(skip) = skips.pop() {
                x = Tensor::cat(vec![x, skip], 1);
            }
            x = level.res0.forward(x, cond.clone());
            x = level.res1.forward(x, cond.clone());
            if let Some(up) = &level.upsample {
                x = up.forward(x);
            }
        }
        self.final_conv.forward(self.final_block.forward(x))
    }

    /// Width of the step embedding this network expects.
    pub fn step_embedding_dim(&self) -> usize {
        self.step_embedding_dim
    }
}

// ---------------------------------------------------------------------------------------------
// Native mirror
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone)]
struct NativeConvBlock {
    conv: NativeConv1d,
    norm: NativeGroupNorm,
}

impl NativeConvBlock {
    fn from_burn(b: &ConvBlock, k: usize, what: &str) -> Result<Self, ModelError> {
        Ok(Self {
            conv: NativeConv1d::from_burn(&b.conv, k / 2, what)?,
            norm: NativeGroupNorm::from_burn(&b.norm, what)?,
        })
    }
}

#[derive(Debug, Clone)]
struct NativeResBlock {
    block0: NativeConvBlock,
    block1: NativeConvBlock,
    film: NativeLinear,
    residual: Option<NativeConv1d>,
    out_channels: usize,
}

impl NativeResBlock {
    fn from_burn(b: &ResBlock, k: usize, what: &str) -> Result<Self, ModelError> {
        Ok(Self {
            block0: NativeConvBlock::from_burn(&b.block0, k, what)?,
            block1: NativeConvBlock::from_burn(&b.block1, k, what)?,
            film: NativeLinear::from_burn(&b.film, what)?,
            residual: match &b.residual {
                Some(c) => Some(NativeConv1d::from_burn(c, 0, what)?),
                None => None,
            },
            out_channels: b.out_channels,
        })
    }
}

/// Scratch buffers of the native forward, reused across calls.
#[derive(Debug, Default, Clone)]
pub struct UnetWorkspace {
    cur: Vec<f32>,
    next: Vec<f32>,
    t1: Vec<f32>,
    col: Vec<f32>,
    res: Vec<f32>,
    skips: Vec<Vec<f32>>,
    skip_h: Vec<usize>,
    cond_tmp: Vec<f32>,
    cond_tmp2: Vec<f32>,
}

/// FiLM scale and bias of every residual block for one condition: `blocks[i] = [scale (c), bias (c)]`.
#[derive(Debug, Clone, Default)]
pub struct FilmTable {
    blocks: Vec<Vec<f32>>,
}

/// The plain-Rust copy of a [`FilmUnet`] (inference only, one condition per call).
#[derive(Debug, Clone)]
pub struct NativeUnet {
    step_mlp0: NativeLinear,
    step_mlp1: NativeLinear,
    obs_mlp0: NativeLinear,
    obs_mlp1: NativeLinear,
    down: Vec<(NativeResBlock, NativeResBlock, Option<NativeConv1d>)>,
    mid: [NativeResBlock; 2],
    up: Vec<(
        NativeResBlock,
        NativeResBlock,
        Option<NativeConvTranspose1d>,
    )>,
    final_block: NativeConvBlock,
    final_conv: NativeConv1d,
    step_embedding_dim: usize,
    action_channels: usize,
}

impl NativeUnet {
    /// Copies the weights out of a Burn U-Net.
    pub fn from_burn(net: &FilmUnet) -> Result<Self, ModelError> {
        let k = net.kernel_size;
        let mut down = Vec::new();
        for (i, l) in net.down.iter().enumerate() {
            let what = format!("unet.down[{i}]");
            down.push((
                NativeResBlock::from_burn(&l.res0, k, &what)?,
                NativeResBlock::from_burn(&l.res1, k, &what)?,
                match &l.downsample {
                    Some(c) => Some(NativeConv1d::from_burn(c, 1, &what)?),
                    None => None,
                },
            ));
        }
        let mut up = Vec::new();
        for (i, l) in net.up.iter().enumerate() {
            let what = format!("unet.up[{i}]");
            up.push((
                NativeResBlock::from_burn(&l.res0, k, &what)?,
                NativeResBlock::from_burn(&l.res1, k, &what)?,
                match &l.upsample {
                    Some(c) => Some(NativeConvTranspose1d::from_burn(c, &what)?),
                    None => None,
                },
            ));
        }
        let final_conv = NativeConv1d::from_burn(&net.final_conv, 0, "unet.final_conv")?;
        Ok(Self {
            step_mlp0: NativeLinear::from_burn(&net.step_mlp0, "unet.step_mlp0")?,
            step_mlp1: NativeLinear::from_burn(&net.step_mlp1, "unet.step_mlp1")?,
            obs_mlp0: NativeLinear::from_burn(&net.obs_mlp0, "unet.obs_mlp0")?,
            obs_mlp1: NativeLinear::from_burn(&net.obs_mlp1, "unet.obs_mlp1")?,
            down,
            mid: [
                NativeResBlock::from_burn(&net.mid0, k, "unet.mid0")?,
                NativeResBlock::from_burn(&net.mid1, k, "unet.mid1")?,
            ],
            up,
            final_block: NativeConvBlock::from_burn(&net.final_block, k, "unet.final_block")?,
            action_channels: final_conv.c_out,
            final_conv,
            step_embedding_dim: net.step_embedding_dim,
        })
    }

    fn blocks(&self) -> impl Iterator<Item = &NativeResBlock> {
        self.down
            .iter()
            .flat_map(|(a, b, _)| [a, b])
            .chain(self.mid.iter())
            .chain(self.up.iter().flat_map(|(a, b, _)| [a, b]))
    }

    /// The observation encoder output for one normalised observation.
    pub fn encode_observation(&self, observation: &[f32], ws: &mut UnetWorkspace) -> Vec<f32> {
        let mut out = Vec::new();
        self.obs_mlp0.forward(observation, 1, &mut ws.cond_tmp);
        mish_in_place(&mut ws.cond_tmp);
        self.obs_mlp1.forward(&ws.cond_tmp, 1, &mut out);
        out
    }

    /// FiLM table for diffusion step `timestep` and an encoded observation.
    pub fn film_table(
        &self,
        timestep: f32,
        observation_encoding: &[f32],
        ws: &mut UnetWorkspace,
    ) -> FilmTable {
        let d = self.step_embedding_dim;
        let mut emb = vec![0.0; d];
        sinusoidal_embedding(timestep, d, &mut emb);
        self.step_mlp0.forward(&emb, 1, &mut ws.cond_tmp);
        mish_in_place(&mut ws.cond_tmp);
        self.step_mlp1.forward(&ws.cond_tmp, 1, &mut ws.cond_tmp2);
        let mut cond = ws.cond_tmp2.clone();
        cond.extend_from_slice(observation_encoding);
        mish_in_place(&mut cond);
        let blocks = self
            .blocks()
            .map(|b| {
                let mut out = Vec::new();
                b.film.forward(&cond, 1, &mut out);
                out
            })
            .collect();
        FilmTable { blocks }
    }

    fn res_forward(
        block: &NativeResBlock,
        film: &[f32],
        input: &[f32],
        batch: usize,
        h: usize,
        out: &mut Vec<f32>,
        t1: &mut Vec<f32>,
        col: &mut Vec<f32>,
        res: &mut Vec<f32>,
    ) {
        let c = block.out_channels;
        block.block0.conv.forward(input, batch, h, col, t1);
        block.block0.norm.forward_in_place(t1, batch, h);
        mish_in_place(t1);
        let n = batch * h;
        for ch in 0..c {
            let (s, b) = (film[ch], film[c + ch]);
            for v in &mut t1[ch * n..(ch + 1) * n] {
                *v = *v * s + b;
            }
        }
        block.block1.conv.forward(t1, batch, h, col, out);
        block.block1.norm.forward_in_place(out, batch, h);
        mish_in_place(out);
        match &block.residual {
            Some(conv) => {
                conv.forward(input, batch, h, col, res);
                for (o, r) in out.iter_mut().zip(res.iter()) {
                    *o += r;
                }
            }
            None => {
                for (o, r) in out.iter_mut().zip(input.iter()) {
                    *o += r;
                }
            }
        }
    }

    /// Predicts the noise for `batch` rows of normalised actions (`batch × 22`) that share one
    /// condition; writes `batch × 22` values into `eps`.
    pub fn forward(
        &self,
        actions: &[f32],
        batch: usize,
        film: &FilmTable,
        ws: &mut UnetWorkspace,
        eps: &mut [f32],
    ) {
        let h0 = UNET_HORIZON;
        let c0 = self.action_channels;
        // [channel][batch][slot]
        ws.cur.clear();
        ws.cur.resize(c0 * batch * h0, 0.0);
        for b in 0..batch {
            for i in 0..ACTION_DIM {
                let (c, s) = action_to_cell(i);
                ws.cur[(c * batch + b) * h0 + s] = actions[b * ACTION_DIM + i];
            }
        }
        let mut h = h0;
        let mut bi = 0;
        let levels = self.down.len();
        if ws.skips.len() < levels {
            ws.skips.resize(levels, Vec::new());
            ws.skip_h.resize(levels, 0);
        }
        let UnetWorkspace {
            cur,
            next,
            t1,
            col,
            res,
            skips,
            skip_h,
            ..
        } = ws;
        for (li, (r0, r1, down)) in self.down.iter().enumerate() {
            Self::res_forward(r0, &film.blocks[bi], cur, batch, h, next, t1, col, res);
            Self::res_forward(r1, &film.blocks[bi + 1], next, batch, h, cur, t1, col, res);
            bi += 2;
            skips[li].clear();
            skips[li].extend_from_slice(cur);
            skip_h[li] = h;
            if let Some(d) = down {
                h = d.forward(cur, batch, h, col, next);
                std::mem::swap(cur, next);
            }
        }
        for r in &self.mid {
            Self::res_forward(r, &film.blocks[bi], cur, batch, h, next, t1, col, res);
            std::mem::swap(cur, next);
            bi += 1;
        }
        let mut skip_index = levels;
        for (r0, r1, up) in &self.up {
            if skip_index > 0 {
                skip_index -= 1;
                // Channel concatenation is row stacking in channel-major layout.
                cur.extend_from_slice(&skips[skip_index]);
            }
            Self::res_forward(r0, &film.blocks[bi], cur, batch, h, next, t1, col, res);
            Self::res_forward(r1, &film.blocks[bi + 1], next, batch, h, cur, t1, col, res);
            bi += 2;
            if let Some(u) = up {
                h = u.forward(cur, batch, h, col, next);
                std::mem::swap(cur, next);
            }
        }
        let fb = &self.final_block;
        fb.conv.forward(cur, batch, h, col, next);
        fb.norm.forward_in_place(next, batch, h);
        mish_in_place(next);
        self.final_conv.forward(next, batch, h, col, cur);
        for b in 0..batch {
            for i in 0..ACTION_DIM {
                let (c, s) = action_to_cell(i);
                eps[b * ACTION_DIM + i] = cur[(c * batch + b) * h + s];
            }
        }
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

    #[test]
    fn native_forward_matches_burn() {
        let device = crate::default_device();
        let cfg = tiny();
        let net = crate::locked_init(&device, |d| cfg.init(d));
        let native = NativeUnet::from_burn(&net).unwrap();
        let batch = 3;
        let actions: Vec<f32> = (0..batch * ACTION_DIM)
            .map(|i| ((i * 7919) % 97) as f32 / 48.0 - 1.0)
            .collect();
        let obs: Vec<f32> = (0..43).map(|i| (i as f32 * 0.3).sin()).collect();
        let t = 37.0;
        let mut ws = UnetWorkspace::default();
        let enc = native.encode_observation(&obs, &mut ws);
        let film = native.film_table(t, &enc, &mut ws);
        let mut eps = vec![0.0; batch * ACTION_DIM];
        native.forward(&actions, batch, &film, &mut ws, &mut eps);

        let mut cells = vec![0.0; batch * 32];
        actions_to_cells(&actions, batch, &mut cells);
        let x = Tensor::<3>::from_data(TensorData::new(cells, [batch, 4, 8]), &device);
        let mut emb = vec![0.0; cfg.step_embedding_dim];
        sinusoidal_embedding(t, cfg.step_embedding_dim, &mut emb);
        let e = Tensor::<2>::from_data(
            TensorData::new(emb.repeat(batch), [batch, cfg.step_embedding_dim]),
            &device,
        );
        let o = Tensor::<2>::from_data(TensorData::new(obs.repeat(batch), [batch, 43]), &device);
        let y = net.forward(x, e, o).try_into_vec_as::<f32>().unwrap();
        for b in 0..batch {
            for i in 0..ACTION_DIM {
                let (c, s) = action_to_cell(i);
                let want = y[b * 32 + c * 8 + s];
                let got = eps[b * ACTION_DIM + i];
                assert!(
                    (want - got).abs() < 1e-4,
                    "b {b} i {i}: burn {want} native {got}"
                );
            }
        }
    }
}
