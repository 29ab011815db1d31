//! Criterion benchmarks of the students at their default (shipped) sizes:
//! one DDPM denoising step for 8 rollouts, the MLP forward for 8 heads, and one training
//! step of each at the default batch size (loss with the assignment for the MLP, backward, AdamW). Run with `RAYON_NUM_THREADS=1 cargo bench -p cgd-models`.

use std::hint::black_box;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use cgd_models::train::{ddpm_loss, mlp_loss};
use cgd_models::{
    seeded_init, DdpmPolicy, Engine, MlpPolicy, TrainConfig, ACTION_DIM, OBSERVATION_DIM,
};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;

fn observation() -> Vec<f32> {
    (0..OBSERVATION_DIM)
        .map(|i| ((i as f32) * 0.37).sin() * 0.5)
        .collect()
}

fn bench_inference(c: &mut Criterion) {
    let device = cgd_models::default_device();
    let config = TrainConfig::default();
    let unet = seeded_init(&device, 1, |d| config.unet.init(d));
    eprintln!("default U-Net parameters: {}", unet.num_params());
    let policy = DdpmPolicy::new(
        unet,
        config.unet.clone(),
        &config.scheduler,
        config.normalizer.clone(),
        &device,
    )
    .unwrap();
    let obs = observation();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut state = policy.begin(&obs, 8, &mut rng);
    c.bench_function("ddpm_step_8_rollouts_native", |b| {
        b.iter(|| {
            policy.step(&mut state, 2, &mut rng).unwrap();
            black_box(&state.x);
        })
    });
    c.bench_function("ddpm_begin_8_rollouts_native", |b| {
        b.iter(|| black_box(policy.begin(&obs, 8, &mut rng)))
    });
    let burn_policy = policy.clone().with_engine(Engine::Burn);
    let mut state_b = burn_policy.begin(&obs, 8, &mut rng);
    c.bench_function("ddpm_step_8_rollouts_burn_flex", |b| {
        b.iter(|| {
            burn_policy.step(&mut state_b, 2, &mut rng).unwrap();
            black_box(&state_b.x);
        })
    });

    let mlp = seeded_init(&device, 2, |d| config.mlp.init(d));
    eprintln!("default MLP parameters: {}", mlp.num_params());
    let mlp_policy = MlpPolicy::new(mlp, config.mlp.clone(), config.normalizer.clone()).unwrap();
    c.bench_function("mlp_forward_8_heads_native", |b| {
        b.iter(|| black_box(mlp_policy.predict(&obs).unwrap()))
    });
}

fn bench_training(c: &mut Criterion) {
    let device = cgd_models::default_device().autodiff();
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

criterion_group!(benches, bench_inference, bench_training);
criterion_main!(benches);
