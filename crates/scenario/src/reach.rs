//! The broad phase: axis-aligned bounds of where a plan and an obstacle can be ([`Aabb`]), the
//! UAV's reach over a plan ([`uav_reach`]) and the scene a planner plans against
//! ([`Scenario::local`]: only the obstacles that can come within that reach). One definition,
//! used by the expert, the sampler, the exact test's scene functions, the certificates and
//! the simulator.
//!
//! Two kinds of bound, for two uses:
//! - **Sound for any plan** ([`Aabb::of_points`] of a trajectory's control points, which hold
//!   the curve and its hover; [`Obstacle::bound_until`], the path's control points plus the
//!   box's largest half sides). Two disjoint bounds prove that the plan and the obstacle never
//!   meet, and their distance is a lower bound on the exact clearance: this is what the exact
//!   test and the certificates skip on, so they stay exact.
//! - **The planners' reach** ([`uav_reach`]): where a plan that keeps the per-axis velocity
//!   limit and ends at the goal at `t_f` can be: per axis `|x − p0| + |x − g| ≤ v_max t_f`.
//!   A planner plans against the obstacles whose bound meets it ([`Scenario::local`], with
//!   `t_f` = [`reach_t_final_s`]); its plan is then checked against every other obstacle with
//!   the sound bounds (and the exact test where those meet), and planned again with any it
//!   reaches. Nothing about a plan changes when obstacles that it cannot reach are added.

use nalgebra::Vector3;

use crate::{Obstacle, Scenario};

/// An axis-aligned box `[lo, hi]` (m); empty when some `lo > hi`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub lo: Vector3<f64>,
    pub hi: Vector3<f64>,
}

impl Aabb {
    /// The smallest box holding `points` (empty for none; all NaN when a coordinate is NaN,
    /// so that no test can prove it apart from anything).
    pub fn of_points<'a>(points: impl IntoIterator<Item = &'a Vector3<f64>>) -> Self {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            for i in 0..3 {
                if p[i].is_nan() {
                    return Self {
                        lo: Vector3::repeat(f64::NAN),
                        hi: Vector3::repeat(f64::NAN),
                    };
                }
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        Self { lo, hi }
    }

    /// The box grown by `by` (≥ 0) on every side of each axis.
    pub fn expanded(&self, by: &Vector3<f64>) -> Self {
        Self {
            lo: self.lo - by,
            hi: self.hi + by,
        }
    }

    /// Euclidean distance between the two boxes (m): 0 when they overlap or touch, and a lower
    /// bound on the distance between any point of one and any point of the other. Infinite for
    /// an empty box; NaN coordinates give NaN (which no skip test accepts).
    pub fn distance_m(&self, other: &Aabb) -> f64 {
        let coordinates = [self.lo, self.hi, other.lo, other.hi];
        if coordinates.iter().any(|v| v.iter().any(|c| c.is_nan())) {
            return f64::NAN;
        }
        if (0..3).any(|i| self.lo[i] > self.hi[i] || other.lo[i] > other.hi[i]) {
            return f64::INFINITY;
        }
        let gap = Vector3::from_fn(|i, _| {
            (self.lo[i] - other.hi[i])
                .max(other.lo[i] - self.hi[i])
                .max(0.0)
        });
        gap.norm()
    }

    /// Whether the two boxes are apart by more than `margin_m` on some axis (false for NaN).
    pub fn apart_from(&self, other: &Aabb, margin_m: f64) -> bool {
        (0..3).any(|i| self.lo[i] - other.hi[i] > margin_m || other.lo[i] - self.hi[i] > margin_m)
    }
}

impl Obstacle {
    /// A box that holds the obstacle's (grown) box at every instant of `[0, until_s]` of its
    /// clock: the path's control points (the centre stays in their hull, and at the last one
    /// after the horizon) plus the half sides at `until_s` (the box never shrinks).
    pub fn bound_until(&self, until_s: f64) -> Aabb {
        Aabb::of_points(self.path.control_points()).expanded(&self.half_size_at(until_s))
    }
}

