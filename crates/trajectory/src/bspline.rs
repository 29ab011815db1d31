//! Clamped uniform B-splines of any degree in any dimension: knots, evaluation of the value and
//! every derivative, derivative control points (the appendix's V, A, J), pinning of the first
//! control points from an initial state, and a dense sampler.

use nalgebra::SVector;

use crate::TrajectoryError;

/// A clamped uniform B-spline of degree `degree` over `[0, t_final_s]`, with control points in
/// `D` dimensions. The knot vector holds `degree + 1` zeros, uniform interior knots and
/// `degree + 1` copies of `t_final_s`, so the curve starts at the first control point and ends
/// at the last.
#[derive(Clone, Debug, PartialEq)]
pub struct BSpline<const D: usize> {
    degree: usize,
    t_final_s: f64,
    control_points: Vec<SVector<f64, D>>,
}

/// The knot vector of a clamped uniform B-spline with `n_control` control points.
pub fn clamped_uniform_knots(degree: usize, n_control: usize, t_final_s: f64) -> Vec<f64> {
    let segments = n_control - degree;
    let mut knots = Vec::with_capacity(n_control + degree + 1);
    knots.extend(std::iter::repeat_n(0.0, degree + 1));
    for k in 1..segments {
        knots.push(t_final_s * k as f64 / segments as f64);
    }
    knots.extend(std::iter::repeat_n(t_final_s, degree + 1));
    knots
}

impl BSpline<1> {
    /// The basis of the clamped uniform splines of `degree` with `n_control` control points over
    /// `[0, t_final_s]`: spline `j` has control point `j` at 1 and the others at 0, so its value
    /// at `t` is the weight of control point `j` there.
    pub fn basis(
        degree: usize,
        n_control: usize,
        t_final_s: f64,
    ) -> Result<Vec<BSpline<1>>, TrajectoryError> {
        (0..n_control)
            .map(|j| {
                let mut unit = vec![SVector::<f64, 1>::zeros(); n_control];
                unit[j][0] = 1.0;
                BSpline::new(degree, t_final_s, unit)
            })
            .collect()
    }
}

impl<const D: usize> BSpline<D> {
    /// Builds a spline; needs at least `degree + 1` control points and a positive finite span.
    pub fn new(
        degree: usize,
        t_final_s: f64,
        control_points: Vec<SVector<f64, D>>,
    ) -> Result<Self, TrajectoryError> {
        if control_points.len() < degree + 1 {
            return Err(TrajectoryError::TooFewControlPoints {
                degree,
                got: control_points.len(),
            });
        }
        if !(t_final_s.is_finite() && t_final_s > 0.0) {
            return Err(TrajectoryError::NonPositiveDuration(t_final_s));
        }
        Ok(Self {
            degree,
            t_final_s,
            control_points,
        })
    }

    pub fn degree(&self) -> usize {
        self.degree
    }
    pub fn t_final_s(&self) -> f64 {
        self.t_final_s
    }
    pub fn control_points(&self) -> &[SVector<f64, D>] {
        &self.control_points
    }
    pub fn control_points_mut(&mut self) -> &mut [SVector<f64, D>] {
        &mut self.control_points
    }
    /// Number of polynomial segments (= number of control points − degree).
    pub fn segments(&self) -> usize {
        self.control_points.len() - self.degree
    }
    /// Duration of one segment.
    pub fn segment_duration_s(&self) -> f64 {
        self.t_final_s / self.segments() as f64
    }
    pub fn knots(&self) -> Vec<f64> {
        clamped_uniform_knots(self.degree, self.control_points.len(), self.t_final_s)
    }

    /// Value at time `t_s` (clamped to `[0, t_final_s]`), by de Boor's algorithm on the uniform
    /// knot vector.
    pub fn value(&self, t_s: f64) -> SVector<f64, D> {
        let t = t_s.clamp(0.0, self.t_final_s);
        let segment = ((t / self.segment_duration_s()) as usize).min(self.segments() - 1);
        self.value_on_segment(segment, t)
    }

