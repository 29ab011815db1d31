//! A discrete Kalman filter of one obstacle's centre, for `prediction = "tracked"`.
//!
//! The state per axis is the centre and its first `order − 1` time derivatives (order 2:
//! position and velocity, the constant-velocity model; order 3: also the acceleration, the
//! constant-acceleration model), driven by continuous white noise of spectral density `q` on the
//! highest derivative: `q` is in m²/s³ (white acceleration) for constant velocity and m²/s⁵
//! (white jerk) for constant acceleration. Each measurement is the centre with independent
//! Gaussian noise of 1σ `noise_sigma_m` on every axis. The axes share the model, the noise and
//! the measurement instants, so they share one covariance (`order × order`); the mean is an
//! `order × 3` matrix (row `j`: the j-th derivative; columns x, y, z).
//!
//! Initialisation: the first `order` measurements are joined by the polynomial of degree
//! `order − 1` through them (its state at the latest measurement, with the covariance the
//! measurement noise gives it); before that the filter holds the polynomial through the
//! measurements it has (one measurement: the centre, at rest). From then on every measurement
//! is fused: predict to its instant (`F(dt)`, `Q(dt)`), then the update in Joseph form
//! (symmetrised), which keeps the covariance symmetric positive semi-definite.

use cgd_scenario::Growth;
use nalgebra::{DMatrix, Vector3};

use crate::config::TrackingModel;

impl TrackingModel {
    /// The filter's state size per axis: 2 (position, velocity) or 3 (and acceleration).
    pub fn order(&self) -> usize {
        match self {
            TrackingModel::ConstantVelocity => 2,
            TrackingModel::ConstantAcceleration => 3,
        }
    }
}

fn factorial(n: usize) -> f64 {
    (1..=n).map(|k| k as f64).product()
}

/// The state transition over `dt_s`: derivative `i` becomes `Σ_{j ≥ i} x_j dt^{j−i} / (j−i)!`.
pub fn transition(order: usize, dt_s: f64) -> DMatrix<f64> {
    DMatrix::from_fn(order, order, |i, j| {
        if j >= i {
            dt_s.powi((j - i) as i32) / factorial(j - i)
        } else {
            0.0
        }
    })
}

/// The process noise over `dt_s` of white noise of spectral density `q` on derivative
/// `order − 1`: `Q_ij = q dt^p / (p (n−1−i)! (n−1−j)!)`, `p = 2n − 1 − i − j`.
pub fn process_noise(order: usize, dt_s: f64, q: f64) -> DMatrix<f64> {
    let n = order;
    DMatrix::from_fn(n, n, |i, j| {
        let p = 2 * n - 1 - i - j;
        q * dt_s.powi(p as i32) / (p as f64 * factorial(n - 1 - i) * factorial(n - 1 - j))
    })
}

/// The mean `mean` (rows: derivatives at some instant) `dt_s` later, on its polynomial.
pub fn extrapolate(mean: &DMatrix<f64>, dt_s: f64) -> Vector3<f64> {
    let mut out = Vector3::zeros();
    for j in 0..mean.nrows() {
        let w = dt_s.powi(j as i32) / factorial(j);
        for axis in 0..3 {
            out[axis] += mean[(j, axis)] * w;
        }
    }
    out
}

/// A quadratic bound of `n_sigma` times the 1σ of the belief's centre predicted `τ` seconds
/// ahead, valid for `τ ∈ [0, horizon_s]`: `(n σ0, g)` with `n σ(τ) ≤ n σ0 + g(τ)` per axis.
///
/// The predicted variance is `fᵀ P f + Q00(τ)`, `f = (1, τ, τ²/2)` (as many as the belief has
/// rows); Cauchy–Schwarz gives `√(fᵀ P f) ≤ Σ_j |f_j| σ_j` (σ_j = √P_jj), and `√(a + b) ≤ √a +
/// √b` splits off the process noise, `√(q/3) τ^1.5` (order 2: at most `√(q/3) (τ + τ²) / 2`,
/// for every τ) or `√(q/20) τ^2.5` (order 3: at most `√(q/20) √horizon τ²` on the horizon).
pub fn sigma_bound(
    belief: &Belief,
    order: usize,
    process_noise: f64,
    n_sigma: f64,
    horizon_s: f64,
) -> (f64, Growth) {
    let m = belief.covariance.nrows();
    let sigma = |j: usize| {
        if j < m {
            belief.covariance[(j, j)].max(0.0).sqrt()
        } else {
            0.0
        }
    };
    let (mut linear, mut quadratic_half) = (sigma(1), 0.5 * sigma(2));
    match order {
        2 => {
            let c = (process_noise.max(0.0) / 3.0).sqrt();
            linear += 0.5 * c;
            quadratic_half += 0.5 * c;
        }
        _ => {
            let c = (process_noise.max(0.0) / 20.0).sqrt();
            quadratic_half += c * horizon_s.max(0.0).sqrt();
        }
    }
    let n = n_sigma.max(0.0);
    (
        n * sigma(0),
        Growth::uniform(n * linear, 2.0 * n * quadratic_half),
    )
}

