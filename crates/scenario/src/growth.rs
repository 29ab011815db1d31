//! How an obstacle's box grows with the age of its prediction ([`Growth`]): the one definition
//! every consumer uses (the exact collision test, the separating planes and certificates, the
//! expert, the collision guide, the safe QP, `cgd check` and the students' observation).
//!
//! An obstacle's half side on axis `i` at `τ` seconds after planning time is
//! `h_i(τ) = inflated_size_i / 2 + speed_m_s_i τ + ½ acceleration_m_s2_i τ²` — a polynomial in
//! time, so the exact test's face conditions stay polynomial and exact. The coefficients are
//! non-negative, so the box never shrinks: over an interval `[τ0, τ1]` the largest box is the
//! one at `τ1`. A predictor sets them from bounds on how far the obstacle may stray from its
//! predicted path (a speed and an acceleration bound give a box that holds the obstacle
//! whenever it keeps them) or from its estimate's covariance.

use nalgebra::Vector3;

/// Per-axis growth of an obstacle's half sides with the prediction's age (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Growth {
    /// Growth rate of each half side (m/s, ≥ 0).
    pub speed_m_s: Vector3<f64>,
    /// Twice the quadratic coefficient of each half side (m/s², ≥ 0).
    pub acceleration_m_s2: Vector3<f64>,
}

impl Growth {
    /// No growth: the box keeps its size.
    pub const NONE: Growth = Growth {
        speed_m_s: Vector3::new(0.0, 0.0, 0.0),
        acceleration_m_s2: Vector3::new(0.0, 0.0, 0.0),
    };

    /// The same growth on every axis.
    pub fn uniform(speed_m_s: f64, acceleration_m_s2: f64) -> Self {
        Self {
            speed_m_s: Vector3::repeat(speed_m_s),
            acceleration_m_s2: Vector3::repeat(acceleration_m_s2),
        }
    }

    /// Whether the box keeps its size (every coefficient exactly 0).
    pub fn is_none(&self) -> bool {
        self.speed_m_s
            .iter()
            .chain(self.acceleration_m_s2.iter())
            .all(|&c| c == 0.0)
    }

    /// What each half side has grown by at `tau_s` (m; 0 for `tau_s ≤ 0`).
    pub fn extra_half_m(&self, tau_s: f64) -> Vector3<f64> {
        if self.is_none() {
            // exactly nothing, at any instant (0 · ∞ would be NaN)
            return Vector3::zeros();
        }
        let tau_s = tau_s.max(0.0);
        self.speed_m_s * tau_s + self.acceleration_m_s2 * (0.5 * tau_s * tau_s)
    }

    /// The growth seen from a clock that starts `delay_s` later: `g(delay + τ) − g(delay)`
    /// (what a plan that takes over `delay_s` after the prediction was made must add to the
    /// box it sees at its own time 0, which is `g(delay)` larger).
    pub fn delayed(&self, delay_s: f64) -> Self {
        let delay_s = delay_s.max(0.0);
        Self {
            speed_m_s: self.speed_m_s + self.acceleration_m_s2 * delay_s,
            acceleration_m_s2: self.acceleration_m_s2,
        }
    }

    /// The sum of two growths (coefficient by coefficient).
    pub fn plus(&self, other: &Growth) -> Self {
        Self {
            speed_m_s: self.speed_m_s + other.speed_m_s,
            acceleration_m_s2: self.acceleration_m_s2 + other.acceleration_m_s2,
        }
    }

    /// Whether every coefficient of `self` is at least `other`'s (then `self`'s box holds
    /// `other`'s at every instant, for the same starting size).
    pub fn covers(&self, other: &Growth) -> bool {
        (0..3).all(|i| {
            self.speed_m_s[i] >= other.speed_m_s[i]
                && self.acceleration_m_s2[i] >= other.acceleration_m_s2[i]
        })
    }

    /// The first coefficient that is negative or not finite, by name, if any.
    pub fn invalid_field(&self) -> Option<&'static str> {
        let bad = |v: &Vector3<f64>| v.iter().any(|&c| !(c.is_finite() && c >= 0.0));
        if bad(&self.speed_m_s) {
            Some("speed_m_s")
        } else if bad(&self.acceleration_m_s2) {
            Some("acceleration_m_s2")
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn delayed_growth_adds_up(
            v in 0.0..2.0f64, a in 0.0..3.0f64, delay in 0.0..1.0f64, tau in 0.0..10.0f64,
        ) {
            let g = Growth::uniform(v, a);
            let late = g.delayed(delay);
            let total = g.extra_half_m(delay + tau);
            let split = g.extra_half_m(delay) + late.extra_half_m(tau);
            prop_assert!((total - split).norm() <= 1e-12 * (1.0 + total.norm()));
        }

        #[test]
        fn growth_never_shrinks(v in 0.0..2.0f64, a in 0.0..3.0f64, t0 in 0.0..5.0f64, dt in 0.0..5.0f64) {
            let g = Growth::uniform(v, a);
            prop_assert!(g.extra_half_m(t0 + dt).x >= g.extra_half_m(t0).x);
        }
    }

    #[test]
    fn invalid_coefficients_are_named() {
        assert_eq!(Growth::NONE.invalid_field(), None);
        assert!(Growth::NONE.is_none());
        let mut g = Growth::uniform(0.1, 0.2);
        assert!(!g.is_none());
        g.acceleration_m_s2.y = -1.0;
        assert_eq!(g.invalid_field(), Some("acceleration_m_s2"));
        g.speed_m_s.z = f64::NAN;
        assert_eq!(g.invalid_field(), Some("speed_m_s"));
        assert!(Growth::uniform(0.2, 0.2).covers(&Growth::uniform(0.1, 0.2)));
        assert!(!Growth::uniform(0.2, 0.1).covers(&Growth::uniform(0.1, 0.2)));
    }
}
