//! The students' architectures, written once. [`VectorOps`] and [`UnetOps`] are the few ops
//! the networks are made of; [`UnetLayers`] holds a U-Net's layers in whatever form an engine
//! computes with; [`unet_run`] (with its parts [`unet_observation_encoding`],
//! [`unet_condition`], [`unet_film`], [`unet_trunk`]) and [`mlp_run`] are the only places the
//! order of the layers, the skips and the FiLM placement are written. Two engines implement
//! the ops: Burn tensors (`burn_ops`, used by training and the Burn forward, so autodiff sees
//! the same graph) and the host kernels (`host_ops`, the single-threaded inference hot path).

use std::fmt::Debug;

use crate::error::ModelError;

/// The layer types one engine computes with (Burn modules, or weights copied to the host).
pub trait LayerTypes {
    /// A dense layer.
    type Linear: Clone + Debug;
    /// A 1D convolution.
    type Conv: Clone + Debug;
    /// A 1D transposed convolution.
    type ConvTranspose: Clone + Debug;
    /// A group normalisation.
    type GroupNorm: Clone + Debug;
    /// A FiLM projection: Linear on the condition to a per-channel `[scale, bias]`.
    type Film: Clone + Debug;
}

/// A dense layer of ops `O`.
pub type LinearOf<O> = <<O as VectorOps>::Layers as LayerTypes>::Linear;
/// A convolution of ops `O`.
pub type ConvOf<O> = <<O as VectorOps>::Layers as LayerTypes>::Conv;
/// A transposed convolution of ops `O`.
pub type ConvTransposeOf<O> = <<O as VectorOps>::Layers as LayerTypes>::ConvTranspose;
/// A group normalisation of ops `O`.
pub type GroupNormOf<O> = <<O as VectorOps>::Layers as LayerTypes>::GroupNorm;
/// A FiLM projection of ops `O`.
pub type FilmOf<O> = <<O as VectorOps>::Layers as LayerTypes>::Film;

/// The ops on feature rows (`[rows, width]`): all the MLP needs, and the U-Net's condition.
pub trait VectorOps {
    /// The layers these ops compute with.
    type Layers: LayerTypes;
    /// Feature rows.
    type Vector;

    /// `x · W + b`.
    fn linear(&mut self, layer: &LinearOf<Self>, x: Self::Vector) -> Self::Vector;
    /// Mish, `x · tanh(softplus(x))`, element-wise.
    fn mish(&mut self, x: Self::Vector) -> Self::Vector;
    /// ReLU, element-wise.
    fn relu(&mut self, x: Self::Vector) -> Self::Vector;
    /// tanh, element-wise.
    fn tanh(&mut self, x: Self::Vector) -> Self::Vector;
    /// `[a, b]` along the feature axis.
    fn concat(&mut self, a: Self::Vector, b: Self::Vector) -> Self::Vector;
}

/// The ops of the U-Net's trunk, on activations `[batch, channels, positions]`.
pub trait UnetOps: VectorOps {
    /// Activations.
    type Act;
    /// What the FiLM layers read for one condition (the Mish-ed condition itself, or every
    /// FiLM layer's projection of it, computed once).
    type FilmContext;

    /// Prepares the FiLM layers' input (the Mish-ed condition) for [`Self::film`].
    fn film_context(&mut self, film_input: Self::Vector) -> Self::FilmContext;
    /// A convolution along the positions.
    fn conv(&mut self, layer: &ConvOf<Self>, x: &Self::Act) -> Self::Act;
    /// A transposed convolution along the positions.
    fn conv_transpose(&mut self, layer: &ConvTransposeOf<Self>, x: &Self::Act) -> Self::Act;
    /// Group normalisation, then Mish.
    fn group_norm_mish(&mut self, layer: &GroupNormOf<Self>, x: Self::Act) -> Self::Act;
    /// FiLM: `x · scale + bias` per channel, `[scale, bias]` = the layer's projection of the
    /// condition.
    fn film(
        &mut self,
        layer: &FilmOf<Self>,
        context: &Self::FilmContext,
        x: Self::Act,
    ) -> Self::Act;
    /// `a + b`.
    fn add(&mut self, a: Self::Act, b: Self::Act) -> Self::Act;
    /// `[a, b]` along the channel axis.
    fn concat_channels(&mut self, a: Self::Act, b: Self::Act) -> Self::Act;
    /// A copy of `x` that outlives it (a skip connection).
    fn duplicate(&mut self, x: &Self::Act) -> Self::Act;
    /// Ends `x`'s life once the last op that reads it has run (the host engine reuses its
    /// buffer for the next output, which keeps the working set small).
    fn release(&mut self, x: Self::Act);
}

