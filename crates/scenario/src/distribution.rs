//! Seeded scenario samplers for the distributions of docs/scenarios.md (`id`, `ood-goal`,
//! `ood-tight`, `id-multi-3`, `id-multi-5`, `id-forest`), with every number in one config
//! struct whose defaults that page lists. The forest of `id-forest` is drawn in [`forest`].

mod forest;
pub use forest::MAX_FOREST_OBSTACLES;

use cgd_trajectory::{BSpline, InitialState, Limits};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::{
    Obstacle, Scenario, ScenarioError, OBSTACLE_PATH_CONTROL_POINTS, OBSTACLE_PATH_DEGREE,
    OBSTACLE_PATH_HORIZON_S,
};

/// The three scenario distributions the paper evaluates on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Distribution {
    /// In distribution: goals 2–4 m ahead, the training limits.
    Id,
    /// Goals 6 m ahead (beyond the training radius).
    OodGoal,
    /// Every limit halved.
    OodTight,
    /// An `id` scene with 2 more obstacles (3 in all) scattered around the start–goal line.
    #[serde(rename = "id-multi-3")]
    IdMulti3,
    /// An `id` scene with 4 more obstacles (5 in all).
    #[serde(rename = "id-multi-5")]
    IdMulti5,
    /// An `id` scene with a seeded forest of static pillars and moving cubes around it
    /// (`forest_*` of [`DistributionConfig`]: by default 20 more boxes, 65 % on trefoils).
    #[serde(rename = "id-forest")]
    IdForest,
    /// The agent-frame queries of closed-loop flights (`cgd simulate --record-queries`): read
    /// from a file, never drawn ([`DistributionConfig::sample`] refuses it).
    Flight,
}

impl Distribution {
    /// The paper's three distributions.
    pub const ALL: [Distribution; 3] = [Self::Id, Self::OodGoal, Self::OodTight];
    /// The scenes with several obstacles.
    pub const MULTI: [Distribution; 2] = [Self::IdMulti3, Self::IdMulti5];
    pub fn name(&self) -> &'static str {
        match self {
            Self::Id => "id",
            Self::OodGoal => "ood-goal",
            Self::OodTight => "ood-tight",
            Self::IdMulti3 => "id-multi-3",
            Self::IdMulti5 => "id-multi-5",
            Self::IdForest => "id-forest",
            Self::Flight => "flight",
        }
    }
    /// How many obstacles a scene of this distribution has before a forest (`id-forest` adds
    /// [`DistributionConfig::forest_obstacles`] to its one).
    pub fn obstacle_count(&self) -> usize {
        match self {
            Self::IdMulti3 => 3,
            Self::IdMulti5 => 5,
            _ => 1,
        }
    }
}

impl std::str::FromStr for Distribution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "id" => Ok(Self::Id),
            "ood-goal" => Ok(Self::OodGoal),
            "ood-tight" => Ok(Self::OodTight),
            "id-multi-3" => Ok(Self::IdMulti3),
            "id-multi-5" => Ok(Self::IdMulti5),
            "id-forest" => Ok(Self::IdForest),
            "flight" => Ok(Self::Flight),
            other => Err(format!(
                "unknown distribution `{other}` (expected id, ood-goal, ood-tight, id-multi-3, id-multi-5, id-forest or flight)"
            )),
        }
    }
}

impl std::fmt::Display for Distribution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How an obstacle moves over the path horizon.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObstacleMotion {
    Static,
    ConstantVelocity,
    Trefoil,
}

