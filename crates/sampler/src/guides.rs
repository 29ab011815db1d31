//! The guiding modules applied between denoising steps (the paper's Algorithm 1): goal
//! conditioning, the t_f guide on the closed-form `dA_dyn/dt_f`, and the collision-avoidance
//! guide. Each works on one trajectory's free variables in physical units.

use cgd_scenario::Scenario;
use cgd_trajectory::{
    clamped_uniform_knots, Action, ConstraintShape, InitialState, FIRST_FREE_POSITION,
    POSITION_CONTROL_POINTS, POSITION_DEGREE,
};
use nalgebra::{Vector1, Vector3};
use serde::{Deserialize, Serialize};

/// Goal conditioning: the final position control point becomes the goal.
pub fn condition_on_goal(action: &mut Action, goal: &Vector3<f64>) {
    action.free_position[action.free_position.len() - 1] = *goal;
}

/// Settings of the t_f guide.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TfGuideConfig {
    /// Step size α_tf (s per unit of relative slack gradient).
    pub step_size_s: f64,
    /// Gradient steps per denoising step (each stops early once no row is violated).
    pub iterations: usize,
    /// Bounds on t_f the guide keeps (s).
    pub min_t_final_s: f64,
    pub max_t_final_s: f64,
}

impl Default for TfGuideConfig {
    fn default() -> Self {
        Self {
            step_size_s: 0.2,
            iterations: 20,
            min_t_final_s: 0.3,
            max_t_final_s: 20.0,
        }
    }
}

/// The t_f guide's shapes and reusable constraint buffers.
pub struct TfGuide {
    config: TfGuideConfig,
    position_shape: ConstraintShape,
    yaw_shape: ConstraintShape,
    position_points: Vec<Vector3<f64>>,
    yaw_points: Vec<Vector1<f64>>,
}

impl TfGuide {
    pub fn new(config: TfGuideConfig, limits: &cgd_trajectory::Limits) -> Self {
        Self {
            config,
            position_shape: limits.position_shape(),
            yaw_shape: limits.yaw_shape(),
            position_points: Vec::with_capacity(POSITION_CONTROL_POINTS),
            yaw_points: Vec::with_capacity(cgd_trajectory::YAW_CONTROL_POINTS),
        }
    }

    /// Re-targets the guide at other limits (same shapes, new bounds).
    pub fn set_limits(&mut self, limits: &cgd_trajectory::Limits) {
        self.position_shape = limits.position_shape();
        self.yaw_shape = limits.yaw_shape();
    }

    /// `t_f ← t_f + α_tf (df/dt_f)_j` at the most violated row `j` of `f = b − A(t_f) q`
    /// (slack measured relative to each row's limit, so that velocity, acceleration, jerk and
    /// yaw-rate rows compare), repeated while a row is violated. Returns the number of steps.
    pub fn apply(&mut self, start: &InitialState, action: &mut Action) -> usize {
        let mut steps = 0;
        for _ in 0..self.config.iterations {
            let t = action.t_final_s;
            self.fill_points(start, action);
            let (f_pos, df_pos) =
                most_violated_relative(&self.position_shape, t, &self.position_points);
            let (f_yaw, df_yaw) = most_violated_relative(&self.yaw_shape, t, &self.yaw_points);
            let (f, df) = if f_pos <= f_yaw {
                (f_pos, df_pos)
            } else {
                (f_yaw, df_yaw)
            };
            if f >= 0.0 || !df.is_finite() {
                break;
            }
            let next = (t + self.config.step_size_s * df)
                .clamp(self.config.min_t_final_s, self.config.max_t_final_s);
            if next == t {
                break;
            }
            action.t_final_s = next;
            steps += 1;
        }
        steps
    }

    fn fill_points(&mut self, start: &InitialState, action: &Action) {
        let t = action.t_final_s;
        self.position_points.clear();
        self.position_points
            .extend_from_slice(&start.pinned_position(t));
        self.position_points
            .extend_from_slice(&action.free_position);
        let last = action.free_position[action.free_position.len() - 1];
        self.position_points.push(last);
        self.position_points.push(last);
        self.yaw_points.clear();
        self.yaw_points
            .extend(start.pinned_yaw(t).iter().map(|&y| Vector1::new(y)));
        self.yaw_points
            .extend(action.free_yaw.iter().map(|&y| Vector1::new(y)));
        let last_yaw = action.free_yaw[action.free_yaw.len() - 1];
        self.yaw_points.push(Vector1::new(last_yaw));
    }
}

