//! Criterion benchmarks of the expert: one whole query (all modes, one thread) on a few `id`
//! and `ood-tight` scenarios (`cargo bench -p cgd-expert`).

use cgd_expert::{plan, ExpertConfig};
use cgd_scenario::{Distribution, DistributionConfig};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn bench_plan(c: &mut Criterion) {
    let scenarios = DistributionConfig::default();
    let config = ExpertConfig::default();
    for (dist, seeds) in [
        (Distribution::Id, [0u64, 1, 2]),
        (Distribution::OodTight, [0, 1, 2]),
    ] {
        let batch: Vec<_> = seeds
            .iter()
            .filter_map(|&s| scenarios.sample(dist, s).ok())
            .collect();
        c.bench_function(&format!("plan_{}_3_scenarios", dist.name()), |b| {
            b.iter(|| {
                for scenario in &batch {
                    let _ = black_box(plan(black_box(scenario), &config));
                }
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench_plan
}
criterion_main!(benches);
