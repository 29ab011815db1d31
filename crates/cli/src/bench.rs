//! `cgd bench far-obstacles`: what obstacles a plan cannot reach cost and change (the broad
//! phase). Each query is an `id` scenario; the same query is planned again with N − 1 static
//! boxes added 15-60 m off its straight path (placed by a low-discrepancy sequence, so every
//! run places them alike), by the expert and by the shipped students (every module, one
//! thread, the same noise seed). For each planner and N it reports the median and p90 query
//! time, their ratio to N = 1, how many plans are the N = 1 plan bit for bit, and how many
//! carry a certificate that verifies against all N obstacles.

use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, Context};
use cgd_expert::ExpertConfig;
use cgd_sampler::{Planner, SamplerConfig};
use cgd_scenario::{Distribution, DistributionConfig, Obstacle, Scenario};
use cgd_trajectory::Trajectory;
use nalgebra::Vector3;
use serde::Serialize;

use crate::Failure;

/// What one planner did at one obstacle count.
#[derive(Debug, Serialize)]
struct Row {
    planner: String,
    obstacles: usize,
    queries: usize,
    median_ms: f64,
    p90_ms: f64,
    /// Median over the N = 1 median.
    median_ratio: f64,
    /// Plans equal to the N = 1 plan bit for bit (control points and t_f).
    identical: usize,
    /// Plans whose certificate verifies against every obstacle.
    certified: usize,
    /// Queries the planner found a plan for.
    planned: usize,
}

/// `base` with `total − 1` static 1 m boxes added 15-60 m off its start–goal line.
pub(crate) fn with_far_obstacles(base: &Scenario, total: usize) -> Scenario {
    let mut scenario = base.clone();
    let along = base.goal - base.start.position;
    let unit = along.try_normalize(1e-9).unwrap_or(Vector3::x());
    // two directions across the line
    let side = unit
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or(Vector3::y());
    let up = side.cross(&unit);
    let fraction = |k: usize, ratio: f64| (k as f64 * ratio).fract();
    for k in 1..total {
        let u = fraction(k, 0.618_033_988_749_895);
        let angle = std::f64::consts::TAU * fraction(k, std::f64::consts::SQRT_2 - 1.0);
        let distance_m = 15.0 + 45.0 * fraction(k, 0.732_050_807_568_877_2);
        let centre =
            base.start.position + along * u + (side * angle.cos() + up * angle.sin()) * distance_m;
        scenario
            .obstacles
            .push(Obstacle::fixed(centre, Vector3::repeat(1.0)));
    }
    scenario
}

fn same_plan(a: &Trajectory, b: &Trajectory) -> bool {
    let bits = |t: &Trajectory| -> Vec<u64> {
        t.position
            .control_points()
            .iter()
            .flat_map(|p| p.iter().map(|v| v.to_bits()))
            .chain([t.t_final_s().to_bits()])
            .collect()
    };
    bits(a) == bits(b)
}

/// One query of one planner: its plan, whether it is certified against every obstacle, and
/// the time it took (ms).
type Planned = (Option<Trajectory>, bool, f64);

enum Bencher {
    Expert(ExpertConfig),
    Student(Box<Planner>),
}

impl Bencher {
    fn plan(&mut self, scenario: &Scenario, seed: u64) -> anyhow::Result<Planned> {
        match self {
            Bencher::Expert(config) => {
                let t0 = Instant::now();
                let outcome = cgd_expert::plan(scenario, config);
                let best = outcome
                    .ok()
                    .and_then(|o| o.demonstrations.into_iter().next())
                    .map(|d| d.trajectory);
                let certified = best.as_ref().is_some_and(|t| {
                    cgd_safety::certify(
                        &t.position,
                        &scenario.obstacles,
                        config.sweep_samples_per_segment,
                    )
                    .is_some()
                });
                Ok((best, certified, t0.elapsed().as_secs_f64() * 1e3))
            }
            Bencher::Student(planner) => {
                let t0 = Instant::now();
                let plan = planner.plan_seeded(scenario, seed)?;
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let best = plan.best_rollout();
                let trajectory = best.and_then(|r| r.trajectory.clone());
                let certified = match (best.and_then(|r| r.certificate.as_ref()), &trajectory) {
                    (Some(c), Some(t)) => {
                        cgd_safety::verify(c, &t.position, &scenario.obstacles).is_ok()
                    }
                    _ => false,
                };
                Ok((trajectory, certified, ms))
            }
        }
    }
}

