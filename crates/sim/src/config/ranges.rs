//! The simulation config's ranges: the caps every number of a config is held to (documented
//! in docs/formats.md, "Valid ranges") and [`SimConfig::validate`], which checks them at
//! load, before anything is allocated or run for them.

use std::path::Path;

use nalgebra::Vector3;

use super::*;

/// Most episodes per row a run may be asked for (`episodes`, `--episodes`, Python's
/// `episodes=`).
pub const MAX_EPISODES: usize = 100_000;

/// Longest episode: `loop.timeout_s` at most this (s).
pub const MAX_TIMEOUT_S: f64 = 3600.0;

/// Most replanning instants per episode: `loop.timeout_s / loop.period_s` at most this.
pub const MAX_REPLANS: f64 = 100_000.0;

/// Most samples of the flight metrics per episode: `loop.timeout_s / loop.sample_period_s` at
/// most this.
pub const MAX_SAMPLES: f64 = 1_000_000.0;

/// Most segments of an obstacle's whole-episode path: `(loop.timeout_s + 11 s) /
/// loop.path_segment_s` at most this (the fit solves a dense system of that size).
pub const MAX_PATH_SEGMENTS: f64 = 2_000.0;

/// Most steps a blocked local goal is moved back by: `loop.local_goal_m /
/// loop.goal_backoff_step_m` at most this.
pub const MAX_BACKOFF_STEPS: f64 = 10_000.0;

/// The world size: every position, side, offset and amplitude of a config at most this in
/// magnitude (m), as a scenario file's coordinates.
pub const MAX_WORLD_M: f64 = cgd_scenario::file::MAX_COORDINATE_M;

/// Longest obstacle period (s).
pub const MAX_OBSTACLE_PERIOD_S: f64 = 1e6;

/// Most `[[world.obstacles]]` entries in a world (a `[world.forest]` adds up to
/// [`MAX_FOREST_OBSTACLES`]).
pub const MAX_OBSTACLES: usize = 100;

/// `episodes` when it is in `1..=MAX_EPISODES`, else why not.
pub fn checked_episodes(episodes: usize) -> Result<usize, String> {
    if episodes == 0 || episodes > MAX_EPISODES {
        return Err(format!("must be in 1..={MAX_EPISODES}, got {episodes}"));
    }
    Ok(episodes)
}

