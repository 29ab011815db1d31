//! `prediction = "tracked"`: the obstacle's centre is measured at `[loop.tracking]
//! sensor_rate_hz` (world times k / rate, k = 0, 1, …) with independent Gaussian noise of 1σ
//! `noise_sigma_m` per axis, and every measurement up to the replanning instant is fused by a
//! Kalman filter ([`KalmanFilter`]; `model` constant velocity or constant acceleration,
//! `process_noise` its spectral density). The planner gets the filter's mean at the latest
//! measurement extrapolated with its model (a line or a parabola, which the 10-point fit
//! reproduces) and the true box size. The noise of obstacle `i` in the episode of seed `s` is
//! ChaCha8 seeded with `s XOR MEASUREMENT_SEED`, stream `i`: the same in every row.

use cgd_scenario::{distribution::fit_path, Obstacle, OBSTACLE_PATH_HORIZON_S};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::kalman::{extrapolate, sigma_bound, Belief, KalmanFilter};
use super::{ObstaclePrediction, Predictor};
use crate::config::TrackingConfig;

/// XORed into the episode's seed for the measurement noise.
pub const MEASUREMENT_SEED: u64 = 0x7ac4_5e9a_0b5e_7e01;

/// A measurement counts at a replanning instant it precedes by at most this rounding (s).
const INSTANT_TOLERANCE_S: f64 = 1e-9;

/// One measured centre.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    /// World time (s).
    pub t_s: f64,
    pub center_m: Vector3<f64>,
}

/// The filter's belief predicted forward, to forecast the estimate's spread over the horizon
/// (a later box may grow with it).
#[derive(Clone, Debug)]
pub struct Forecast {
    filter: KalmanFilter,
}

impl Forecast {
    /// The predicted centre at world time `t_s` (at or after the latest measurement).
    pub fn center_m(&self, t_s: f64) -> Vector3<f64> {
        self.filter
            .predicted(t_s)
            .map(|b| extrapolate(&b.mean, 0.0))
            .unwrap_or_default()
    }

    /// 1σ per axis of the predicted centre at world time `t_s` (m): `√(F P Fᵀ + Q)₀₀`.
    pub fn position_sigma_m(&self, t_s: f64) -> Vector3<f64> {
        let variance = self
            .filter
            .predicted(t_s)
            .map_or(0.0, |b| b.covariance[(0, 0)]);
        Vector3::repeat(variance.max(0.0).sqrt())
    }
}

impl PartialEq for Forecast {
    fn eq(&self, other: &Self) -> bool {
        self.filter.belief() == other.filter.belief()
    }
}

/// The estimate at a replanning instant (the belief at the latest measurement predicted to it).
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    /// World time (s).
    pub t_s: f64,
    pub center_m: Vector3<f64>,
    /// None from a single measurement (the centre is held at rest).
    pub velocity_m_s: Option<Vector3<f64>>,
    /// The constant-acceleration model's, once it has three measurements.
    pub acceleration_m_s2: Option<Vector3<f64>>,
    /// 1σ per axis of the centre (m).
    pub position_sigma_m: Vector3<f64>,
    /// 1σ per axis of the velocity (m/s).
    pub velocity_sigma_m_s: Option<Vector3<f64>>,
    /// The spread over the horizon; None until the filter runs (its first measurements).
    pub forecast: Option<Forecast>,
}

impl Estimate {
    fn of(belief: &Belief, filter: &KalmanFilter) -> Self {
        let m = belief.mean.nrows();
        let row = |j: usize| {
            Vector3::new(
                belief.mean[(j, 0)],
                belief.mean[(j, 1)],
                belief.mean[(j, 2)],
            )
        };
        let sigma = |j: usize| Vector3::repeat(belief.covariance[(j, j)].max(0.0).sqrt());
        Self {
            t_s: belief.t_s,
            center_m: row(0),
            velocity_m_s: (m >= 2).then(|| row(1)),
            acceleration_m_s2: (m >= 3).then(|| row(2)),
            position_sigma_m: sigma(0),
            velocity_sigma_m_s: (m >= 2).then(|| sigma(1)),
            forecast: filter.is_initialised().then(|| Forecast {
                filter: filter.clone(),
            }),
        }
    }
}

/// What a tracked predictor measured and estimated at one replanning instant.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackStep {
    /// The measurements fused since the previous instant, in order.
    pub measurements: Vec<Measurement>,
    pub estimate: Estimate,
}

/// One obstacle's sensor and filter.
#[derive(Clone, Debug)]
pub struct TrackedPredictor {
    sensor_rate_hz: f64,
    noise_sigma_m: f64,
    rng: ChaCha8Rng,
    filter: KalmanFilter,
    next_measurement: u64,
    /// `[loop.growth] n_sigma`: the box grows by this many of the forecast 1σ (0: not).
    n_sigma: f64,
}

