//! The QP's answers: one projection at a t_f, and the t_f attempts around it (raising t_f
//! until the dynamic limits hold; for the safe QP, also lowering it, with the planes refreshed
//! and the certificate checked).

use super::*;

impl MinimumDeviationQp {
    /// Projects `target` onto the dynamically feasible set at its t_f, raising t_f when needed.
    pub fn project(
        &mut self,
        start: &InitialState,
        target: &Action,
    ) -> Result<QpOutcome, SamplerError> {
        let attempts = self.raise_schedule(false);
        self.project_plain_over(start, target, &attempts)
    }

    /// Projects `target` onto the dynamically feasible set at exactly its t_f (no raise).
    pub fn project_exactly(
        &mut self,
        start: &InitialState,
        target: &Action,
    ) -> Result<QpOutcome, SamplerError> {
        self.project_plain_over(start, target, &[(0, 1.0)])
    }

    /// The dynamic-limits QP over `attempts`; refused for a QP laid out with plane rows.
    pub(super) fn project_plain_over(
        &mut self,
        start: &InitialState,
        target: &Action,
        attempts: &[(usize, f64)],
    ) -> Result<QpOutcome, SamplerError> {
        if self.obstacles != 0 {
            return Err(SamplerError::Qp(
                "this QP was laid out with plane rows: use project_safe or project_safe_exactly"
                    .into(),
            ));
        }
        self.project_with(start, target, None, attempts)
    }

    /// The safe QP: projects `target` onto the set that is dynamically feasible and beyond
    /// `finder`'s planes for every obstacle and segment (chosen afresh for each t_f tried);
    /// a solved outcome carries those planes as its certificate.
    pub fn project_safe(
        &mut self,
        start: &InitialState,
        target: &Action,
        finder: &PlaneFinder,
    ) -> Result<QpOutcome, SamplerError> {
        let attempts = self.raise_schedule(true);
        self.project_safe_over(start, target, finder, &attempts)
    }

    /// The safe QP at exactly `target`'s t_f (no raise, no lowering).
    pub fn project_safe_exactly(
        &mut self,
        start: &InitialState,
        target: &Action,
        finder: &PlaneFinder,
    ) -> Result<QpOutcome, SamplerError> {
        self.project_safe_over(start, target, finder, &[(0, 1.0)])
    }

    /// t_f as given, then raised; the safe QP then also tries it lowered: when the start
    /// heads for an obstacle, the points fixed by the start state clear it only on a short
    /// first segment. Each entry is (raises counted, scale of the target's t_f).
    pub(super) fn raise_schedule(&self, safe: bool) -> Vec<(usize, f64)> {
        let factor = self.config.t_final_raise_factor;
        let lowerings = if safe {
            self.config.safe_t_final_lowerings
        } else {
            0
        };
        (0..=self.config.max_t_final_raises)
            .map(|k| (k, factor.powi(k as i32)))
            .chain((1..=lowerings).map(|k| (0, factor.powi(-(k as i32)))))
            .collect()
    }

    pub(super) fn project_safe_over(
        &mut self,
        start: &InitialState,
        target: &Action,
        finder: &PlaneFinder,
        attempts: &[(usize, f64)],
    ) -> Result<QpOutcome, SamplerError> {
        if finder.obstacle_count() != self.obstacles {
            return Err(SamplerError::Qp(format!(
                "safe QP laid out for {} obstacles, asked about {}",
                self.obstacles,
                finder.obstacle_count()
            )));
        }
        self.plane_margin_m = finder.margin_m();
        let mut outcome = self.project_with(start, target, Some(finder), attempts)?;
        if outcome.feasible {
            let certificate = Certificate::new(
                self.planes.iter().map(|p| p.plane).collect(),
                finder.obstacles(),
            );
            // The solver's tolerance is far inside the margin, but nothing is certified
            // unchecked: the planes must verify on the trajectory actually returned.
            let trajectory = cgd_trajectory::Trajectory::from_action(start, &outcome.action)
                .map_err(|e| SamplerError::Qp(e.to_string()))?;
            match cgd_safety::verify(&certificate, &trajectory.position, finder.obstacles()) {
                Ok(()) => outcome.certificate = Some(certificate),
                Err(e) => {
                    outcome.feasible = false;
                    outcome.solver_status = format!("{} but {e}", outcome.solver_status);
                }
            }
        }
        Ok(outcome)
    }

    pub(super) fn project_with(
        &mut self,
        start: &InitialState,
        target: &Action,
        finder: Option<&PlaneFinder>,
        attempts: &[(usize, f64)],
    ) -> Result<QpOutcome, SamplerError> {
        let mut current = *target;
        let mut solves = 0;
        let mut iterations = 0;
        let mut last_status = String::from("not solved");
        for &(raise, scale) in attempts {
            current.t_final_s = target.t_final_s * scale;
            if let Some(finder) = finder {
                let q = cgd_trajectory::Trajectory::from_action(start, &current)
                    .map_err(|e| SamplerError::Qp(e.to_string()))?;
                let points = cgd_safety::certificate::position_points(&q.position)
                    .ok_or_else(|| SamplerError::Qp("trajectory shape".into()))?;
                self.planes = finder.planes(&points, current.t_final_s);
            }
            if !self.assemble(start, &current) {
                last_status = "start state infeasible at this t_f".into();
                continue;
            }
            if self.target_is_feasible() {
                return Ok(QpOutcome {
                    action: current,
                    t_final_raises: raise,
                    feasible: true,
                    solver_status: "target already feasible".into(),
                    solves,
                    iterations,
                    certificate: None,
                });
            }
            let solution = self.solve_once()?;
            solves += 1;
            iterations += self.last_iterations;
            last_status = format!("{:?}", solution.status());
            match solution {
                Solution::Solved { x, .. } => {
                    let mut action = current;
                    unpack(&x, &mut action);
                    return Ok(QpOutcome {
                        action,
                        t_final_raises: raise,
                        feasible: true,
                        solver_status: last_status,
                        solves,
                        iterations,
                        certificate: None,
                    });
                }
                // a non-finite minimiser: the next t_f may do better
                Solution::Failed {
                    status: SolverStatus::Solved | SolverStatus::AlmostSolved,
                }
                | Solution::Infeasible { .. } => {}
                Solution::Failed { .. } => {
                    return Ok(QpOutcome {
                        action: current,
                        t_final_raises: raise,
                        feasible: false,
                        solver_status: last_status,
                        solves,
                        iterations,
                        certificate: None,
                    })
                }
            }
        }
        Ok(QpOutcome {
            action: current,
            t_final_raises: attempts.iter().map(|&(raise, _)| raise).max().unwrap_or(0),
            feasible: false,
            solver_status: last_status,
            solves,
            iterations,
            certificate: None,
        })
    }
}
