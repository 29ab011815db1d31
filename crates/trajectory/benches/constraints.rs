//! Benchmarks of the sampler's hot path in this crate: assembling `A_dyn(t_f)` and
//! `dA_dyn/dt_f` for one trajectory, and finding the most violated row (the t_f guide's input).

use cgd_trajectory::{Action, InitialState, Limits, Trajectory};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;

fn bench(c: &mut Criterion) {
    let limits = Limits::TRAINING;
    let position_shape = limits.position_shape();
    let yaw_shape = limits.yaw_shape();
    let mut position = position_shape.at::<3>(2.0);
    let mut yaw = yaw_shape.at::<1>(2.0);
    c.bench_function(
        "a_dyn + da_dyn/dt_f assembly (position + yaw, in place)",
        |b| {
            let mut t = 2.0;
            b.iter(|| {
                t = if t > 3.0 { 2.0 } else { t + 1e-3 };
                position_shape.assemble_into(black_box(t), &mut position);
                yaw_shape.assemble_into(black_box(t), &mut yaw);
            })
        },
    );
    c.bench_function(
        "a_dyn + da_dyn/dt_f assembly (position + yaw, fresh)",
        |b| {
            b.iter(|| {
                let p = position_shape.at::<3>(black_box(2.3));
                let y = yaw_shape.at::<1>(black_box(2.3));
                black_box((p, y))
            })
        },
    );
    let start = InitialState::at_rest();
    let action = Action {
        free_position: [
            Vector3::new(0.8, 0.1, 0.0),
            Vector3::new(1.4, 0.5, 0.1),
            Vector3::new(2.0, 0.6, 0.1),
            Vector3::new(2.6, 0.3, 0.0),
            Vector3::new(3.0, 0.0, 0.0),
        ],
        free_yaw: [0.1, 0.2, 0.3, 0.2, 0.1, 0.0],
        t_final_s: 2.2,
    };
    let trajectory = Trajectory::from_action(&start, &action).expect("valid action");
    let q = trajectory.position.control_points().to_vec();
    position_shape.assemble_into(2.2, &mut position);
    c.bench_function("most violated row and df/dt_f (position)", |b| {
        b.iter(|| black_box(position.most_violated(black_box(&q))))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