/// Where a plan from `start` that keeps `|v_i| ≤ v_max` on every axis and ends at `goal` at
/// `t_final_s` can be: per axis, the points with `|x − p0| + |x − g| ≤ v_max t_f` (the
/// interval around the midpoint of half width `v_max t_f / 2`, or at least the two ends).
pub fn uav_reach(
    start: &Vector3<f64>,
    goal: &Vector3<f64>,
    velocity_limit_m_s: f64,
    t_final_s: f64,
) -> Aabb {
    let half_width = 0.5 * velocity_limit_m_s * t_final_s;
    let mid = (start + goal) * 0.5;
    let ends = Aabb::of_points([start, goal]);
    Aabb {
        lo: ends.lo.inf(&mid.add_scalar(-half_width)),
        hi: ends.hi.sup(&mid.add_scalar(half_width)),
    }
}

/// The `t_f` the planners' reach assumes: `2 t_min + 1 s`, `t_min` the straight flight's time
/// at the velocity limit on its longest axis. Plans that take longer, or leave the reach, are
/// still checked against every obstacle (see the module doc).
pub fn reach_t_final_s(scenario: &Scenario) -> f64 {
    let longest_m = (scenario.goal - scenario.start.position).abs().max();
    let t_min_s = longest_m / scenario.limits.velocity;
    if t_min_s.is_finite() {
        2.0 * t_min_s + 1.0
    } else {
        crate::OBSTACLE_PATH_HORIZON_S
    }
}

/// The scene a planner plans against: a scenario with some of the obstacles, and where each
/// came from.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalScene {
    pub scenario: Scenario,
    /// `indices[k]`: the index in the whole scenario of the local scenario's obstacle `k`
    /// (increasing).
    pub indices: Vec<usize>,
}

impl LocalScene {
    /// Whether every obstacle of the whole scenario is in the local one.
    pub fn is_whole(&self, whole: &Scenario) -> bool {
        self.indices.len() == whole.obstacles.len()
    }

    /// The indices of the whole scenario's obstacles that are not in the local one.
    pub fn far_indices(&self, whole: &Scenario) -> Vec<usize> {
        let mut local = self.indices.iter().peekable();
        (0..whole.obstacles.len())
            .filter(|i| {
                if local.peek() == Some(&i) {
                    local.next();
                    false
                } else {
                    true
                }
            })
            .collect()
    }
}

impl Scenario {
    /// The broad phase's scene: the obstacles whose bound over the reach's `t_f`
    /// ([`reach_t_final_s`]) meets the UAV's reach ([`uav_reach`]), the observed obstacle
    /// ([`Scenario::observed_obstacle_index`]) and every index of `also`, in their original
    /// order. With every obstacle near it is the scenario itself.
    pub fn local(&self, also: &[usize]) -> LocalScene {
        let t_final_s = reach_t_final_s(self);
        let reach = uav_reach(
            &self.start.position,
            &self.goal,
            self.limits.velocity,
            t_final_s,
        );
        let observed = self.observed_obstacle_index();
        let indices: Vec<usize> = (0..self.obstacles.len())
            .filter(|&i| {
                i == observed
                    || also.contains(&i)
                    || !self.obstacles[i]
                        .bound_until(t_final_s)
                        .apart_from(&reach, 0.0)
            })
            .collect();
        let scenario = Scenario {
            start: self.start,
            goal: self.goal,
            obstacles: indices.iter().map(|&i| self.obstacles[i].clone()).collect(),
            limits: self.limits,
        };
        LocalScene { scenario, indices }
    }
}