impl SimConfig {
    /// Checks every number (the worlds themselves are checked when drawn).
    pub fn validate(&self, path: &Path) -> Result<(), SimError> {
        let bad = |field: &str, reason: String| SimError::Config {
            path: path.to_path_buf(),
            field: field.to_string(),
            reason,
        };
        let within = |field: &str, v: f64, lo_open: bool, lo: f64, hi: f64| {
            let above = if lo_open { v > lo } else { v >= lo };
            if v.is_finite() && above && v <= hi {
                Ok(())
            } else {
                let open = if lo_open { "(" } else { "[" };
                Err(bad(field, format!("must be in {open}{lo}, {hi}], got {v}")))
            }
        };
        let ratio = |field: &str, what: &str, count: f64, cap: f64| {
            if count <= cap {
                Ok(())
            } else {
                Err(bad(
                    field,
                    format!("{what} = {count:.0} exceeds the {cap:.0} an episode may have"),
                ))
            }
        };
        checked_episodes(self.episodes).map_err(|e| bad("episodes", e))?;
        if self.seed.checked_add(self.episodes as u64).is_none() {
            return Err(bad(
                "seed",
                format!(
                    "seed {} + {} episodes overflows 2^64",
                    self.seed, self.episodes
                ),
            ));
        }
        let l = &self.loop_;
        within("loop.timeout_s", l.timeout_s, true, 0.0, MAX_TIMEOUT_S)?;
        within("loop.period_s", l.period_s, true, 0.0, l.timeout_s)?;
        ratio(
            "loop.period_s",
            "loop.timeout_s / loop.period_s (replanning instants)",
            l.timeout_s / l.period_s,
            MAX_REPLANS,
        )?;
        within(
            "loop.local_goal_m",
            l.local_goal_m,
            true,
            0.0,
            MAX_GOAL_DISTANCE_M,
        )?;
        within(
            "loop.goal_tolerance_m",
            l.goal_tolerance_m,
            true,
            0.0,
            MAX_WORLD_M,
        )?;
        within(
            "loop.goal_speed_m_s",
            l.goal_speed_m_s,
            true,
            0.0,
            MAX_LIMITS.velocity,
        )?;
        within(
            "loop.goal_backoff_step_m",
            l.goal_backoff_step_m,
            true,
            0.0,
            MAX_WORLD_M,
        )?;
        ratio(
            "loop.goal_backoff_step_m",
            "loop.local_goal_m / loop.goal_backoff_step_m (back-off steps)",
            l.local_goal_m / l.goal_backoff_step_m,
            MAX_BACKOFF_STEPS,
        )?;
        let episode_s = l.timeout_s + PREDICTION_HORIZON_S + 1.0;
        within(
            "loop.path_segment_s",
            l.path_segment_s,
            true,
            0.0,
            episode_s,
        )?;
        ratio(
            "loop.path_segment_s",
            "(loop.timeout_s + 11 s) / loop.path_segment_s (path segments)",
            episode_s / l.path_segment_s,
            MAX_PATH_SEGMENTS,
        )?;
        within(
            "loop.sample_period_s",
            l.sample_period_s,
            true,
            0.0,
            l.timeout_s,
        )?;
        ratio(
            "loop.sample_period_s",
            "loop.timeout_s / loop.sample_period_s (metric samples)",
            l.timeout_s / l.sample_period_s,
            MAX_SAMPLES,
        )?;
        within(
            "loop.stuck_after_s",
            l.stuck_after_s,
            true,
            0.0,
            MAX_TIMEOUT_S,
        )?;
        within(
            "loop.stuck_radius_m",
            l.stuck_radius_m,
            false,
            0.0,
            MAX_WORLD_M,
        )?;
        let tracking = l.tracking.clone().unwrap_or_default();
        let tracked = l.prediction == Prediction::Tracked;
        tracking
            .check(tracked)
            .map_err(|(f, reason)| bad(f, reason))?;
        if !(l.hover_horizon_s.is_finite()
            && l.hover_horizon_s > 0.0
            && l.hover_horizon_s <= PREDICTION_HORIZON_S)
        {
            return Err(bad(
                "loop.hover_horizon_s",
                format!(
                    "must be in (0, {PREDICTION_HORIZON_S}] s (the prediction horizon), got {}",
                    l.hover_horizon_s
                ),
            ));
        }
        if l.detour_angles_deg.len() > 8
            || l.detour_angles_deg
                .iter()
                .any(|a| !(a.is_finite() && *a > 0.0 && *a <= 180.0))
        {
            return Err(bad(
                "loop.detour_angles_deg",
                format!(
                    "give at most 8 angles, each in (0, 180] deg, got {:?}",
                    l.detour_angles_deg
                ),
            ));
        }
        if let Some(growth) = &l.growth {
            growth
                .check(tracked)
                .map_err(|(f, reason)| bad(f, reason))?;
        }
        let w = &self.world;
        for (field, v) in [("world.start", w.start), ("world.goal", w.goal)] {
            if !v.iter().all(|x| x.is_finite() && x.abs() <= MAX_WORLD_M) {
                return Err(bad(
                    field,
                    format!(
                        "every coordinate must be finite and within ±{MAX_WORLD_M} m, got {v:?}"
                    ),
                ));
            }
        }
        if w.start_yaw_rad.is_nan() || w.start_yaw_rad.abs() > std::f64::consts::TAU {
            return Err(bad(
                "world.start_yaw_rad",
                format!("must be within ±2π, got {}", w.start_yaw_rad),
            ));
        }
        let m = MAX_LIMITS;
        within(
            "world.limits.velocity",
            w.limits.velocity,
            true,
            0.0,
            m.velocity,
        )?;
        within(
            "world.limits.acceleration",
            w.limits.acceleration,
            true,
            0.0,
            m.acceleration,
        )?;
        within("world.limits.jerk", w.limits.jerk, true, 0.0, m.jerk)?;
        within(
            "world.limits.yaw_rate",
            w.limits.yaw_rate,
            true,
            0.0,
            m.yaw_rate,
        )?;
        let forest_count = w.forest.as_ref().map_or(0, |f| f.count);
        if w.obstacles.len() > MAX_OBSTACLES || w.obstacles.len() + forest_count == 0 {
            return Err(bad(
                "world.obstacles",
                format!(
                    "give 1 to {MAX_OBSTACLES} [[world.obstacles]] entries (or a [world.forest] with count >= 1), got {}",
                    w.obstacles.len()
                ),
            ));
        }
        if let Some(forest) = &w.forest {
            forest
                .check(MAX_WORLD_M, MAX_OBSTACLE_PERIOD_S)
                .map_err(|(f, reason)| bad(&f, reason))?;
        }
        let apart = (Vector3::from(w.goal) - Vector3::from(w.start)).norm();
        if apart <= l.goal_tolerance_m {
            return Err(bad(
                "world.goal",
                format!(
                    "{apart} m from the start, within loop.goal_tolerance_m = {} m: nothing to fly",
                    l.goal_tolerance_m
                ),
            ));
        }
        for (i, o) in w.obstacles.iter().enumerate() {
            let field = |name: &str| format!("world.obstacles[{i}].{name}");
            if o.families.is_empty() {
                return Err(bad(&field("families"), "list at least one family".into()));
            }
            // (name, range, lo exclusive, largest hi)
            let ranges = [
                ("side_m", o.side_m, true, MAX_WORLD_M),
                ("crossing_fraction", o.crossing_fraction, false, 1.0),
                ("crossing_offset_m", o.crossing_offset_m, false, MAX_WORLD_M),
                ("crossing_time_s", o.crossing_time_s, false, MAX_TIMEOUT_S),
                ("amplitude_m", o.amplitude_m, false, MAX_WORLD_M),
                ("period_s", o.period_s, true, MAX_OBSTACLE_PERIOD_S),
            ];
            for (name, [lo, hi], strictly_positive, max) in ranges {
                let ok = lo.is_finite()
                    && hi.is_finite()
                    && lo <= hi
                    && hi <= max
                    && if strictly_positive {
                        lo > 0.0
                    } else {
                        lo >= 0.0
                    };
                if !ok {
                    return Err(bad(
                        &field(name),
                        format!(
                            "need a range [lo, hi] with {} lo <= hi <= {max}, got [{lo}, {hi}]",
                            if strictly_positive { "0 <" } else { "0 <=" }
                        ),
                    ));
                }
            }
            within(
                &field("uav_radius_m"),
                o.uav_radius_m,
                false,
                0.0,
                MAX_WORLD_M,
            )?;
        }
        if self.rows.is_empty() {
            return Err(bad("rows", "at least one [[rows]] entry is needed".into()));
        }
        if let Some(e) = &self.expert {
            e.validate().map_err(|e| bad("expert", e.to_string()))?;
        }
        if let Some(s) = &self.sampler {
            s.validate().map_err(|e| bad("sampler", e.to_string()))?;
        }
        for (i, row) in self.rows.iter().enumerate() {
            if let RowConfig::Student {
                checkpoint,
                modules,
                start_step,
                rollouts,
                ..
            } = row
            {
                let field = |name: &str| format!("rows[{i}].{name}");
                modules
                    .parse::<ModuleSet>()
                    .map_err(|e| bad(&field("modules"), e))?;
                if *start_step == Some(0) {
                    return Err(bad(
                        &field("start_step"),
                        "denoising steps are numbered from 1".into(),
                    ));
                }
                if let Some(n) = rollouts.filter(|n| *n == 0 || *n > MAX_ROLLOUTS) {
                    return Err(bad(
                        &field("rollouts"),
                        format!("must be in 1..={MAX_ROLLOUTS}, got {n}"),
                    ));
                }
                if let Err(e) = cgd_models::CheckpointSource::resolve(checkpoint) {
                    return Err(bad(&field("checkpoint"), e.to_string()));
                }
            }
        }
        Ok(())
    }
}
