//! Criterion benchmarks of the students at their default (shipped) sizes: one DDPM denoising
//! step for 8 rollouts (host engine on one thread and split over two, and Burn), and the MLP
//! forward for 8 heads. Run with
//! `RAYON_NUM_THREADS=1 cargo bench -p cgd-models`; the training step is benchmarked in
//! cgd-train (`cargo bench -p cgd-train`).

use std::hint::black_box;

use burn::module::Module;
use cgd_models::{
    seeded_init, DdpmPolicy, DdpmSchedulerConfig, Engine, MlpConfig, MlpPolicy, Normalizer,
    UnetConfig, OBSERVATION_DIM,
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
    let unet_config = UnetConfig::new();
    let unet = seeded_init(&device, 1, |d| unet_config.init(d));
    eprintln!("default U-Net parameters: {}", unet.num_params());
    let policy = DdpmPolicy::new(
        unet,
        unet_config,
        &DdpmSchedulerConfig::default(),
        Normalizer::default(),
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
    // the same step with the rollouts split over a 2-worker pool (the planner's `threads = 2`)
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut state_2 = policy.begin(&obs, 8, &mut rng);
    state_2.run_on(std::sync::Arc::new(pool));
    c.bench_function("ddpm_step_8_rollouts_native_2_threads", |b| {
        b.iter(|| {
            policy.step(&mut state_2, 2, &mut rng).unwrap();
            black_box(&state_2.x);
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

    let mlp_config = MlpConfig::new();
    let mlp = seeded_init(&device, 2, |d| mlp_config.init(d));
    eprintln!("default MLP parameters: {}", mlp.num_params());
    let mlp_policy = MlpPolicy::new(mlp, mlp_config, Normalizer::default()).unwrap();
    c.bench_function("mlp_forward_8_heads_native", |b| {
        b.iter(|| black_box(mlp_policy.predict(&obs).unwrap()))
    });
}

criterion_group!(benches, bench_inference);
criterion_main!(benches);
