//! The dynamic constraints as linear algebra: per-axis bounds on the velocity, acceleration and
//! jerk control points (and the yaw rate) of a clamped uniform B-spline, written as
//! `A_dyn(t_f) q <= b_dyn` over the flattened control points, with `dA_dyn/dt_f` in closed form.
//!
//! Because the knots of a clamped uniform spline scale with `t_f`, the k-th derivative operator
//! is `D_k(t_f) = D̂_k / t_f^k` with `D̂_k` fixed, so `dD_k/dt_f = −k D̂_k / t_f^(k+1)`.
//! For `D`-dimensional control points flattened point-major (`q[i·D + axis]`), every operator
//! row `r` and axis gives two rows of `A_dyn`: `+D_r q_axis <= limit_r` and `−D_r q_axis <= limit_r`.

use nalgebra::{DMatrix, DVector, SVector};

use crate::bspline::clamped_uniform_knots;

/// One bounded derivative order and its per-axis limit (absolute value).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DerivativeBound {
    /// 1 = velocity (or yaw rate), 2 = acceleration, 3 = jerk.
    pub order: usize,
    pub limit: f64,
}

/// Which derivative control point an operator row bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowKind {
    pub order: usize,
    /// Index of the derivative control point (0-based).
    pub index: usize,
}

/// The derivative operators of one clamped uniform spline shape, for one `t_f`.
#[derive(Clone, Debug)]
pub struct DynamicConstraints<const D: usize> {
    n_control: usize,
    t_final_s: f64,
    /// Row-major `rows × n_control`: each row maps one axis' control points to one derivative
    /// control point.
    operator: Vec<f64>,
    d_operator_d_tf: Vec<f64>,
    rows: Vec<RowKind>,
    limits: Vec<f64>,
}

/// Unit-duration derivative operators of a spline shape, computed once and rescaled per `t_f`.
#[derive(Clone, Debug)]
pub struct ConstraintShape {
    degree: usize,
    n_control: usize,
    /// Row-major `rows × n_control` operators at `t_f = 1`.
    unit_operator: Vec<f64>,
    rows: Vec<RowKind>,
    bounds: Vec<DerivativeBound>,
}

/// See [`DynamicConstraints::row_band`].
fn row_band(row: RowKind, n_control: usize) -> std::ops::Range<usize> {
    row.index..(row.index + row.order + 1).min(n_control)
}

impl ConstraintShape {
    /// Precomputes the unit operators for a clamped uniform spline of `degree` with `n_control`
    /// control points and the given bounds (orders must be ≤ degree).
    pub fn new(degree: usize, n_control: usize, bounds: &[DerivativeBound]) -> Self {
        let knots = clamped_uniform_knots(degree, n_control, 1.0);
        // operators[k] = matrix (n_control - k) × n_control mapping points to k-th derivative points
        let mut current = DMatrix::<f64>::identity(n_control, n_control);
        let mut per_order = vec![current.clone()];
        for k in 1..=degree {
            let rows = n_control - k;
            let mut diff = DMatrix::<f64>::zeros(rows, rows + 1);
            for i in 0..rows {
                let c = (degree - k + 1) as f64 / (knots[i + degree + 1] - knots[i + k]);
                diff[(i, i)] = -c;
                diff[(i, i + 1)] = c;
            }
            current = diff * current;
            per_order.push(current.clone());
        }
        let mut unit_operator = Vec::new();
        let mut rows = Vec::new();
        for bound in bounds {
            let m = &per_order[bound.order];
            for i in 0..m.nrows() {
                rows.push(RowKind {
                    order: bound.order,
                    index: i,
                });
                unit_operator.extend((0..n_control).map(|j| m[(i, j)]));
            }
        }
        Self {
            degree,
            n_control,
            unit_operator,
            rows,
            bounds: bounds.to_vec(),
        }
    }

    pub fn degree(&self) -> usize {
        self.degree
    }
    pub fn n_control(&self) -> usize {
        self.n_control
    }
    pub fn bounds(&self) -> &[DerivativeBound] {
        &self.bounds
    }

