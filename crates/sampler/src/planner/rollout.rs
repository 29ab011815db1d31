//! One rollout after the guides: its QP (safe, then the dynamic limits alone), its metrics,
//! and the t_f shortening of the chosen one; the solvers each worker keeps for them.

use super::*;

/// One worker's QP solvers: the dynamic-limits QP, and the safe QP laid out for one limit set
/// and obstacle count.
#[derive(Default)]
pub(super) struct RolloutSolvers {
    pub(super) qp: Option<MinimumDeviationQp>,
    pub(super) safe_qp: Option<MinimumDeviationQp>,
}

impl RolloutSolvers {
    pub(super) fn ensure(&mut self, config: &QpConfig, limits: &Limits, obstacles: usize) {
        if self.qp.as_ref().map(|q| q.limits()) != Some(limits) {
            self.qp = Some(MinimumDeviationQp::new(config.clone(), limits));
        }
        let safe_layout = self.safe_qp.as_ref().map(|q| (*q.limits(), q.obstacles()));
        if safe_layout != Some((*limits, obstacles)) {
            self.safe_qp = Some(MinimumDeviationQp::with_planes(
                config.clone(),
                limits,
                obstacles,
            ));
        }
    }
}

/// The time one rollout spent in the QP and the metrics (ms).
#[derive(Clone, Copy, Default)]
pub(super) struct StageTiming {
    pub(super) qp_ms: f64,
    pub(super) metrics_ms: f64,
}

/// One rollout after the guides: the QP (safe, then the dynamic limits alone where it finds
/// nothing) and the metrics. Returns the rollout and its QP input.
pub(super) fn finish_rollout(
    solvers: &mut RolloutSolvers,
    scenario: &Scenario,
    config: &SamplerConfig,
    plane_finder: Option<&PlaneFinder>,
    action: &Action,
    finite: bool,
) -> Result<(Rollout, Action, StageTiming), SamplerError> {
    let mut timing = StageTiming::default();
    if !finite {
        let rollout = Rollout {
            action: *action,
            trajectory: None,
            evaluation: None,
            status: RolloutStatus::NonFinite("the network produced a non-finite value".into()),
            t_final_raises: 0,
            t_final_shortenings: 0,
            certificate: None,
        };
        return Ok((rollout, *action, timing));
    }
    let mut action = *action;
    action.t_final_s = action
        .t_final_s
        .clamp(config.tf.min_t_final_s, config.tf.max_t_final_s);
    let target = action;
    let mut status = RolloutStatus::Ok;
    let mut raises = 0;
    let mut certificate = None;
    if config.qp_enabled {
        let t0 = Instant::now();
        let mut uncertified = None;
        if let (Some(qp), Some(finder)) = (solvers.safe_qp.as_mut(), plane_finder) {
            let outcome = qp.project_safe(&scenario.start, &action, finder)?;
            if outcome.feasible {
                raises = outcome.t_final_raises;
                action = outcome.action;
                certificate = outcome.certificate;
            } else {
                uncertified = Some(format!(
                    "no plan beyond separating planes after {} t_f raises (last status {}); \
                     the dynamic-limits QP's answer is kept, uncertified",
                    outcome.t_final_raises, outcome.solver_status
                ));
            }
        }
        let needs_plain_qp = certificate.is_none();
        if let (true, Some(qp)) = (needs_plain_qp, solvers.qp.as_mut()) {
            let outcome = qp.project(&scenario.start, &action)?;
            raises = outcome.t_final_raises;
            if outcome.feasible {
                action = outcome.action;
                if let Some(reason) = uncertified {
                    status = RolloutStatus::Uncertified(reason);
                }
            } else {
                status = RolloutStatus::QpFailed(format!(
                    "no feasible QP after {} t_f raises (last status {})",
                    outcome.t_final_raises, outcome.solver_status
                ));
            }
        }
        timing.qp_ms = ms(t0);
    }
    let t0 = Instant::now();
    let trajectory = Trajectory::from_action(&scenario.start, &action).ok();
    let evaluation = trajectory
        .as_ref()
        .map(|t| evaluate(t, scenario, &config.cost));
    timing.metrics_ms = ms(t0);
    let rollout = Rollout {
        action,
        trajectory,
        evaluation,
        status,
        t_final_raises: raises,
        t_final_shortenings: 0,
        certificate,
    };
    Ok((rollout, target, timing))
}

/// The QP's t_f shortening (`qp.t_final_shortenings`): projects `target` (the rollout's QP
/// input) at the kept t_f divided by the raise factor, again and again, and keeps each
/// shorter plan that is feasible by the exact test (and certified when `finder` is given)
/// and cheaper than the one it replaces; stops at the first that is not. The paper's QP
/// keeps the first t_f that works, which after the t_f guide is often longer than needed.
pub(super) fn shorten_t_final(
    qp: &mut MinimumDeviationQp,
    finder: Option<&PlaneFinder>,
    scenario: &Scenario,
    target: &Action,
    config: &SamplerConfig,
    rollout: &mut Rollout,
) -> Result<(), SamplerError> {
    let Some(mut kept_cost) = rollout.evaluation.map(|e| e.cost.total) else {
        return Ok(());
    };
    let mut kept_is_feasible = rollout.evaluation.is_some_and(|e| e.is_feasible());
    for _ in 0..config.qp.t_final_shortenings {
        let mut candidate = *target;
        candidate.t_final_s = rollout.action.t_final_s / config.qp.t_final_raise_factor;
        if candidate.t_final_s < config.tf.min_t_final_s {
            break;
        }
        let outcome = match finder {
            Some(finder) => qp.project_safe_exactly(&scenario.start, &candidate, finder)?,
            None => qp.project_exactly(&scenario.start, &candidate)?,
        };
        let certified = finder.is_none() || outcome.certificate.is_some();
        if !(outcome.feasible && certified) {
            break;
        }
        let Ok(trajectory) = Trajectory::from_action(&scenario.start, &outcome.action) else {
            break;
        };
        let evaluation = evaluate(&trajectory, scenario, &config.cost);
        let better =
            evaluation.is_feasible() && (!kept_is_feasible || evaluation.cost.total < kept_cost);
        if !better {
            break;
        }
        kept_cost = evaluation.cost.total;
        kept_is_feasible = true;
        rollout.action = outcome.action;
        rollout.trajectory = Some(trajectory);
        rollout.evaluation = Some(evaluation);
        rollout.certificate = outcome.certificate;
        rollout.t_final_shortenings += 1;
    }
    Ok(())
}