impl TrackedPredictor {
    /// The predictor of obstacle `index` in the episode of `seed`, its boxes grown by
    /// `n_sigma` × the forecast 1σ; `Err` without a sensor rate.
    pub fn new(
        tracking: &TrackingConfig,
        n_sigma: f64,
        seed: u64,
        index: usize,
    ) -> Result<Self, String> {
        let sensor_rate_hz = tracking.sensor_rate_hz.ok_or_else(|| {
            "loop.tracking.sensor_rate_hz: prediction = \"tracked\" needs a sensor rate".to_string()
        })?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ MEASUREMENT_SEED);
        rng.set_stream(index as u64);
        Ok(Self {
            sensor_rate_hz,
            noise_sigma_m: tracking.noise_sigma_m,
            rng,
            filter: KalmanFilter::new(
                tracking.model,
                tracking.noise_sigma_m,
                tracking.process_noise,
            ),
            next_measurement: 0,
            n_sigma,
        })
    }

    /// Measures and fuses every sensor instant up to `t_s`.
    fn measure_until(&mut self, truth: &Obstacle, t_s: f64) -> Vec<Measurement> {
        let mut out = Vec::new();
        loop {
            let t_k = self.next_measurement as f64 / self.sensor_rate_hz;
            if t_k > t_s + INSTANT_TOLERANCE_S {
                return out;
            }
            let sigma = self.noise_sigma_m;
            let rng = &mut self.rng;
            let noise = Vector3::from_fn(|_, _| sigma * rng.sample::<f64, _>(StandardNormal));
            let center_m = truth.center_at(t_k) + noise;
            self.filter.measure(t_k, center_m);
            out.push(Measurement { t_s: t_k, center_m });
            self.next_measurement += 1;
        }
    }
}

