//! The students' ops ([`crate::topology`]) over the host kernels of `native`, for the
//! single-threaded CPU inference hot path: the layers are weights copied once out of the Burn
//! modules ([`FromBurn`], which reads each layer's kernel size, stride and padding from the
//! layer itself), vectors are one row, and activations live in a reusable workspace,
//! channel-major (`[channel][batch][position]`), so that no step allocates once warm.

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear};

use crate::burn_ops::BurnLayers;
use crate::error::ModelError;
use crate::native::{
    add_in_place, mish_in_place, scale_and_shift_rows, NativeConv1d, NativeConvTranspose1d,
    NativeGroupNorm, NativeLinear,
};
use crate::topology::{LayerMapper, LayerTypes, UnetOps, VectorOps};

/// Where a FiLM layer's projection sits in a [`FilmTable`] (and its weights in the list the
/// host network keeps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct FilmSlot(pub usize);

/// The host layer types.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HostLayers;

impl LayerTypes for HostLayers {
    type Linear = NativeLinear;
    type Conv = NativeConv1d;
    type ConvTranspose = NativeConvTranspose1d;
    type GroupNorm = NativeGroupNorm;
    type Film = FilmSlot;
}

/// Every FiLM layer's `[scale (c), bias (c)]` for one condition, by [`FilmSlot`].
#[derive(Debug, Clone, Default)]
pub(crate) struct FilmTable {
    projections: Vec<Vec<f32>>,
}

/// Copies Burn layers to the host ([`crate::topology::UnetLayers::try_map`]); the FiLM
/// layers' weights are collected in `films`, in the order met.
#[derive(Debug, Default)]
pub(crate) struct FromBurn {
    /// The FiLM projections, by slot.
    pub films: Vec<NativeLinear>,
}

impl<'a> LayerMapper<BurnLayers<'a>, HostLayers> for FromBurn {
    fn linear(&mut self, layer: &&'a Linear, path: &str) -> Result<NativeLinear, ModelError> {
        NativeLinear::from_burn(layer, path)
    }

    fn conv(&mut self, layer: &&'a Conv1d, path: &str) -> Result<NativeConv1d, ModelError> {
        NativeConv1d::from_burn(layer, path)
    }

    fn conv_transpose(
        &mut self,
        layer: &&'a ConvTranspose1d,
        path: &str,
    ) -> Result<NativeConvTranspose1d, ModelError> {
        NativeConvTranspose1d::from_burn(layer, path)
    }

    fn group_norm(
        &mut self,
        layer: &&'a GroupNorm,
        path: &str,
    ) -> Result<NativeGroupNorm, ModelError> {
        NativeGroupNorm::from_burn(layer, path)
    }

    fn film(&mut self, layer: &&'a Linear, path: &str) -> Result<FilmSlot, ModelError> {
        self.films.push(NativeLinear::from_burn(layer, path)?);
        Ok(FilmSlot(self.films.len() - 1))
    }
}

/// Activation buffers and scratch, kept between forwards so a warm forward does not allocate.
#[derive(Debug, Default, Clone)]
pub(crate) struct HostWorkspace {
    /// Activation buffers, by slot.
    buffers: Vec<Vec<f32>>,
    /// Slots whose activation was consumed, reused first (last freed, first reused).
    free: Vec<usize>,
    /// Slots handed out since the last reset.
    handed_out: usize,
    /// im2col / transposed-convolution scratch.
    col: Vec<f32>,
    /// A vector buffer the next dense layer writes into.
    spare: Vec<f32>,
}

impl HostWorkspace {
    /// Frees every slot (the activations of the previous forward are gone).
    fn reset(&mut self) {
        self.free.clear();
        self.handed_out = 0;
    }

    fn take_slot(&mut self) -> usize {
        if let Some(slot) = self.free.pop() {
            return slot;
        }
        let slot = self.handed_out;
        self.handed_out += 1;
        if self.buffers.len() < self.handed_out {
            self.buffers.push(Vec::new());
        }
        slot
    }
}

/// An activation `[channel][batch][position]` in a workspace slot. Not `Clone`: an op that
/// consumes it frees the slot ([`UnetOps::duplicate`] makes a copy).
#[derive(Debug)]
pub(crate) struct HostAct {
    slot: usize,
    positions: usize,
}

impl HostAct {
    /// Positions per row.
    pub fn positions(&self) -> usize {
        self.positions
    }
}

