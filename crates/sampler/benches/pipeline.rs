//! Whole planning queries with the shipped checkpoints (8 rollouts, every module, one thread;
//! the DDPM's also on two worker threads) and the minimum-deviation QP alone, per trajectory. Before the criterion runs it prints
//! the per-module split (median over 200 queries) that BENCHMARKS.md reports.
//!
//! `RAYON_NUM_THREADS=1 cargo bench -p cgd-sampler --bench pipeline`

use std::path::PathBuf;

use cgd_sampler::qp::{MinimumDeviationQp, QpConfig};
use cgd_sampler::{ModuleSet, ModuleTiming, Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig, Scenario};
use cgd_trajectory::Action;
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn checkpoint(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../checkpoints")
        .join(name)
}

fn planner(name: &str, modules: ModuleSet) -> Planner {
    planner_on(name, modules, 1)
}

/// The planner with `threads` workers for one query's rollouts.
fn planner_on(name: &str, modules: ModuleSet, threads: usize) -> Planner {
    let config = SamplerConfig {
        threads,
        ..SamplerConfig::default().with_modules(modules, None)
    };
    Planner::from_checkpoint(&checkpoint(name), config, &cgd_models::default_device())
        .unwrap_or_else(|e| panic!("checkpoint {name}: {e}"))
}

fn scenarios(n: u64) -> Vec<Scenario> {
    let config = DistributionConfig::default();
    (0..n)
        .map(|s| config.sample(Distribution::Id, s).expect("id sampler"))
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median of every module's time over `queries` queries.
fn split(planner: &mut Planner, scenarios: &[Scenario], label: &str) {
    let timings: Vec<ModuleTiming> = scenarios
        .iter()
        .enumerate()
        .map(|(i, s)| planner.plan_seeded(s, i as u64).expect("plan").timing)
        .collect();
    let m = |f: fn(&ModuleTiming) -> f64| median(timings.iter().map(f).collect());
    eprintln!(
        "{label}: median over {} queries (ms): total {:.3} | network {:.3} | goal {:.4} | \
         t_f guide {:.3} | collision guide {:.4} | QP {:.3} | metrics {:.3}",
        timings.len(),
        m(|t| t.total_ms),
        m(|t| t.network_ms),
        m(|t| t.goal_ms),
        m(|t| t.tf_guide_ms),
        m(|t| t.collision_guide_ms),
        m(|t| t.qp_ms),
        m(|t| t.metrics_ms),
    );
}

fn bench(c: &mut Criterion) {
    let scenarios = scenarios(200);
    for (name, label, threads) in [("ddpm", "DDPM", 1), ("mlp", "MLP", 1), ("ddpm", "DDPM", 2)] {
        let mut p = planner_on(name, ModuleSet::ALL, threads);
        let label = if threads == 1 {
            label.to_string()
        } else {
            format!("{label} on {threads} threads")
        };
        split(&mut p, &scenarios, &format!("{label}, every module, N = 8"));
        let mut i = 0usize;
        c.bench_function(&format!("{label} query, every module, N = 8"), |b| {
            b.iter(|| {
                i = (i + 1) % scenarios.len();
                black_box(p.plan_seeded(&scenarios[i], i as u64).expect("plan"))
            })
        });
    }

    // The QP alone, on the DDPM's raw rollouts (no guide: most need the solver).
    let mut raw = planner("ddpm", ModuleSet::NONE);
    let targets: Vec<(usize, Action)> = scenarios
        .iter()
        .enumerate()
        .take(50)
        .flat_map(|(i, s)| {
            let plan = raw.plan_seeded(s, i as u64).expect("plan");
            plan.rollouts
                .into_iter()
                .map(move |r| (i, r.action))
                .collect::<Vec<_>>()
        })
        .collect();
    let limits = scenarios[0].limits;
    assert!(scenarios.iter().all(|s| s.limits == limits));
    let mut qp = MinimumDeviationQp::new(QpConfig::default(), &limits);
    let needing_solver: Vec<(usize, Action)> = targets
        .iter()
        .filter(|(i, a)| {
            qp.project(&scenarios[*i].start, a)
                .map(|o| o.solves > 0)
                .unwrap_or(false)
        })
        .copied()
        .collect();
    eprintln!(
        "QP: {} of {} raw DDPM rollouts need the solver",
        needing_solver.len(),
        targets.len()
    );
    let targets = if needing_solver.is_empty() {
        targets
    } else {
        needing_solver
    };
    let mut k = 0usize;
    c.bench_function(
        "QP per trajectory (raw DDPM rollouts that need the solver)",
        |b| {
            b.iter(|| {
                k = (k + 1) % targets.len();
                let (i, a) = &targets[k];
                black_box(qp.project(&scenarios[*i].start, a).expect("qp"))
            })
        },
    );

    // The safe QP (dynamic limits + a separating plane per segment, certified) on the same
    // rollouts; each scenario's plane finder is built once, as a query does.
    let finders: Vec<cgd_safety::PlaneFinder> = scenarios
        .iter()
        .map(|s| {
            let safe = cgd_sampler::SafeConfig::default();
            cgd_safety::PlaneFinder::new(
                &s.obstacles,
                safe.sweep_samples_per_segment,
                safe.margin_m,
            )
        })
        .collect();
    {
        let (mut solves, mut iterations, mut safe_solves, mut safe_iterations) = (0, 0, 0, 0);
        let mut probe = MinimumDeviationQp::with_planes(QpConfig::default(), &limits, 1);
        for (i, a) in &targets {
            let plain = qp.project(&scenarios[*i].start, a).expect("qp");
            solves += plain.solves;
            iterations += plain.iterations;
            let safe = probe
                .project_safe(&scenarios[*i].start, a, &finders[*i])
                .expect("safe qp");
            safe_solves += safe.solves;
            safe_iterations += safe.iterations;
        }
        let n = targets.len().max(1) as f64;
        eprintln!(
            "QP per trajectory: {:.2} solves, {:.1} interior-point iterations; safe QP: {:.2} solves, {:.1} iterations",
            solves as f64 / n,
            iterations as f64 / n,
            safe_solves as f64 / n,
            safe_iterations as f64 / n
        );
    }
    let mut safe_qp = MinimumDeviationQp::with_planes(QpConfig::default(), &limits, 1);
    let mut k = 0usize;
    c.bench_function(
        "safe QP per trajectory (same rollouts; planes, solve, certificate check)",
        |b| {
            b.iter(|| {
                k = (k + 1) % targets.len();
                let (i, a) = &targets[k];
                black_box(
                    safe_qp
                        .project_safe(&scenarios[*i].start, a, &finders[*i])
                        .expect("safe qp"),
                )
            })
        },
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