    /// Operator rows (each bounds one derivative control point on every axis).
    pub fn rows(&self) -> &[RowKind] {
        &self.rows
    }

    /// Row `r`'s unit-duration coefficients on its band ([`DynamicConstraints::row_band`]),
    /// and that band: at `t_f` the row is these times `t_f^-k`.
    pub fn unit_row_band(&self, r: usize) -> (&[f64], std::ops::Range<usize>) {
        let band = row_band(self.rows[r], self.n_control);
        let start = r * self.n_control;
        (
            &self.unit_operator[start + band.start..start + band.end],
            band,
        )
    }

    /// The same shape with other limits (same orders, same order of bounds).
    pub fn with_limits(&self, limits: &[f64]) -> Self {
        let mut shape = self.clone();
        for (bound, &limit) in shape.bounds.iter_mut().zip(limits) {
            bound.limit = limit;
        }
        shape
    }

    /// The operators and their `t_f`-derivative at `t_final_s`.
    pub fn at<const D: usize>(&self, t_final_s: f64) -> DynamicConstraints<D> {
        let mut constraints = DynamicConstraints {
            n_control: self.n_control,
            t_final_s,
            operator: vec![0.0; self.unit_operator.len()],
            d_operator_d_tf: vec![0.0; self.unit_operator.len()],
            rows: self.rows.clone(),
            limits: self
                .rows
                .iter()
                .map(|row| self.limit_of(row.order))
                .collect(),
        };
        self.assemble_into(t_final_s, &mut constraints);
        constraints
    }

    /// Re-assembles `constraints` in place for another `t_final_s` (no allocation).
    pub fn assemble_into<const D: usize>(
        &self,
        t_final_s: f64,
        constraints: &mut DynamicConstraints<D>,
    ) {
        constraints.t_final_s = t_final_s;
        let n = self.n_control;
        for (r, row) in self.rows.iter().enumerate() {
            let k = row.order as i32;
            let scale = t_final_s.powi(-k);
            let d_scale = -(k as f64) * t_final_s.powi(-k - 1);
            // outside the row's band the unit operator is exactly zero, and so stays its
            // scaled copy (set by `at`)
            let band = row_band(*row, n);
            let (lo, hi) = (r * n + band.start, r * n + band.end);
            let unit = &self.unit_operator[lo..hi];
            let op = &mut constraints.operator[lo..hi];
            for (o, u) in op.iter_mut().zip(unit) {
                *o = u * scale;
            }
            let dop = &mut constraints.d_operator_d_tf[lo..hi];
            for (o, u) in dop.iter_mut().zip(unit) {
                *o = u * d_scale;
            }
        }
    }

    /// The bound on derivatives of `order` (infinite when none).
    pub fn limit_of(&self, order: usize) -> f64 {
        self.bounds
            .iter()
            .find(|b| b.order == order)
            .map_or(f64::INFINITY, |b| b.limit)
    }
}

impl<const D: usize> DynamicConstraints<D> {
    pub fn t_final_s(&self) -> f64 {
        self.t_final_s
    }
    pub fn n_control(&self) -> usize {
        self.n_control
    }
    /// Operator rows (each bounds one derivative control point on every axis).
    pub fn rows(&self) -> &[RowKind] {
        &self.rows
    }
    /// Row `r` of the per-axis operator (`n_control` coefficients).
    pub fn operator_row(&self, r: usize) -> &[f64] {
        &self.operator[r * self.n_control..(r + 1) * self.n_control]
    }
    /// Row `r` of `d(operator)/dt_f`.
    pub fn d_operator_row_d_tf(&self, r: usize) -> &[f64] {
        &self.d_operator_d_tf[r * self.n_control..(r + 1) * self.n_control]
    }
    /// The control points operator row `r` reads: a derivative of order k at index i is a
    /// combination of points i..=i+k, and every other coefficient is exactly zero.
    pub fn row_band(&self, r: usize) -> std::ops::Range<usize> {
        row_band(self.rows[r], self.n_control)
    }
    pub fn row_limit(&self, r: usize) -> f64 {
        self.limits[r]
    }