    /// Value at `t_s` of the polynomial piece of `segment` (extrapolated outside it).
    pub fn value_on_segment(&self, segment: usize, t: f64) -> SVector<f64, D> {
        let p = self.degree;
        let m = self.segments();
        let h = self.segment_duration_s();
        // knot(i) for the clamped uniform vector without materialising it
        let knot = |i: isize| -> f64 {
            let k = i - p as isize;
            (k.clamp(0, m as isize) as f64) * h
        };
        let span = segment + p; // knots[span] <= t < knots[span+1]
        let mut d = [SVector::<f64, D>::zeros(); 8];
        let mut work: Vec<SVector<f64, D>>;
        let buf: &mut [SVector<f64, D>] = if p < 8 {
            &mut d[..=p]
        } else {
            work = vec![SVector::zeros(); p + 1];
            &mut work[..]
        };
        for (j, slot) in buf.iter_mut().enumerate() {
            *slot = self.control_points[j + span - p];
        }
        for r in 1..=p {
            for j in (r..=p).rev() {
                let i = (j + span - p) as isize;
                let left = knot(i);
                let right = knot(i + 1 + p as isize - r as isize);
                let denom = right - left;
                let alpha = if denom > 0.0 { (t - left) / denom } else { 0.0 };
                buf[j] = buf[j - 1] * (1.0 - alpha) + buf[j] * alpha;
            }
        }
        buf[p]
    }

    /// The derivative curve: a clamped uniform spline of degree `degree − 1` over the same
    /// span, whose control points are the appendix's `V_i = p / (t_{i+p+1} − t_{i+1}) (P_{i+1} − P_i)`.
    /// The derivative of a degree-0 spline is the zero spline of degree 0.
    pub fn derivative(&self) -> BSpline<D> {
        let p = self.degree;
        if p == 0 {
            return BSpline {
                degree: 0,
                t_final_s: self.t_final_s,
                control_points: vec![SVector::zeros(); self.control_points.len()],
            };
        }
        let knots = self.knots();
        let control_points = self
            .control_points
            .windows(2)
            .enumerate()
            .map(|(i, w)| (w[1] - w[0]) * (p as f64 / (knots[i + p + 1] - knots[i + 1])))
            .collect();
        BSpline {
            degree: p - 1,
            t_final_s: self.t_final_s,
            control_points,
        }
    }

    /// The `order`-th derivative curve (`order = 0` is a copy).
    pub fn nth_derivative(&self, order: usize) -> BSpline<D> {
        let mut curve = self.clone();
        for _ in 0..order {
            curve = curve.derivative();
        }
        curve
    }

    /// Samples the curve every `dt_s` from 0 up to and including `t_final_s`.
    pub fn sample_every(&self, dt_s: f64) -> Vec<(f64, SVector<f64, D>)> {
        sample_times(self.t_final_s, dt_s)
            .map(|t| (t, self.value(t)))
            .collect()
    }
}

/// Times `0, dt, 2 dt, …` up to `t_final_s`, with `t_final_s` itself always included last.
pub fn sample_times(t_final_s: f64, dt_s: f64) -> impl Iterator<Item = f64> {
    let n = (t_final_s / dt_s).floor() as usize;
    let include_end = (n as f64) * dt_s < t_final_s - 1e-12;
    (0..=n)
        .map(move |k| k as f64 * dt_s)
        .chain(include_end.then_some(t_final_s))
}

