//! The boxes of a `[world.forest]` ([`ForestConfig`]), drawn per episode after the listed
//! obstacles from their own stream of the episode seed: each centre uniform over the region
//! around the start→goal line (its frame as the listed obstacles': along, sideways, up), the
//! first `round(count × moving_share)` boxes cubes on trefoils about that centre (amplitude,
//! period and phase drawn), the rest static pillars there. A box that covers the start over
//! the first second or the goal over the whole episode is redrawn (up to
//! [`MAX_FOREST_DRAWS`] times, then the world is refused naming `world.forest`). The moving
//! boxes' whole-episode paths share one factored fit ([`LongPathFit`]).

use cgd_scenario::{Growth, Obstacle};
use cgd_trajectory::BSpline;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{keeps_clear, line_frame, uniform, unit_curve, LongPathFit, World};
use crate::config::forest::MAX_FOREST_DRAWS;
use crate::config::{Family, ForestConfig};
use crate::SimError;

/// Salt of the forest's stream (the listed obstacles use `seed ^ 0x5151_c0de`).
const FOREST_SALT: u64 = 0xf0e5_7f0e;

/// Appends the forest's boxes to `world` (see the module doc).
pub(crate) fn draw_forest(
    forest: &ForestConfig,
    world: &mut World,
    seed: u64,
    episode_s: f64,
    segment_s: f64,
    source: &str,
) -> Result<(), SimError> {
    if forest.count == 0 {
        return Ok(());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ FOREST_SALT);
    let start = world.start.position;
    let goal = world.goal;
    let length_m = (goal - start).norm();
    let [along, side, up] = line_frame(&start, &goal);
    let moving = forest.moving_count();
    let fit = if moving > 0 {
        Some(LongPathFit::new(episode_s, segment_s)?)
    } else {
        None
    };
    let r2 = 2.0 * forest.uav_radius_m;
    let cube = Vector3::repeat(forest.cube_side_m + r2);
    let pillar = Vector3::from(forest.pillar_size_m).add_scalar(r2);
    world.obstacles.reserve(forest.count);
    world.families.reserve(forest.count);
    for k in 0..forest.count {
        let mut placed = None;
        for _ in 0..MAX_FOREST_DRAWS {
            let a = uniform(
                &mut rng,
                [-forest.along_before_m, length_m + forest.along_after_m],
            );
            let s = uniform(
                &mut rng,
                [-forest.lateral_half_width_m, forest.lateral_half_width_m],
            );
            let u = uniform(
                &mut rng,
                [-forest.vertical_half_width_m, forest.vertical_half_width_m],
            );
            let center = start + along * a + side * s + up * u;
            let obstacle = match &fit {
                Some(fit) if k < moving => {
                    let amplitude = uniform(&mut rng, forest.amplitude_m);
                    let period = uniform(&mut rng, forest.period_s);
                    let phase = rng.random_range(0.0..std::f64::consts::TAU);
                    let omega = std::f64::consts::TAU / period;
                    let path = fit.fit(|t| {
                        let c = unit_curve(Family::Trefoil, phase + omega * t);
                        center + (side * c.x + up * c.y + along * c.z) * amplitude
                    })?;
                    Obstacle {
                        inflated_size: cube,
                        path,
                        growth: Growth::NONE,
                    }
                }
                _ => Obstacle {
                    inflated_size: pillar,
                    path: BSpline::new(3, episode_s, vec![center; 8])
                        .map_err(|e| SimError::Fit(e.to_string()))?,
                    growth: Growth::NONE,
                },
            };
            if keeps_clear(&obstacle, &start, &goal, episode_s) {
                placed = Some(obstacle);
                break;
            }
        }
        let Some(obstacle) = placed else {
            return Err(SimError::World {
                source_name: source.to_string(),
                field: "world.forest".into(),
                reason: format!(
                    "box {k}: no draw in {MAX_FOREST_DRAWS} keeps the start (first second) and the goal (whole episode) clear: widen the region or shrink the boxes"
                ),
            });
        };
        world.obstacles.push(obstacle);
        world.families.push(if k < moving {
            Family::Trefoil
        } else {
            Family::Static
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ObstacleConfig, WorldConfig};
    use crate::world::draw_world;

    const EPISODE_S: f64 = 51.0;

    fn forest(count: usize) -> ForestConfig {
        ForestConfig {
            count,
            lateral_half_width_m: 3.0,
            vertical_half_width_m: 1.0,
            ..ForestConfig::default()
        }
    }

    fn world_config(forest: Option<ForestConfig>) -> WorldConfig {
        WorldConfig {
            goal: [20.0, 0.0, 0.0],
            obstacles: vec![ObstacleConfig {
                families: vec![Family::Trefoil],
                ..ObstacleConfig::default()
            }],
            forest,
            ..WorldConfig::default()
        }
    }

    #[test]
    fn a_forest_is_seeded_counted_placed_in_its_region_and_off_start_and_goal() {
        let config = world_config(Some(forest(40)));
        let world = draw_world(&config, 0, 3, EPISODE_S, 0.25, "f.toml").unwrap();
        assert_eq!(
            world,
            draw_world(&config, 0, 3, EPISODE_S, 0.25, "f.toml").unwrap()
        );
        assert_ne!(
            world,
            draw_world(&config, 0, 4, EPISODE_S, 0.25, "f.toml").unwrap()
        );
        // the listed obstacle comes first, drawn as without the forest
        let bare = draw_world(&world_config(None), 0, 3, EPISODE_S, 0.25, "f.toml").unwrap();
        assert_eq!(bare.obstacles.len(), 1);
        assert_eq!(world.obstacles[0], bare.obstacles[0]);
        assert_eq!(world.obstacles.len(), 41);
        let f = forest(40);
        assert_eq!(f.moving_count(), 26);
        let trefoils = world.families[1..]
            .iter()
            .filter(|f| **f == Family::Trefoil)
            .count();
        assert_eq!(trefoils, 26);
        // a trefoil's unit curve stays within √3 of its centre
        let reach = f.amplitude_m[1] * 3f64.sqrt();
        for (k, (o, family)) in world.obstacles[1..]
            .iter()
            .zip(&world.families[1..])
            .enumerate()
        {
            let moving = k < 26;
            assert_eq!(*family == Family::Trefoil, moving, "{k}");
            let want = if moving {
                Vector3::repeat(1.0)
            } else {
                Vector3::new(1.0, 1.0, 4.2)
            };
            assert!((o.inflated_size - want).norm() < 1e-12, "{k}");
            let slack = if moving { reach } else { 1e-9 };
            let mut moved = 0.0f64;
            for step in 0..=100 {
                let c = o.center_at(step as f64 * 0.5);
                moved = moved.max((c - o.center_at(0.0)).norm());
                assert!(c.x >= -2.0 - slack && c.x <= 22.0 + slack, "{k}: {c:?}");
                assert!(
                    c.y.abs() <= 3.0 + slack && c.z.abs() <= 1.0 + slack,
                    "{k}: {c:?}"
                );
            }
            assert_eq!(moving, moved > 0.1, "{k}: {moved}");
            for step in 0..=20 {
                assert!(
                    !o.contains(&world.start.position, step as f64 * 0.05),
                    "{k}"
                );
            }
            for step in 0..=1020 {
                assert!(!o.contains(&world.goal, step as f64 * 0.05), "{k}");
            }
        }
    }

    #[test]
    fn a_forest_that_must_cover_the_start_or_goal_is_refused_by_field() {
        let config = WorldConfig {
            goal: [1.0, 0.0, 0.0],
            obstacles: Vec::new(),
            forest: Some(ForestConfig {
                count: 3,
                moving_share: 0.0,
                lateral_half_width_m: 0.05,
                vertical_half_width_m: 0.0,
                along_before_m: 0.0,
                along_after_m: 0.0,
                pillar_size_m: [3.0, 3.0, 3.0],
                ..ForestConfig::default()
            }),
            ..WorldConfig::default()
        };
        let e = draw_world(&config, 0, 1, EPISODE_S, 0.25, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("f.toml: field `world.forest`: box 0"), "{e}");
        assert_eq!(e.lines().count(), 1);
    }
}