    /// The derivative control point of each operator row: `D_r q` on every axis.
    pub fn apply(&self, q: &[SVector<f64, D>]) -> Vec<SVector<f64, D>> {
        (0..self.rows.len())
            .map(|r| apply_row(self.operator_row(r), q))
            .collect()
    }

    /// Number of rows of the full `A_dyn`.
    pub fn n_rows(&self) -> usize {
        2 * D * self.rows.len()
    }

    /// Index of the full-matrix row for operator row `r`, axis `axis`, sign (+ first).
    pub fn full_row_index(r: usize, axis: usize, positive: bool) -> usize {
        (r * D + axis) * 2 + usize::from(!positive)
    }

    /// `f = b_dyn − A_dyn q` (non-negative where the constraints hold), in full-row order.
    pub fn slack(&self, q: &[SVector<f64, D>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.n_rows());
        for r in 0..self.rows.len() {
            let value = apply_row(self.operator_row(r), q);
            for axis in 0..D {
                out.push(self.limits[r] - value[axis]);
                out.push(self.limits[r] + value[axis]);
            }
        }
        out
    }

    /// `df/dt_f = −(dA_dyn/dt_f) q`, in full-row order.
    pub fn slack_derivative_tf(&self, q: &[SVector<f64, D>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.n_rows());
        for r in 0..self.rows.len() {
            let value = apply_row(self.d_operator_row_d_tf(r), q);
            for axis in 0..D {
                out.push(-value[axis]);
                out.push(value[axis]);
            }
        }
        out
    }

    /// The most violated (smallest) slack `f_j` and `(df/dt_f)_j` at that row, without
    /// allocating: the input of the paper's t_f guide.
    pub fn most_violated(&self, q: &[SVector<f64, D>]) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0);
        for r in 0..self.rows.len() {
            let value = apply_row(self.operator_row(r), q);
            let d_value = apply_row(self.d_operator_row_d_tf(r), q);
            for axis in 0..D {
                let upper = self.limits[r] - value[axis];
                if upper < best.0 {
                    best = (upper, -d_value[axis]);
                }
                let lower = self.limits[r] + value[axis];
                if lower < best.0 {
                    best = (lower, d_value[axis]);
                }
            }
        }
        best
    }

    /// The full dense `A_dyn` over point-major flattened control points.
    pub fn dense_a(&self) -> DMatrix<f64> {
        self.dense_from(&self.operator)
    }
    /// The full dense `dA_dyn/dt_f`.
    pub fn dense_da_dtf(&self) -> DMatrix<f64> {
        self.dense_from(&self.d_operator_d_tf)
    }
    /// The full `b_dyn`.
    pub fn dense_b(&self) -> DVector<f64> {
        DVector::from_iterator(
            self.n_rows(),
            (0..self.rows.len()).flat_map(|r| std::iter::repeat_n(self.limits[r], 2 * D)),
        )
    }

    fn dense_from(&self, operator: &[f64]) -> DMatrix<f64> {
        let n = self.n_control;
        let mut a = DMatrix::zeros(self.n_rows(), n * D);
        for r in 0..self.rows.len() {
            for axis in 0..D {
                for j in 0..n {
                    let c = operator[r * n + j];
                    a[(Self::full_row_index(r, axis, true), j * D + axis)] = c;
                    a[(Self::full_row_index(r, axis, false), j * D + axis)] = -c;
                }
            }
        }
        a
    }
}

fn apply_row<const D: usize>(row: &[f64], q: &[SVector<f64, D>]) -> SVector<f64, D> {
    row.iter()
        .zip(q)
        .fold(SVector::zeros(), |acc, (c, p)| acc + p * *c)
}

