//! `[world.forest]`: a forest of obstacles drawn per episode from the episode seed, as the
//! dynamic-obstacle benchmarks (DYNUS, SANDO, Deep-PANTHER) fly among: `count` boxes spread
//! uniformly over a region around the start→goal line, `moving_share` of them (rounded) 0.8 m
//! cubes on trefoils ([`Family::Trefoil`](super::Family::Trefoil), centred on their drawn
//! point), the rest static pillars (0.8 × 0.8 × 4 m, tall in world z). The region is given in
//! the line's frame: along it from `along_before_m` before the start to `along_after_m` past
//! the goal, across it within `lateral_half_width_m` (horizontally) and
//! `vertical_half_width_m` (0: every centre at the line's height, a 2-D forest). A box whose
//! draw covers the start (over the first second) or the goal (over the whole episode) is
//! redrawn, up to [`MAX_FOREST_DRAWS`] times, then the world is refused.
//!
//! The forest adds to `[[world.obstacles]]` (both apply: the listed ones first, drawn exactly
//! as without a forest, then the forest's), so a forest world may list none (`obstacles = []`).

use serde::{Deserialize, Serialize};

/// Most boxes a forest may have.
pub const MAX_FOREST_OBSTACLES: usize = 2000;

/// Draws per forest box before a world whose start or goal it keeps covering is refused.
pub const MAX_FOREST_DRAWS: usize = 100;

/// `[world.forest]` (see the module doc). Every default is in the `Default` impl.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForestConfig {
    /// Boxes per episode, 0 to [`MAX_FOREST_OBSTACLES`].
    pub count: usize,
    /// Share of them on trefoils, [0, 1]; `round(count × share)` move, the rest are pillars.
    pub moving_share: f64,
    /// Half width of the region across the line, horizontally (m, > 0).
    pub lateral_half_width_m: f64,
    /// Half width of the region across the line, vertically (m, >= 0; 0: a 2-D forest).
    pub vertical_half_width_m: f64,
    /// The region starts this far before the start along the line (m, >= 0) ...
    pub along_before_m: f64,
    /// ... and ends this far past the goal (m, >= 0).
    pub along_after_m: f64,
    /// Side of a moving cube before inflation (m).
    pub cube_side_m: f64,
    /// Size of a static pillar before inflation, world x, y, z (m).
    pub pillar_size_m: [f64; 3],
    /// UAV radius added on every side of every box (m).
    pub uav_radius_m: f64,
    /// Trefoil scale (m), drawn per cube.
    pub amplitude_m: [f64; 2],
    /// One loop of the trefoil per period (s), drawn per cube: the speed.
    pub period_s: [f64; 2],
}

impl Default for ForestConfig {
    fn default() -> Self {
        Self {
            count: 0,
            moving_share: 0.65,
            lateral_half_width_m: 5.0,
            vertical_half_width_m: 1.5,
            along_before_m: 2.0,
            along_after_m: 2.0,
            cube_side_m: 0.8,
            pillar_size_m: [0.8, 0.8, 4.0],
            uav_radius_m: 0.1,
            amplitude_m: [0.5, 1.0],
            period_s: [8.0, 12.0],
        }
    }
}

impl ForestConfig {
    /// How many of the boxes move (the first ones drawn).
    pub fn moving_count(&self) -> usize {
        ((self.count as f64 * self.moving_share).round() as usize).min(self.count)
    }

