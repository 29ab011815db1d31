//! `prediction = "constant-velocity"`: the centre and velocity observed (exactly) at the
//! replanning instant, extrapolated on a line.

use cgd_scenario::{distribution::fit_path, Obstacle};
use nalgebra::Vector3;

use super::{ObstaclePrediction, Predictor};

/// The true centre and velocity at the replanning instant, on a line.
#[derive(Clone, Copy, Debug, Default)]
pub struct ConstantVelocityPredictor;

impl Predictor for ConstantVelocityPredictor {
    /// The line through the centre at `t_observe` with the velocity there (zero beyond the
    /// path's end), over `[t_switch, t_switch + 10]` with time 0 at `t_switch`; the true box.
    fn predict(
        &mut self,
        truth: &Obstacle,
        t_observe_s: f64,
        t_switch_s: f64,
    ) -> Result<ObstaclePrediction, String> {
        let c0 = truth.path.value(t_observe_s);
        let v = if t_observe_s < truth.path.t_final_s() {
            truth.path.derivative().value(t_observe_s)
        } else {
            Vector3::zeros()
        };
        // a line: the fit reproduces it exactly
        let path = fit_path(|tau| c0 + v * (t_switch_s + tau - t_observe_s))
            .map_err(|e| format!("prediction fit: {e}"))?;
        Ok(ObstaclePrediction {
            anchor_s: t_observe_s,
            obstacle: Obstacle {
                inflated_size: truth.inflated_size,
                path,
                growth: cgd_scenario::Growth::NONE,
            },
            track: None,
        })
    }
}
