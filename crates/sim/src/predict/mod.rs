//! Where the planner's predicted obstacle paths come from: one [`Predictor`] per obstacle and
//! episode, as `[loop] prediction` says ([`predictors`]) — [`exact::ExactPredictor`] (the true
//! path), [`constant_velocity::ConstantVelocityPredictor`] (the true centre and velocity at the
//! replanning instant, on a line) or [`tracked::TrackedPredictor`] (noisy measurements of the
//! centre at a sensor rate, a Kalman filter ([`kalman`]), its mean extrapolated with its model).
//! Every predictor answers in the planners' format: the box and its centre path over
//! `[t_switch, t_switch + 10 s]` in world coordinates, time 0 at `t_switch`, 10 control points;
//! the tracked one adds what it measured and estimated ([`tracked::TrackStep`]: the estimate's
//! 1σ at the replanning instant and a forecast of it over the horizon).
//!
//! `[loop.growth]` makes every predicted box grow with the prediction's age
//! ([`cgd_scenario::Growth`], counted from the replanning instant, so the box a plan sees at
//! its time 0 — the switch, Δ later — has already grown by `g(Δ)`): its speed and acceleration
//! bounds for every predictor ([`Grown`]), and `n_sigma` times the filter's 1σ bound for the
//! tracked one, both counted from the instant the prediction extrapolates (its `anchor_s`: the
//! replanning instant, or the filter's latest measurement). The bounds hold an obstacle that
//! keeps them around a prediction that was exact at its anchor (constant velocity: the centre
//! and velocity observed then, so an acceleration bound covers how the obstacle turns); within
//! the 10 s prediction horizon, after which the predicted centre is held.

pub mod constant_velocity;
pub mod exact;
pub mod kalman;
pub mod tracked;

use cgd_scenario::{Growth, Obstacle};

use crate::config::{LoopConfig, Prediction};

pub use constant_velocity::ConstantVelocityPredictor;
pub use exact::ExactPredictor;
pub use tracked::{Estimate, Forecast, Measurement, TrackStep, TrackedPredictor};

/// What a predictor gives the planner for one obstacle at one replanning instant.
#[derive(Clone, Debug, PartialEq)]
pub struct ObstaclePrediction {
    /// The predicted box and centre path (world coordinates, time 0 at `t_switch`).
    pub obstacle: Obstacle,
    /// The world time of what the prediction extrapolates (s): the replanning instant, or the
    /// tracked filter's latest measurement. `[loop.growth]` counts the prediction's age from it.
    pub anchor_s: f64,
    /// `tracked`: the measurements fused since the previous instant and the estimate.
    pub track: Option<TrackStep>,
}

/// One obstacle's predictor over an episode.
pub trait Predictor {
    /// The prediction at the replanning instant `t_observe_s` for a plan that takes over at
    /// `t_switch_s`, from what this predictor observes of `truth` (the obstacle's true box and
    /// whole-episode path, world time) up to `t_observe_s`. Called at increasing instants.
    fn predict(
        &mut self,
        truth: &Obstacle,
        t_observe_s: f64,
        t_switch_s: f64,
    ) -> Result<ObstaclePrediction, String>;
}

/// The predictors of an episode's `obstacles` obstacles; `seed` is the episode's (the tracked
/// measurements' noise). `Err` names the missing setting.
pub fn predictors(
    config: &LoopConfig,
    obstacles: usize,
    seed: u64,
) -> Result<Vec<Box<dyn Predictor>>, String> {
    let growth = config.growth.clone().unwrap_or_default();
    let bounds = growth.bounds();
    (0..obstacles)
        .map(|i| {
            let predictor: Box<dyn Predictor> = match config.prediction {
                Prediction::Exact => Box::new(ExactPredictor),
                Prediction::ConstantVelocity => Box::new(ConstantVelocityPredictor),
                Prediction::Tracked => {
                    let tracking = config.tracking.clone().unwrap_or_default();
                    Box::new(TrackedPredictor::new(&tracking, growth.n_sigma, seed, i)?)
                }
            };
            Ok(if bounds.is_none() {
                predictor
            } else {
                Box::new(Grown {
                    inner: predictor,
                    bounds,
                })
            })
        })
        .collect()
}

/// `obstacle` grown by `growth` counted from `delay_s` before its time 0: the box at its time
/// 0 is `g(delay)` larger on each half side, and it grows by `g(delay + τ) − g(delay)` after.
pub fn grown(mut obstacle: Obstacle, growth: &Growth, delay_s: f64) -> Obstacle {
    obstacle.inflated_size += growth.extra_half_m(delay_s) * 2.0;
    obstacle.growth = obstacle.growth.plus(&growth.delayed(delay_s));
    obstacle
}

/// A predictor whose boxes grow by the `[loop.growth]` bounds from the replanning instant.
pub struct Grown {
    pub inner: Box<dyn Predictor>,
    pub bounds: Growth,
}

impl Predictor for Grown {
    fn predict(
        &mut self,
        truth: &Obstacle,
        t_observe_s: f64,
        t_switch_s: f64,
    ) -> Result<ObstaclePrediction, String> {
        let mut prediction = self.inner.predict(truth, t_observe_s, t_switch_s)?;
        prediction.obstacle = grown(
            prediction.obstacle,
            &self.bounds,
            (t_switch_s - prediction.anchor_s.min(t_observe_s)).max(0.0),
        );
        Ok(prediction)
    }
}

/// The tracked predictors' record of one replanning instant, one entry per obstacle.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackInstant {
    /// The replanning instant (world time, s).
    pub t_s: f64,
    pub obstacles: Vec<TrackStep>,
}

#[cfg(test)]
mod growth_tests;
#[cfg(test)]
mod tests;
