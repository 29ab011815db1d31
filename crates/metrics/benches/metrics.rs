//! Benchmarks of a full metrics evaluation (cost terms, collision and violation checks with
//! 10 ms dense sampling) of one trajectory, as the sampler and the evaluation run it, and of the
//! exact continuous-time collision test of that trajectory against its obstacle.

use cgd_metrics::collision::exact_collision;
use cgd_metrics::{evaluate, CostConfig};
use cgd_scenario::{Distribution, DistributionConfig};
use cgd_trajectory::{Action, Trajectory};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn bench(c: &mut Criterion) {
    let config = DistributionConfig::default();
    // a moving obstacle, to include its path evaluation
    let scenario = (0..100)
        .map(|s| config.sample(Distribution::Id, s).expect("sampler"))
        .find(|s| !s.obstacles[0].is_static())
        .expect("a moving obstacle among 100 scenarios");
    let g = scenario.goal;
    let action = Action {
        free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| g * f),
        free_yaw: [0.0; 6],
        t_final_s: 2.5,
    };
    let trajectory = Trajectory::from_action(&scenario.start, &action).expect("valid");
    let cost = CostConfig::default();
    c.bench_function(
        "full metrics evaluation (t_f = 2.5 s, 10 ms sampling)",
        |b| b.iter(|| black_box(evaluate(black_box(&trajectory), &scenario, &cost))),
    );
    c.bench_function("exact collision test, one obstacle", |b| {
        b.iter(|| {
            black_box(exact_collision(
                black_box(&trajectory.position),
                black_box(&scenario.obstacles[0]),
            ))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
