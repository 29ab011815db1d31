//! Fixed per-block affine maps between physical units and the network's roughly [-1, 1] space.
//!
//! `normalised = (physical - offset) / half_range`. One position map (per-axis offset, one
//! scalar half range) serves the goal and the obstacle control points. The action's free
//! position control points q3..q7 are mapped in one of two frames ([`ActionPositionFrame`]):
//! `absolute` uses the same position map (overwriting q7 with the goal is exact because both
//! share it); `goal_line` subtracts each point's place on the straight line from the start to
//! the goal first and scales the residual by its own, smaller half range, so q7 = goal is a
//! residual of exactly zero and goal conditioning stays exact.
//! The defaults cover the training distribution (docs/scenarios.md#id-in-distribution): goals 2–4 m ahead along +x, the
//! OOD goal at 6 m still inside [-1, 1] on x; |v0| ≤ 1.25 m/s; |a0| ≤ 1.65 m/s²;
//! |yaw rate| ≤ 5 rad/s; box about 1 m; t_final in 0–6 s; yaw within ±1.5π: the expert's
//! yaw is continuous (never wrapped) and, following the obstacle past the agent, reaches
//! 4.34 rad in the shipped data set (16 % of its yaw control points lie beyond ±π). A DDPM
//! clips its x̂0 estimate to ±1, so training refuses a range that leaves the data outside.

use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::layout::*;

/// How the action's free position control points are expressed before scaling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionPositionFrame {
    /// Agent-frame positions, through the observation's position map.
    #[default]
    Absolute,
    /// Each free point minus `s_i · goal` (its place on the start–goal line, `s_i` the point's
    /// Greville abscissa, 1 for q7), divided by `position_residual_half_range_m`.
    GoalLine,
}

/// Fraction of the start–goal line at which each free position control point q3..q7 sits on a
/// straight, uniformly parametrised 7-segment cubic: the Greville abscissae 2/7..5/7, and 1 for
/// q7 (= q8 = q9 = the goal).
pub const GOAL_LINE_FRACTIONS: [f32; FREE_POSITION_POINTS] =
    [2.0 / 7.0, 3.0 / 7.0, 4.0 / 7.0, 5.0 / 7.0, 1.0];

/// One block of the action and the normaliser field that scales it ([`Normalizer::action_blocks`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ActionBlock {
    /// Indices of the block in a 22-value action.
    pub indices: std::ops::Range<usize>,
    /// The normaliser field (dotted) holding its half range.
    pub half_range_field: &'static str,
    /// Its half range, in `unit`.
    pub half_range: f32,
    pub unit: &'static str,
}

/// The normalisation constants, stored in every checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Normalizer {
    /// Position offset per axis (m), subtracted before scaling.
    pub position_offset_m: [f32; 3],
    /// Position half range (m), the same for all three axes.
    pub position_half_range_m: f32,
    /// Velocity half range (m/s).
    pub velocity_half_range_m_per_s: f32,
    /// Acceleration half range (m/s²).
    pub acceleration_half_range_m_per_s2: f32,
    /// Yaw-rate half range (rad/s).
    pub yaw_rate_half_range_rad_per_s: f32,
    /// Inflated box size offset (m).
    pub box_size_offset_m: f32,
    /// Inflated box size half range (m).
    pub box_size_half_range_m: f32,
    /// Yaw control point half range (rad).
    pub yaw_half_range_rad: f32,
    /// t_final offset (s).
    pub t_final_offset_s: f32,
    /// t_final half range (s).
    pub t_final_half_range_s: f32,
    /// Frame of the action's free position control points (checkpoints written before this
    /// field existed read as `absolute`).
    pub action_position_frame: ActionPositionFrame,
    /// Half range (m) of a position residual in the `goal_line` frame (unused by `absolute`).
    pub position_residual_half_range_m: f32,
}

impl Default for Normalizer {
    fn default() -> Self {
        Self {
            position_offset_m: [2.5, 0.0, 0.0],
            position_half_range_m: 3.75,
            velocity_half_range_m_per_s: 1.25,
            acceleration_half_range_m_per_s2: 1.65,
            yaw_rate_half_range_rad_per_s: 5.0,
            box_size_offset_m: 1.0,
            box_size_half_range_m: 0.5,
            yaw_half_range_rad: 1.5 * std::f32::consts::PI,
            t_final_offset_s: 3.0,
            t_final_half_range_s: 3.0,
            action_position_frame: ActionPositionFrame::Absolute,
            position_residual_half_range_m: 2.0,
        }
    }
}