/// The smallest relative slack `f_j / limit_j` and `(df/dt_f)_j / limit_j` at that row, of
/// `shape` at `t_final_s`. Each row is read straight from the unit operator, its coefficients
/// scaled on the way (`u·t_f^-k`, and `u·(−k t_f^(−k−1))` for the derivative): the same
/// products and sums, in the same order, as applying [`ConstraintShape::at`]'s rows, so the
/// same numbers to the last bit, without writing the operator out.
fn most_violated_relative<const D: usize>(
    shape: &ConstraintShape,
    t_final_s: f64,
    points: &[nalgebra::SVector<f64, D>],
) -> (f64, f64) {
    // t_f^-k, −k t_f^(−k−1) and the limit of each order, computed once per call (k ≤ 3 in a
    // table; a higher order, which no shape here has, as it comes)
    let per_order = |order: usize| {
        let k = order as i32;
        (
            t_final_s.powi(-k),
            -(k as f64) * t_final_s.powi(-k - 1),
            shape.limit_of(order),
        )
    };
    let table: [(f64, f64, f64); 4] = std::array::from_fn(per_order);
    let mut best = (f64::INFINITY, 0.0);
    for (r, row) in shape.rows().iter().enumerate() {
        let (unit, band) = shape.unit_row_band(r);
        let (scale, d_scale, limit) = table
            .get(row.order)
            .copied()
            .unwrap_or_else(|| per_order(row.order));
        let mut value = nalgebra::SVector::<f64, D>::zeros();
        let mut d_value = nalgebra::SVector::<f64, D>::zeros();
        for (u, p) in unit.iter().zip(&points[band]) {
            value += p * (u * scale);
            d_value += p * (u * d_scale);
        }
        for axis in 0..D {
            let upper = (limit - value[axis]) / limit;
            if upper < best.0 {
                best = (upper, -d_value[axis] / limit);
            }
            let lower = (limit + value[axis]) / limit;
            if lower < best.0 {
                best = (lower, d_value[axis] / limit);
            }
        }
    }
    best
}

/// Settings of the collision-avoidance guide.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollisionGuideConfig {
    /// Pushing scale α_obst (m²): a point at distance d moves by α_obst / d.
    pub alpha_obst: f64,
    /// Points farther than this from the obstacle's centre are left alone (m); infinite
    /// pushes every point, as the paper does.
    pub influence_radius_m: f64,
    /// Largest single push (m), so a point next to the centre is not thrown away.
    pub max_push_m: f64,
    /// Whether the final control point (the goal) is pushed too. Off by default: pushing it
    /// after the last goal conditioning only moves the plan's end off the goal (the paper's
    /// Algorithm 1 does not re-apply goal conditioning after the last step).
    pub push_final_point: bool,
}

impl Default for CollisionGuideConfig {
    fn default() -> Self {
        Self {
            alpha_obst: 1.0,
            influence_radius_m: f64::INFINITY,
            max_push_m: 1.0,
            push_final_point: false,
        }
    }
}

/// The time at which each free position control point "acts": its Greville abscissa.
pub fn free_point_times(t_final_s: f64) -> [f64; 5] {
    let knots = clamped_uniform_knots(POSITION_DEGREE, POSITION_CONTROL_POINTS, t_final_s);
    let mut times = [0.0; 5];
    for (k, time) in times.iter_mut().enumerate() {
        let i = FIRST_FREE_POSITION + k;
        *time = (knots[i + 1] + knots[i + 2] + knots[i + 3]) / 3.0;
    }
    times
}

