//! Plain-Rust CPU kernels that mirror the Burn layers; one file, though over 600 lines,
//! because a quarter of it is the property tests of its private kernels (against f64 and
//! against plain-loop references, to the bit). They serve the single-threaded inference hot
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

/// Defines `$name` twice over: as written, and compiled for AVX2 + FMA, and calls the second
/// where the CPU has those features. Only the vector width changes: Rust never fuses a
/// multiply and an add on its own, so both round every value the same way.
macro_rules! simd_kernel {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn plain($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn wide($($arg: $ty),*) {
                plain($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            {
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has the features `wide` was compiled for (checked here).
                    unsafe { wide($($arg),*) };
                    return;
                }
            }
            plain($($arg),*)
        }
    };
}

/// `e^x` for `x` in [−87, 88] (clamped there), to about 2 ulp: Cephes' `expf` (a degree-6
/// polynomial on `x − k ln 2`, then `2^k` built from its exponent bits), written without
/// branches or calls so that a loop over it vectorises.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // adding and subtracting 1.5·2^23 rounds to the nearest integer
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2_E + ROUND;
    let k = shifted - ROUND;
    // `shifted`'s low mantissa bits hold k: its bits minus ROUND's are k as an integer (a
    // cast with `as` would saturate, and that does not vectorise)
    let k_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5; // Cephes' 5.0000001201e-1, which is 0.5 in f32
    let y = (p * (r * r) + r) + 1.0;
    y * f32::from_bits(k_bits.wrapping_add(127) << 23)
}

/// Mish activation, `x · tanh(softplus(x))`, with one exponential: with `e = eˣ`,
/// `tanh(ln(1 + e)) = n / (n + 2)` for `n = e(e + 2)`; `x` itself above 20 (where the ratio
/// is 1 in f32).
#[inline(always)]
pub(crate) fn mish(x: f32) -> f32 {
    let e = exp_f32(x.min(20.0));
    let n = e * (e + 2.0);
    let y = x * n / (n + 2.0);
    if x > 20.0 {
        x
    } else {
        y
    }
}

simd_kernel! {
    /// Applies mish to every value.
    pub(crate) fn mish_in_place(values: &mut [f32]) {
        for v in values {
            *v = mish(*v);
        }
    }
}

simd_kernel! {
    /// `x[ch][..] = x[ch][..] · scale[ch] + bias[ch]` over `channels` rows of `n` values.
    pub(crate) fn scale_and_shift_rows(x: &mut [f32], scale: &[f32], bias: &[f32], n: usize) {
        for ((row, s), b) in x.chunks_exact_mut(n).zip(scale).zip(bias) {
            for v in row {
                *v = *v * s + b;
            }
        }
    }
}

simd_kernel! {
    /// `a[i] += b[i]`.
    pub(crate) fn add_in_place(a: &mut [f32], b: &[f32]) {
        for (o, r) in a.iter_mut().zip(b) {
            *o += r;
        }
    }
}

/// `ROWS` output rows × `COLS` columns from column `j` on, accumulated in registers: each
/// value is `bias` plus the products in the order of `r`, exactly as a plain loop adds them.
#[inline(always)]
fn matmul_block<const ROWS: usize, const COLS: usize>(
    w: &[f32],
    r_dim: usize,
    col: &[f32],
    n: usize,
    j: usize,
    bias: &[f32],
    out: &mut [f32],
) {
    let mut acc = [[0.0f32; COLS]; ROWS];
    for (k, row) in acc.iter_mut().enumerate() {
        *row = [bias[k]; COLS];
    }
    for r in 0..r_dim {
        let c = &col[r * n + j..r * n + j + COLS];
        for (k, row) in acc.iter_mut().enumerate() {
            let a = w[k * r_dim + r];
            for l in 0..COLS {
                row[l] += a * c[l];
            }
        }
    }
    for (k, row) in acc.iter().enumerate() {
        out[k * n + j..k * n + j + COLS].copy_from_slice(row);
    }
}

/// `ROWS` output rows over every column: blocks of 16 columns, then 8, then 1.
#[inline(always)]
fn matmul_row_block<const ROWS: usize>(
    w: &[f32],
    r_dim: usize,
    col: &[f32],
    n: usize,
    bias: &[f32],
    out: &mut [f32],
) {
    let mut j = 0;
    while j + 16 <= n {
        matmul_block::<ROWS, 16>(w, r_dim, col, n, j, bias, out);
        j += 16;
    }
    while j + 8 <= n {
        matmul_block::<ROWS, 8>(w, r_dim, col, n, j, bias, out);
        j += 8;
    }
    while j < n {
        matmul_block::<ROWS, 1>(w, r_dim, col, n, j, bias, out);
        j += 1;
    }
}