/// Conv1d → GroupNorm → Mish.
#[derive(Debug, Clone)]
pub struct ConvBlockLayers<K: LayerTypes> {
    /// The convolution ("same" length: stride 1, padding k / 2).
    pub conv: K::Conv,
    /// Its normalisation.
    pub norm: K::GroupNorm,
}

/// A conditional residual block.
#[derive(Debug, Clone)]
pub struct ResBlockLayers<K: LayerTypes> {
    /// First conv block (changes the channel count).
    pub block0: ConvBlockLayers<K>,
    /// Second conv block.
    pub block1: ConvBlockLayers<K>,
    /// FiLM between the two blocks.
    pub film: K::Film,
    /// 1×1 convolution on the residual when the channel count changes.
    pub residual: Option<K::Conv>,
}

/// One level of the contracting path.
#[derive(Debug, Clone)]
pub struct DownLevelLayers<K: LayerTypes> {
    /// First residual block.
    pub res0: ResBlockLayers<K>,
    /// Second residual block.
    pub res1: ResBlockLayers<K>,
    /// Strided convolution halving the positions (all levels but the last).
    pub downsample: Option<K::Conv>,
}

/// One level of the expanding path.
#[derive(Debug, Clone)]
pub struct UpLevelLayers<K: LayerTypes> {
    /// First residual block (reads the skip too).
    pub res0: ResBlockLayers<K>,
    /// Second residual block.
    pub res1: ResBlockLayers<K>,
    /// Transposed convolution doubling the positions.
    pub upsample: Option<K::ConvTranspose>,
}

/// The layers of a FiLM U-Net, named as in `FilmUnet`.
#[derive(Debug, Clone)]
pub struct UnetLayers<K: LayerTypes> {
    /// Diffusion-step MLP: Linear(d, 4d), Linear(4d, d).
    pub step_mlp: [K::Linear; 2],
    /// Observation encoder: Linear(43, e), Linear(e, e).
    pub observation_mlp: [K::Linear; 2],
    /// Contracting path.
    pub down: Vec<DownLevelLayers<K>>,
    /// Two middle residual blocks.
    pub mid: [ResBlockLayers<K>; 2],
    /// Expanding path.
    pub up: Vec<UpLevelLayers<K>>,
    /// Last conv block.
    pub final_block: ConvBlockLayers<K>,
    /// 1×1 convolution to the action channels.
    pub final_conv: K::Conv,
}

/// Turns the layers of one engine into another's, one layer at a time (`path` names the layer
/// after the Burn module's fields, for error messages).
pub trait LayerMapper<A: LayerTypes, B: LayerTypes> {
    /// A dense layer.
    fn linear(&mut self, layer: &A::Linear, path: &str) -> Result<B::Linear, ModelError>;
    /// A convolution.
    fn conv(&mut self, layer: &A::Conv, path: &str) -> Result<B::Conv, ModelError>;
    /// A transposed convolution.
    fn conv_transpose(
        &mut self,
        layer: &A::ConvTranspose,
        path: &str,
    ) -> Result<B::ConvTranspose, ModelError>;
    /// A group normalisation.
    fn group_norm(&mut self, layer: &A::GroupNorm, path: &str) -> Result<B::GroupNorm, ModelError>;
    /// A FiLM projection.
    fn film(&mut self, layer: &A::Film, path: &str) -> Result<B::Film, ModelError>;
}

impl<K: LayerTypes> ConvBlockLayers<K> {
    fn try_map<B: LayerTypes>(
        &self,
        m: &mut impl LayerMapper<K, B>,
        path: &str,
    ) -> Result<ConvBlockLayers<B>, ModelError> {
        Ok(ConvBlockLayers {
            conv: m.conv(&self.conv, &format!("{path}.conv"))?,
            norm: m.group_norm(&self.norm, &format!("{path}.norm"))?,
        })
    }
}

