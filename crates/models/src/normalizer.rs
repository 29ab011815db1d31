//! Fixed per-block affine maps between physical units and the network's roughly [-1, 1] space.
//!
//! `normalised = (physical - offset) / half_range`. One position map (per-axis offset, one
//! scalar half range) serves the goal, the obstacle control points and the action's position
//! control points, so that overwriting q7 with the goal is exact in normalised space.
//! The defaults cover the training distribution (SPEC §1): goals 2–4 m ahead along +x, the
//! OOD goal at 6 m still inside [-1, 1] on x; |v0| ≤ 1.25 m/s; |a0| ≤ 1.65 m/s²;
//! |yaw rate| ≤ 5 rad/s; box about 1 m; yaw within ±π; t_final in 0–6 s.

use serde::{Deserialize, Serialize};

use crate::error::ModelError;
use crate::layout::*;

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
            yaw_half_range_rad: std::f32::consts::PI,
            t_final_offset_s: 3.0,
            t_final_half_range_s: 3.0,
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

    /// (offset, half range) for each action index.
    fn action_map(&self, index: usize) -> (f32, f32) {
        match index {
            i if i < ACT_YAW => (self.position_offset_m[i % 3], self.position_half_range_m),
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

    /// Normalises one or more actions in place (a multiple of 22 values, row-major).
    pub fn normalize_action_in_place(&self, actions: &mut [f32]) -> Result<(), ModelError> {
        if actions.len() % ACTION_DIM != 0 {
            return Err(ModelError::input(
                "action",
                format!("length {} is not a multiple of {ACTION_DIM}", actions.len()),
            ));
        }
        for (i, v) in actions.iter_mut().enumerate() {
            let (o, s) = self.action_map(i % ACTION_DIM);
            *v = (*v - o) / s;
        }
        Ok(())
    }

    /// Maps one or more normalised actions back to physical units in place.
    pub fn denormalize_action_in_place(&self, actions: &mut [f32]) -> Result<(), ModelError> {
        if actions.len() % ACTION_DIM != 0 {
            return Err(ModelError::input(
                "action",
                format!("length {} is not a multiple of {ACTION_DIM}", actions.len()),
            ));
        }
        for (i, v) in actions.iter_mut().enumerate() {
            let (o, s) = self.action_map(i % ACTION_DIM);
            *v = *v * s + o;
        }
        Ok(())
    }

    /// Normalises actions (a multiple of 22 physical values).
    pub fn normalize_action(&self, actions: &[f32]) -> Result<Vec<f32>, ModelError> {
        let mut out = actions.to_vec();
        self.normalize_action_in_place(&mut out)?;
        Ok(out)
    }

    /// Maps normalised actions back to physical units.
    pub fn denormalize_action(&self, actions: &[f32]) -> Result<Vec<f32>, ModelError> {
        let mut out = actions.to_vec();
        self.denormalize_action_in_place(&mut out)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_and_final_position_share_one_map() {
        let n = Normalizer::default();
        let mut obs = vec![0.0; OBSERVATION_DIM];
        obs[OBS_GOAL..OBS_GOAL + 3].copy_from_slice(&[3.1, -0.7, 0.4]);
        let mut act = vec![0.0; ACTION_DIM];
        act[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3].copy_from_slice(&[3.1, -0.7, 0.4]);
        let on = n.normalize_observation(&obs).unwrap();
        let an = n.normalize_action(&act).unwrap();
        assert_eq!(
            &on[OBS_GOAL..OBS_GOAL + 3],
            &an[ACT_FINAL_POSITION..ACT_FINAL_POSITION + 3]
        );
    }

    #[test]
    fn action_round_trip_and_range() {
        let n = Normalizer::default();
        let mut act: Vec<f32> = (0..2 * ACTION_DIM)
            .map(|i| (i as f32 * 0.37).sin() * 2.0 + 1.0)
            .collect();
        act[ACT_T_FINAL] = 2.5;
        let back = n
            .denormalize_action(&n.normalize_action(&act).unwrap())
            .unwrap();
        for (a, b) in act.iter().zip(&back) {
            assert!((a - b).abs() < 1e-5);
        }
        // ID goals (2–4 m) and the OOD goal (6 m) stay in [-1, 1].
        for x in [2.0, 4.0, 6.0] {
            assert!(n.normalize_position([x, 0.0, 0.0])[0].abs() <= 1.0);
        }
        assert!(n.normalize_action(&act[..5]).is_err());
    }
}