/// Flattens control points point-major: `[p0x, p0y, p0z, p1x, …]`.
pub fn flatten<const D: usize>(q: &[SVector<f64, D>]) -> DVector<f64> {
    DVector::from_iterator(q.len() * D, q.iter().flat_map(|p| p.iter().copied()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bspline::BSpline;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    fn shape() -> ConstraintShape {
        ConstraintShape::new(
            3,
            10,
            &[
                DerivativeBound {
                    order: 1,
                    limit: 2.5,
                },
                DerivativeBound {
                    order: 2,
                    limit: 5.5,
                },
                DerivativeBound {
                    order: 3,
                    limit: 30.0,
                },
            ],
        )
    }

    fn points() -> impl Strategy<Value = Vec<Vector3<f64>>> {
        proptest::collection::vec(
            (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z)),
            10,
        )
    }

    proptest! {
        #[test]
        fn a_dyn_q_equals_derivative_control_points(q in points(), t_final in 0.3..6.0f64) {
            let constraints = shape().at::<3>(t_final);
            let spline = BSpline::new(3, t_final, q.clone()).unwrap();
            let aq = constraints.dense_a() * flatten(&q);
            for (r, row) in constraints.rows().iter().enumerate() {
                let expected = spline.nth_derivative(row.order).control_points()[row.index];
                for axis in 0..3 {
                    let got = aq[DynamicConstraints::<3>::full_row_index(r, axis, true)];
                    prop_assert!((got - expected[axis]).abs() < 1e-9 * (1.0 + expected[axis].abs()));
                    let neg = aq[DynamicConstraints::<3>::full_row_index(r, axis, false)];
                    prop_assert!((neg + expected[axis]).abs() < 1e-9 * (1.0 + expected[axis].abs()));
                }
            }
            // slack is b - A q
            let slack = constraints.slack(&q);
            let expected = constraints.dense_b() - aq;
            for (s, e) in slack.iter().zip(expected.iter()) {
                prop_assert!((s - e).abs() < 1e-9 * (1.0 + e.abs()));
            }
        }

        #[test]
        fn da_dtf_matches_finite_differences(q in points(), t_final in 0.3..6.0f64) {
            let s = shape();
            let h = 1e-6 * t_final;
            let fd = (s.at::<3>(t_final + h).dense_a() - s.at::<3>(t_final - h).dense_a()) / (2.0 * h);
            let exact = s.at::<3>(t_final).dense_da_dtf();
            let err = (&fd - &exact).abs().max();
            prop_assert!(err < 1e-5 * (1.0 + exact.abs().max()), "err {err}");
            let constraints = s.at::<3>(t_final);
            let df = constraints.slack_derivative_tf(&q);
            let expected = -(exact * flatten(&q));
            for (a, b) in df.iter().zip(expected.iter()) {
                prop_assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()));
            }
            let (f_min, df_min) = constraints.most_violated(&q);
            let slack = constraints.slack(&q);
            let j = slack.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
            prop_assert!((f_min - slack[j]).abs() < 1e-12);
            prop_assert!((df_min - df[j]).abs() < 1e-9 * (1.0 + df[j].abs()));
        }
    }

    #[test]
    fn reassembly_in_place_matches_fresh() {
        let s = shape();
        let mut c = s.at::<3>(1.0);
        s.assemble_into(2.7, &mut c);
        let fresh = s.at::<3>(2.7);
        assert_eq!(c.dense_a(), fresh.dense_a());
        assert_eq!(c.dense_da_dtf(), fresh.dense_da_dtf());
    }

    #[test]
    fn coefficients_outside_a_rows_band_are_exactly_zero() {
        let c = shape().at::<3>(1.7);
        for r in 0..c.rows().len() {
            let band = c.row_band(r);
            assert!(!band.is_empty());
            for (j, (a, d)) in c
                .operator_row(r)
                .iter()
                .zip(c.d_operator_row_d_tf(r))
                .enumerate()
            {
                if !band.contains(&j) {
                    assert_eq!((*a, *d), (0.0, 0.0), "row {r} column {j}");
                }
            }
        }
    }

    #[test]
    fn row_counts() {
        let c = shape().at::<3>(2.0);
        assert_eq!(c.rows().len(), 9 + 8 + 7);
        assert_eq!(c.n_rows(), 2 * 3 * 24);
    }
}
