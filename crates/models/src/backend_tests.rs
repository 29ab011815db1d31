//! Flex and ndarray must compute the same U-Net and MLP from the same weights.

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor, TensorData};

use crate::init::seeded_init;
use crate::mlp::MlpConfig;
use crate::unet::UnetConfig;

#[allow(deprecated)]
fn ndarray() -> Device {
    Device::ndarray()
}

/// `n` test inputs in [−1, 1), a different sequence for each `k`.
pub(crate) fn values(n: usize, k: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i * 37 + k) % 101) as f32 / 50.0) - 1.0)
        .collect()
}

#[test]
fn flex_and_ndarray_agree() {
    let flex = crate::default_device();
    let nd = ndarray();
    let cfg = UnetConfig::new()
        .with_down_dims(vec![8, 16])
        .with_step_embedding_dim(8)
        .with_observation_embedding_dim(8);
    let a = seeded_init(&flex, 1, |d| cfg.init(d));
    let bytes = a.clone().into_record().into_bytes().unwrap();
    let b = crate::locked_init(&nd, |d| cfg.init(d))
        .load_record(ModuleRecord::from_bytes(bytes).unwrap());
    let run = |m: &crate::unet::FilmUnet, d: &Device| {
        let x = Tensor::<3>::from_data(TensorData::new(values(2 * 32, 1), [2, 4, 8]), d);
        let e = Tensor::<2>::from_data(TensorData::new(values(2 * 8, 2), [2, 8]), d);
        let o = Tensor::<2>::from_data(TensorData::new(values(2 * 43, 3), [2, 43]), d);
        m.forward(x, e, o).try_into_vec_as::<f32>().unwrap()
    };
    let (ya, yb) = (run(&a, &flex), run(&b, &nd));
    assert_eq!(ya.len(), yb.len());
    for (p, q) in ya.iter().zip(&yb) {
        assert!((p - q).abs() < 1e-4, "unet flex {p} ndarray {q}");
    }

    let mcfg = MlpConfig::new().with_hidden_sizes(vec![16]).with_heads(2);
    let ma = seeded_init(&flex, 2, |d| mcfg.init(d));
    let bytes = ma.clone().into_record().into_bytes().unwrap();
    let mb = crate::locked_init(&nd, |d| mcfg.init(d))
        .load_record(ModuleRecord::from_bytes(bytes).unwrap());
    let obs = values(3 * 43, 4);
    let ya = ma
        .forward(Tensor::<2>::from_data(
            TensorData::new(obs.clone(), [3, 43]),
            &flex,
        ))
        .try_into_vec_as::<f32>()
        .unwrap();
    let yb = mb
        .forward(Tensor::<2>::from_data(TensorData::new(obs, [3, 43]), &nd))
        .try_into_vec_as::<f32>()
        .unwrap();
    for (p, q) in ya.iter().zip(&yb) {
        assert!((p - q).abs() < 1e-4, "mlp flex {p} ndarray {q}");
    }
}