/// The first control points that reproduce a start state `(p0, v0, a0)` at `t = 0` for a clamped
/// uniform spline of degree `degree` with `n_control` points over `[0, t_final_s]`: returns
/// `q0` (and `q1` when `derivatives >= 1`, `q2` when `derivatives >= 2`). `derivatives` ≤
/// `degree` is the number of derivatives pinned (`state[0]` is the value, `state[k]` the k-th
/// derivative).
pub fn pinned_start<const D: usize>(
    degree: usize,
    n_control: usize,
    t_final_s: f64,
    state: &[SVector<f64, D>],
) -> Vec<SVector<f64, D>> {
    let knots = clamped_uniform_knots(degree, n_control, t_final_s);
    let pinned = state.len().min(degree + 1);
    // Derivative of order k at 0 is the first control point of the k-th derivative curve:
    // D^k_0 = c_k (D^{k-1}_1 − D^{k-1}_0), with c_k = (p−k+1) / (t_{p+1} − t_k).
    // Build a triangle of derivative control points: tri[k][i] = i-th control point of the k-th
    // derivative, for i + k < pinned.
    let coefficient = |k: usize, i: usize| -> f64 {
        // the i-th control point of derivative k is c * (D^{k-1}_{i+1} - D^{k-1}_{i}),
        // c = (p - k + 1) / (t_{i+p+1} - t_{i+k})
        (degree - k + 1) as f64 / (knots[i + degree + 1] - knots[i + k])
    };
    let mut tri: Vec<Vec<SVector<f64, D>>> = vec![Vec::new(); pinned];
    for (k, row) in tri.iter_mut().enumerate() {
        row.resize(pinned - k, SVector::zeros());
        row[0] = state[k];
    }
    // Fill the anti-diagonals: tri[k][i] for i >= 1 from tri[k+1][i-1] and tri[k][i-1].
    for i in 1..pinned {
        for k in (0..pinned - i).rev() {
            // tri[k+1][i-1] = c(k+1, i-1) * (tri[k][i] - tri[k][i-1])
            let c = coefficient(k + 1, i - 1);
            tri[k][i] = tri[k][i - 1] + tri[k + 1][i - 1] / c;
        }
    }
    tri.swap_remove(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn vec3() -> impl Strategy<Value = Vector3<f64>> {
        (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    proptest! {
        #[test]
        fn derivatives_match_finite_differences(
            points in proptest::collection::vec(vec3(), 10),
            t_final in 0.5..5.0f64,
            frac in 0.02..0.98f64,
        ) {
            let spline = BSpline::new(3, t_final, points).unwrap();
            let t = frac * t_final;
            let h = 1e-5 * t_final;
            for order in 1..=3usize {
                let lower = spline.nth_derivative(order - 1);
                let fd = (lower.value(t + h) - lower.value(t - h)) / (2.0 * h);
                let exact = spline.nth_derivative(order).value(t);
                // jerk is piecewise constant: skip points too close to a knot
                let h_seg = spline.segment_duration_s();
                let near_knot = ((t / h_seg) - (t / h_seg).round()).abs() * h_seg < 2.0 * h;
                if order == 3 && near_knot { continue; }
                let scale = 1.0 + exact.norm();
                prop_assert!((fd - exact).norm() < 1e-4 * scale, "order {order}: fd {fd:?} exact {exact:?}");
            }
        }

        #[test]
        fn pinned_start_reproduces_state(
            p0 in vec3(), v0 in vec3(), a0 in vec3(), t_final in 0.5..5.0f64,
            rest in proptest::collection::vec(vec3(), 7),
        ) {
            let first = pinned_start(3, 10, t_final, &[p0, v0, a0]);
            prop_assert_eq!(first.len(), 3);
            let mut points = first.clone();
            points.extend(rest);
            let spline = BSpline::new(3, t_final, points).unwrap();
            prop_assert!((spline.value(0.0) - p0).norm() < 1e-9);
            prop_assert!((spline.derivative().value(0.0) - v0).norm() < 1e-9);
            prop_assert!((spline.nth_derivative(2).value(0.0) - a0).norm() < 1e-8 * (1.0 + a0.norm()));
        }

        #[test]
        fn repeated_last_points_stop(points in proptest::collection::vec(vec3(), 8), t_final in 0.5..5.0f64) {
            let mut points = points;
            let last = points[7];
            points.push(last);
            points.push(last);
            let spline = BSpline::new(3, t_final, points).unwrap();
            prop_assert!((spline.value(t_final) - last).norm() < 1e-12);
            prop_assert!(spline.derivative().value(t_final).norm() < 1e-9);
            prop_assert!(spline.nth_derivative(2).value(t_final).norm() < 1e-7);
        }

        #[test]
        fn reproduces_a_line(a in vec3(), b in vec3(), t_final in 0.5..5.0f64, frac in 0.0..1.0f64) {
            // Greville abscissae of a clamped uniform cubic: control points on the line at those
            // parameters reproduce the line exactly (linear precision).
            let n = 10;
            let knots = clamped_uniform_knots(3, n, t_final);
            let points: Vec<Vector3<f64>> = (0..n)
                .map(|i| {
                    let greville = (knots[i + 1] + knots[i + 2] + knots[i + 3]) / 3.0;
                    a + (b - a) * (greville / t_final)
                })
                .collect();
            let spline = BSpline::new(3, t_final, points).unwrap();
            let t = frac * t_final;
            prop_assert!((spline.value(t) - (a + (b - a) * frac)).norm() < 1e-9);
        }
    }

    #[test]
    fn knots_are_clamped_and_uniform() {
        let k = clamped_uniform_knots(3, 10, 7.0);
        assert_eq!(
            k,
            vec![0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 7.0, 7.0, 7.0]
        );
        let k = clamped_uniform_knots(2, 9, 7.0);
        assert_eq!(k.len(), 12);
    }

    #[test]
    fn quadratic_yaw_pins_value_and_rate() {
        let first = pinned_start::<1>(
            2,
            9,
            2.0,
            &[SVector::<f64, 1>::new(0.3), SVector::<f64, 1>::new(-1.2)],
        );
        let mut points = first;
        points.extend((0..7).map(|i| SVector::<f64, 1>::new(i as f64)));
        let spline = BSpline::new(2, 2.0, points).unwrap();
        assert!((spline.value(0.0)[0] - 0.3).abs() < 1e-12);
        assert!((spline.derivative().value(0.0)[0] + 1.2).abs() < 1e-12);
    }

    #[test]
    fn sample_times_include_the_end() {
        let t: Vec<f64> = sample_times(0.025, 0.01).collect();
        assert_eq!(t.len(), 4);
        assert!((t[3] - 0.025).abs() < 1e-15);
        let t: Vec<f64> = sample_times(0.02, 0.01).collect();
        assert_eq!(t.len(), 3);
    }
}

/// A B-spline converted to one polynomial per segment (power basis in the local time
/// `τ = t − t_segment_start`), for fast dense evaluation of the value and its derivatives.
/// The coefficients of every derivative are formed once, so an evaluation is one Horner pass.
#[derive(Clone, Debug)]
pub struct PiecewisePolynomial<const D: usize> {
    degree: usize,
    segments: usize,
    segment_duration_s: f64,
    /// `coefficients[order][s * (degree + 1) + m]` multiplies `τ^m` in the `order`-th
    /// derivative on segment `s` (terms past `degree − order` are zero).
    coefficients: Vec<Vec<SVector<f64, D>>>,
}

impl<const D: usize> PiecewisePolynomial<D> {
    pub fn from_spline(spline: &BSpline<D>) -> Self {
        let mut derivatives: Vec<BSpline<D>> = Vec::with_capacity(spline.degree());
        for _ in 0..spline.degree() {
            let next = derivatives.last().unwrap_or(spline).derivative();
            derivatives.push(next);
        }
        Self::with_derivatives(spline, &derivatives)
    }

    /// The same polynomial from a spline and its derivative curves (`derivatives[k − 1]` the
    /// k-th, as [`BSpline::derivative`] makes them), for a caller that has them already; too
    /// few are made here.
    pub fn with_derivatives(spline: &BSpline<D>, derivatives: &[BSpline<D>]) -> Self {
        let p = spline.degree();
        if derivatives.len() < p {
            return Self::from_spline(spline);
        }
        let h = spline.segment_duration_s();
        let segments = spline.segments();
        // Taylor coefficients c_k = f^(k)(t0) / k! of each segment, from the derivative splines.
        let mut taylor = vec![SVector::<f64, D>::zeros(); segments * (p + 1)];
        let mut factorial = 1.0;
        for (k, derivative) in std::iter::once(spline)
            .chain(derivatives)
            .enumerate()
            .take(p + 1)
        {
            if k > 0 {
                factorial *= k as f64;
            }
            for s in 0..segments {
                let piece = s.min(derivative.segments() - 1);
                taylor[s * (p + 1) + k] =
                    derivative.value_on_segment(piece, s as f64 * h) / factorial;
            }
        }
        // d^order/dτ^order of Σ c_k τ^k = Σ_m c_(m+order) (m+order)!/m! τ^m
        let coefficients = (0..=p)
            .map(|order| {
                let mut out = vec![SVector::<f64, D>::zeros(); segments * (p + 1)];
                for s in 0..segments {
                    for m in 0..=(p - order) {
                        let falling: f64 = ((m + 1)..=(m + order)).map(|i| i as f64).product();
                        out[s * (p + 1) + m] = taylor[s * (p + 1) + m + order] * falling;
                    }
                }
                out
            })
            .collect();
        Self {
            degree: p,
            segments,
            segment_duration_s: h,
            coefficients,
        }
    }

    /// The segment holding `t_s` (clamped to the span's segments) and the time into it (s).
    pub fn locate(&self, t_s: f64) -> (usize, f64) {
        let s = ((t_s.max(0.0) / self.segment_duration_s) as usize).min(self.segments - 1);
        (s, t_s - s as f64 * self.segment_duration_s)
    }

    /// The `order`-th derivative at `t_s` (clamped to the span's segments).
    pub fn derivative(&self, t_s: f64, order: usize) -> SVector<f64, D> {
        let (segment, tau_s) = self.locate(t_s);
        self.derivative_on(segment, tau_s, order)
    }

    /// The `order`-th derivative `tau_s` into `segment` (as [`Self::locate`] gives them), for
    /// a caller that wants several orders at one time without locating it again.
    pub fn derivative_on(&self, segment: usize, tau_s: f64, order: usize) -> SVector<f64, D> {
        if order > self.degree {
            return SVector::zeros();
        }
        let start = segment * (self.degree + 1);
        let c = &self.coefficients[order][start..start + self.degree + 1 - order];
        c.iter()
            .rev()
            .fold(SVector::zeros(), |acc, ck| acc * tau_s + ck)
    }

    pub fn value(&self, t_s: f64) -> SVector<f64, D> {
        self.derivative(t_s, 0)
    }
}

#[cfg(test)]
mod piecewise_tests {
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn piecewise_polynomial_matches_de_boor(
            points in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64), 10),
            t_final in 0.5..5.0f64,
            frac in 0.0..1.0f64,
        ) {
            let points = points.into_iter().map(|(x, y, z)| Vector3::new(x, y, z)).collect();
            let spline = BSpline::new(3, t_final, points).unwrap();
            let poly = PiecewisePolynomial::from_spline(&spline);
            let t = frac * t_final;
            for order in 0..=3 {
                let a = poly.derivative(t, order);
                let b = spline.nth_derivative(order).value(t);
                prop_assert!((a - b).norm() < 1e-8 * (1.0 + b.norm()), "order {order}");
            }
            prop_assert!(poly.derivative(t, 4).norm() == 0.0);
        }
    }
}
