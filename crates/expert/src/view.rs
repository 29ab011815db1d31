//! The view search: keeping the observed obstacle where the camera can see it. The camera
//! looks level, so no yaw sees the obstacle's centre above or below the cone's half-angle θ:
//! at each sample the elevation must satisfy `|Δz| ≤ tan θ · h` (Δ from the UAV to the centre,
//! h its horizontal length). With the bearing `u` of a reference path, `u · Δ_xy ≤ h`, so
//! `|Δz| ≤ tan θ · u · Δ_xy` is a linear inner approximation: the [`ViewRows`] the position QP
//! adds. A mode whose demonstration loses the obstacle from view and could still be the
//! cheapest is planned again with them (linearised around its path), then with them
//! linearised around the new path and its `t_f` searched again, and kept where it is cheaper.

use cgd_scenario::{Obstacle, Scenario};
use cgd_trajectory::{BSpline, POSITION_CONTROL_POINTS, POSITION_DEGREE};
use nalgebra::{Vector2, Vector3};

use cgd_safety::hull::{free_coefficients, pinned_part};

use crate::position::{PositionOutcome, PositionProblem, POSITION_VARIABLES};
use crate::search::{demonstration, position_spline, Planned};
use crate::t_final::refine_t_final;
use crate::{ExpertConfig, SolveStats};

/// Samples of the elevation rows along the path (fractions of `t_f` in (0, 1]).
const VIEW_SAMPLES: usize = 24;

/// One elevation sample: where along the path, the basis weights of the position there, and
/// the reference bearing (unit, horizontal).
#[derive(Clone, Debug)]
struct ViewSample {
    fraction: f64,
    weights: [f64; POSITION_CONTROL_POINTS],
    bearing: Vector2<f64>,
}

/// The elevation rows of the position QP: `±(c_z − p_z) ≤ tan θ · u · (c_xy − p_xy)` at each
/// sample, `c` the observed obstacle's centre.
#[derive(Clone, Debug)]
pub struct ViewRows {
    obstacle: Obstacle,
    tan_limit: f64,
    samples: Vec<ViewSample>,
}

impl ViewRows {
    /// The rows linearised around `path` (samples where the UAV is under or over the centre
    /// itself are left out: they have no bearing).
    pub fn around(path: &BSpline<3>, obstacle: &Obstacle, half_angle_rad: f64) -> Option<ViewRows> {
        let t_final = path.t_final_s();
        let basis = BSpline::basis(POSITION_DEGREE, POSITION_CONTROL_POINTS, 1.0).ok()?;
        let samples = (1..=VIEW_SAMPLES)
            .filter_map(|k| {
                let fraction = k as f64 / VIEW_SAMPLES as f64;
                let t = fraction * t_final;
                let offset: Vector3<f64> = obstacle.center_at(t) - path.value(t);
                let bearing = offset.xy().try_normalize(1e-6)?;
                Some(ViewSample {
                    fraction,
                    weights: std::array::from_fn(|j| basis[j].value(fraction)[0]),
                    bearing,
                })
            })
            .collect();
        Some(ViewRows {
            obstacle: obstacle.clone(),
            tan_limit: half_angle_rad.tan(),
            samples,
        })
    }

    /// The rows at `t_final_s` (dense, over q3..q7 point-major) appended to `a` and `b`.
    pub(crate) fn append(
        &self,
        t_final_s: f64,
        pinned: &[Vector3<f64>; 3],
        a: &mut Vec<f64>,
        b: &mut Vec<f64>,
    ) {
        for sample in &self.samples {
            let center = self.obstacle.center_at(sample.fraction * t_final_s);
            let f = free_coefficients(&sample.weights);
            let constant = pinned_part(&sample.weights, pinned);
            let u = sample.bearing;
            for sign in [1.0, -1.0] {
                // −σ p_z + T u·p_xy ≤ T u·c_xy − σ c_z
                let start = a.len();
                a.resize(start + POSITION_VARIABLES, 0.0);
                for (k, fk) in f.iter().enumerate() {
                    a[start + 3 * k] = self.tan_limit * u.x * fk;
                    a[start + 3 * k + 1] = self.tan_limit * u.y * fk;
                    a[start + 3 * k + 2] = -sign * fk;
                }
                let pinned_value = -sign * constant.z + self.tan_limit * u.dot(&constant.xy());
                b.push(self.tan_limit * u.dot(&center.xy()) - sign * center.z - pinned_value);
            }
        }
    }
}

