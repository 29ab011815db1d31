//! Criterion benchmark of one training step of each student at the default batch size
//! (forward, loss — with the assignment for the MLP —, backward, AdamW) on the default
//! (shipped) network sizes. Run with `RAYON_NUM_THREADS=1 cargo bench -p cgd-train`; on
//! Burn's ndarray backend instead of flex with `CGD_BACKEND=ndarray` and `--features ndarray`.

use burn::optim::{AdamWConfig, GradientsParams};
use cgd_models::{seeded_init, ACTION_DIM, OBSERVATION_DIM};
use cgd_train::loss::{ddpm_loss, mlp_loss};
use cgd_train::TrainConfig;
use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;

/// Flex, or ndarray where `CGD_BACKEND=ndarray` asks for it (and the feature is built).
fn backend() -> burn::tensor::Device {
    #[cfg(feature = "ndarray")]
    if std::env::var("CGD_BACKEND").as_deref() == Ok("ndarray") {
        return cgd_models::BackendChoice::Ndarray.device();
    }
    cgd_models::default_device()
}

fn bench_training(c: &mut Criterion) {
    let device = cgd_train::training_device(&backend());
    let config = TrainConfig::default();
    let b = config.batch_size;
    let mut group = c.benchmark_group("training");
    group.sample_size(10);

    let mut unet = Some(seeded_init(&device, 3, |d| config.unet.init(d)));
    let mut optim = AdamWConfig::new().init();
    let scheduler = config.scheduler.build().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let observations: Vec<Vec<f32>> = (0..b)
        .map(|r| {
            (0..OBSERVATION_DIM)
                .map(|i| (((r * 7 + i) % 11) as f32) / 11.0)
                .collect()
        })
        .collect();
    let actions: Vec<Vec<f32>> = (0..b)
        .map(|r| {
            (0..ACTION_DIM)
                .map(|i| (((r * 3 + i) % 13) as f32) / 13.0 - 0.5)
                .collect()
        })
        .collect();
    let demos: Vec<Vec<Vec<f32>>> = (0..b)
        .map(|r| {
            vec![
                actions[r].clone(),
                actions[(r + 1) % b].clone(),
                actions[(r + 2) % b].clone(),
            ]
        })
        .collect();
    let obs_rows: Vec<&[f32]> = observations.iter().map(|v| v.as_slice()).collect();
    let act_rows: Vec<&[f32]> = actions.iter().map(|v| v.as_slice()).collect();
    let demo_rows: Vec<&Vec<Vec<f32>>> = demos.iter().collect();
    group.bench_function("ddpm_train_step_default_batch", |bench| {
        bench.iter(|| {
            let model = unet.take().unwrap();
            let loss = ddpm_loss(&model, &scheduler, &obs_rows, &act_rows, &mut rng, &device);
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            unet = Some(optim.step(1e-4, model, grads));
        })
    });

    let mut mlp = Some(seeded_init(&device, 4, |d| config.mlp.init(d)));
    let mut optim = AdamWConfig::new().init();
    group.bench_function("mlp_train_step_default_batch", |bench| {
        bench.iter(|| {
            let model = mlp.take().unwrap();
            let loss = mlp_loss(&model, &config.mlp_loss, &obs_rows, &demo_rows, &device).unwrap();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            mlp = Some(optim.step(1e-4, model, grads));
        })
    });
    group.finish();
}

criterion_group!(benches, bench_training);
criterion_main!(benches);