/// The host ops for `batch` activation rows that share one condition.
#[derive(Debug)]
pub(crate) struct HostOps<'a> {
    workspace: &'a mut HostWorkspace,
    batch: usize,
    films: &'a [NativeLinear],
}

impl<'a> HostOps<'a> {
    /// Ops for a forward on `batch` rows with the FiLM projections `films` (by slot); frees
    /// every activation slot of `workspace`.
    pub fn new(workspace: &'a mut HostWorkspace, batch: usize, films: &'a [NativeLinear]) -> Self {
        workspace.reset();
        Self {
            workspace,
            batch,
            films,
        }
    }

    /// An activation of `channels × batch × positions` values, written by `fill` (which gets
    /// them zeroed, channel-major).
    pub fn activation(
        &mut self,
        channels: usize,
        positions: usize,
        fill: impl FnOnce(&mut [f32]),
    ) -> HostAct {
        let slot = self.workspace.take_slot();
        let buffer = &mut self.workspace.buffers[slot];
        buffer.clear();
        buffer.resize(channels * self.batch * positions, 0.0);
        fill(buffer);
        HostAct { slot, positions }
    }

    /// The values of `x`, channel-major.
    pub fn values(&self, x: &HostAct) -> &[f32] {
        &self.workspace.buffers[x.slot]
    }

    fn free(&mut self, x: HostAct) {
        self.workspace.free.push(x.slot);
    }
}

impl VectorOps for HostOps<'_> {
    type Layers = HostLayers;
    /// One row.
    type Vector = Vec<f32>;

    fn linear(&mut self, layer: &NativeLinear, x: Vec<f32>) -> Vec<f32> {
        let mut out = std::mem::take(&mut self.workspace.spare);
        layer.forward(&x, 1, &mut out);
        self.workspace.spare = x;
        out
    }

    fn mish(&mut self, mut x: Vec<f32>) -> Vec<f32> {
        mish_in_place(&mut x);
        x
    }

    fn relu(&mut self, mut x: Vec<f32>) -> Vec<f32> {
        x.iter_mut().for_each(|v| *v = v.max(0.0));
        x
    }

    fn tanh(&mut self, mut x: Vec<f32>) -> Vec<f32> {
        x.iter_mut().for_each(|v| *v = v.tanh());
        x
    }

    fn concat(&mut self, mut a: Vec<f32>, b: Vec<f32>) -> Vec<f32> {
        a.extend_from_slice(&b);
        a
    }
}

impl UnetOps for HostOps<'_> {
    type Act = HostAct;
    type FilmContext = FilmTable;

    fn film_context(&mut self, film_input: Vec<f32>) -> FilmTable {
        let projections = self
            .films
            .iter()
            .map(|film| {
                let mut out = Vec::new();
                film.forward(&film_input, 1, &mut out);
                out
            })
            .collect();
        FilmTable { projections }
    }

    fn conv(&mut self, layer: &NativeConv1d, x: &HostAct) -> HostAct {
        let slot = self.workspace.take_slot();
        let HostWorkspace { buffers, col, .. } = &mut *self.workspace;
        let mut out = std::mem::take(&mut buffers[slot]);
        let positions = layer.forward(&buffers[x.slot], self.batch, x.positions, col, &mut out);
        buffers[slot] = out;
        HostAct { slot, positions }
    }

    fn conv_transpose(&mut self, layer: &NativeConvTranspose1d, x: &HostAct) -> HostAct {
        let slot = self.workspace.take_slot();
        let HostWorkspace { buffers, col, .. } = &mut *self.workspace;
        let mut out = std::mem::take(&mut buffers[slot]);
        let positions = layer.forward(&buffers[x.slot], self.batch, x.positions, col, &mut out);
        buffers[slot] = out;
        HostAct { slot, positions }
    }

    fn group_norm_mish(&mut self, layer: &NativeGroupNorm, x: HostAct) -> HostAct {
        let buffer = &mut self.workspace.buffers[x.slot];
        layer.forward_mish_in_place(buffer, self.batch, x.positions);
        x
    }

    fn film(&mut self, layer: &FilmSlot, context: &FilmTable, x: HostAct) -> HostAct {
        let projection = &context.projections[layer.0];
        let channels = projection.len() / 2;
        let n = self.batch * x.positions;
        let buffer = &mut self.workspace.buffers[x.slot];
        let (scale, bias) = projection.split_at(channels);
        scale_and_shift_rows(&mut buffer[..channels * n], scale, bias, n);
        x
    }

    fn add(&mut self, a: HostAct, b: HostAct) -> HostAct {
        let other = std::mem::take(&mut self.workspace.buffers[b.slot]);
        add_in_place(&mut self.workspace.buffers[a.slot], &other);
        self.workspace.buffers[b.slot] = other;
        self.free(b);
        a
    }

    fn concat_channels(&mut self, a: HostAct, b: HostAct) -> HostAct {
        // Channel concatenation is row stacking in the channel-major layout.
        let other = std::mem::take(&mut self.workspace.buffers[b.slot]);
        self.workspace.buffers[a.slot].extend_from_slice(&other);
        self.workspace.buffers[b.slot] = other;
        self.free(b);
        a
    }

    fn duplicate(&mut self, x: &HostAct) -> HostAct {
        let slot = self.workspace.take_slot();
        let mut out = std::mem::take(&mut self.workspace.buffers[slot]);
        out.clear();
        out.extend_from_slice(&self.workspace.buffers[x.slot]);
        self.workspace.buffers[slot] = out;
        HostAct {
            slot,
            positions: x.positions,
        }
    }

    fn release(&mut self, x: HostAct) {
        self.free(x);
    }
}