impl<K: LayerTypes> ResBlockLayers<K> {
    fn try_map<B: LayerTypes>(
        &self,
        m: &mut impl LayerMapper<K, B>,
        path: &str,
    ) -> Result<ResBlockLayers<B>, ModelError> {
        Ok(ResBlockLayers {
            block0: self.block0.try_map(m, &format!("{path}.block0"))?,
            block1: self.block1.try_map(m, &format!("{path}.block1"))?,
            film: m.film(&self.film, &format!("{path}.film"))?,
            residual: match &self.residual {
                Some(conv) => Some(m.conv(conv, &format!("{path}.residual"))?),
                None => None,
            },
        })
    }
}

impl<K: LayerTypes> UnetLayers<K> {
    /// The same network with every layer mapped by `m` (e.g. copied to the host).
    pub fn try_map<B: LayerTypes>(
        &self,
        m: &mut impl LayerMapper<K, B>,
    ) -> Result<UnetLayers<B>, ModelError> {
        let [s0, s1] = &self.step_mlp;
        let [o0, o1] = &self.observation_mlp;
        let [m0, m1] = &self.mid;
        let mut down = Vec::with_capacity(self.down.len());
        for (i, level) in self.down.iter().enumerate() {
            let path = format!("unet.down[{i}]");
            down.push(DownLevelLayers {
                res0: level.res0.try_map(m, &format!("{path}.res0"))?,
                res1: level.res1.try_map(m, &format!("{path}.res1"))?,
                downsample: match &level.downsample {
                    Some(conv) => Some(m.conv(conv, &format!("{path}.downsample"))?),
                    None => None,
                },
            });
        }
        let mut up = Vec::with_capacity(self.up.len());
        for (i, level) in self.up.iter().enumerate() {
            let path = format!("unet.up[{i}]");
            up.push(UpLevelLayers {
                res0: level.res0.try_map(m, &format!("{path}.res0"))?,
                res1: level.res1.try_map(m, &format!("{path}.res1"))?,
                upsample: match &level.upsample {
                    Some(conv) => Some(m.conv_transpose(conv, &format!("{path}.upsample"))?),
                    None => None,
                },
            });
        }
        Ok(UnetLayers {
            step_mlp: [
                m.linear(s0, "unet.step_mlp0")?,
                m.linear(s1, "unet.step_mlp1")?,
            ],
            observation_mlp: [
                m.linear(o0, "unet.obs_mlp0")?,
                m.linear(o1, "unet.obs_mlp1")?,
            ],
            down,
            mid: [m0.try_map(m, "unet.mid0")?, m1.try_map(m, "unet.mid1")?],
            up,
            final_block: self.final_block.try_map(m, "unet.final_block")?,
            final_conv: m.conv(&self.final_conv, "unet.final_conv")?,
        })
    }
}

/// The observation encoder: Linear → Mish → Linear.
pub fn unet_observation_encoding<O: UnetOps>(
    net: &UnetLayers<O::Layers>,
    ops: &mut O,
    observation: O::Vector,
) -> O::Vector {
    let [first, second] = &net.observation_mlp;
    let hidden = ops.linear(first, observation);
    let hidden = ops.mish(hidden);
    ops.linear(second, hidden)
}

/// The condition `[step MLP(step embedding), observation encoding]`; the step MLP is
/// Linear → Mish → Linear.
pub fn unet_condition<O: UnetOps>(
    net: &UnetLayers<O::Layers>,
    ops: &mut O,
    step_embedding: O::Vector,
    observation_encoding: O::Vector,
) -> O::Vector {
    let [first, second] = &net.step_mlp;
    let hidden = ops.linear(first, step_embedding);
    let hidden = ops.mish(hidden);
    let step = ops.linear(second, hidden);
    ops.concat(step, observation_encoding)
}