/// Pushes each free position control point away from every obstacle's centre at that
/// point's time: `q ← q + Σ_o α_obst / d_o · (q − c_o) / ‖q − c_o‖` with `d_o = ‖q − c_o‖` less
/// how far the obstacle's box has grown toward `q` by then (`Σ_i |u_i| g_i(t)`, `u` the unit
/// direction; nothing for a box that does not grow), each obstacle's push capped at
/// `max_push_m`, all computed from the point before it moves.
pub fn push_from_obstacle(action: &mut Action, scenario: &Scenario, config: &CollisionGuideConfig) {
    let times = free_point_times(action.t_final_s);
    let pushed = if config.push_final_point { 5 } else { 4 };
    for (q, &t) in action.free_position.iter_mut().zip(&times).take(pushed) {
        let mut total = Vector3::zeros();
        for obstacle in &scenario.obstacles {
            let away = *q - obstacle.center_at(t);
            let distance = away.norm();
            if distance > config.influence_radius_m {
                continue;
            }
            let direction = if distance > 1e-9 {
                away / distance
            } else {
                Vector3::z()
            };
            let distance = if obstacle.growth.is_none() {
                distance
            } else {
                distance - direction.abs().dot(&obstacle.growth.extra_half_m(t))
            };
            total += direction * (config.alpha_obst / distance.max(1e-9)).min(config.max_push_m);
        }
        *q += total;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{Distribution, DistributionConfig};
    use cgd_trajectory::{Limits, Trajectory};

    proptest::proptest! {
        /// The fused row scan gives, to the last bit, what the assembled operator
        /// ([`ConstraintShape::at`]) gives row by row.
        #[test]
        fn fused_scan_is_the_assembled_operator_to_the_bit(
            t_final in 0.3f64..12.0,
            values in proptest::collection::vec(-4.0f64..4.0, 30),
        ) {
            let limits = Limits { velocity: 3.0, acceleration: 6.0, jerk: 40.0, yaw_rate: 1.5 };
            let shape = limits.position_shape();
            let points: Vec<Vector3<f64>> = values
                .chunks_exact(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect();
            let points = &points[..shape.n_control()];
            let constraints = shape.at::<3>(t_final);
            let mut reference: (f64, f64) = (f64::INFINITY, 0.0);
            for r in 0..constraints.rows().len() {
                let limit = constraints.row_limit(r);
                let band = constraints.row_band(r);
                let fold = |row: &[f64]| {
                    row[band.clone()]
                        .iter()
                        .zip(&points[band.clone()])
                        .fold(Vector3::zeros(), |acc, (c, p)| acc + p * *c)
                };
                let value = fold(constraints.operator_row(r));
                let d_value = fold(constraints.d_operator_row_d_tf(r));
                for axis in 0..3 {
                    let upper = (limit - value[axis]) / limit;
                    if upper < reference.0 {
                        reference = (upper, -d_value[axis] / limit);
                    }
                    let lower = (limit + value[axis]) / limit;
                    if lower < reference.0 {
                        reference = (lower, d_value[axis] / limit);
                    }
                }
            }
            let fused = most_violated_relative(&shape, t_final, points);
            proptest::prop_assert_eq!(fused.0.to_bits(), reference.0.to_bits());
            proptest::prop_assert_eq!(fused.1.to_bits(), reference.1.to_bits());
        }
    }

    fn action(t_final: f64, goal: Vector3<f64>) -> Action {
        Action {
            free_position: [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| goal * f),
            free_yaw: [0.0; 6],
            t_final_s: t_final,
        }
    }

    #[test]
    fn tf_guide_removes_violations_by_slowing_down() {
        let limits = Limits::TRAINING.scaled(0.5);
        let mut guide = TfGuide::new(TfGuideConfig::default(), &limits);
        let start = InitialState::at_rest();
        let mut a = action(0.8, Vector3::new(3.0, 0.0, 0.0));
        let shape = limits.position_shape();
        let before = Trajectory::from_action(&start, &a).unwrap();
        let slack_before = shape
            .at::<3>(0.8)
            .slack(before.position.control_points())
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        assert!(slack_before < 0.0);
        let steps = guide.apply(&start, &mut a);
        assert!(steps > 0);
        assert!(a.t_final_s > 0.8);
        let after = Trajectory::from_action(&start, &a).unwrap();
        let slack_after = shape
            .at::<3>(a.t_final_s)
            .slack(after.position.control_points())
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        assert!(slack_after > slack_before);
        // already feasible: the guide leaves t_f alone
        let mut slow = action(6.0, Vector3::new(3.0, 0.0, 0.0));
        assert_eq!(guide.apply(&start, &mut slow), 0);
        assert_eq!(slow.t_final_s, 6.0);
    }

    #[test]
    fn collision_guide_pushes_away_with_inverse_distance() {
        let s = DistributionConfig::default()
            .sample(Distribution::Id, 1)
            .unwrap();
        let mut a = action(2.0, s.goal);
        let before = a;
        push_from_obstacle(&mut a, &s, &CollisionGuideConfig::default());
        let times = free_point_times(2.0);
        assert_eq!(a.free_position[4], before.free_position[4]);
        for (k, &t) in times.iter().enumerate().take(4) {
            let c = s.obstacles[0].center_at(t);
            let d0 = (before.free_position[k] - c).norm();
            let d1 = (a.free_position[k] - c).norm();
            let expected = (1.0 / d0).min(1.0);
            assert!((d1 - d0 - expected).abs() < 1e-9, "point {k}: {d0} -> {d1}");
        }
    }

    #[test]
    fn a_growing_box_pushes_as_if_its_faces_were_nearer() {
        let s = DistributionConfig::default()
            .sample(Distribution::Id, 1)
            .unwrap();
        let mut grown = s.clone();
        grown.obstacles[0].growth = cgd_scenario::Growth::uniform(0.1, 0.0);
        let config = CollisionGuideConfig {
            max_push_m: f64::INFINITY,
            ..CollisionGuideConfig::default()
        };
        let mut plain = action(2.0, s.goal);
        let mut pushed = plain;
        let before = plain;
        push_from_obstacle(&mut plain, &s, &config);
        push_from_obstacle(&mut pushed, &grown, &config);
        for (k, &t) in free_point_times(2.0).iter().enumerate().take(4) {
            let c = s.obstacles[0].center_at(t);
            let away = before.free_position[k] - c;
            let d0 = away.norm();
            let nearer = d0 - (away / d0).abs().sum() * 0.1 * t;
            let d1 = (pushed.free_position[k] - c).norm();
            assert!((d1 - d0 - 1.0 / nearer).abs() < 1e-9, "point {k}");
            assert!(d1 > (plain.free_position[k] - c).norm());
        }
    }

    #[test]
    fn goal_conditioning_overwrites_the_last_point() {
        let mut a = action(2.0, Vector3::new(1.0, 1.0, 1.0));
        condition_on_goal(&mut a, &Vector3::new(3.0, 0.5, 0.2));
        assert_eq!(a.free_position[4], Vector3::new(3.0, 0.5, 0.2));
    }
}
