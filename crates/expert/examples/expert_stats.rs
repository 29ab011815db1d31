//! Prints the expert's statistics over N scenarios of each distribution (one thread):
//! solved %, verified %, modes, time (median / mean / max), best cost (mean / median).
//!
//! `cargo run --release -p cgd-expert --example expert_stats -- [N] [dist…]`
//! (set `EXPERT_STATS_VERBOSE=1` to list the scenarios whose best cost exceeds 40, and
//! `EXPERT_STATS_CONFIG=<file.toml>` to run an expert config other than the default).

use cgd_expert::{plan, ExpertConfig, ExpertError};
use cgd_scenario::{Distribution, DistributionConfig};

fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    values[values.len() / 2]
}

/// CPU time (user + system) of this process so far, ms, from /proc (None elsewhere): a check
/// on the wall times when the machine is shared.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) * 10.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: u64 = args.first().map(|s| s.parse()).transpose()?.unwrap_or(100);
    let dists: Vec<Distribution> = if args.len() > 1 {
        args[1..]
            .iter()
            .map(|s| s.parse::<Distribution>())
            .collect::<Result<_, _>>()?
    } else {
        Distribution::ALL.to_vec()
    };
    let scenarios = DistributionConfig::default();
    let config: ExpertConfig = match std::env::var_os("EXPERT_STATS_CONFIG") {
        Some(path) => toml::from_str(&std::fs::read_to_string(&path)?)?,
        None => ExpertConfig::default(),
    };
    let verbose = std::env::var_os("EXPERT_STATS_VERBOSE").is_some();
    println!(
        "{:<10} {:>4} {:>7} {:>8} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}",
        "dist",
        "N",
        "solved%",
        "verified",
        "modes",
        ">=2modes%",
        "med_ms",
        "mean_ms",
        "max_ms",
        "mean_cost",
        "med_cost",
        "qp/scn",
        "cpu_ms"
    );
    for dist in dists {
        let mut solved = 0usize;
        let mut verified_plans = 0usize;
        let mut plans = 0usize;
        let mut two_modes = 0usize;
        let mut modes_total = 0usize;
        let mut times = Vec::new();
        let mut costs = Vec::new();
        let mut qp_solves = 0usize;
        let mut qp_iterations = 0usize;
        let mut infeasible_qps = 0usize;
        let mut qp_time_ms = 0.0;
        let mut solver_failures = 0usize;
        let mut rejected = 0usize;
        let mut failures = Vec::new();
        let cpu_start = process_cpu_ms();
        for seed in 0..n {
            let scenario = scenarios.sample(dist, seed)?;
            let result = plan(&scenario, &config);
            match result {
                Ok(outcome) => {
                    solved += 1;
                    times.push(outcome.stats.wall_time_ms);
                    qp_solves += outcome.stats.qp_solves;
                    qp_iterations += outcome.stats.qp_iterations;
                    infeasible_qps += outcome.stats.infeasible_qps;
                    qp_time_ms += outcome.stats.qp_time_ms;
                    solver_failures += outcome.stats.solver_failures;
                    rejected += outcome.stats.rejected_candidates;
                    let m = outcome.demonstrations.len();
                    modes_total += m;
                    if m >= 2 {
                        two_modes += 1;
                    }
                    for d in &outcome.demonstrations {
                        plans += 1;
                        // independent re-check of every returned plan
                        let e = cgd_metrics::evaluate(&d.trajectory, &scenario, &config.cost);
                        if e.is_feasible() {
                            verified_plans += 1;
                        }
                    }
                    if let Some(best) = outcome.demonstrations.first() {
                        costs.push(best.evaluation.cost.total);
                        if verbose && best.evaluation.cost.total > 40.0 {
                            let c = best.evaluation.cost;
                            println!(
                                "    seed {seed}: best {} cost {:.1} (t_f {:.2}, goal {:.1}, fov {:.1})",
                                best.mode, c.total, best.trajectory.t_final_s(), c.goal, c.fov
                            );
                        }
                    }
                }
                Err(ExpertError::Infeasible { reason, stats }) => {
                    times.push(stats.wall_time_ms);
                    qp_solves += stats.qp_solves;
                    qp_iterations += stats.qp_iterations;
                    infeasible_qps += stats.infeasible_qps;
                    qp_time_ms += stats.qp_time_ms;
                    failures.push(format!("seed {seed}: {reason}"));
                }
                Err(e) => return Err(e.into()),
            }
        }
        let cpu_ms_per_scenario = match (cpu_start, process_cpu_ms()) {
            (Some(a), Some(b)) => (b - a) / n.max(1) as f64,
            _ => f64::NAN,
        };
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let mean_ms = mean(&times);
        let max_ms = times.iter().copied().fold(0.0, f64::max);
        let mean_cost = mean(&costs);
        println!(
            "{:<10} {:>4} {:>7.1} {:>8} {:>8.2} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.2} {:>8.2} {:>8.0} {:>8.1}",
            dist.name(),
            n,
            100.0 * solved as f64 / n as f64,
            format!("{verified_plans}/{plans}"),
            modes_total as f64 / solved.max(1) as f64,
            100.0 * two_modes as f64 / n as f64,
            median(&mut times),
            mean_ms,
            max_ms,
            mean_cost,
            median(&mut costs),
            qp_solves as f64 / n as f64,
            cpu_ms_per_scenario,
        );
        println!(
            "    {qp_solves} QP solves ({:.1} iterations, {:.0} µs in the QP each; {infeasible_qps} infeasible), {solver_failures} solver failures, {rejected} candidates rejected by verification",
            qp_iterations as f64 / qp_solves.max(1) as f64,
            1e3 * qp_time_ms / qp_solves.max(1) as f64,
        );
        for f in failures {
            println!("    {f}");
        }
    }
    Ok(())
}
