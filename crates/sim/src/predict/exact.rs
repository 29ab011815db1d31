//! `prediction = "exact"`: the planner gets the obstacle's true path over the horizon, fitted
//! with the planners' 10 control points, in a box grown by the fit's error.

use cgd_scenario::{distribution::fit_path, Obstacle};
use nalgebra::Vector3;

use super::{ObstaclePrediction, Predictor};
use crate::world::PREDICTION_HORIZON_S;

/// Samples per predicted horizon at which an exact prediction's fit is compared with the
/// true path, to size the planner's box (only the planner's input: plans are judged exactly).
const FIT_CHECK_SAMPLES: usize = 400;

/// The true path (an oracle: the whole future of the obstacle is observed).
#[derive(Clone, Copy, Debug, Default)]
pub struct ExactPredictor;

impl Predictor for ExactPredictor {
    /// The true path over `[t_switch, t_switch + 10]`, fitted in world coordinates with time 0
    /// at `t_switch`. The box is grown on each axis by 1.25× the fit's largest sampled
    /// deviation from the true path on that axis (+ 1 mm a side), so that a plan clear of the
    /// fit is usually clear of the truth too; the commit is judged against the truth
    /// regardless.
    fn predict(
        &mut self,
        truth: &Obstacle,
        _t_observe_s: f64,
        t_switch_s: f64,
    ) -> Result<ObstaclePrediction, String> {
        let path = fit_path(|tau| truth.path.value(t_switch_s + tau))
            .map_err(|e| format!("prediction fit: {e}"))?;
        let mut deviation = Vector3::<f64>::zeros();
        for k in 0..=FIT_CHECK_SAMPLES {
            let tau = PREDICTION_HORIZON_S * k as f64 / FIT_CHECK_SAMPLES as f64;
            let d = (path.value(tau) - truth.path.value(t_switch_s + tau)).abs();
            deviation = deviation.sup(&d);
        }
        Ok(ObstaclePrediction {
            anchor_s: t_switch_s,
            obstacle: Obstacle {
                inflated_size: truth.inflated_size
                    + (deviation * 1.25 + Vector3::repeat(0.001)) * 2.0,
                path,
                growth: cgd_scenario::Growth::NONE,
            },
            track: None,
        })
    }
}
