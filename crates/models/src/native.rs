//! Plain-Rust CPU kernels that mirror the Burn layers, for the single-threaded inference hot
//! path (a denoising step for 8 rollouts has to fit in about 2 ms, far below Burn's per-op
//! floor times the U-Net's few hundred ops). Each layer's weights, and its kernel size,
//! stride and padding, are read out of the Burn module (`from_burn`), so the Burn forward
//! (training, any device) and this one compute the same function; `host_ops` runs them as the
//! host engine of `topology`, and its tests check each kernel against the Burn op it mirrors.
//!
//! Activations are channel-major: `[channel][batch][position]`, so that a convolution is one
//! im2col plus one row-axpy matrix product with long contiguous inner loops.

use burn::module::Param;
use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear, PaddingConfig1d};
use burn::tensor::Tensor;

use crate::error::ModelError;

/// Reads a parameter tensor back to the host.
pub(crate) fn param_values<const D: usize>(
    param: &Param<Tensor<D>>,
    what: &str,
) -> Result<Vec<f32>, ModelError> {
    param
        .val()
        .try_into_vec_as::<f32>()
        .map_err(|e| ModelError::TensorRead {
            stage: what.to_string(),
            reason: format!("{e:?}"),
        })
}

/// Mish activation, `x · tanh(softplus(x))`, with one exponential.
#[inline]
pub(crate) fn mish(x: f32) -> f32 {
    if x > 20.0 {
        return x;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// Applies mish to every value.
pub(crate) fn mish_in_place(values: &mut [f32]) {
    for v in values {
        *v = mish(*v);
    }
}

/// `out[o][..n] = bias[o] + Σ_r w[o][r] · col[r][..n]` for `rows_out` output rows.
#[inline(always)]
fn matmul_rows_body(w: &[f32], r_dim: usize, col: &[f32], n: usize, bias: &[f32], out: &mut [f32]) {
    let rows_out = bias.len();
    let mut o = 0;
    while o + 4 <= rows_out {
        let block = &mut out[o * n..(o + 4) * n];
        let (r0, rest) = block.split_at_mut(n);
        let (r1, rest) = rest.split_at_mut(n);
        let (r2, r3) = rest.split_at_mut(n);
        r0.fill(bias[o]);
        r1.fill(bias[o + 1]);
        r2.fill(bias[o + 2]);
        r3.fill(bias[o + 3]);
        let w0 = &w[o * r_dim..(o + 1) * r_dim];
        let w1 = &w[(o + 1) * r_dim..(o + 2) * r_dim];
        let w2 = &w[(o + 2) * r_dim..(o + 3) * r_dim];
        let w3 = &w[(o + 3) * r_dim..(o + 4) * r_dim];
        for r in 0..r_dim {
            let c = &col[r * n..(r + 1) * n];
            let (a0, a1, a2, a3) = (w0[r], w1[r], w2[r], w3[r]);
            for j in 0..n {
                let cj = c[j];
                r0[j] += a0 * cj;
                r1[j] += a1 * cj;
                r2[j] += a2 * cj;
                r3[j] += a3 * cj;
            }
        }
        o += 4;
    }
    while o < rows_out {
        let row = &mut out[o * n..(o + 1) * n];
        row.fill(bias[o]);
        let wr = &w[o * r_dim..(o + 1) * r_dim];
        for r in 0..r_dim {
            let c = &col[r * n..(r + 1) * n];
            let a = wr[r];
            for j in 0..n {
                row[j] += a * c[j];
            }
        }
        o += 1;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn matmul_rows_avx2(w: &[f32], r_dim: usize, col: &[f32], n: usize, bias: &[f32], out: &mut [f32]) {
    matmul_rows_body(w, r_dim, col, n, bias, out)
}

/// Dense product `out = W · col + bias` (W is `bias.len() × r_dim`, col is `r_dim × n`).
pub(crate) fn matmul_rows(
    w: &[f32],
    r_dim: usize,
    col: &[f32],
    n: usize,
    bias: &[f32],
    out: &mut [f32],
) {
    debug_assert_eq!(w.len(), bias.len() * r_dim);
    debug_assert!(col.len() >= r_dim * n);
    debug_assert!(out.len() >= bias.len() * n);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the function was compiled for (checked above).
            unsafe { matmul_rows_avx2(w, r_dim, col, n, bias, out) };
            return;
        }
    }
    matmul_rows_body(w, r_dim, col, n, bias, out)
}

/// A dense layer; weight stored `[d_in][d_out]` as Burn's row layout.
#[derive(Debug, Clone)]
pub(crate) struct NativeLinear {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl NativeLinear {
    pub fn from_burn(layer: &Linear, what: &str) -> Result<Self, ModelError> {
        let [d_in, d_out] = layer.weight.val().dims();
        let weight = param_values(&layer.weight, what)?;
        let bias = match &layer.bias {
            Some(b) => param_values(b, what)?,
            None => vec![0.0; d_out],
        };
        Ok(Self {
            d_in,
            d_out,
            weight,
            bias,
        })
    }

    /// `out[row][..] = x[row][..] · W + b` for `rows` rows (row-major).
    pub fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.resize(rows * self.d_out, 0.0);
        for r in 0..rows {
            let xr = &x[r * self.d_in..(r + 1) * self.d_in];
            let or = &mut out[r * self.d_out..(r + 1) * self.d_out];
            // A 1 × d_in by d_in × d_out product: one row-axpy per input.
            matmul_rows(xr, self.d_in, &self.weight, self.d_out, &[0.0], or);
            for (o, b) in or.iter_mut().zip(&self.bias) {
                *o += b;
            }
        }
    }
}

/// The host kernels compute ungrouped, undilated convolutions only.
fn check_plain_conv(dilation: usize, groups: usize, what: &str) -> Result<(), ModelError> {
    if dilation != 1 || groups != 1 {
        return Err(ModelError::config(
            what,
            format!("the host engine needs dilation 1 and groups 1, got {dilation} and {groups}"),
        ));
    }
    Ok(())
}

/// Refuses a layer whose weight's kernel length differs from the kernel size it records.
fn check_kernel(weight_kernel: usize, layer_kernel: usize, what: &str) -> Result<(), ModelError> {
    if weight_kernel != layer_kernel {
        return Err(ModelError::config(
            what,
            format!("weight has kernel {weight_kernel}, layer says {layer_kernel}"),
        ));
    }
    Ok(())
}

/// A 1D convolution (`groups = 1`, dilation 1); weight `[c_out][c_in·k]`.
#[derive(Debug, Clone)]
pub(crate) struct NativeConv1d {
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad_left: usize,
    pub pad_right: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl NativeConv1d {
    /// Copies a Burn convolution: weights, kernel size, stride and (explicit or valid) padding.
    pub fn from_burn(conv: &Conv1d, what: &str) -> Result<Self, ModelError> {
        check_plain_conv(conv.dilation, conv.groups, what)?;
        let (pad_left, pad_right) = match conv.padding {
            PaddingConfig1d::Valid => (0, 0),
            PaddingConfig1d::Explicit(left, right) => (left, right),
            PaddingConfig1d::Same => {
                return Err(ModelError::config(
                    what,
                    "the host engine needs explicit or valid padding, got `Same`",
                ))
            }
        };
        let [c_out, c_in, kernel] = conv.weight.val().dims();
        check_kernel(kernel, conv.kernel_size, what)?;
        let weight = param_values(&conv.weight, what)?;
        let bias = match &conv.bias {
            Some(b) => param_values(b, what)?,
            None => vec![0.0; c_out],
        };
        Ok(Self {
            c_in,
            c_out,
            kernel,
            stride: conv.stride,
            pad_left,
            pad_right,
            weight,
            bias,
        })
    }

    pub fn out_len(&self, h_in: usize) -> usize {
        (h_in + self.pad_left + self.pad_right - self.kernel) / self.stride + 1
    }

    /// `input` is `[c_in][batch][h_in]`; `out` becomes `[c_out][batch][h_out]`.
    pub fn forward(
        &self,
        input: &[f32],
        batch: usize,
        h_in: usize,
        col: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) -> usize {
        let h_out = self.out_len(h_in);
        let n = batch * h_out;
        out.resize(self.c_out * n, 0.0);
        if self.kernel == 1 && self.stride == 1 && self.pad_left == 0 && self.pad_right == 0 {
            matmul_rows(&self.weight, self.c_in, input, n, &self.bias, out);
            return h_out;
        }
        let r_dim = self.c_in * self.kernel;
        col.resize(r_dim * n, 0.0);
        for ci in 0..self.c_in {
            for kk in 0..self.kernel {
                let row = &mut col[(ci * self.kernel + kk) * n..(ci * self.kernel + kk + 1) * n];
                for b in 0..batch {
                    let src = &input[(ci * batch + b) * h_in..(ci * batch + b + 1) * h_in];
                    for t in 0..h_out {
                        let pos = (t * self.stride + kk) as isize - self.pad_left as isize;
                        row[b * h_out + t] = if pos >= 0 && (pos as usize) < h_in {
                            src[pos as usize]
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
        matmul_rows(&self.weight, r_dim, col, n, &self.bias, out);
        h_out
    }
}

/// A 1D transposed convolution (`groups = 1`, dilation 1); weight rearranged to
/// `[c_out·k][c_in]`.
#[derive(Debug, Clone)]
pub(crate) struct NativeConvTranspose1d {
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub padding_out: usize,
    pub weight_ok: Vec<f32>,
    pub bias: Vec<f32>,
    zero_bias: Vec<f32>,
}

impl NativeConvTranspose1d {
    /// Copies a Burn transposed convolution: weights, kernel size, stride and paddings.
    pub fn from_burn(conv: &ConvTranspose1d, what: &str) -> Result<Self, ModelError> {
        check_plain_conv(conv.dilation, conv.groups, what)?;
        let [c_in, c_out, kernel] = conv.weight.val().dims();
        check_kernel(kernel, conv.kernel_size, what)?;
        let w = param_values(&conv.weight, what)?;
        let mut weight_ok = vec![0.0; c_out * kernel * c_in];
        for ci in 0..c_in {
            for co in 0..c_out {
                for kk in 0..kernel {
                    weight_ok[(co * kernel + kk) * c_in + ci] = w[(ci * c_out + co) * kernel + kk];
                }
            }
        }
        let bias = match &conv.bias {
            Some(b) => param_values(b, what)?,
            None => vec![0.0; c_out],
        };
        Ok(Self {
            c_in,
            c_out,
            kernel,
            stride: conv.stride,
            padding: conv.padding,
            padding_out: conv.padding_out,
            weight_ok,
            bias,
            zero_bias: vec![0.0; c_out * kernel],
        })
    }

    /// `input` is `[c_in][batch][h_in]`; `out` becomes `[c_out][batch][h_out]`.
    pub fn forward(
        &self,
        input: &[f32],
        batch: usize,
        h_in: usize,
        scratch: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) -> usize {
        let h_out = (h_in - 1) * self.stride + self.kernel + self.padding_out - 2 * self.padding;
        let n_in = batch * h_in;
        let rows = self.c_out * self.kernel;
        scratch.resize(rows * n_in, 0.0);
        matmul_rows(
            &self.weight_ok,
            self.c_in,
            input,
            n_in,
            &self.zero_bias,
            scratch,
        );
        out.resize(self.c_out * batch * h_out, 0.0);
        for co in 0..self.c_out {
            for b in 0..batch {
                let dst = &mut out[(co * batch + b) * h_out..(co * batch + b + 1) * h_out];
                dst.fill(self.bias[co]);
                for kk in 0..self.kernel {
                    let src = &scratch[(co * self.kernel + kk) * n_in + b * h_in
                        ..(co * self.kernel + kk) * n_in + (b + 1) * h_in];
                    for (ti, v) in src.iter().enumerate() {
                        let pos = (ti * self.stride + kk) as isize - self.padding as isize;
                        if pos >= 0 && (pos as usize) < h_out {
                            dst[pos as usize] += v;
                        }
                    }
                }
            }
        }
        h_out
    }
}

/// Group normalisation over `[channel][batch][position]` activations.
#[derive(Debug, Clone)]
pub(crate) struct NativeGroupNorm {
    pub groups: usize,
    pub channels: usize,
    pub epsilon: f32,
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
}

impl NativeGroupNorm {
    pub fn from_burn(norm: &GroupNorm, what: &str) -> Result<Self, ModelError> {
        let channels = norm.num_channels;
        let gamma = match &norm.gamma {
            Some(g) => param_values(g, what)?,
            None => vec![1.0; channels],
        };
        let beta = match &norm.beta {
            Some(b) => param_values(b, what)?,
            None => vec![0.0; channels],
        };
        Ok(Self {
            groups: norm.num_groups,
            channels,
            epsilon: norm.epsilon as f32,
            gamma,
            beta,
        })
    }

    pub fn forward_in_place(&self, x: &mut [f32], batch: usize, h: usize) {
        let per_group = self.channels / self.groups;
        let count = (per_group * h) as f32;
        for b in 0..batch {
            for g in 0..self.groups {
                let mut sum = 0.0f32;
                for c in g * per_group..(g + 1) * per_group {
                    sum += x[(c * batch + b) * h..(c * batch + b + 1) * h]
                        .iter()
                        .sum::<f32>();
                }
                let mean = sum / count;
                let mut sq = 0.0f32;
                for c in g * per_group..(g + 1) * per_group {
                    for v in &x[(c * batch + b) * h..(c * batch + b + 1) * h] {
                        let d = v - mean;
                        sq += d * d;
                    }
                }
                let inv = 1.0 / (sq / count + self.epsilon).sqrt();
                for c in g * per_group..(g + 1) * per_group {
                    let (ga, be) = (self.gamma[c], self.beta[c]);
                    for v in &mut x[(c * batch + b) * h..(c * batch + b + 1) * h] {
                        *v = (*v - mean) * inv * ga + be;
                    }
                }
            }
        }
    }
}