/// Every number of the scenario distributions (docs/scenarios.md), defaults in one place.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistributionConfig {
    /// In-distribution goal distance range (m).
    pub goal_distance_m: [f64; 2],
    /// Out-of-distribution goal distance (m).
    pub ood_goal_distance_m: f64,
    /// Goal azimuth half-range about +x (deg).
    pub goal_azimuth_deg: f64,
    /// Goal elevation half-range (deg).
    pub goal_elevation_deg: f64,
    /// Obstacle side before inflation (m).
    pub obstacle_side_m: f64,
    /// UAV radius used to inflate the box (m).
    pub uav_radius_m: f64,
    /// Where along start→goal the obstacle is placed (fractions).
    pub obstacle_fraction: [f64; 2],
    /// Largest lateral offset of the obstacle from the straight line (m).
    pub obstacle_lateral_offset_m: f64,
    /// Probabilities of static, constant-velocity and trefoil obstacles (normalised).
    pub motion_weights: [f64; 3],
    /// Largest constant-velocity speed, across the start→goal line (m/s).
    pub obstacle_speed_m_s: f64,
    /// Trefoil amplitude (m) and period (s).
    pub trefoil_amplitude_m: f64,
    pub trefoil_period_s: f64,
    /// `id-multi-N`: where along start→goal each extra obstacle is placed (fractions) ...
    pub extra_obstacle_fraction: [f64; 2],
    /// ... its lateral offset from the line, in any direction (m) ...
    pub extra_obstacle_lateral_offset_m: [f64; 2],
    /// ... and the least gap between two boxes at planning time, per axis (m): no two boxes
    /// of a scene overlap, so a passage between them stays possible.
    pub extra_obstacle_gap_m: f64,
    /// `id-forest`: boxes added around the `id` scene (at most [`MAX_FOREST_OBSTACLES`]) ...
    pub forest_obstacles: usize,
    /// ... the share of them (rounded) that are cubes of `obstacle_side_m` on trefoils, the
    /// rest static pillars ([0, 1]) ...
    pub forest_moving_share: f64,
    /// ... spread uniformly over the region from `forest_along_margin_m` before the start to
    /// as far past the goal along the start→goal line, within `forest_lateral_half_width_m`
    /// of it sideways and `forest_vertical_half_width_m` up or down (m) ...
    pub forest_along_margin_m: f64,
    pub forest_lateral_half_width_m: f64,
    pub forest_vertical_half_width_m: f64,
    /// ... a pillar's world x, y, z sizes before inflation (m) ...
    pub forest_pillar_size_m: [f64; 3],
    /// ... and a cube's trefoil scale (m) and period (s), drawn per cube.
    pub forest_trefoil_amplitude_m: [f64; 2],
    pub forest_trefoil_period_s: [f64; 2],
    /// |v0| <= this × v_max; |a0| <= this × a_max; |yaw_dot0| <= this × yaw-rate max.
    pub initial_velocity_fraction: f64,
    pub initial_acceleration_fraction: f64,
    pub initial_yaw_rate_fraction: f64,
    /// Limits of the training data; `ood-tight` multiplies them by `tight_factor`.
    pub limits: Limits,
    pub tight_factor: f64,
}

impl Default for DistributionConfig {
    fn default() -> Self {
        Self {
            goal_distance_m: [2.0, 4.0],
            ood_goal_distance_m: 6.0,
            goal_azimuth_deg: 30.0,
            goal_elevation_deg: 10.0,
            obstacle_side_m: 0.8,
            uav_radius_m: 0.1,
            obstacle_fraction: [0.3, 0.7],
            obstacle_lateral_offset_m: 0.3,
            motion_weights: [0.5, 0.25, 0.25],
            obstacle_speed_m_s: 0.3,
            trefoil_amplitude_m: 0.15,
            trefoil_period_s: 10.0,
            extra_obstacle_fraction: [0.15, 0.95],
            extra_obstacle_lateral_offset_m: [0.7, 1.6],
            extra_obstacle_gap_m: 0.3,
            forest_obstacles: 20,
            forest_moving_share: 0.65,
            forest_along_margin_m: 3.0,
            forest_lateral_half_width_m: 6.0,
            forest_vertical_half_width_m: 1.0,
            forest_pillar_size_m: [0.8, 0.8, 4.0],
            forest_trefoil_amplitude_m: [0.5, 1.0],
            forest_trefoil_period_s: [8.0, 12.0],
            initial_velocity_fraction: 0.5,
            initial_acceleration_fraction: 0.3,
            initial_yaw_rate_fraction: 0.2,
            limits: Limits::TRAINING,
            tight_factor: 0.5,
        }
    }
}