impl Predictor for TrackedPredictor {
    fn predict(
        &mut self,
        truth: &Obstacle,
        t_observe_s: f64,
        t_switch_s: f64,
    ) -> Result<ObstaclePrediction, String> {
        let measurements = self.measure_until(truth, t_observe_s);
        let latest =
            self.filter.belief().cloned().ok_or_else(|| {
                format!("tracked prediction: no measurement by t = {t_observe_s} s")
            })?;
        let at_instant = self
            .filter
            .predicted(t_observe_s.max(latest.t_s))
            .unwrap_or_else(|| latest.clone());
        let path = fit_path(|tau| extrapolate(&latest.mean, t_switch_s + tau - latest.t_s))
            .map_err(|e| format!("prediction fit: {e}"))?;
        let mut obstacle = Obstacle::new(truth.inflated_size, path);
        if self.n_sigma > 0.0 {
            // the bound's horizon: from the latest measurement to the prediction's end
            let delay_s = (t_switch_s - latest.t_s).max(0.0);
            let (at_zero_m, growth) = sigma_bound(
                &latest,
                self.filter.order(),
                self.filter.process_noise(),
                self.n_sigma,
                delay_s + OBSTACLE_PATH_HORIZON_S,
            );
            obstacle.inflated_size += Vector3::repeat(2.0 * at_zero_m);
            obstacle = super::grown(obstacle, &growth, delay_s);
        }
        Ok(ObstaclePrediction {
            anchor_s: latest.t_s,
            obstacle,
            track: Some(TrackStep {
                measurements,
                estimate: Estimate::of(&at_instant, &self.filter),
            }),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrackingModel;
    use cgd_trajectory::BSpline;

    fn tracking(rate: f64, sigma: f64, model: TrackingModel) -> TrackingConfig {
        TrackingConfig {
            sensor_rate_hz: Some(rate),
            noise_sigma_m: sigma,
            model,
            process_noise: 0.5,
        }
    }

    /// A box whose centre moves on a line, `c0 + v t`, over `[0, 60] s`.
    fn line_mover(c0: Vector3<f64>, v: Vector3<f64>) -> Obstacle {
        let path = crate::world::fit_long_path(|t| c0 + v * t, 60.0, 0.25).unwrap();
        Obstacle {
            inflated_size: Vector3::repeat(1.0),
            path,
            growth: cgd_scenario::Growth::NONE,
        }
    }

    #[test]
    fn every_sensor_instant_up_to_the_replanning_instant_is_measured_once() {
        let truth = line_mover(Vector3::new(1.0, 2.0, 0.0), Vector3::new(0.3, 0.0, 0.1));
        let mut p = TrackedPredictor::new(
            &tracking(20.0, 0.05, TrackingModel::ConstantVelocity),
            0.0,
            3,
            0,
        )
        .unwrap();
        let mut times = Vec::new();
        for k in 0..=10 {
            let t = k as f64 * 0.1;
            let step = p.predict(&truth, t, t + 0.1).unwrap().track.unwrap();
            assert_eq!(step.measurements.len(), if k == 0 { 1 } else { 2 }, "{k}");
            assert!((step.estimate.t_s - t).abs() < 1e-12);
            times.extend(step.measurements.iter().map(|m| m.t_s));
        }
        let want: Vec<f64> = (0..=20).map(|k| k as f64 / 20.0).collect();
        assert_eq!(times, want);
    }

    #[test]
    fn without_noise_a_line_is_predicted_exactly_and_the_spread_grows_over_the_horizon() {
        let (c0, v) = (Vector3::new(1.0, 2.0, 0.0), Vector3::new(0.3, -0.4, 0.1));
        let truth = line_mover(c0, v);
        for model in [
            TrackingModel::ConstantVelocity,
            TrackingModel::ConstantAcceleration,
        ] {
            let mut p = TrackedPredictor::new(&tracking(10.0, 0.0, model), 0.0, 1, 0).unwrap();
            let first = p.predict(&truth, 0.0, 0.1).unwrap();
            // one measurement: the centre held at rest, no velocity, no forecast
            let e = &first.track.as_ref().unwrap().estimate;
            assert!(e.velocity_m_s.is_none() && e.forecast.is_none());
            assert!((first.obstacle.path.value(5.0) - c0).norm() < 1e-9);
            let (t, t_switch) = (1.0, 1.1);
            let out = p.predict(&truth, t, t_switch).unwrap();
            for k in 0..=100 {
                let tau = k as f64 * 0.1;
                let err = (out.obstacle.path.value(tau) - truth.center_at(t_switch + tau)).norm();
                assert!(err < 1e-6, "{model:?} {tau}: {err}");
            }
            let e = &out.track.unwrap().estimate;
            assert!((e.velocity_m_s.unwrap() - v).norm() < 1e-6, "{e:?}");
            assert_eq!(e.acceleration_m_s2.is_some(), model.order() == 3);
            assert_eq!(out.obstacle.inflated_size, truth.inflated_size);
        }
        // with noise the forecast starts at the estimate's spread and grows with the horizon
        let mut p = TrackedPredictor::new(
            &tracking(20.0, 0.05, TrackingModel::ConstantVelocity),
            0.0,
            1,
            0,
        )
        .unwrap();
        let mut estimate = None;
        for k in 0..=20 {
            let t = k as f64 * 0.1;
            estimate = p
                .predict(&truth, t, t + 0.1)
                .unwrap()
                .track
                .map(|s| s.estimate);
        }
        let e = estimate.unwrap();
        let forecast = e.forecast.as_ref().unwrap();
        let sigma_now = forecast.position_sigma_m(e.t_s);
        assert!((sigma_now - e.position_sigma_m).norm() < 1e-12);
        assert!(e.position_sigma_m.x < 0.05, "{e:?}");
        let mut last = 0.0;
        for k in 0..=20 {
            let s = forecast.position_sigma_m(e.t_s + 0.1 + k as f64 * 0.5).x;
            assert!(s > last, "{k}: {s} after {last}");
            last = s;
        }
        assert!((forecast.center_m(e.t_s) - e.center_m).norm() < 1e-12);
    }

    #[test]
    fn measurements_are_seeded_per_episode_and_obstacle() {
        let truth = Obstacle {
            inflated_size: Vector3::repeat(1.0),
            path: BSpline::new(3, 60.0, vec![Vector3::new(2.0, 0.0, 0.0); 8]).unwrap(),
            growth: cgd_scenario::Growth::NONE,
        };
        let settings = tracking(20.0, 0.1, TrackingModel::ConstantVelocity);
        let run = |seed: u64, index: usize| {
            let mut p = TrackedPredictor::new(&settings, 0.0, seed, index).unwrap();
            let step = p.predict(&truth, 1.0, 1.1).unwrap().track.unwrap();
            step.measurements
        };
        let a = run(5, 0);
        assert_eq!(a.len(), 21);
        assert_eq!(a, run(5, 0));
        assert_ne!(a, run(5, 1));
        assert_ne!(a, run(6, 0));
        // the noise has the configured spread (63 samples: loosely)
        let spread = (a
            .iter()
            .map(|m| (m.center_m - truth.center_at(m.t_s)).norm_squared())
            .sum::<f64>()
            / (3.0 * a.len() as f64))
            .sqrt();
        assert!((0.06..0.15).contains(&spread), "{spread}");
    }

    #[test]
    fn a_tracked_predictor_needs_a_sensor_rate() {
        let e = TrackedPredictor::new(&TrackingConfig::default(), 0.0, 0, 0).unwrap_err();
        assert!(e.contains("loop.tracking.sensor_rate_hz"), "{e}");
    }
}
