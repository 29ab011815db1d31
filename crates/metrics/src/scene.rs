//! The exact test against a whole scene, with the broad phase of [`cgd_scenario::reach`]: an
//! obstacle whose bound ([`cgd_scenario::Obstacle::bound_until`]) is apart from the plan's
//! control-point box cannot meet the plan, and the boxes' distance bounds its clearance from
//! below, so it is skipped once that bound exceeds the best clearance already found. The
//! merged report is the one testing every obstacle would give (collision, first instant,
//! penetration and the smallest clearance are the same; times inside are summed over the
//! obstacles that are entered, in their order), at a cost that does not grow with obstacles
//! the plan cannot reach.

use cgd_scenario::{Aabb, Obstacle};
use cgd_trajectory::BSpline;

use crate::collision::{exact_collision_window, CollisionReport, CollisionWindow};

/// How far apart (m, on some axis) two bounds must be for the broad phase to skip the exact
/// test: far above the rounding of the coordinates a scene holds (a scenario file's are within
/// 1e4 m, a simulated world's within 1e4 m too; rounding reaches 1e-9 m only beyond 1e6 m).
pub const SKIP_MARGIN_M: f64 = 1e-9;

/// The control-point box of `position`: it holds the curve over `[0, t_f]` and its hover.
fn plan_bound(position: &BSpline<3>) -> Aabb {
    Aabb::of_points(position.control_points())
}

/// How far the obstacle's bound over the window is from the plan's (m), when apart by more
/// than [`SKIP_MARGIN_M`]; `None` when they may meet, or when the exact test would refuse the
/// input (then it reports a collision, which no skip may hide), or a coordinate is not finite.
fn separation_m(
    position: &BSpline<3>,
    plan: &Aabb,
    obstacle: &Obstacle,
    window: &CollisionWindow,
) -> Option<f64> {
    crate::collision::validate_window(position, obstacle, window).ok()?;
    let bound = obstacle.bound_until(window.obstacle_time_offset_s + window.until_s);
    let finite = |b: &Aabb| b.lo.iter().chain(b.hi.iter()).all(|c| c.is_finite());
    if !(finite(&bound) && finite(plan)) {
        return None;
    }
    let apart = bound.apart_from(plan, SKIP_MARGIN_M);
    let distance_m = bound.distance_m(plan);
    (apart && distance_m.is_finite() && distance_m > 0.0).then_some(distance_m)
}

/// The exact test of `position` over `window` against every obstacle, merged (see the module
/// doc): `base` merged with each obstacle's report, skipping those the broad phase proves
/// farther than the best clearance so far.
pub fn scene_collision_from(
    base: CollisionReport,
    position: &BSpline<3>,
    obstacles: &[&Obstacle],
    window: &CollisionWindow,
) -> CollisionReport {
    let plan = plan_bound(position);
    let mut report = base;
    let mut apart: Vec<(f64, &Obstacle)> = Vec::new();
    for o in obstacles {
        match separation_m(position, &plan, o, window) {
            None => report = report.merge(exact_collision_window(position, o, window)),
            Some(distance_m) => apart.push((distance_m, o)),
        }
    }
    apart.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (distance_m, o) in apart {
        if distance_m > report.min_clearance_m {
            break;
        }
        report = report.merge(exact_collision_window(position, o, window));
    }
    report
}

/// [`scene_collision_from`] from [`CollisionReport::CLEAR`].
pub fn scene_collision_window(
    position: &BSpline<3>,
    obstacles: &[Obstacle],
    window: &CollisionWindow,
) -> CollisionReport {
    let all: Vec<&Obstacle> = obstacles.iter().collect();
    scene_collision_from(CollisionReport::CLEAR, position, &all, window)
}