/// What the FiLM layers read: every block's FiLM projection is Mish → Linear on the condition
/// (diffusion_policy's `cond_encoder`), so the Mish is applied once here for all of them.
pub fn unet_film<O: UnetOps>(ops: &mut O, condition: O::Vector) -> O::FilmContext {
    let input = ops.mish(condition);
    ops.film_context(input)
}

/// Conv1d → GroupNorm → Mish.
fn conv_block<O: UnetOps>(ops: &mut O, block: &ConvBlockLayers<O::Layers>, x: &O::Act) -> O::Act {
    let h = ops.conv(&block.conv, x);
    ops.group_norm_mish(&block.norm, h)
}

/// Conditional residual block: conv block, FiLM, conv block, plus the (1×1-convolved when the
/// channel count changes) input.
fn res_block<O: UnetOps>(
    ops: &mut O,
    block: &ResBlockLayers<O::Layers>,
    x: O::Act,
    film: &O::FilmContext,
) -> O::Act {
    let h = conv_block(ops, &block.block0, &x);
    let h = ops.film(&block.film, film, h);
    let out = conv_block(ops, &block.block1, &h);
    ops.release(h);
    let residual = match &block.residual {
        Some(conv) => {
            let r = ops.conv(conv, &x);
            ops.release(x);
            r
        }
        None => x,
    };
    ops.add(out, residual)
}

/// The U-Net's trunk on `x` (`[batch, action channels, horizon]`): per level two residual
/// blocks and a downsample (all but the last level); two middle blocks; per up level the
/// skip of the matching down level concatenated on the channels, two residual blocks and an
/// upsample; a conv block and a 1×1 convolution. The up path reads the skips of all down
/// levels but the first, deepest first (diffusion_policy's arrangement).
pub fn unet_trunk<O: UnetOps>(
    net: &UnetLayers<O::Layers>,
    ops: &mut O,
    x: O::Act,
    film: &O::FilmContext,
) -> O::Act {
    let first_read_skip = net.down.len().saturating_sub(net.up.len());
    let mut skips = Vec::with_capacity(net.up.len());
    let mut x = x;
    for (i, level) in net.down.iter().enumerate() {
        x = res_block(ops, &level.res0, x, film);
        x = res_block(ops, &level.res1, x, film);
        if i >= first_read_skip {
            skips.push(ops.duplicate(&x));
        }
        if let Some(downsample) = &level.downsample {
            let y = ops.conv(downsample, &x);
            ops.release(x);
            x = y;
        }
    }
    let [mid0, mid1] = &net.mid;
    x = res_block(ops, mid0, x, film);
    x = res_block(ops, mid1, x, film);
    for level in &net.up {
        if let Some(skip) = skips.pop() {
            x = ops.concat_channels(x, skip);
        }
        x = res_block(ops, &level.res0, x, film);
        x = res_block(ops, &level.res1, x, film);
        if let Some(upsample) = &level.upsample {
            let y = ops.conv_transpose(upsample, &x);
            ops.release(x);
            x = y;
        }
    }
    let h = conv_block(ops, &net.final_block, &x);
    ops.release(x);
    let y = ops.conv(&net.final_conv, &h);
    ops.release(h);
    y
}

/// The whole U-Net: the noise predicted for `x` at the diffusion step whose sinusoidal
/// embedding is `step_embedding`, given the normalised `observation`.
pub fn unet_run<O: UnetOps>(
    net: &UnetLayers<O::Layers>,
    ops: &mut O,
    x: O::Act,
    step_embedding: O::Vector,
    observation: O::Vector,
) -> O::Act {
    let encoding = unet_observation_encoding(net, ops, observation);
    let condition = unet_condition(net, ops, step_embedding, encoding);
    let film = unet_film(ops, condition);
    unet_trunk(net, ops, x, &film)
}

/// The MLP: each layer Linear, then ReLU, except the last, then tanh.
pub fn mlp_run<O: VectorOps>(
    ops: &mut O,
    layers: &[LinearOf<O>],
    observation: O::Vector,
) -> O::Vector {
    let last = layers.len().saturating_sub(1);
    let mut x = observation;
    for (i, layer) in layers.iter().enumerate() {
        x = ops.linear(layer, x);
        x = if i < last { ops.relu(x) } else { ops.tanh(x) };
    }
    x
}