/// The view search (see the file's doc comment) over `planned`, in place.
pub(crate) fn search_view(
    problem: &mut PositionProblem,
    planned: &mut [Planned],
    scenario: &Scenario,
    config: &ExpertConfig,
    stats: &mut SolveStats,
) {
    let half_angle_rad = (config.cost.fov_half_angle_deg - config.view_margin_deg).to_radians();
    // a cone of 90° or more has no elevation to keep (and no finite tangent)
    if !config.view_search || half_angle_rad >= std::f64::consts::FRAC_PI_2 {
        return;
    }
    let obstacle = scenario.observed_obstacle();
    for index in 0..planned.len() {
        let best_total = planned
            .iter()
            .map(|p| p.demonstration.evaluation.cost.total)
            .fold(f64::INFINITY, f64::min);
        let here = &planned[index];
        let cost = &here.demonstration.evaluation.cost;
        if cost.fov <= 0.0 || cost.total - cost.fov >= best_total {
            continue;
        }
        let allowed = here.allowed.as_deref();
        let base = &here.bracket.best;
        // rows around the mode's path; its t_f, else a longer one (a wider pass)
        problem.set_view_rows(ViewRows::around(
            &here.demonstration.trajectory.position,
            obstacle,
            half_angle_rad,
        ));
        // (never past the longest t_f searched)
        let mut stretched: Vec<f64> = [0, 1, 2]
            .into_iter()
            .map(|k| {
                (base.t_final_s / config.t_final_scan_factor.powi(k))
                    .min(config.t_final_max_s.max(base.t_final_s))
            })
            .collect();
        stretched.dedup();
        let first =
            stretched
                .into_iter()
                .find_map(|t| match problem.scp(t, &base.free, allowed, stats) {
                    PositionOutcome::Solved(s) => Some(s),
                    _ => None,
                });
        // rows around that path, and its t_f searched again
        let searched = first.and_then(|first| {
            let path = position_spline(scenario, &first)?;
            let rows = ViewRows::around(&path, obstacle, half_angle_rad)?;
            problem.set_view_rows(Some(rows.clone()));
            let bracket = refine_t_final(problem, first, allowed, scenario, config, stats);
            Some((bracket, rows))
        });
        problem.set_view_rows(None);
        let Some((bracket, rows)) = searched else {
            continue;
        };
        let Some(path) = position_spline(scenario, &bracket.best) else {
            continue;
        };
        let mode = here.demonstration.mode.clone();
        let Some(d) = demonstration(scenario, config, &mode, &bracket.best, &path, stats) else {
            continue;
        };
        if d.evaluation.cost.total < planned[index].demonstration.evaluation.cost.total {
            let allowed = planned[index].allowed.clone();
            planned[index] = Planned {
                demonstration: d,
                bracket,
                allowed,
                view: Some(rows),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_safety::hull::full_control_points;
    use cgd_scenario::{Distribution, DistributionConfig};
    use cgd_trajectory::{InitialState, FREE_POSITION_POINTS};
    use proptest::prelude::*;

    fn vec3(range: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn path(
        start: &InitialState,
        free: &[Vector3<f64>; FREE_POSITION_POINTS],
        t_final_s: f64,
    ) -> BSpline<3> {
        let pinned = start.pinned_position(t_final_s);
        BSpline::new(3, t_final_s, full_control_points(&pinned, free).to_vec()).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]
        /// The rows are an inner bound of the cone: a path that keeps every row keeps the
        /// obstacle's centre within the elevation limit at every sample; and each row's
        /// residual is the inequality written on the path itself.
        #[test]
        fn a_path_within_the_rows_sees_the_obstacle_at_every_sample(
            reference in proptest::collection::vec(vec3(3.0), 5),
            candidate in proptest::collection::vec(vec3(3.0), 5),
            center in vec3(2.0),
            velocity in vec3(1.0),
            t_final_s in 0.5..4.0f64,
            half_angle_deg in 10.0..60.0f64,
        ) {
            let start = InitialState { velocity, ..InitialState::at_rest() };
            let reference: [Vector3<f64>; 5] = std::array::from_fn(|k| reference[k]);
            let candidate: [Vector3<f64>; 5] = std::array::from_fn(|k| candidate[k]);
            let obstacle = Obstacle::fixed(center, Vector3::repeat(0.5));
            let half_angle = half_angle_deg.to_radians();
            let rows = ViewRows::around(&path(&start, &reference, t_final_s), &obstacle, half_angle)
                .unwrap();
            let (mut a, mut b) = (Vec::new(), Vec::new());
            let pinned = start.pinned_position(t_final_s);
            rows.append(t_final_s, &pinned, &mut a, &mut b);
            let x: Vec<f64> = candidate.iter().flat_map(|p| p.iter().copied()).collect();
            let residuals: Vec<f64> = b
                .iter()
                .enumerate()
                .map(|(r, b)| {
                    let ax: f64 = (0..POSITION_VARIABLES).map(|c| a[r * POSITION_VARIABLES + c] * x[c]).sum();
                    ax - b
                })
                .collect();
            let curve = path(&start, &candidate, t_final_s);
            for (k, sample) in rows.samples.iter().enumerate() {
                let offset = center - curve.value(sample.fraction * t_final_s);
                let level = half_angle.tan() * sample.bearing.dot(&offset.xy());
                for (s, sign) in [1.0, -1.0].into_iter().enumerate() {
                    let written = sign * offset.z - level;
                    prop_assert!((residuals[2 * k + s] - written).abs() <= 1e-9 * (1.0 + written.abs()));
                }
                if residuals[2 * k] <= 0.0 && residuals[2 * k + 1] <= 0.0 {
                    prop_assert!(offset.z.abs() <= half_angle.tan() * offset.xy().norm() + 1e-9);
                }
            }
        }
    }

    /// `id` seeds whose cheapest mode without the view search passes under or beside the box
    /// with it far above or below the camera: the search brings it into view, cheaper.
    #[test]
    fn the_view_search_keeps_the_obstacle_in_view_and_costs_less() {
        let scenarios = DistributionConfig::default();
        let with = ExpertConfig::default();
        let without = ExpertConfig {
            view_search: false,
            ..ExpertConfig::default()
        };
        let mut improved = 0;
        for seed in [1005, 1007, 1009] {
            let scenario = scenarios.sample(Distribution::Id, seed).unwrap();
            let best = |config: &ExpertConfig| {
                crate::plan(&scenario, config).unwrap().demonstrations[0]
                    .evaluation
                    .cost
            };
            let (searched, plain) = (best(&with), best(&without));
            assert!(
                searched.total <= plain.total + 1e-9,
                "seed {seed}: {searched:?} vs {plain:?}"
            );
            if plain.fov > 0.0 && searched.fov == 0.0 && searched.total < plain.total {
                improved += 1;
            }
        }
        assert!(improved >= 2, "{improved} of 3 seeds brought into view");
    }
}