simd_kernel! {
    /// Dense product `out = W · col + bias` (W is `bias.len() × r_dim`, col is `r_dim × n`):
    /// `out[o][..n] = bias[o] + Σ_r w[o][r] · col[r][..n]`, in blocks of 4 rows × 16 (then 8,
    /// then 1) columns that live in registers.
    pub(crate) fn matmul_rows(
        w: &[f32],
        r_dim: usize,
        col: &[f32],
        n: usize,
        bias: &[f32],
        out: &mut [f32],
    ) {
        let rows_out = bias.len();
        let mut o = 0;
        while o < rows_out {
            let rows = if o + 4 <= rows_out { 4 } else { 1 };
            let w_rows = &w[o * r_dim..(o + rows) * r_dim];
            let b_rows = &bias[o..o + rows];
            let out_rows = &mut out[o * n..(o + rows) * n];
            if rows == 4 {
                matmul_row_block::<4>(w_rows, r_dim, col, n, b_rows, out_rows);
            } else {
                matmul_row_block::<1>(w_rows, r_dim, col, n, b_rows, out_rows);
            }
            o += rows;
        }
    }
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
                // output positions t read input t·stride + kk − pad_left: inside the input
                // for t in [t_lo, t_hi), padding (zero) outside
                let stride = self.stride;
                let t_lo = self.pad_left.saturating_sub(kk).div_ceil(stride).min(h_out);
                let t_hi = (h_in + self.pad_left)
                    .saturating_sub(kk)
                    .div_ceil(stride)
                    .clamp(t_lo, h_out);
                for b in 0..batch {
                    let src = &input[(ci * batch + b) * h_in..(ci * batch + b + 1) * h_in];
                    let dst = &mut row[b * h_out..(b + 1) * h_out];
                    dst[..t_lo].fill(0.0);
                    dst[t_hi..].fill(0.0);
                    let first = t_lo * stride + kk - self.pad_left;
                    if stride == 1 {
                        dst[t_lo..t_hi].copy_from_slice(&src[first..first + (t_hi - t_lo)]);
                    } else {
                        for (d, t) in dst[t_lo..t_hi].iter_mut().zip(0..) {
                            *d = src[first + t * stride];
                        }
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

    /// Group norm, then mish, over `x` (`[channel][batch][position]`) in place.
    pub fn forward_mish_in_place(&self, x: &mut [f32], batch: usize, h: usize) {
        group_norm_mish(self, x, batch, h)
    }
}

simd_kernel! {
    /// Each `(batch row, group)`'s statistics are the same sequential sums a plain loop takes
    /// (each channel's row summed from the neutral element of `Iterator::sum`, those added in
    /// channel order; the squared deviations added one by one), but the batch rows run side
    /// by side: independent chains, where one row's chain after another's waited on every
    /// addition. Bit-identical to the plain loop (test).
    fn group_norm_mish(norm: &NativeGroupNorm, x: &mut [f32], batch: usize, h: usize) {
        let per_group = norm.channels / norm.groups;
        let count = (per_group * h) as f32;
        let neutral: f32 = std::iter::empty::<f32>().sum();
        let at = |c: usize, b: usize, p: usize| (c * batch + b) * h + p;
        let mut row = vec![0.0f32; batch];
        // each batch row's sum, then (divided in place) its mean
        let mut mean = vec![0.0f32; batch];
        // each batch row's sum of squared deviations, then (in place) 1 / its deviation
        let mut inv = vec![0.0f32; batch];
        for g in 0..norm.groups {
            let channels = g * per_group..(g + 1) * per_group;
            mean.fill(0.0);
            for c in channels.clone() {
                row.fill(neutral);
                for p in 0..h {
                    for b in 0..batch {
                        row[b] += x[at(c, b, p)];
                    }
                }
                for b in 0..batch {
                    mean[b] += row[b];
                }
            }
            for m in mean.iter_mut() {
                *m /= count;
            }
            inv.fill(0.0);
            for c in channels.clone() {
                for p in 0..h {
                    for b in 0..batch {
                        let d = x[at(c, b, p)] - mean[b];
                        inv[b] += d * d;
                    }
                }
            }
            for v in inv.iter_mut() {
                *v = 1.0 / (*v / count + norm.epsilon).sqrt();
            }
            for c in channels {
                let (ga, be) = (norm.gamma[c], norm.beta[c]);
                for b in 0..batch {
                    let (mean, inv) = (mean[b], inv[b]);
                    for v in &mut x[at(c, b, 0)..at(c, b, h)] {
                        *v = (*v - mean) * inv * ga + be;
                    }
                }
            }
        }
        // one long pass (vectorised) rather than a short one per channel
        for v in x.iter_mut() {
            *v = mish(*v);
        }
    }
}

#[cfg(test)]
mod tests;