impl Scenario {
    /// The obstacles among `candidates` (indices) that `position` may reach: those whose bound
    /// over its `t_f` is not apart from the box of its control points by more than `margin_m`.
    pub fn reached_by(
        &self,
        candidates: &[usize],
        position: &cgd_trajectory::BSpline<3>,
        margin_m: f64,
    ) -> Vec<usize> {
        let plan = Aabb::of_points(position.control_points());
        let t_final_s = position.t_final_s();
        candidates
            .iter()
            .copied()
            .filter(|&o| {
                !self.obstacles[o]
                    .bound_until(t_final_s)
                    .apart_from(&plan, margin_m)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgd_trajectory::{InitialState, Limits};
    use proptest::prelude::*;

    fn scenario_with(obstacles: Vec<Obstacle>) -> Scenario {
        Scenario {
            start: InitialState::at_rest(),
            goal: Vector3::new(10.0, 0.0, 0.0),
            obstacles,
            limits: Limits::TRAINING,
        }
    }

    proptest! {
        /// The distance of two boxes is a lower bound on the distance of any two of their
        /// points, and 0 exactly when they are not apart.
        #[test]
        fn box_distance_bounds_point_distance(
            a in prop::array::uniform3(-5.0f64..5.0), b in prop::array::uniform3(-5.0f64..5.0),
            c in prop::array::uniform3(-5.0f64..5.0), d in prop::array::uniform3(-5.0f64..5.0),
            s in prop::array::uniform3(0.0f64..1.0), t in prop::array::uniform3(0.0f64..1.0),
        ) {
            let one = Aabb::of_points(&[Vector3::from(a), Vector3::from(b)]);
            let two = Aabb::of_points(&[Vector3::from(c), Vector3::from(d)]);
            let p = one.lo + (one.hi - one.lo).component_mul(&Vector3::from(s));
            let q = two.lo + (two.hi - two.lo).component_mul(&Vector3::from(t));
            prop_assert!(one.distance_m(&two) <= (p - q).norm() + 1e-12);
            prop_assert_eq!(one.distance_m(&two) > 0.0, one.apart_from(&two, 0.0));
        }

        /// A plan that keeps the per-axis velocity limit and ends at the goal stays in the
        /// reach: here a straight line at any speed up to the limit, then a hover.
        #[test]
        fn reach_holds_limited_flights(
            goal in prop::array::uniform3(-10.0f64..10.0), slack in 1.0f64..3.0, u in 0.0f64..1.0,
        ) {
            let goal = Vector3::from(goal);
            let v_max = 2.5;
            let t_final_s = goal.abs().max() / v_max * slack;
            let reach = uav_reach(&Vector3::zeros(), &goal, v_max, t_final_s);
            let p = goal * u;
            prop_assert!((0..3).all(|i| reach.lo[i] <= p[i] && p[i] <= reach.hi[i]));
        }
    }

    #[test]
    fn the_bound_of_a_moving_grown_obstacle_holds_it_at_every_instant() {
        let growth = crate::Growth::uniform(0.3, 0.1);
        let s = crate::DistributionConfig::default()
            .sample(crate::Distribution::Id, 7)
            .unwrap();
        let obstacle = s.obstacles[0].clone().with_growth(growth);
        let bound = obstacle.bound_until(6.0);
        for k in 0..=600 {
            let t = k as f64 * 0.01;
            let c = obstacle.center_at(t);
            let h = obstacle.half_size_at(t);
            for corner in [c - h, c + h] {
                assert!((0..3).all(|i| bound.lo[i] <= corner[i] && corner[i] <= bound.hi[i]));
            }
        }
    }

    #[test]
    fn the_local_scene_drops_far_obstacles_and_keeps_the_observed_one() {
        let near = Obstacle::fixed(Vector3::new(5.0, 0.5, 0.0), Vector3::repeat(1.0));
        let far = Obstacle::fixed(Vector3::new(5.0, 40.0, 0.0), Vector3::repeat(1.0));
        let whole = scenario_with(vec![far.clone(), near, far.clone()]);
        let local = whole.local(&[]);
        assert_eq!(local.indices, vec![1]);
        assert_eq!(local.far_indices(&whole), vec![0, 2]);
        assert_eq!(local.scenario.obstacles, vec![whole.obstacles[1].clone()]);
        // asked for: kept
        assert_eq!(whole.local(&[2]).indices, vec![1, 2]);
        // a far obstacle alone is still the observed one: the scene is never empty
        let lonely = scenario_with(vec![far]);
        assert_eq!(lonely.local(&[]).indices, vec![0]);
        assert!(lonely.local(&[]).is_whole(&lonely));
    }
}