    /// The forest's one-line error, as `(field, reason)`: `max_world_m` bounds every size,
    /// `max_period_s` the periods.
    pub fn check(&self, max_world_m: f64, max_period_s: f64) -> Result<(), (String, String)> {
        let field = |name: &str| format!("world.forest.{name}");
        if self.count > MAX_FOREST_OBSTACLES {
            return Err((
                field("count"),
                format!("at most {MAX_FOREST_OBSTACLES} boxes, got {}", self.count),
            ));
        }
        if !(self.moving_share.is_finite() && (0.0..=1.0).contains(&self.moving_share)) {
            return Err((
                field("moving_share"),
                format!("must be in [0, 1], got {}", self.moving_share),
            ));
        }
        // (name, value, zero allowed)
        let sizes = [
            ("lateral_half_width_m", self.lateral_half_width_m, false),
            ("vertical_half_width_m", self.vertical_half_width_m, true),
            ("along_before_m", self.along_before_m, true),
            ("along_after_m", self.along_after_m, true),
            ("cube_side_m", self.cube_side_m, false),
            ("pillar_size_m", self.pillar_size_m[0], false),
            ("pillar_size_m", self.pillar_size_m[1], false),
            ("pillar_size_m", self.pillar_size_m[2], false),
            ("uav_radius_m", self.uav_radius_m, true),
        ];
        for (name, v, zero) in sizes {
            let above = if zero { v >= 0.0 } else { v > 0.0 };
            if !(v.is_finite() && above && v <= max_world_m) {
                let open = if zero { "[" } else { "(" };
                let shown = if name == "pillar_size_m" {
                    format!("{:?}", self.pillar_size_m)
                } else {
                    v.to_string()
                };
                return Err((
                    field(name),
                    format!("must be in {open}0, {max_world_m}] m, got {shown}"),
                ));
            }
        }
        for (name, [lo, hi], zero, max) in [
            ("amplitude_m", self.amplitude_m, true, max_world_m),
            ("period_s", self.period_s, false, max_period_s),
        ] {
            let above = if zero { lo >= 0.0 } else { lo > 0.0 };
            if !(lo.is_finite() && hi.is_finite() && above && lo <= hi && hi <= max) {
                return Err((
                    field(name),
                    format!(
                        "need a range [lo, hi] with {} lo <= hi <= {max}, got [{lo}, {hi}]",
                        if zero { "0 <=" } else { "0 <" }
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bad_setting_is_named_and_the_defaults_pass() {
        let ok = ForestConfig {
            count: 10,
            ..ForestConfig::default()
        };
        assert!(ok.check(1e4, 1e6).is_ok());
        assert_eq!(ok.moving_count(), 7);
        let bad = |f: ForestConfig| f.check(1e4, 1e6).unwrap_err().0;
        for (forest, field) in [
            (
                ForestConfig {
                    count: MAX_FOREST_OBSTACLES + 1,
                    ..ok.clone()
                },
                "world.forest.count",
            ),
            (
                ForestConfig {
                    moving_share: f64::NAN,
                    ..ok.clone()
                },
                "world.forest.moving_share",
            ),
            (
                ForestConfig {
                    moving_share: 1.5,
                    ..ok.clone()
                },
                "world.forest.moving_share",
            ),
            (
                ForestConfig {
                    lateral_half_width_m: 0.0,
                    ..ok.clone()
                },
                "world.forest.lateral_half_width_m",
            ),
            (
                ForestConfig {
                    vertical_half_width_m: -1.0,
                    ..ok.clone()
                },
                "world.forest.vertical_half_width_m",
            ),
            (
                ForestConfig {
                    pillar_size_m: [0.8, 0.0, 4.0],
                    ..ok.clone()
                },
                "world.forest.pillar_size_m",
            ),
            (
                ForestConfig {
                    period_s: [8.0, 4.0],
                    ..ok.clone()
                },
                "world.forest.period_s",
            ),
            (
                ForestConfig {
                    amplitude_m: [-0.1, 1.0],
                    ..ok.clone()
                },
                "world.forest.amplitude_m",
            ),
        ] {
            assert_eq!(bad(forest), field);
        }
        let all = ForestConfig {
            moving_share: 1.0,
            ..ok.clone()
        };
        assert_eq!(all.moving_count(), 10);
        let none = ForestConfig {
            moving_share: 0.0,
            ..ok
        };
        assert_eq!(none.moving_count(), 0);
    }
}
