//! The students' ops ([`crate::topology`]) over Burn tensors: what training and the Burn
//! forward run, on any device (autodiff included), with the Burn modules as the layers.

use std::marker::PhantomData;

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear};
use burn::tensor::activation::relu;
use burn::tensor::Tensor;

use crate::topology::{
    ConvOf, ConvTransposeOf, FilmOf, GroupNormOf, LayerTypes, LinearOf, UnetOps, VectorOps,
};

/// The Burn modules of a network, borrowed for one forward.
#[derive(Debug, Clone, Copy)]
pub struct BurnLayers<'a>(PhantomData<&'a ()>);

impl<'a> LayerTypes for BurnLayers<'a> {
    type Linear = &'a Linear;
    type Conv = &'a Conv1d;
    type ConvTranspose = &'a ConvTranspose1d;
    type GroupNorm = &'a GroupNorm;
    type Film = &'a Linear;
}

/// The ops on Burn tensors: vectors `[rows, width]`, activations `[batch, channels, positions]`.
#[derive(Debug, Clone, Copy, Default)]
pub struct BurnOps<'a>(PhantomData<&'a ()>);

impl BurnOps<'_> {
    /// The ops (they hold no state).
    pub fn new() -> Self {
        Self(PhantomData)
    }
}

impl<'a> VectorOps for BurnOps<'a> {
    type Layers = BurnLayers<'a>;
    type Vector = Tensor<2>;

    fn linear(&mut self, layer: &LinearOf<Self>, x: Tensor<2>) -> Tensor<2> {
        layer.forward(x)
    }

    fn mish(&mut self, x: Tensor<2>) -> Tensor<2> {
        mish_one_exp(x)
    }

    fn relu(&mut self, x: Tensor<2>) -> Tensor<2> {
        relu(x)
    }

    fn tanh(&mut self, x: Tensor<2>) -> Tensor<2> {
        x.tanh()
    }

    fn concat(&mut self, a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
        Tensor::cat(vec![a, b], 1)
    }
}

impl UnetOps for BurnOps<'_> {
    type Act = Tensor<3>;
    /// The Mish-ed condition, `[batch, condition width]`.
    type FilmContext = Tensor<2>;

    fn film_context(&mut self, film_input: Tensor<2>) -> Tensor<2> {
        film_input
    }

    fn conv(&mut self, layer: &ConvOf<Self>, x: &Tensor<3>) -> Tensor<3> {
        layer.forward(x.clone())
    }

    fn conv_transpose(&mut self, layer: &ConvTransposeOf<Self>, x: &Tensor<3>) -> Tensor<3> {
        layer.forward(x.clone())
    }

    fn group_norm_mish(&mut self, layer: &GroupNormOf<Self>, x: Tensor<3>) -> Tensor<3> {
        mish_one_exp(layer.forward(x))
    }

    fn film(&mut self, layer: &FilmOf<Self>, context: &Tensor<2>, x: Tensor<3>) -> Tensor<3> {
        let embed = layer.forward(context.clone());
        let channels = embed.dims()[1] / 2;
        let scale = embed.clone().narrow(1, 0, channels).unsqueeze_dim::<3>(2);
        let bias = embed.narrow(1, channels, channels).unsqueeze_dim::<3>(2);
        x * scale + bias
    }

    fn add(&mut self, a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
        a + b
    }

    fn concat_channels(&mut self, a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
        Tensor::cat(vec![a, b], 1)
    }

    fn duplicate(&mut self, x: &Tensor<3>) -> Tensor<3> {
        x.clone()
    }

    fn release(&mut self, x: Tensor<3>) {
        drop(x);
    }
}

/// Mish as `x · n / (n + 2)` with `n = e(e + 2)`, `e = exp(min(x, 20))`: the same function as
/// Burn's `activation::mish` (`x · tanh(softplus(x))`), with one exponential where that one
/// takes an exp, a log1p and a tanh (and their derivatives in training: scalar library calls
/// that were a third of a DDPM training step on the CPU). Above 20 the ratio is 1 in f32; the
/// host kernel computes the same formula.
fn mish_one_exp<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let e = x.clone().clamp_max(20.0).exp();
    let n = e.clone() * e.add_scalar(2.0);
    x * n.clone() / n.add_scalar(2.0)
}