fn check_len(what: &str, got: usize, want: usize) -> Result<(), ModelError> {
    if got != want {
        return Err(ModelError::input(
            what,
            format!("expected {want} values, got {got}"),
        ));
    }
    Ok(())
}

impl Normalizer {
    /// Checks that every half range is finite and positive and every offset finite.
    pub fn validate(&self) -> Result<(), ModelError> {
        let ranges = [
            (
                "normalizer.position_half_range_m",
                self.position_half_range_m,
            ),
            (
                "normalizer.velocity_half_range_m_per_s",
                self.velocity_half_range_m_per_s,
            ),
            (
                "normalizer.acceleration_half_range_m_per_s2",
                self.acceleration_half_range_m_per_s2,
            ),
            (
                "normalizer.yaw_rate_half_range_rad_per_s",
                self.yaw_rate_half_range_rad_per_s,
            ),
            (
                "normalizer.box_size_half_range_m",
                self.box_size_half_range_m,
            ),
            ("normalizer.yaw_half_range_rad", self.yaw_half_range_rad),
            ("normalizer.t_final_half_range_s", self.t_final_half_range_s),
            (
                "normalizer.position_residual_half_range_m",
                self.position_residual_half_range_m,
            ),
        ];
        for (field, value) in ranges {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError::config(
                    field,
                    format!("must be finite and > 0, got {value}"),
                ));
            }
        }
        let offsets = [
            self.position_offset_m[0],
            self.position_offset_m[1],
            self.position_offset_m[2],
            self.box_size_offset_m,
            self.t_final_offset_s,
        ];
        if offsets.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::config("normalizer offsets", "must be finite"));
        }
        Ok(())
    }

    /// Normalises one position (m) into network space.
    pub fn normalize_position(&self, p: [f32; 3]) -> [f32; 3] {
        let s = self.position_half_range_m;
        let o = self.position_offset_m;
        [(p[0] - o[0]) / s, (p[1] - o[1]) / s, (p[2] - o[2]) / s]
    }

    /// Maps a normalised position back to metres.
    pub fn denormalize_position(&self, p: [f32; 3]) -> [f32; 3] {
        let s = self.position_half_range_m;
        let o = self.position_offset_m;
        [p[0] * s + o[0], p[1] * s + o[1], p[2] * s + o[2]]
    }

    /// Normalises a t_final (s).
    pub fn normalize_t_final(&self, t_final_s: f32) -> f32 {
        (t_final_s - self.t_final_offset_s) / self.t_final_half_range_s
    }

    /// Maps a normalised t_final back to seconds.
    pub fn denormalize_t_final(&self, t_final_normalized: f32) -> f32 {
        t_final_normalized * self.t_final_half_range_s + self.t_final_offset_s
    }

    /// (offset, half range) for each observation index.
    fn observation_map(&self, index: usize) -> (f32, f32) {
        match index {
            i if i < OBS_ACCELERATION => (0.0, self.velocity_half_range_m_per_s),
            i if i < OBS_YAW_RATE => (0.0, self.acceleration_half_range_m_per_s2),
            i if i < OBS_GOAL => (0.0, self.yaw_rate_half_range_rad_per_s),
            i if i < OBS_BOX_SIZE => {
                let axis = (i - OBS_GOAL) % 3;
                (self.position_offset_m[axis], self.position_half_range_m)
            }
            _ => (self.box_size_offset_m, self.box_size_half_range_m),
        }
    }

    /// The action's three blocks (free positions, free yaw, t_final), each with the field
    /// that scales it and its half range, in the frame this normaliser uses.
    pub fn action_blocks(&self) -> [ActionBlock; 3] {
        let (position_field, position_half_range) = match self.action_position_frame {
            ActionPositionFrame::Absolute => (
                "normalizer.position_half_range_m",
                self.position_half_range_m,
            ),
            ActionPositionFrame::GoalLine => (
                "normalizer.position_residual_half_range_m",
                self.position_residual_half_range_m,
            ),
        };
        [
            ActionBlock {
                indices: ACT_POSITION..ACT_YAW,
                half_range_field: position_field,
                half_range: position_half_range,
                unit: "m",
            },
            ActionBlock {
                indices: ACT_YAW..ACT_T_FINAL,
                half_range_field: "normalizer.yaw_half_range_rad",
                half_range: self.yaw_half_range_rad,
                unit: "rad",
            },
            ActionBlock {
                indices: ACT_T_FINAL..ACTION_DIM,
                half_range_field: "normalizer.t_final_half_range_s",
                half_range: self.t_final_half_range_s,
                unit: "s",
            },
        ]
    }

    /// (offset, half range) for each action index, given the goal (m) of the query.
    fn action_map(&self, index: usize, goal_m: [f32; 3]) -> (f32, f32) {
        match index {
            i if i < ACT_YAW => match self.action_position_frame {
                ActionPositionFrame::Absolute => {
                    (self.position_offset_m[i % 3], self.position_half_range_m)
                }
                ActionPositionFrame::GoalLine => (
                    GOAL_LINE_FRACTIONS[i / 3] * goal_m[i % 3],
                    self.position_residual_half_range_m,
                ),
            },
            i if i < ACT_T_FINAL => (0.0, self.yaw_half_range_rad),
            _ => (self.t_final_offset_s, self.t_final_half_range_s),
        }
    }

    /// Normalises an observation in place (43 values).
    pub fn normalize_observation_in_place(
        &self,
        observation: &mut [f32],
    ) -> Result<(), ModelError> {
        check_len("observation", observation.len(), OBSERVATION_DIM)?;
        for (i, v) in observation.iter_mut().enumerate() {
            let (o, s) = self.observation_map(i);
            *v = (*v - o) / s;
        }
        Ok(())
    }

    /// Normalises an observation (43 physical values).
    pub fn normalize_observation(&self, observation: &[f32]) -> Result<Vec<f32>, ModelError> {
        let mut out = observation.to_vec();
        self.normalize_observation_in_place(&mut out)?;
        Ok(out)
    }

    /// Applies `f(value, offset, half_range)` to every value of one or more actions of one
    /// query (goal in m), after checking the length is a multiple of 22.
    fn map_actions_in_place(
        &self,
        actions: &mut [f32],
        goal_m: [f32; 3],
        f: impl Fn(f32, f32, f32) -> f32,
    ) -> Result<(), ModelError> {
        if !actions.len().is_multiple_of(ACTION_DIM) {
            return Err(ModelError::input(
                "action",
                format!("length {} is not a multiple of {ACTION_DIM}", actions.len()),
            ));
        }
        for (i, v) in actions.iter_mut().enumerate() {
            let (o, s) = self.action_map(i % ACTION_DIM, goal_m);
            *v = f(*v, o, s);
        }
        Ok(())
    }

    /// Normalises one or more actions of one query (goal in m, agent frame) in place (a
    /// multiple of 22 values, row-major).
    pub fn normalize_action_in_place(
        &self,
        actions: &mut [f32],
        goal_m: [f32; 3],
    ) -> Result<(), ModelError> {
        self.map_actions_in_place(actions, goal_m, |v, o, s| (v - o) / s)
    }

    /// Maps one or more normalised actions of one query (goal in m) back to physical units in
    /// place.
    pub fn denormalize_action_in_place(
        &self,
        actions: &mut [f32],
        goal_m: [f32; 3],
    ) -> Result<(), ModelError> {
        self.map_actions_in_place(actions, goal_m, |v, o, s| v * s + o)
    }

    /// Normalises actions of one query (a multiple of 22 physical values; goal in m).
    pub fn normalize_action(
        &self,
        actions: &[f32],
        goal_m: [f32; 3],
    ) -> Result<Vec<f32>, ModelError> {
        let mut out = actions.to_vec();
        self.normalize_action_in_place(&mut out, goal_m)?;
        Ok(out)
    }

    /// Maps normalised actions of one query (goal in m) back to physical units.
    pub fn denormalize_action(
        &self,
        actions: &[f32],
        goal_m: [f32; 3],
    ) -> Result<Vec<f32>, ModelError> {
        let mut out = actions.to_vec();
        self.denormalize_action_in_place(&mut out, goal_m)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn goal_line() -> Normalizer {
        Normalizer {
            action_position_frame: ActionPositionFrame::GoalLine,
            ..Normalizer::default()
        }
    }

    #[test]
    fn goal_and_final_position_share_one_map() {
        let n = Normalizer::default();
        let goal = [3.1, -0.7, 0.4];
        let mut obs = vec![0.0; OBSERVATION_DIM];
        obs[OBS_GOAL..OBS_GOAL + 3].copy_from_slice(&goal);
        let mut act = vec![0.0; ACTION_DIM];
        act[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3].copy_from_slice(&goal);
        let on = n.normalize_observation(&obs).unwrap();
        let an = n.normalize_action(&act, goal).unwrap();
        assert_eq!(
            &on[OBS_GOAL..OBS_GOAL + 3],
            &an[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3]
        );
    }

    #[test]
    fn goal_line_frame_maps_the_goal_to_a_zero_residual_and_the_line_to_zero() {
        let n = goal_line();
        let goal = [3.1f32, -0.7, 0.4];
        let mut act = vec![0.0; ACTION_DIM];
        for (k, s) in GOAL_LINE_FRACTIONS.iter().enumerate() {
            for axis in 0..3 {
                act[ACT_POSITION + 3 * k + axis] = s * goal[axis];
            }
        }
        let an = n.normalize_action(&act, goal).unwrap();
        assert!(an[..ACT_YAW].iter().all(|v| *v == 0.0), "{an:?}");
        // Overwriting q7 with the goal in metres is a residual of exactly zero.
        assert_eq!(&an[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3], &[0.0; 3]);
        // A residual of 0.3 m on q4.y is 0.3 / half range, whatever the goal.
        act[ACT_POSITION + 3 + 1] += 0.3;
        let an = n.normalize_action(&act, goal).unwrap();
        let expected = 0.3 / n.position_residual_half_range_m;
        assert!((an[ACT_POSITION + 4] - expected).abs() < 1e-6);
    }

    #[test]
    fn checkpoints_without_the_frame_read_as_absolute() {
        let mut json = serde_json::to_value(Normalizer::default()).unwrap();
        let map = json.as_object_mut().unwrap();
        map.remove("action_position_frame");
        map.remove("position_residual_half_range_m");
        let n: Normalizer = serde_json::from_value(json).unwrap();
        assert_eq!(n.action_position_frame, ActionPositionFrame::Absolute);
        let frame: Normalizer =
            serde_json::from_str(r#"{"action_position_frame": "goal_line"}"#).unwrap();
        assert_eq!(frame.action_position_frame, ActionPositionFrame::GoalLine);
    }

    #[test]
    fn action_blocks_tile_the_action_and_name_the_frames_position_range() {
        for (n, field) in [
            (Normalizer::default(), "normalizer.position_half_range_m"),
            (goal_line(), "normalizer.position_residual_half_range_m"),
        ] {
            let blocks = n.action_blocks();
            assert_eq!(blocks[0].indices.start, 0);
            assert_eq!(blocks[2].indices.end, ACTION_DIM);
            assert!(blocks
                .windows(2)
                .all(|w| w[0].indices.end == w[1].indices.start));
            assert_eq!(blocks[0].half_range_field, field);
            // each block's half range is the one action_map scales that block by
            for block in &blocks {
                for i in block.indices.clone() {
                    assert_eq!(n.action_map(i, [0.0; 3]).1, block.half_range);
                }
            }
        }
    }

    #[test]
    fn bad_residual_range_is_named() {
        let n = Normalizer {
            position_residual_half_range_m: 0.0,
            ..goal_line()
        };
        let err = n.validate().unwrap_err().to_string();
        assert!(err.contains("position_residual_half_range_m"), "{err}");
    }

    proptest! {
        #[test]
        fn action_round_trip_in_both_frames(
            values in proptest::collection::vec(-3.0f32..3.0, 2 * ACTION_DIM),
            goal in proptest::array::uniform3(-6.0f32..6.0),
            frame_is_goal_line in any::<bool>(),
        ) {
            let n = if frame_is_goal_line { goal_line() } else { Normalizer::default() };
            let back = n
                .denormalize_action(&n.normalize_action(&values, goal).unwrap(), goal)
                .unwrap();
            for (a, b) in values.iter().zip(&back) {
                prop_assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn action_range_and_length() {
        let n = Normalizer::default();
        // ID goals (2–4 m) and the OOD goal (6 m) stay in [-1, 1].
        for x in [2.0, 4.0, 6.0] {
            assert!(n.normalize_position([x, 0.0, 0.0])[0].abs() <= 1.0);
        }
        assert!(n.normalize_action(&[0.0; 5], [0.0; 3]).is_err());
        assert!(n.denormalize_action(&[0.0; 23], [0.0; 3]).is_err());
    }
}
