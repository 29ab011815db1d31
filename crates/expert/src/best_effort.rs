//! The high-effort expert ([`plan_best_effort`]): the expert planned several times, from the
//! given config and from stronger ones (16 guess directions, a finer `t_f` search, more plane
//! refreshes, other guess clearances and a later starting `t_f`), keeping the cheapest
//! feasible demonstration of them all. It is the reference `cgd eval`'s "best known" column
//! measures every row against (docs/evaluation.md#best-known). The starts run one after
//! another on the calling thread.

use crate::{broad::plan, Demonstration, ExpertConfig, ExpertError, SolveStats};

/// The cheapest feasible demonstration over every start of [`plan_best_effort`].
#[derive(Clone, Debug)]
pub struct BestEffort {
    pub demonstration: Demonstration,
    /// Name of the start that found it ([`best_effort_starts`]); `base` is the given config.
    pub start: String,
    /// Counters summed over every start (wall time included).
    pub stats: SolveStats,
}

/// The stronger settings every high-effort start uses (each at least as fine as `base`'s).
fn finer(base: &ExpertConfig) -> ExpertConfig {
    ExpertConfig {
        guess_directions: 16,
        max_scp_iterations: base.max_scp_iterations.max(8),
        t_final_scan_factor: base.t_final_scan_factor.max(0.95),
        t_final_bracket_evaluations: base.t_final_bracket_evaluations.max(8),
        t_final_tolerance: base.t_final_tolerance.min(0.005),
        t_final_polish_evaluations: base.t_final_polish_evaluations.max(12),
        t_final_polish_tolerance: base.t_final_polish_tolerance.min(0.0005),
        ..base.clone()
    }
}

/// The configs [`plan_best_effort`] plans with, named, in order: `base` itself first (so the
/// result is never costlier than `base`'s cheapest demonstration), then the finer search with
/// guess clearances 0.15, 0.3 and 0.6 m, then the finer search starting its `t_f` 1.5 times
/// later. Each is valid when `base` is.
pub fn best_effort_starts(base: &ExpertConfig) -> Vec<(String, ExpertConfig)> {
    let fine = finer(base);
    let mut starts = vec![("base".to_string(), base.clone())];
    for clearance_m in [0.15, 0.3, 0.6] {
        starts.push((
            format!("fine clearance {clearance_m} m"),
            ExpertConfig {
                guess_clearance_m: clearance_m,
                ..fine.clone()
            },
        ));
    }
    starts.push((
        "fine t_f start x1.5".to_string(),
        ExpertConfig {
            t_final_start_factor: (base.t_final_start_factor * 1.5).min(4.0),
            ..fine
        },
    ));
    starts
}

/// Plans `scenario` with every config of [`best_effort_starts`] (one after another) and
/// returns the cheapest feasible demonstration found (the earlier start on a tie).
/// `Err(Infeasible)` when no start found one (its stats summed over them all);
/// `Err(Config)` when `base` is invalid.
pub fn plan_best_effort(
    scenario: &cgd_scenario::Scenario,
    base: &ExpertConfig,
) -> Result<BestEffort, ExpertError> {
    base.validate()?;
    let mut stats = SolveStats::default();
    let mut best: Option<(Demonstration, String)> = None;
    let mut reasons: Vec<String> = Vec::new();
    for (name, config) in best_effort_starts(base) {
        let outcome = match plan(scenario, &config) {
            Ok(outcome) => outcome,
            Err(ExpertError::Infeasible {
                reason,
                stats: counted,
            }) => {
                add(&mut stats, &counted);
                reasons.push(format!("{name}: {reason}"));
                continue;
            }
            Err(e) => return Err(e),
        };
        add(&mut stats, &outcome.stats);
        let cheapest = outcome
            .demonstrations
            .into_iter()
            .filter(|d| d.evaluation.is_feasible() && d.evaluation.cost.total.is_finite())
            .min_by(|a, b| a.evaluation.cost.total.total_cmp(&b.evaluation.cost.total));
        if let Some(d) = cheapest {
            let better = best
                .as_ref()
                .is_none_or(|(b, _)| d.evaluation.cost.total < b.evaluation.cost.total);
            if better {
                best = Some((d, name));
            }
        }
    }
    match best {
        Some((demonstration, start)) => Ok(BestEffort {
            demonstration,
            start,
            stats,
        }),
        None => Err(ExpertError::Infeasible {
            reason: if reasons.is_empty() {
                "no start returned a feasible demonstration".into()
            } else {
                reasons.join("; ")
            },
            stats,
        }),
    }
}

