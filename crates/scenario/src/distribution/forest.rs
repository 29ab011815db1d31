//! The forest of an `id-forest` scene: `forest_obstacles` boxes around the `id` scene, as the
//! dynamic-obstacle benchmarks (DYNUS, SANDO, Deep-PANTHER) fly among — the first
//! `round(count × forest_moving_share)` cubes of `obstacle_side_m` on trefoils (the drawn
//! point is the cube's centre at planning time; amplitude, period and phase drawn per cube),
//! the rest static pillars of `forest_pillar_size_m` (tall in z), each inflated by the UAV
//! radius. Every point is uniform over the region around the start→goal line (along it from
//! `forest_along_margin_m` before the start to as far past the goal, across it within the
//! lateral and vertical half widths). A box that meets the start over the first second or the
//! goal over the path horizon is redrawn, up to 100 times.

use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;

use super::{fit_path, uniform, DistributionConfig};
use crate::{Growth, Obstacle, Scenario, ScenarioError};

/// Most boxes an `id-forest` scene may add.
pub const MAX_FOREST_OBSTACLES: usize = 2000;

/// Draws per forest box before the scene is drawn again.
const DRAWS_PER_BOX: usize = 100;

impl DistributionConfig {
    /// The forest settings' error, naming the field.
    fn check_forest(&self) -> Result<(), ScenarioError> {
        let bad = |field: &str, reason: String| {
            Err(ScenarioError::Sampler(format!(
                "scenario.{field}: {reason}"
            )))
        };
        if self.forest_obstacles > MAX_FOREST_OBSTACLES {
            return bad(
                "forest_obstacles",
                format!(
                    "at most {MAX_FOREST_OBSTACLES} boxes, got {}",
                    self.forest_obstacles
                ),
            );
        }
        if !(self.forest_moving_share.is_finite()
            && (0.0..=1.0).contains(&self.forest_moving_share))
        {
            return bad(
                "forest_moving_share",
                format!("must be in [0, 1], got {}", self.forest_moving_share),
            );
        }
        for (field, v, zero) in [
            (
                "forest_lateral_half_width_m",
                self.forest_lateral_half_width_m,
                false,
            ),
            (
                "forest_vertical_half_width_m",
                self.forest_vertical_half_width_m,
                true,
            ),
            ("forest_along_margin_m", self.forest_along_margin_m, true),
            ("forest_pillar_size_m", self.forest_pillar_size_m[0], false),
            ("forest_pillar_size_m", self.forest_pillar_size_m[1], false),
            ("forest_pillar_size_m", self.forest_pillar_size_m[2], false),
            (
                "forest_trefoil_amplitude_m",
                self.forest_trefoil_amplitude_m[0],
                true,
            ),
            (
                "forest_trefoil_period_s",
                self.forest_trefoil_period_s[0],
                false,
            ),
        ] {
            if !(v.is_finite() && if zero { v >= 0.0 } else { v > 0.0 }) {
                let sign = if zero { ">= 0" } else { "> 0" };
                return bad(field, format!("must be finite and {sign}, got {v}"));
            }
        }
        for (field, [lo, hi]) in [
            (
                "forest_trefoil_amplitude_m",
                self.forest_trefoil_amplitude_m,
            ),
            ("forest_trefoil_period_s", self.forest_trefoil_period_s),
        ] {
            if !(hi.is_finite() && lo <= hi) {
                return bad(field, format!("need lo <= hi, got [{lo}, {hi}]"));
            }
        }
        Ok(())
    }