impl DistributionConfig {
    /// The scenario of `dist` for `seed`: the same seed always gives the same scenario.
    /// Draws that would put the start or the goal inside an obstacle (at any time up to the
    /// path's horizon for the goal, the first second for the start) are redrawn from the same
    /// seeded stream.
    ///
    /// `id-multi-N`: the `id` scene, then N − 1 more obstacles of the same size and motion
    /// families, each at a fraction in `extra_obstacle_fraction` of the way to the goal, offset
    /// from the line by `extra_obstacle_lateral_offset_m` in a uniformly drawn direction, and
    /// kept `extra_obstacle_gap_m` clear of every other box at planning time (redrawn up to
    /// 100 times each). The first obstacle stays the `id` one.
    ///
    /// `id-forest`: the `id` scene, then `forest_obstacles` boxes over the `forest_*` region
    /// (see [`forest`]), each kept clear of the start and the goal as the `id` obstacle
    /// (redrawn up to 100 times each; they may overlap each other).
    pub fn sample(&self, dist: Distribution, seed: u64) -> Result<Scenario, ScenarioError> {
        if dist == Distribution::Flight {
            return Err(ScenarioError::Sampler(
                "the `flight` scenarios are recorded in closed-loop flights (`cgd simulate --record-queries`), not drawn: give a data set their file (`queries`)".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ dist_salt(dist));
        let clear_of = |scenario: &Scenario, obstacle: &Obstacle| {
            let goal_clear = (0..=100).all(|k| {
                !obstacle.contains(&scenario.goal, k as f64 * OBSTACLE_PATH_HORIZON_S / 100.0)
            });
            let start_clear =
                (0..=20).all(|k| !obstacle.contains(&scenario.start.position, k as f64 * 0.05));
            goal_clear && start_clear
        };
        for _ in 0..100 {
            let mut scenario = self.draw(dist, &mut rng)?;
            if !(clear_of(&scenario, &scenario.obstacles[0])
                && scenario.validate("sampler").is_ok())
            {
                continue;
            }
            let mut complete = true;
            for _ in 1..dist.obstacle_count() {
                let mut placed = false;
                for _ in 0..100 {
                    let extra = self.draw_extra_obstacle(&scenario, &mut rng)?;
                    let gap = self.extra_obstacle_gap_m;
                    let apart = scenario.obstacles.iter().all(|o| {
                        let d = (o.center_at(0.0) - extra.center_at(0.0)).abs();
                        let reach = (o.inflated_size + extra.inflated_size) * 0.5;
                        (0..3).any(|i| d[i] >= reach[i] + gap)
                    });
                    if apart && clear_of(&scenario, &extra) {
                        scenario.obstacles.push(extra);
                        placed = true;
                        break;
                    }
                }
                if !placed {
                    complete = false;
                    break;
                }
            }
            if complete && dist == Distribution::IdForest {
                complete = self.add_forest(&mut scenario, &mut rng, &clear_of)?;
            }
            if complete && scenario.validate("sampler").is_ok() {
                return Ok(scenario);
            }
        }
        Err(ScenarioError::Sampler(format!(
            "no valid {dist} scenario in 100 draws for seed {seed}: check the distribution config"
        )))
    }

    fn draw(&self, dist: Distribution, rng: &mut ChaCha8Rng) -> Result<Scenario, ScenarioError> {
        let limits = match dist {
            Distribution::OodTight => self.limits.scaled(self.tight_factor),
            _ => self.limits,
        };
        let distance = match dist {
            Distribution::OodGoal => self.ood_goal_distance_m,
            _ => uniform(rng, self.goal_distance_m[0], self.goal_distance_m[1]),
        };
        let azimuth = uniform(rng, -self.goal_azimuth_deg, self.goal_azimuth_deg).to_radians();
        let elevation =
            uniform(rng, -self.goal_elevation_deg, self.goal_elevation_deg).to_radians();
        let goal = distance
            * Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            );
        let velocity = random_direction(rng)
            * uniform(rng, 0.0, self.initial_velocity_fraction * limits.velocity);
        let acceleration = random_direction(rng)
            * uniform(
                rng,
                0.0,
                self.initial_acceleration_fraction * limits.acceleration,
            );
        let yaw_rate_max = self.initial_yaw_rate_fraction * limits.yaw_rate;
        let start = InitialState {
            position: Vector3::zeros(),
            velocity,
            acceleration,
            yaw: 0.0,
            yaw_rate: uniform(rng, -yaw_rate_max, yaw_rate_max),
        };
        // Obstacle: along the straight line, offset sideways (in the plane orthogonal to it).
        let along = goal.normalize();
        let side = along.cross(&Vector3::z()).normalize();
        let up = side.cross(&along);
        let fraction = uniform(rng, self.obstacle_fraction[0], self.obstacle_fraction[1]);
        let offset_angle = uniform(rng, 0.0, std::f64::consts::TAU);
        let offset = uniform(rng, 0.0, self.obstacle_lateral_offset_m);
        let center =
            goal * fraction + (side * offset_angle.cos() + up * offset_angle.sin()) * offset;
        let side_m = self.obstacle_side_m + 2.0 * self.uav_radius_m;
        let inflated_size = Vector3::new(side_m, side_m, side_m);
        let obstacle = self.draw_motion(rng, center, inflated_size, side, up)?;
        Ok(Scenario {
            start,
            goal,
            obstacles: vec![obstacle],
            limits,
        })
    }

    /// One more obstacle for an `id-multi-N` scene (see [`DistributionConfig::sample`]).
    fn draw_extra_obstacle(
        &self,
        scenario: &Scenario,
        rng: &mut ChaCha8Rng,
    ) -> Result<Obstacle, ScenarioError> {
        let goal = scenario.goal;
        let along = goal.normalize();
        let side = along.cross(&Vector3::z()).normalize();
        let up = side.cross(&along);
        let fraction = uniform(
            rng,
            self.extra_obstacle_fraction[0],
            self.extra_obstacle_fraction[1],
        );
        let offset_angle = uniform(rng, 0.0, std::f64::consts::TAU);
        let offset = uniform(
            rng,
            self.extra_obstacle_lateral_offset_m[0],
            self.extra_obstacle_lateral_offset_m[1],
        );
        let center =
            goal * fraction + (side * offset_angle.cos() + up * offset_angle.sin()) * offset;
        let side_m = self.obstacle_side_m + 2.0 * self.uav_radius_m;
        self.draw_motion(rng, center, Vector3::repeat(side_m), side, up)
    }

    /// An obstacle at `center` (at planning time) moving as one of the motion families.
    fn draw_motion(
        &self,
        rng: &mut ChaCha8Rng,
        center: Vector3<f64>,
        inflated_size: Vector3<f64>,
        side: Vector3<f64>,
        up: Vector3<f64>,
    ) -> Result<Obstacle, ScenarioError> {
        let total: f64 = self.motion_weights.iter().sum();
        let pick = uniform(rng, 0.0, total);
        let motion = if pick < self.motion_weights[0] {
            ObstacleMotion::Static
        } else if pick < self.motion_weights[0] + self.motion_weights[1] {
            ObstacleMotion::ConstantVelocity
        } else {
            ObstacleMotion::Trefoil
        };
        Ok(match motion {
            ObstacleMotion::Static => Obstacle::fixed(center, inflated_size),
            ObstacleMotion::ConstantVelocity => {
                let angle = uniform(rng, 0.0, std::f64::consts::TAU);
                let speed = uniform(rng, 0.0, self.obstacle_speed_m_s);
                let v = (side * angle.cos() + up * angle.sin()) * speed;
                Obstacle {
                    inflated_size,
                    path: fit_path(|t| center + v * t)?,
                    growth: crate::Growth::NONE,
                }
            }
            ObstacleMotion::Trefoil => {
                let phase = uniform(rng, 0.0, std::f64::consts::TAU);
                let w = std::f64::consts::TAU / self.trefoil_period_s;
                let a = self.trefoil_amplitude_m;
                let trefoil = move |t: f64| {
                    let s = w * t + phase;
                    let s0 = phase;
                    let p = |s: f64| {
                        Vector3::new(
                            s.sin() + 2.0 * (2.0 * s).sin(),
                            s.cos() - 2.0 * (2.0 * s).cos(),
                            -(3.0 * s).sin(),
                        )
                    };
                    center + (p(s) - p(s0)) * a
                };
                Obstacle {
                    inflated_size,
                    path: fit_path(trefoil)?,
                    growth: crate::Growth::NONE,
                }
            }
        })
    }
}

fn dist_salt(dist: Distribution) -> u64 {
    match dist {
        Distribution::Id => 0x1d1d_1d1d,
        Distribution::OodGoal => 0x600d_600d,
        Distribution::OodTight => 0x7167_7167,
        Distribution::IdMulti3 => 0x3333_1d1d,
        Distribution::IdMulti5 => 0x5555_1d1d,
        Distribution::IdForest => 0xf0e5_1d1d,
        Distribution::Flight => 0xf119_4700,
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

fn random_direction(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 1e-3 && n <= 1.0 {
            return v / n;
        }
    }
}

/// Least-squares fit of a clamped uniform cubic B-spline with 10 control points over
/// `[0, 10] s` to a path (lines are reproduced exactly).
pub fn fit_path(path: impl Fn(f64) -> Vector3<f64>) -> Result<BSpline<3>, ScenarioError> {
    let n = OBSTACLE_PATH_CONTROL_POINTS;
    let samples = 101;
    let mut basis = DMatrix::<f64>::zeros(samples, n);
    for j in 0..n {
        let mut unit = vec![Vector3::zeros(); n];
        unit[j] = Vector3::new(1.0, 0.0, 0.0);
        let spline = BSpline::new(OBSTACLE_PATH_DEGREE, OBSTACLE_PATH_HORIZON_S, unit)
            .map_err(|e| ScenarioError::Sampler(e.to_string()))?;
        for k in 0..samples {
            basis[(k, j)] = spline
                .value(k as f64 * OBSTACLE_PATH_HORIZON_S / (samples - 1) as f64)
                .x;
        }
    }
    let svd = basis.svd(true, true);
    let mut points = vec![Vector3::zeros(); n];
    for axis in 0..3 {
        let rhs = DVector::from_iterator(
            samples,
            (0..samples)
                .map(|k| path(k as f64 * OBSTACLE_PATH_HORIZON_S / (samples - 1) as f64)[axis]),
        );
        let solution = svd
            .solve(&rhs, 1e-12)
            .map_err(|e| ScenarioError::Sampler(e.to_string()))?;
        for (p, v) in points.iter_mut().zip(solution.iter()) {
            p[axis] = *v;
        }
    }
    BSpline::new(OBSTACLE_PATH_DEGREE, OBSTACLE_PATH_HORIZON_S, points)
        .map_err(|e| ScenarioError::Sampler(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_within_the_distribution() {
        let config = DistributionConfig::default();
        for dist in Distribution::ALL {
            for seed in 0..200 {
                let a = config.sample(dist, seed).unwrap();
                let b = config.sample(dist, seed).unwrap();
                assert_eq!(a, b);
                let d = a.goal.norm();
                match dist {
                    Distribution::OodGoal => assert!((d - 6.0).abs() < 1e-9),
                    _ => assert!((2.0..=4.0).contains(&d), "{d}"),
                }
                let azimuth = a.goal.y.atan2(a.goal.x).to_degrees();
                assert!(azimuth.abs() <= 30.0 + 1e-9);
                let tight = dist == Distribution::OodTight;
                let vmax = if tight { 1.25 } else { 2.5 };
                assert!(a.start.velocity.norm() <= 0.5 * vmax + 1e-9);
                assert!((a.obstacles[0].inflated_size.x - 1.0).abs() < 1e-12);
                assert_eq!(a.limits.velocity, vmax);
            }
        }
    }

    #[test]
    fn every_motion_kind_appears_and_lines_are_exact() {
        let config = DistributionConfig::default();
        let moving = (0..100)
            .filter(|&s| !config.sample(Distribution::Id, s).unwrap().obstacles[0].is_static())
            .count();
        assert!((30..=70).contains(&moving), "{moving} moving of 100");
        let v = Vector3::new(0.1, -0.2, 0.05);
        let path = fit_path(|t| Vector3::new(1.0, 2.0, 3.0) + v * t).unwrap();
        for k in 0..=20 {
            let t = k as f64 * 0.5;
            assert!((path.value(t) - (Vector3::new(1.0, 2.0, 3.0) + v * t)).norm() < 1e-9);
        }
    }

    #[test]
    fn multi_obstacle_scenes_are_separated_and_keep_the_id_obstacle() {
        let config = DistributionConfig::default();
        for dist in Distribution::MULTI {
            for seed in 0..100 {
                let s = config.sample(dist, seed).unwrap();
                assert_eq!(s.obstacles.len(), dist.obstacle_count());
                assert_eq!(s, config.sample(dist, seed).unwrap());
                for (i, a) in s.obstacles.iter().enumerate() {
                    for b in &s.obstacles[i + 1..] {
                        let d = (a.center_at(0.0) - b.center_at(0.0)).abs();
                        assert!((0..3).any(|k| d[k] >= 1.0 + config.extra_obstacle_gap_m - 1e-9));
                    }
                }
                s.validate("x").unwrap();
            }
        }
    }

    #[test]
    fn distribution_names_parse() {
        for d in Distribution::ALL
            .into_iter()
            .chain(Distribution::MULTI)
            .chain([Distribution::IdForest])
        {
            assert_eq!(d.name().parse::<Distribution>().unwrap(), d);
            let toml_name = serde_json::to_string(&d).unwrap();
            assert_eq!(toml_name, format!("\"{}\"", d.name()));
        }
        assert!("far".parse::<Distribution>().is_err());
    }
}