/// The filter's belief at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct Belief {
    /// World time of the belief (s).
    pub t_s: f64,
    /// `m × 3`, m ≤ order: row j the j-th derivative of the centre (m, m/s, m/s²).
    pub mean: DMatrix<f64>,
    /// `m × m`, the same for every axis.
    pub covariance: DMatrix<f64>,
}

/// One obstacle's filter.
#[derive(Clone, Debug)]
pub struct KalmanFilter {
    order: usize,
    noise_sigma_m: f64,
    process_noise: f64,
    /// The belief at the latest measurement (None before the first).
    belief: Option<Belief>,
    /// The measurements so far while fewer than `order` (the initialisation's).
    first: Vec<(f64, Vector3<f64>)>,
}

impl KalmanFilter {
    pub fn new(model: TrackingModel, noise_sigma_m: f64, process_noise: f64) -> Self {
        Self {
            order: model.order(),
            noise_sigma_m,
            process_noise,
            belief: None,
            first: Vec::new(),
        }
    }

    /// Whether the filter runs (it has had `order` measurements).
    pub fn is_initialised(&self) -> bool {
        self.belief
            .as_ref()
            .is_some_and(|b| b.mean.nrows() == self.order)
    }

    /// The belief at the latest measurement.
    pub fn belief(&self) -> Option<&Belief> {
        self.belief.as_ref()
    }

    /// The state size per axis ([`TrackingModel::order`]).
    pub fn order(&self) -> usize {
        self.order
    }

    /// The spectral density of the process noise (m²/s³ or m²/s⁵).
    pub fn process_noise(&self) -> f64 {
        self.process_noise
    }

    /// Fuses the measured centre `center_m` at world time `t_s` (not before the latest).
    pub fn measure(&mut self, t_s: f64, center_m: Vector3<f64>) {
        if !self.is_initialised() {
            self.first.push((t_s, center_m));
            self.fit_first();
            return;
        }
        let Some(prior) = self.predicted(t_s) else {
            return;
        };
        let r = self.noise_sigma_m * self.noise_sigma_m;
        let p = &prior.covariance;
        let s = p[(0, 0)] + r;
        if !(s > 0.0 && s.is_finite()) {
            // a certain estimate and an exact measurement: nothing to fuse
            self.belief = Some(prior);
            return;
        }
        let n = self.order;
        let gain = p.column(0) / s;
        let mut mean = prior.mean.clone();
        for axis in 0..3 {
            let innovation = center_m[axis] - mean[(0, axis)];
            for j in 0..n {
                mean[(j, axis)] += gain[j] * innovation;
            }
        }
        let mut i_kh = DMatrix::<f64>::identity(n, n);
        for j in 0..n {
            i_kh[(j, 0)] -= gain[j];
        }
        let joseph = &i_kh * p * i_kh.transpose() + &gain * gain.transpose() * r;
        let covariance = (&joseph + joseph.transpose()) * 0.5;
        self.belief = Some(Belief {
            t_s,
            mean,
            covariance,
        });
    }

    /// The polynomial through the first measurements (the newest ones if two share an
    /// instant), its state at the latest; when there are `order` of them the filter runs.
    fn fit_first(&mut self) {
        while !self.first.is_empty() {
            let m = self.first.len();
            let (t_last, _) = self.first[m - 1];
            let a = DMatrix::from_fn(m, m, |k, j| {
                (self.first[k].0 - t_last).powi(j as i32) / factorial(j)
            });
            if let Some(inverse) = a.clone().try_inverse() {
                let z = DMatrix::from_fn(m, 3, |k, axis| self.first[k].1[axis]);
                let r = self.noise_sigma_m * self.noise_sigma_m;
                let covariance = &inverse * inverse.transpose() * r;
                self.belief = Some(Belief {
                    t_s: t_last,
                    mean: &inverse * z,
                    covariance: (&covariance + covariance.transpose()) * 0.5,
                });
                if m == self.order {
                    self.first.clear();
                }
                return;
            }
            self.first.remove(0);
        }
    }

