//! `[loop.growth]`: how the predicted boxes grow with the prediction's age
//! ([`cgd_scenario::Growth`]). Two sources add up: bounds on how far an obstacle may stray
//! from its predicted path (a per-axis speed and acceleration, counted from the instant the
//! prediction extrapolates: around a prediction exact at that instant — constant velocity
//! observes the centre and its velocity — a box grown by an acceleration bound holds an
//! obstacle that keeps it, within the 10 s prediction horizon), and, for
//! `prediction = "tracked"`, `n_sigma` times the Kalman filter's forecast of its own 1σ (a
//! quadratic bound of it, [`crate::predict::kalman::sigma_bound`]). Without the table no box
//! grows.

use cgd_scenario::Growth;
use serde::{Deserialize, Serialize};

/// The largest growth speed (m/s), acceleration (m/s²) and σ multiple a run may ask for.
pub const MAX_GROWTH_SPEED_M_S: f64 = 100.0;
pub const MAX_GROWTH_ACCELERATION_M_S2: f64 = 1000.0;
pub const MAX_N_SIGMA: f64 = 10.0;

/// `[loop.growth]` (see the module doc).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrowthConfig {
    /// How fast, per axis, an obstacle may stray from its predicted path (m/s): each half side
    /// grows by this times the prediction's age.
    pub speed_m_s: f64,
    /// The same for an acceleration bound (m/s²): each half side grows by ½ a τ².
    pub acceleration_m_s2: f64,
    /// `tracked` only: each half side also grows by this many of the filter's forecast 1σ.
    pub n_sigma: f64,
}

impl GrowthConfig {
    /// The bounds' growth (the same on every axis).
    pub fn bounds(&self) -> Growth {
        Growth::uniform(self.speed_m_s, self.acceleration_m_s2)
    }

    /// The one-line error of these settings, as `(field, reason)`; `tracked` says whether the
    /// run predicts with a filter (`n_sigma` needs one).
    pub fn check(&self, tracked: bool) -> Result<(), (&'static str, String)> {
        for (field, v, most) in [
            (
                "loop.growth.speed_m_s",
                self.speed_m_s,
                MAX_GROWTH_SPEED_M_S,
            ),
            (
                "loop.growth.acceleration_m_s2",
                self.acceleration_m_s2,
                MAX_GROWTH_ACCELERATION_M_S2,
            ),
            ("loop.growth.n_sigma", self.n_sigma, MAX_N_SIGMA),
        ] {
            if !(v.is_finite() && (0.0..=most).contains(&v)) {
                return Err((field, format!("must be in [0, {most}], got {v}")));
            }
        }
        if self.n_sigma > 0.0 && !tracked {
            return Err((
                "loop.growth.n_sigma",
                "a σ growth needs prediction = \"tracked\" (a filter's covariance)".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bad_setting_is_named() {
        assert!(GrowthConfig::default().check(false).is_ok());
        let bad = |g: GrowthConfig, tracked: bool| g.check(tracked).unwrap_err().0;
        let speed = GrowthConfig {
            speed_m_s: -0.1,
            ..GrowthConfig::default()
        };
        assert_eq!(bad(speed, true), "loop.growth.speed_m_s");
        let nan = GrowthConfig {
            acceleration_m_s2: f64::NAN,
            ..GrowthConfig::default()
        };
        assert_eq!(bad(nan, true), "loop.growth.acceleration_m_s2");
        let sigma = GrowthConfig {
            n_sigma: 2.0,
            ..GrowthConfig::default()
        };
        assert!(sigma.check(true).is_ok());
        assert_eq!(bad(sigma, false), "loop.growth.n_sigma");
        let huge = GrowthConfig {
            n_sigma: 11.0,
            ..GrowthConfig::default()
        };
        assert_eq!(bad(huge, true), "loop.growth.n_sigma");
    }
}