    /// Adds the forest to an `id` scene (see the module doc); `false` when a box found no
    /// place clear of the start and the goal (the caller draws the scene again).
    pub(super) fn add_forest(
        &self,
        scenario: &mut Scenario,
        rng: &mut ChaCha8Rng,
        clear_of: &dyn Fn(&Scenario, &Obstacle) -> bool,
    ) -> Result<bool, ScenarioError> {
        self.check_forest()?;
        let goal = scenario.goal;
        let along = goal.normalize();
        let side = along.cross(&Vector3::z()).normalize();
        let up = side.cross(&along);
        let length_m = goal.norm();
        let count = self.forest_obstacles;
        let moving = ((count as f64 * self.forest_moving_share).round() as usize).min(count);
        let r2 = 2.0 * self.uav_radius_m;
        let cube = Vector3::repeat(self.obstacle_side_m + r2);
        let pillar = Vector3::from(self.forest_pillar_size_m).add_scalar(r2);
        let margin = self.forest_along_margin_m;
        let (lateral, vertical) = (
            self.forest_lateral_half_width_m,
            self.forest_vertical_half_width_m,
        );
        scenario.obstacles.reserve(count);
        for k in 0..count {
            let mut placed = false;
            for _ in 0..DRAWS_PER_BOX {
                let center = along * uniform(rng, -margin, length_m + margin)
                    + side * uniform(rng, -lateral, lateral)
                    + up * uniform(rng, -vertical, vertical);
                let obstacle = if k < moving {
                    let [a_lo, a_hi] = self.forest_trefoil_amplitude_m;
                    let [p_lo, p_hi] = self.forest_trefoil_period_s;
                    let amplitude = uniform(rng, a_lo, a_hi);
                    let omega = std::f64::consts::TAU / uniform(rng, p_lo, p_hi);
                    let phase = uniform(rng, 0.0, std::f64::consts::TAU);
                    // the sim's unit trefoil (radius about 1) in (sideways, up, along)
                    let curve = move |s: f64| {
                        (side * (s.sin() + 2.0 * (2.0 * s).sin())
                            + up * (s.cos() - 2.0 * (2.0 * s).cos())
                            - along * (3.0 * s).sin())
                            / 3.0
                    };
                    let at_zero = curve(phase);
                    Obstacle {
                        inflated_size: cube,
                        path: fit_path(|t| {
                            center + (curve(phase + omega * t) - at_zero) * amplitude
                        })?,
                        growth: Growth::NONE,
                    }
                } else {
                    Obstacle::fixed(center, pillar)
                };
                if clear_of(scenario, &obstacle) {
                    scenario.obstacles.push(obstacle);
                    placed = true;
                    break;
                }
            }
            if !placed {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Distribution;

    #[test]
    fn forest_scenes_are_seeded_counted_and_keep_off_the_start_and_the_goal() {
        let config = DistributionConfig::default();
        let moving_wanted = (20.0f64 * 0.65).round() as usize;
        for seed in 0..40 {
            let s = config.sample(Distribution::IdForest, seed).unwrap();
            assert_eq!(s, config.sample(Distribution::IdForest, seed).unwrap());
            assert_ne!(s, config.sample(Distribution::IdForest, seed + 1).unwrap());
            assert_eq!(s.obstacles.len(), 21);
            s.validate("x").unwrap();
            let forest = &s.obstacles[1..];
            let moving = forest.iter().filter(|o| !o.is_static()).count();
            assert_eq!(moving, moving_wanted, "{seed}");
            for (k, o) in forest.iter().enumerate() {
                let want = if k < moving_wanted {
                    Vector3::repeat(1.0)
                } else {
                    Vector3::new(1.0, 1.0, 4.2)
                };
                assert!((o.inflated_size - want).norm() < 1e-12, "{seed} {k}");
                for step in 0..=20 {
                    assert!(!o.contains(&s.start.position, step as f64 * 0.05));
                }
                for step in 0..=100 {
                    assert!(!o.contains(&s.goal, step as f64 * 0.1));
                }
                // the centre at planning time lies in the region (a cube's 10-point path
                // fit may stray from its drawn point by up to its amplitude)
                let c = o.center_at(0.0);
                let slack = if o.is_static() { 1e-9 } else { 1.0 };
                let along = s.goal.normalize();
                let a = c.dot(&along);
                assert!(a >= -3.0 - slack && a <= s.goal.norm() + 3.0 + slack, "{a}");
                assert!((c - along * a).norm() <= 37f64.sqrt() + slack);
            }
        }
        // the first obstacle is the `id` scene's obstacle, drawn from the same stream shape
        let s = config.sample(Distribution::IdForest, 3).unwrap();
        assert!((s.obstacles[0].inflated_size.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_forest_settings_are_refused_by_field() {
        for (config, field) in [
            (
                DistributionConfig {
                    forest_moving_share: 1.5,
                    ..DistributionConfig::default()
                },
                "forest_moving_share",
            ),
            (
                DistributionConfig {
                    forest_obstacles: MAX_FOREST_OBSTACLES + 1,
                    ..DistributionConfig::default()
                },
                "forest_obstacles",
            ),
            (
                DistributionConfig {
                    forest_lateral_half_width_m: 0.0,
                    ..DistributionConfig::default()
                },
                "forest_lateral_half_width_m",
            ),
        ] {
            let e = config
                .sample(Distribution::IdForest, 0)
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("scenario.{field}")), "{e}");
        }
        // the other distributions ignore the forest settings
        let odd = DistributionConfig {
            forest_moving_share: 1.5,
            ..DistributionConfig::default()
        };
        assert_eq!(
            odd.sample(Distribution::Id, 4).unwrap(),
            DistributionConfig::default()
                .sample(Distribution::Id, 4)
                .unwrap()
        );
    }
}