    /// The belief predicted to world time `t_s` (at or after the latest measurement): the
    /// mean on its polynomial, the covariance `F P Fᵀ + Q` (`Q` only once the filter runs: the
    /// noise drives a derivative the initialisation does not have yet).
    pub fn predicted(&self, t_s: f64) -> Option<Belief> {
        let b = self.belief.as_ref()?;
        let dt = t_s - b.t_s;
        let m = b.mean.nrows();
        let f = transition(m, dt);
        let mut covariance = &f * &b.covariance * f.transpose();
        if m == self.order {
            covariance += process_noise(m, dt, self.process_noise);
        }
        Some(Belief {
            t_s,
            mean: &f * &b.mean,
            covariance: (&covariance + covariance.transpose()) * 0.5,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    fn symmetric_positive_definite(p: &DMatrix<f64>) -> bool {
        let scale = p.amax().max(1e-300);
        (p - p.transpose()).amax() <= 1e-12 * scale && p.clone().cholesky().is_some()
    }

    /// A target's centre at `t`: `c0 + v t + a t² / 2`.
    fn target(c0: [f64; 3], v: [f64; 3], a: [f64; 3], t: f64) -> Vector3<f64> {
        Vector3::from(c0) + Vector3::from(v) * t + Vector3::from(a) * (0.5 * t * t)
    }

    fn vector() -> impl Strategy<Value = [f64; 3]> {
        [-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64]
    }

    #[test]
    fn the_transition_and_process_noise_are_the_textbook_ones() {
        let dt = 0.3;
        let f = transition(3, dt);
        let want =
            DMatrix::from_row_slice(3, 3, &[1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0]);
        assert!((f - want).amax() < 1e-15);
        let q = process_noise(2, dt, 2.0);
        let want =
            DMatrix::from_row_slice(2, 2, &[dt.powi(3) / 3.0, dt * dt / 2.0, dt * dt / 2.0, dt])
                * 2.0;
        assert!((q - want).amax() < 1e-15);
        let q = process_noise(3, dt, 1.0);
        assert!((q[(0, 0)] - dt.powi(5) / 20.0).abs() < 1e-15);
        assert!((q[(0, 1)] - dt.powi(4) / 8.0).abs() < 1e-15);
        assert!((q[(0, 2)] - dt.powi(3) / 6.0).abs() < 1e-15);
        assert!((q[(2, 2)] - dt).abs() < 1e-15);
        // the continuous model's noise composes: Q(a + b) = F(b) Q(a) F(b)ᵀ + Q(b)
        for order in [2, 3] {
            let (a, b) = (0.2, 0.45);
            let composed = transition(order, b)
                * process_noise(order, a, 1.5)
                * transition(order, b).transpose()
                + process_noise(order, b, 1.5);
            assert!((composed - process_noise(order, a + b, 1.5)).amax() < 1e-14);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Zero noise, a constant-velocity target: after the two initialising measurements
        /// the estimate is the truth (position and velocity), and stays it, whatever `q`.
        #[test]
        fn zero_noise_converges_to_a_constant_velocity_target(
            c0 in vector(), v in vector(), q in 0.0..5.0f64, rate in 2.0..50.0f64,
        ) {
            let mut f = KalmanFilter::new(TrackingModel::ConstantVelocity, 0.0, q);
            for k in 0..40 {
                let t = k as f64 / rate;
                f.measure(t, target(c0, v, [0.0; 3], t));
                let b = f.belief().unwrap();
                let err = (extrapolate(&b.mean, 0.0) - target(c0, v, [0.0; 3], t)).norm();
                prop_assert!(err < 1e-9, "{k}: {err}");
                if k >= 1 {
                    prop_assert!(f.is_initialised());
                    let vel = Vector3::new(b.mean[(1, 0)], b.mean[(1, 1)], b.mean[(1, 2)]);
                    prop_assert!((vel - Vector3::from(v)).norm() < 1e-7, "{k}: {vel:?}");
                }
            }
            // the prediction a second ahead is the truth there too
            let ahead = f.predicted(40.0 / rate).unwrap();
            let want = target(c0, v, [0.0; 3], 40.0 / rate);
            prop_assert!((extrapolate(&ahead.mean, 0.0) - want).norm() < 1e-7);
        }

        /// The covariance stays symmetric positive definite through every prediction and
        /// update, an update never raises a variance, and with more measurements (no process
        /// noise) the position and velocity variances only shrink.
        #[test]
        fn the_covariance_stays_positive_definite_and_shrinks(
            sigma in 0.01..1.0f64, q in 0.0..3.0f64, rate in 2.0..50.0f64, seed in 0u64..1000,
            acceleration_model in any::<bool>(),
        ) {
            let model = if acceleration_model {
                TrackingModel::ConstantAcceleration
            } else {
                TrackingModel::ConstantVelocity
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut f = KalmanFilter::new(model, sigma, q);
            let mut still = KalmanFilter::new(model, sigma, 0.0);
            let mut last_still: Option<DMatrix<f64>> = None;
            for k in 0..60 {
                let t = k as f64 / rate;
                let z = target([1.0, 2.0, 0.0], [0.5, -0.2, 0.1], [0.0; 3], t)
                    + Vector3::from_fn(|_, _| sigma * rng.sample::<f64, _>(StandardNormal));
                let prior = f.predicted(t);
                f.measure(t, z);
                still.measure(t, z);
                let p = &f.belief().unwrap().covariance;
                prop_assert!(symmetric_positive_definite(p), "{k}: {p}");
                if let (true, Some(prior)) = (k >= model.order(), prior) {
                    prop_assert!(symmetric_positive_definite(&prior.covariance));
                    for i in 0..model.order() {
                        prop_assert!(p[(i, i)] <= prior.covariance[(i, i)] * (1.0 + 1e-12));
                    }
                }
                let ps = still.belief().unwrap().covariance.clone();
                if let (true, Some(before)) = (still.is_initialised(), &last_still) {
                    if before.nrows() == ps.nrows() {
                        prop_assert!(ps[(0, 0)] <= before[(0, 0)] * (1.0 + 1e-9), "{k}");
                        prop_assert!(ps[(1, 1)] <= before[(1, 1)] * (1.0 + 1e-9), "{k}");
                    }
                }
                last_still = Some(ps);
            }
            // after 60 measurements the still filter knows the position better than one does
            let ps = &still.belief().unwrap().covariance;
            prop_assert!(ps[(0, 0)] < sigma * sigma, "{} vs {}", ps[(0, 0)], sigma * sigma);
        }

        /// With noise, the estimate's error is within 5σ of its own covariance on every axis.
        #[test]
        fn the_estimate_error_is_within_a_few_sigma(
            c0 in vector(), v in vector(), sigma in 0.01..0.5f64, seed in 0u64..100_000,
        ) {
            let rate = 20.0;
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut f = KalmanFilter::new(TrackingModel::ConstantVelocity, sigma, 1e-3);
            for k in 0..50 {
                let t = k as f64 / rate;
                let noise = Vector3::from_fn(|_, _| sigma * rng.sample::<f64, _>(StandardNormal));
                f.measure(t, target(c0, v, [0.0; 3], t) + noise);
            }
            let b = f.belief().unwrap();
            let truth = target(c0, v, [0.0; 3], b.t_s);
            let sd_p = b.covariance[(0, 0)].sqrt();
            let sd_v = b.covariance[(1, 1)].sqrt();
            for axis in 0..3 {
                prop_assert!((b.mean[(0, axis)] - truth[axis]).abs() <= 5.0 * sd_p);
                prop_assert!((b.mean[(1, axis)] - v[axis]).abs() <= 5.0 * sd_v);
            }
            prop_assert!(sd_p < sigma, "{sd_p} vs {sigma}");
        }

        /// The constant-acceleration model tracks a constant-acceleration target: without
        /// noise exactly (position, velocity, acceleration), a second ahead too.
        #[test]
        fn the_acceleration_model_tracks_an_accelerating_target(
            c0 in vector(), v in vector(), a in vector(), q in 0.0..2.0f64,
        ) {
            let rate = 10.0;
            let mut f = KalmanFilter::new(TrackingModel::ConstantAcceleration, 0.0, q);
            for k in 0..30 {
                let t = k as f64 / rate;
                f.measure(t, target(c0, v, a, t));
            }
            let b = f.belief().unwrap();
            prop_assert!(f.is_initialised());
            let t = b.t_s;
            for axis in 0..3 {
                prop_assert!((b.mean[(0, axis)] - target(c0, v, a, t)[axis]).abs() < 1e-8);
                prop_assert!((b.mean[(1, axis)] - (v[axis] + a[axis] * t)).abs() < 1e-7);
                prop_assert!((b.mean[(2, axis)] - a[axis]).abs() < 1e-6);
            }
            let ahead = f.predicted(t + 1.0).unwrap();
            prop_assert!((extrapolate(&ahead.mean, 0.0) - target(c0, v, a, t + 1.0)).norm() < 1e-6);
            // while the constant-velocity model lags behind it (a ≠ 0)
            let mut cv = KalmanFilter::new(TrackingModel::ConstantVelocity, 0.0, 0.0);
            for k in 0..30 {
                let t = k as f64 / rate;
                cv.measure(t, target(c0, v, a, t));
            }
            let lag = (extrapolate(&cv.predicted(t + 1.0).unwrap().mean, 0.0)
                - target(c0, v, a, t + 1.0)).norm();
            prop_assert!(lag > 0.1 * Vector3::from(a).norm() || Vector3::from(a).norm() < 1e-3);
        }
    }

    /// Over many seeds the normalised squared error of the position averages to 1 per axis
    /// (the covariance is the error's, neither optimistic nor timid).
    #[test]
    fn the_covariance_is_calibrated_over_many_seeds() {
        let (sigma, q, rate) = (0.1, 0.5, 20.0);
        let mut sum = 0.0;
        let mut count = 0usize;
        for seed in 0..400u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut f = KalmanFilter::new(TrackingModel::ConstantVelocity, sigma, q);
            // a target driven by the model's own white acceleration (discretised)
            let mut x = DMatrix::<f64>::zeros(2, 3);
            let dt = 1.0 / rate;
            let chol = process_noise(2, dt, q).cholesky().unwrap().l();
            for k in 0..80 {
                if k > 0 {
                    let w = DMatrix::from_fn(2, 3, |_, _| rng.sample::<f64, _>(StandardNormal));
                    x = transition(2, dt) * &x + &chol * w;
                }
                let noise = Vector3::from_fn(|_, _| sigma * rng.sample::<f64, _>(StandardNormal));
                f.measure(
                    k as f64 * dt,
                    extrapolate(&x.rows(0, 1).into_owned(), 0.0) + noise,
                );
            }
            let b = f.belief().unwrap();
            for axis in 0..3 {
                sum += (b.mean[(0, axis)] - x[(0, axis)]).powi(2) / b.covariance[(0, 0)];
                count += 1;
            }
        }
        let nees = sum / count as f64;
        assert!((0.85..1.15).contains(&nees), "{nees}");
    }

    proptest! {
        /// The quadratic σ bound holds the filter's own forecast 1σ over the horizon, for both
        /// models, before and after the filter initialises.
        #[test]
        fn sigma_bound_holds_the_forecast(
            constant_acceleration in proptest::bool::ANY,
            measurements in 1usize..30,
            rate_hz in 2.0..50.0f64,
            noise_sigma_m in 0.001..0.3f64,
            q in 0.0..5.0f64,
            n_sigma in 0.5..4.0f64,
            seed in 0u64..1000,
        ) {
            let model = if constant_acceleration {
                TrackingModel::ConstantAcceleration
            } else {
                TrackingModel::ConstantVelocity
            };
            let mut filter = KalmanFilter::new(model, noise_sigma_m, q);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for k in 0..measurements {
                let t = k as f64 / rate_hz;
                let noise = Vector3::from_fn(|_, _| noise_sigma_m * rng.sample::<f64, _>(StandardNormal));
                filter.measure(t, Vector3::new(0.5 * t, 1.0, -0.2 * t * t) + noise);
            }
            let belief = filter.belief().unwrap().clone();
            let horizon_s = 10.0;
            let (at_zero, growth) = sigma_bound(&belief, model.order(), q, n_sigma, horizon_s);
            for k in 0..=400 {
                let tau = horizon_s * k as f64 / 400.0;
                let predicted = filter.predicted(belief.t_s + tau).unwrap();
                let sigma = predicted.covariance[(0, 0)].max(0.0).sqrt();
                let bound = at_zero + growth.extra_half_m(tau).x;
                prop_assert!(n_sigma * sigma <= bound * (1.0 + 1e-9) + 1e-12,
                    "τ {tau}: {} > {bound}", n_sigma * sigma);
            }
        }
    }
}
