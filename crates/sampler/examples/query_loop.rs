//! Runs shipped-checkpoint queries in a loop, for a profiler to watch one student at a time
//! (the criterion bench `pipeline` runs both students in one process):
//!
//! `cargo run --release -p cgd-sampler --example query_loop -- mlp 2000`
//! then, e.g., `perf record -g target/release/examples/query_loop mlp 2000`.

use std::path::PathBuf;

use cgd_sampler::{ModuleSet, Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let student = args.next().unwrap_or_else(|| "mlp".to_string());
    let queries: usize = args.next().map(|n| n.parse()).transpose()?.unwrap_or(1000);
    let checkpoint = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../checkpoints")
        .join(&student);
    let config = SamplerConfig::default().with_modules(ModuleSet::ALL, None);
    let mut planner = Planner::from_checkpoint(&checkpoint, config, &cgd_models::default_device())?;
    let distribution = DistributionConfig::default();
    let scenarios = (0..200)
        .map(|seed| distribution.sample(Distribution::Id, seed))
        .collect::<Result<Vec<_>, _>>()?;
    let started = std::time::Instant::now();
    let mut successes = 0usize;
    let mut cost_sum = 0.0;
    for i in 0..queries {
        let plan = planner.plan_seeded(&scenarios[i % scenarios.len()], i as u64)?;
        let best = plan.best.and_then(|b| plan.rollouts[b].evaluation);
        successes += usize::from(best.is_some());
        cost_sum += best.map_or(0.0, |e| e.cost.total);
    }
    let per_query_ms = started.elapsed().as_secs_f64() * 1e3 / queries.max(1) as f64;
    println!(
        "{student}: {queries} queries, {per_query_ms:.3} ms each, {successes} with a plan, \
         mean chosen cost {:.12}",
        cost_sum / successes.max(1) as f64
    );
    Ok(())
}