#[cfg(test)]
mod tests {
    //! Each host op against the Burn op it mirrors, on random layers, in both layouts.

    use burn::module::Module;
    use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
    use burn::nn::{GroupNormConfig, LinearConfig, PaddingConfig1d};
    use burn::tensor::{Tensor, TensorData};

    use super::*;
    use crate::burn_ops::BurnOps;

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 7919 + seed * 104_729) % 211) as f32 / 52.0 - 2.0)
            .collect()
    }

    fn init<M: Module>(init: impl FnOnce(&burn::tensor::Device) -> M) -> M {
        crate::locked_init(&crate::default_device(), init)
    }

    fn read<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.try_into_vec_as::<f32>().unwrap()
    }

    /// Burn's `[batch][channel][position]` as the host's `[channel][batch][position]`.
    fn to_host(v: &[f32], batch: usize, channels: usize, positions: usize) -> Vec<f32> {
        let mut out = vec![0.0; v.len()];
        for b in 0..batch {
            for c in 0..channels {
                for p in 0..positions {
                    out[(c * batch + b) * positions + p] = v[(b * channels + c) * positions + p];
                }
            }
        }
        out
    }

    fn burn_act(v: &[f32], batch: usize, channels: usize, positions: usize) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(v.to_vec(), [batch, channels, positions]),
            &crate::default_device(),
        )
    }

    fn burn_rows(v: &[f32]) -> Tensor<2> {
        Tensor::from_data(
            TensorData::new(v.to_vec(), [1, v.len()]),
            &crate::default_device(),
        )
    }

    fn assert_close(host: &[f32], burn: &[f32], tolerance: f32, what: &str) {
        assert_eq!(host.len(), burn.len(), "{what}: lengths");
        for (i, (h, b)) in host.iter().zip(burn).enumerate() {
            assert!(
                (h - b).abs() <= tolerance * (1.0 + b.abs()),
                "{what} [{i}]: host {h} burn {b}"
            );
        }
    }

    /// Runs a host activation op on `x` (Burn layout) and returns its output in Burn layout's
    /// host transcription, with its positions.
    fn host_act(
        x: &[f32],
        batch: usize,
        channels: usize,
        positions: usize,
        films: &[NativeLinear],
        op: impl FnOnce(&mut HostOps<'_>, HostAct) -> HostAct,
    ) -> (Vec<f32>, usize) {
        let mut ws = HostWorkspace::default();
        let mut ops = HostOps::new(&mut ws, batch, films);
        let host_x = to_host(x, batch, channels, positions);
        let x = ops.activation(channels, positions, |v| v.copy_from_slice(&host_x));
        let y = op(&mut ops, x);
        let positions = y.positions();
        (ops.values(&y).to_vec(), positions)
    }

    #[test]
    fn linear_and_vector_ops_match_burn() {
        let layer = init(|d| LinearConfig::new(7, 5).init(d));
        let host = NativeLinear::from_burn(&layer, "linear").unwrap();
        let x = values(7, 1);
        let mut ws = HostWorkspace::default();
        let mut ops = HostOps::new(&mut ws, 1, &[]);
        let mut burn = BurnOps::new();
        let want = read(burn.linear(&&layer, burn_rows(&x)));
        assert_close(&ops.linear(&host, x.clone()), &want, 1e-6, "linear");
        let want = read(burn.mish(burn_rows(&x)));
        assert_close(&ops.mish(x.clone()), &want, 1e-6, "mish");
        let want = read(burn.relu(burn_rows(&x)));
        assert_close(&ops.relu(x.clone()), &want, 0.0, "relu");
        let want = read(burn.tanh(burn_rows(&x)));
        assert_close(&ops.tanh(x.clone()), &want, 1e-6, "tanh");
        let y = values(3, 2);
        let want = read(burn.concat(burn_rows(&x), burn_rows(&y)));
        assert_close(&ops.concat(x, y), &want, 0.0, "concat");
    }

    #[test]
    fn mish_is_exact_far_out() {
        let x = vec![-90.0, -20.0, -1e-3, 0.0, 1e-3, 19.9, 20.1, 90.0];
        let mut ws = HostWorkspace::default();
        let host = HostOps::new(&mut ws, 1, &[]).mish(x.clone());
        let want = read(BurnOps::new().mish(burn_rows(&x)));
        assert_close(&host, &want, 1e-6, "mish");
    }

    #[test]
    fn conv_matches_burn_for_kernels_strides_and_paddings() {
        let cases = [
            (3, 5, 3, 1, PaddingConfig1d::Explicit(1, 1)),
            (4, 6, 5, 1, PaddingConfig1d::Explicit(2, 2)),
            (4, 4, 3, 2, PaddingConfig1d::Explicit(1, 1)),
            (3, 2, 1, 1, PaddingConfig1d::Valid),
            (2, 3, 3, 1, PaddingConfig1d::Explicit(2, 0)),
            (3, 3, 4, 2, PaddingConfig1d::Valid),
        ];
        let (batch, positions) = (3, 8);
        for (i, (c_in, c_out, k, stride, padding)) in cases.into_iter().enumerate() {
            let conv = init(|d| {
                Conv1dConfig::new(c_in, c_out, k)
                    .with_stride(stride)
                    .with_padding(padding)
                    .init(d)
            });
            let host = NativeConv1d::from_burn(&conv, "conv").unwrap();
            let x = values(batch * c_in * positions, i);
            let want = BurnOps::new().conv(&&conv, &burn_act(&x, batch, c_in, positions));
            let [_, _, out_positions] = want.dims();
            let want = to_host(&read(want), batch, c_out, out_positions);
            let (got, got_positions) = host_act(&x, batch, c_in, positions, &[], |ops, x| {
                ops.conv(&host, &x)
            });
            assert_eq!(got_positions, out_positions, "case {i}");
            assert_close(&got, &want, 1e-5, &format!("conv case {i}"));
        }
    }

    #[test]
    fn conv_transpose_matches_burn() {
        let cases = [(4, 4, 4, 2, 1, 0), (3, 5, 3, 1, 1, 0), (2, 3, 4, 2, 1, 1)];
        let (batch, positions) = (2, 4);
        for (i, (c_in, c_out, k, stride, padding, padding_out)) in cases.into_iter().enumerate() {
            let conv = init(|d| {
                ConvTranspose1dConfig::new([c_in, c_out], k)
                    .with_stride(stride)
                    .with_padding(padding)
                    .with_padding_out(padding_out)
                    .init(d)
            });
            let host = NativeConvTranspose1d::from_burn(&conv, "conv_transpose").unwrap();
            let x = values(batch * c_in * positions, i + 10);
            let want = BurnOps::new().conv_transpose(&&conv, &burn_act(&x, batch, c_in, positions));
            let [_, _, out_positions] = want.dims();
            let want = to_host(&read(want), batch, c_out, out_positions);
            let (got, got_positions) = host_act(&x, batch, c_in, positions, &[], |ops, x| {
                ops.conv_transpose(&host, &x)
            });
            assert_eq!(got_positions, out_positions, "case {i}");
            assert_close(&got, &want, 1e-5, &format!("conv_transpose case {i}"));
        }
    }

    #[test]
    fn host_rejects_layers_it_cannot_compute() {
        let same = init(|d| {
            Conv1dConfig::new(2, 2, 3)
                .with_padding(PaddingConfig1d::Same)
                .init(d)
        });
        assert!(NativeConv1d::from_burn(&same, "same").is_err());
        let dilated = init(|d| {
            Conv1dConfig::new(2, 2, 3)
                .with_dilation(2)
                .with_padding(PaddingConfig1d::Explicit(2, 2))
                .init(d)
        });
        assert!(NativeConv1d::from_burn(&dilated, "dilated").is_err());
        let grouped = init(|d| ConvTranspose1dConfig::new([4, 4], 4).with_groups(2).init(d));
        assert!(NativeConvTranspose1d::from_burn(&grouped, "grouped").is_err());
    }

    #[test]
    fn group_norm_mish_matches_burn() {
        let (batch, positions) = (3, 5);
        for (groups, channels) in [(2, 6), (8, 16), (1, 3)] {
            let norm = init(|d| GroupNormConfig::new(groups, channels).init(d));
            let host = NativeGroupNorm::from_burn(&norm, "norm").unwrap();
            let x = values(batch * channels * positions, groups);
            let want =
                BurnOps::new().group_norm_mish(&&norm, burn_act(&x, batch, channels, positions));
            let want = to_host(&read(want), batch, channels, positions);
            let (got, _) = host_act(&x, batch, channels, positions, &[], |ops, x| {
                ops.group_norm_mish(&host, x)
            });
            assert_close(
                &got,
                &want,
                1e-5,
                &format!("group norm {groups}×{channels}"),
            );
        }
    }

    #[test]
    fn film_matches_burn() {
        let (batch, channels, positions, width) = (3, 4, 6, 9);
        let layer = init(|d| LinearConfig::new(width, 2 * channels).init(d));
        let mut gather = FromBurn::default();
        let slot = gather.film(&&layer, "film").unwrap();
        let condition = values(width, 3);
        let x = values(batch * channels * positions, 4);
        let rows = Tensor::from_data(
            TensorData::new(condition.repeat(batch), [batch, width]),
            &crate::default_device(),
        );
        let mut burn = BurnOps::new();
        let context = burn.film_context(rows);
        let want = burn.film(&&layer, &context, burn_act(&x, batch, channels, positions));
        let want = to_host(&read(want), batch, channels, positions);
        let (got, _) = host_act(&x, batch, channels, positions, &gather.films, |ops, x| {
            let table = ops.film_context(condition.clone());
            ops.film(&slot, &table, x)
        });
        assert_close(&got, &want, 1e-5, "film");
    }

    #[test]
    fn add_concat_and_duplicate_match_burn() {
        let (batch, positions) = (2, 4);
        let (a, b) = (
            values(batch * 3 * positions, 5),
            values(batch * 2 * positions, 6),
        );
        let c = values(batch * 3 * positions, 7);
        let mut burn = BurnOps::new();
        let sum = burn.add(
            burn_act(&a, batch, 3, positions),
            burn_act(&c, batch, 3, positions),
        );
        let cat = burn.concat_channels(
            burn_act(&a, batch, 3, positions),
            burn_act(&b, batch, 2, positions),
        );
        let copy = burn.duplicate(&burn_act(&b, batch, 2, positions));
        let mut ws = HostWorkspace::default();
        let mut ops = HostOps::new(&mut ws, batch, &[]);
        let host = |v: &[f32], ch| to_host(v, batch, ch, positions);
        let (ha, hb, hc) = (host(&a, 3), host(&b, 2), host(&c, 3));
        let xa = ops.activation(3, positions, |v| v.copy_from_slice(&ha));
        let xc = ops.activation(3, positions, |v| v.copy_from_slice(&hc));
        let got_sum = ops.add(xa, xc);
        assert_close(ops.values(&got_sum), &host(&read(sum), 3), 0.0, "add");
        let xa = ops.activation(3, positions, |v| v.copy_from_slice(&ha));
        let xb = ops.activation(2, positions, |v| v.copy_from_slice(&hb));
        let got_copy = ops.duplicate(&xb);
        let got_cat = ops.concat_channels(xa, xb);
        assert_close(
            ops.values(&got_cat),
            &host(&read(cat), 5),
            0.0,
            "concat_channels",
        );
        assert_close(
            ops.values(&got_copy),
            &host(&read(copy), 2),
            0.0,
            "duplicate",
        );
    }
}
