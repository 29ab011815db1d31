//! The students' ops ([`crate::topology`]) over Burn tensors: what training and the Burn
//! forward run, on any device (autodiff included), with the Burn modules as the layers.

use std::marker::PhantomData;

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear, PaddingConfig1d};
use burn::tensor::activation::relu;
use burn::tensor::ops::PadMode;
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
        conv_as_matmul(layer, x).unwrap_or_else(|| layer.forward(x.clone()))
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

/// A stride-1 convolution as one matmul over its taps (im2col, channels last): the same
/// function as `layer.forward`, whose backward on the CPU backends runs a transposed
/// convolution for the input's gradient (a quarter of a DDPM training step on flex), where a
/// matmul's backward is two matmuls. `None` for the layers this form does not cover
/// (stride, dilation or groups other than 1, `Same` padding), which keep `layer.forward`.
fn conv_as_matmul(layer: &Conv1d, x: &Tensor<3>) -> Option<Tensor<3>> {
    let (left, right) = match layer.padding {
        PaddingConfig1d::Explicit(left, right) => (left, right),
        PaddingConfig1d::Valid => (0, 0),
        PaddingConfig1d::Same => return None,
    };
    if layer.stride != 1 || layer.dilation != 1 || layer.groups != 1 {
        return None;
    }
    let [batch, channels, length] = x.dims();
    let taps = layer.kernel_size;
    let out_length = (length + left + right).checked_sub(taps)? + 1;
    let weight = layer.weight.val();
    let out_channels = weight.dims()[0];
    // [out, in, tap] → [tap · in, out], the order of the columns below
    let weight = weight
        .permute([2, 1, 0])
        .reshape([taps * channels, out_channels]);
    let mut padded = x.clone().swap_dims(1, 2);
    if left + right > 0 {
        padded = padded.pad([(left, right), (0, 0)], PadMode::Constant(0.0));
    }
    let columns = if taps == 1 {
        padded
    } else {
        Tensor::cat(
            (0..taps)
                .map(|tap| padded.clone().narrow(1, tap, out_length))
                .collect(),
            2,
        )
    };
    let mut y = columns
        .reshape([batch * out_length, taps * channels])
        .matmul(weight);
    if let Some(bias) = &layer.bias {
        y = y + bias.val().unsqueeze_dim(0);
    }
    Some(y.reshape([batch, out_length, out_channels]).swap_dims(1, 2))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend_tests::values;
    use burn::nn::conv::Conv1dConfig;
    use burn::tensor::TensorData;
    use proptest::prelude::*;

    fn close(a: &[f32], b: &[f32], what: &str) -> Result<(), TestCaseError> {
        prop_assert_eq!(a.len(), b.len());
        for (p, q) in a.iter().zip(b) {
            prop_assert!(
                (p - q).abs() <= 1e-4 * (1.0 + q.abs()),
                "{}: {} vs {}",
                what,
                p,
                q
            );
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// The matmul form is the module's convolution, and so are its gradients (input,
        /// weight, bias).
        #[test]
        fn conv_as_matmul_matches_the_module_and_its_gradients(
            batch in 1usize..3,
            channels in 1usize..5,
            out_channels in 1usize..5,
            taps in prop::sample::select(vec![1usize, 3, 5]),
            left in 0usize..3,
            right in 0usize..3,
            length in 1usize..9,
            bias in any::<bool>(),
            seed in 0u64..1000,
        ) {
            prop_assume!(length + left + right >= taps);
            let device = crate::default_device().autodiff();
            let layer = crate::seeded_init(&device, seed, |d| {
                Conv1dConfig::new(channels, out_channels, taps)
                    .with_padding(PaddingConfig1d::Explicit(left, right))
                    .with_bias(bias)
                    .init(d)
            });
            let x = Tensor::<3>::from_data(
                TensorData::new(values(batch * channels * length, seed as usize), [batch, channels, length]),
                &device,
            )
            .require_grad();
            let reference = layer.forward(x.clone());
            let matmul = conv_as_matmul(&layer, &x).expect("stride 1, explicit padding");
            prop_assert_eq!(reference.dims(), matmul.dims());
            let out = reference.dims();
            let weights = Tensor::<3>::from_data(
                TensorData::new(values(out.iter().product(), 7), out),
                &device,
            );
            let gradient_of = |y: Tensor<3>| {
                let grads = (y * weights.clone()).sum().backward();
                let of = |t: Option<Tensor<3>>| t.map(|t| t.try_into_vec_as::<f32>().unwrap());
                (
                    of(x.grad(&grads)),
                    of(layer.weight.val().grad(&grads)),
                    layer.bias.as_ref().and_then(|b| b.val().grad(&grads)).map(|t| t.try_into_vec_as::<f32>().unwrap()),
                )
            };
            close(
                &matmul.clone().try_into_vec_as::<f32>().unwrap(),
                &reference.clone().try_into_vec_as::<f32>().unwrap(),
                "output",
            )?;
            let (gx_ref, gw_ref, gb_ref) = gradient_of(reference);
            let (gx, gw, gb) = gradient_of(matmul);
            close(&gx.unwrap(), &gx_ref.unwrap(), "input gradient")?;
            close(&gw.unwrap(), &gw_ref.unwrap(), "weight gradient")?;
            prop_assert_eq!(gb.is_some(), bias);
            if let (Some(gb), Some(gb_ref)) = (gb, gb_ref) {
                close(&gb, &gb_ref, "bias gradient")?;
            }
        }
    }

    /// The layers it does not cover keep the module's forward.
    #[test]
    fn strided_and_same_padded_convolutions_are_left_to_the_module() {
        let device = crate::default_device();
        let x = Tensor::<3>::zeros([1, 2, 8], &device);
        let strided = Conv1dConfig::new(2, 2, 3).with_stride(2).init(&device);
        let same = Conv1dConfig::new(2, 2, 3)
            .with_padding(PaddingConfig1d::Same)
            .init(&device);
        assert!(conv_as_matmul(&strided, &x).is_none());
        assert!(conv_as_matmul(&same, &x).is_none());
    }
}