fn add(total: &mut SolveStats, more: &SolveStats) {
    total.qp_solves += more.qp_solves;
    total.solver_failures += more.solver_failures;
    total.infeasible_qps += more.infeasible_qps;
    total.rejected_candidates += more.rejected_candidates;
    total.wall_time_ms += more.wall_time_ms;
    total.qp_iterations += more.qp_iterations;
    total.qp_time_ms += more.qp_time_ms;
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{Distribution, DistributionConfig};
    use proptest::prelude::*;

    #[test]
    fn best_effort_is_never_costlier_than_the_base_expert() {
        let scenarios = DistributionConfig::default();
        let base = ExpertConfig::default();
        for seed in [0u64, 5] {
            let scenario = scenarios.sample(Distribution::Id, seed).unwrap();
            let outcome = plan(&scenario, &base).unwrap();
            let base_cost = outcome
                .demonstrations
                .iter()
                .filter(|d| d.evaluation.is_feasible())
                .map(|d| d.evaluation.cost.total)
                .fold(f64::INFINITY, f64::min);
            let best = plan_best_effort(&scenario, &base).unwrap();
            let cost = best.demonstration.evaluation.cost.total;
            assert!(best.demonstration.evaluation.is_feasible());
            assert!(cost <= base_cost, "seed {seed}: {cost} > {base_cost}");
            assert!(
                best.stats.qp_solves > outcome.stats.qp_solves,
                "every start ran"
            );
            let names: Vec<String> = best_effort_starts(&base).into_iter().map(|s| s.0).collect();
            assert!(names.contains(&best.start), "{}", best.start);
            // the demonstration is the evaluation it claims
            let again =
                cgd_metrics::evaluate(&best.demonstration.trajectory, &scenario, &base.cost);
            assert_eq!(again.cost.total, cost);
        }
    }

    #[test]
    fn an_invalid_base_is_refused_by_field() {
        let scenario = DistributionConfig::default()
            .sample(Distribution::Id, 0)
            .unwrap();
        let base = ExpertConfig {
            guess_directions: 3,
            ..ExpertConfig::default()
        };
        assert!(matches!(
            plan_best_effort(&scenario, &base),
            Err(ExpertError::Config { ref field, .. }) if field == "guess_directions"
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn every_start_is_valid_and_at_least_as_fine_as_the_base(
            scan in 0.01..0.99f64,
            bracket in 0usize..=100,
            polish in 0usize..=100,
            scp in 1usize..=100,
            tolerance in 0.0..0.1f64,
            polish_tolerance in 0.0..0.1f64,
            start_factor in 0.25..4.0f64,
            clearance_m in 0.0..2.0f64,
            sixteen in any::<bool>(),
        ) {
            let base = ExpertConfig {
                t_final_scan_factor: scan,
                t_final_bracket_evaluations: bracket,
                t_final_polish_evaluations: polish,
                max_scp_iterations: scp,
                t_final_tolerance: tolerance,
                t_final_polish_tolerance: polish_tolerance,
                t_final_start_factor: start_factor,
                guess_clearance_m: clearance_m,
                guess_directions: if sixteen { 16 } else { 8 },
                ..ExpertConfig::default()
            };
            prop_assert!(base.validate().is_ok());
            let starts = best_effort_starts(&base);
            prop_assert_eq!(starts.len(), 5);
            prop_assert_eq!(&starts[0].1, &base);
            for (name, c) in &starts[1..] {
                prop_assert!(c.validate().is_ok(), "{}: {:?}", name, c.validate());
                prop_assert_eq!(c.guess_directions, 16);
                prop_assert!(c.t_final_scan_factor >= base.t_final_scan_factor);
                prop_assert!(c.t_final_bracket_evaluations >= base.t_final_bracket_evaluations);
                prop_assert!(c.t_final_polish_evaluations >= base.t_final_polish_evaluations);
                prop_assert!(c.max_scp_iterations >= base.max_scp_iterations);
                prop_assert!(c.t_final_tolerance <= base.t_final_tolerance);
                prop_assert!(c.t_final_polish_tolerance <= base.t_final_polish_tolerance);
                prop_assert_eq!(&c.cost, &base.cost);
            }
        }
    }
}