fn quantile(mut values: Vec<f64>, q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let index = ((values.len() as f64 - 1.0) * q).round() as usize;
    values.get(index).copied().unwrap_or(f64::NAN)
}

/// Runs the bench: `planners` among expert and shipped checkpoint names, obstacle `counts`
/// (each ≥ 1, the first the reference), `queries` seeds; prints a Markdown table and writes
/// the rows to `out` (JSON).
pub(crate) fn far_obstacles(
    planners: &[String],
    counts: &[usize],
    queries: usize,
    out: &Path,
    device: &cgd_models::Device,
) -> Result<(), Failure> {
    if counts.is_empty() || counts.contains(&0) || counts.iter().any(|&n| n > 100_000) {
        return Err(anyhow!("--counts: give obstacle counts from 1 to 100000").into());
    }
    if !(1..=10_000).contains(&queries) {
        return Err(anyhow!("--queries: give 1 to 10000").into());
    }
    let mut counts = counts.to_vec();
    if counts[0] != 1 {
        counts.insert(0, 1);
    }
    let distribution = DistributionConfig::default();
    let bases: Vec<Scenario> = (0..queries as u64)
        .map(|seed| distribution.sample(Distribution::Id, seed))
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::from)?;
    let mut rows: Vec<Row> = Vec::new();
    println!("| planner | obstacles | median ms | p90 ms | median / N=1 | identical | certified |");
    println!("|---|---|---|---|---|---|---|");
    for name in planners {
        let mut bencher = if name == "expert" {
            Bencher::Expert(ExpertConfig::default())
        } else {
            let source = cgd_models::CheckpointSource::resolve(Path::new(name))
                .with_context(|| format!("--planners: `{name}`"))?;
            let planner = Planner::from_source(&source, SamplerConfig::default(), device)
                .map_err(|e| anyhow!("--planners: `{name}`: {e}"))?;
            Bencher::Student(Box::new(planner))
        };
        // one query unmeasured: caches and solver set-up
        bencher.plan(&bases[0], 0)?;
        let mut reference: Vec<Option<Trajectory>> = Vec::new();
        let mut reference_median_ms = f64::NAN;
        for &count in &counts {
            let mut times = Vec::with_capacity(queries);
            let (mut identical, mut certified, mut planned) = (0, 0, 0);
            for (seed, base) in bases.iter().enumerate() {
                let scenario = with_far_obstacles(base, count);
                let (trajectory, is_certified, ms) = bencher.plan(&scenario, seed as u64)?;
                times.push(ms);
                certified += usize::from(is_certified);
                planned += usize::from(trajectory.is_some());
                if count == 1 {
                    reference.push(trajectory);
                    identical += 1;
                } else if let (Some(a), Some(Some(b))) = (&trajectory, reference.get(seed)) {
                    identical += usize::from(same_plan(a, b));
                } else if trajectory.is_none() && matches!(reference.get(seed), Some(None)) {
                    identical += 1;
                }
            }
            let median_ms = quantile(times.clone(), 0.5);
            if count == 1 {
                reference_median_ms = median_ms;
            }
            let row = Row {
                planner: name.clone(),
                obstacles: count,
                queries,
                median_ms,
                p90_ms: quantile(times, 0.9),
                median_ratio: median_ms / reference_median_ms,
                identical,
                certified,
                planned,
            };
            println!(
                "| {} | {} | {:.2} | {:.2} | {:.2} | {}/{q} | {}/{q} |",
                row.planner,
                row.obstacles,
                row.median_ms,
                row.p90_ms,
                row.median_ratio,
                row.identical,
                row.certified,
                q = queries
            );
            rows.push(row);
        }
    }
    cgd_io::write_json_atomically(out, &rows, cgd_io::JsonLayout::Pretty)
        .map_err(anyhow::Error::from)?;
    println!("wrote {}", out.display());
    Ok(())
}