/// Whether `position` over `window` enters none of the obstacles (the exact test on those the
/// broad phase cannot rule out; stops at the first collision).
pub fn scene_clear_window(
    position: &BSpline<3>,
    obstacles: &[Obstacle],
    window: &CollisionWindow,
) -> bool {
    let plan = plan_bound(position);
    obstacles.iter().all(|o| {
        separation_m(position, &plan, o, window).is_some()
            || !exact_collision_window(position, o, window).collision
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_scenario::{Distribution, DistributionConfig, Growth};
    use nalgebra::Vector3;
    use proptest::prelude::*;

    /// The straight flight from the scenario's start to its goal in 4 s.
    fn straight_plan(s: &cgd_scenario::Scenario) -> cgd_trajectory::Trajectory {
        let free_position =
            [0.2, 0.4, 0.6, 0.8, 1.0].map(|f| s.start.position + (s.goal - s.start.position) * f);
        let action = cgd_trajectory::Action {
            free_position,
            free_yaw: [0.0; 6],
            t_final_s: 4.0,
        };
        cgd_trajectory::Trajectory::from_action(&s.start, &action).unwrap()
    }

    /// Every obstacle tested, in order: what the broad phase must reproduce.
    fn every_obstacle(
        position: &BSpline<3>,
        obstacles: &[Obstacle],
        window: &CollisionWindow,
    ) -> CollisionReport {
        obstacles
            .iter()
            .map(|o| exact_collision_window(position, o, window))
            .fold(CollisionReport::CLEAR, CollisionReport::merge)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Scenes of moving, growing, near and far boxes: the broad phase gives the report of
        /// testing every obstacle, bit for bit, and the same clear verdict.
        #[test]
        fn the_broad_phase_gives_the_report_of_every_obstacle(
            seed in 0u64..10_000, offsets in prop::collection::vec(
                (prop::array::uniform3(-30.0f64..30.0), 0.0f64..0.4), 1..12),
            hover_s in 0.0f64..5.0,
        ) {
            let s = DistributionConfig::default().sample(Distribution::Id, seed).unwrap();
            let t = straight_plan(&s);
            let mut obstacles = Vec::new();
            for (shift, growth) in offsets {
                let mut o = s.obstacles[0].clone().with_growth(Growth::uniform(growth, 0.0));
                let shift = Vector3::from(shift);
                let points: Vec<_> = o.path.control_points().iter().map(|p| p + shift).collect();
                o.path = BSpline::new(3, o.path.t_final_s(), points).unwrap();
                obstacles.push(o);
            }
            obstacles.push(s.obstacles[0].clone());
            let window = CollisionWindow {
                obstacle_time_offset_s: 0.0,
                from_s: 0.0,
                until_s: t.position.t_final_s() + hover_s,
            };
            let expected = every_obstacle(&t.position, &obstacles, &window);
            let found = scene_collision_window(&t.position, &obstacles, &window);
            prop_assert_eq!(found.collision, expected.collision);
            prop_assert_eq!(found.first_inside_s, expected.first_inside_s);
            prop_assert_eq!(found.max_penetration_m.to_bits(), expected.max_penetration_m.to_bits());
            prop_assert_eq!(found.min_clearance_m.to_bits(), expected.min_clearance_m.to_bits());
            prop_assert!((found.time_inside_s - expected.time_inside_s).abs() <= 1e-12);
            prop_assert_eq!(
                scene_clear_window(&t.position, &obstacles, &window),
                !expected.collision
            );
        }
    }

    #[test]
    fn a_non_finite_plan_is_never_skipped() {
        let s = DistributionConfig::default()
            .sample(Distribution::Id, 3)
            .unwrap();
        let t = straight_plan(&s);
        let mut points = t.position.control_points().to_vec();
        points[4].x = f64::NAN;
        let broken = BSpline::new(3, t.position.t_final_s(), points).unwrap();
        let far = Obstacle::fixed(Vector3::new(0.0, 500.0, 0.0), Vector3::repeat(1.0));
        let window = CollisionWindow::whole(broken.t_final_s());
        assert!(scene_collision_window(&broken, std::slice::from_ref(&far), &window).collision);
        assert!(!scene_clear_window(
            &broken,
            std::slice::from_ref(&far),
            &window
        ));
        // an infinite coordinate on one axis, the box far on another: still the exact test's
        // verdict (undecided: a collision)
        let mut points = t.position.control_points().to_vec();
        points[4].x = f64::INFINITY;
        let infinite = BSpline::new(3, t.position.t_final_s(), points).unwrap();
        assert!(scene_collision_window(&infinite, std::slice::from_ref(&far), &window).collision);
        // a growth the exact test refuses (negative) is never skipped either
        let shrinking = far.with_growth(Growth::uniform(-1.0, 0.0));
        let whole = CollisionWindow::whole(t.position.t_final_s());
        assert!(!scene_clear_window(&t.position, &[shrinking], &whole));
    }
}
