//! The position QP as a projection. Its Hessian is one 5 × 5 block `H` per axis (the jerk
//! integral, the goal term and the regulariser act on each axis alike), so with the Cholesky
//! factor `H = L Lᵀ` and `y = Lᵀ x` per axis the objective `½ xᵀPx + qᵀx` is `½ ‖y − y₀‖²` up
//! to a constant (`y₀ = −L⁻¹ q`) and each row `a·x ≤ b` is `(L⁻¹ a)·y ≤ b`. The change of
//! variables is exact, so [`cgd_qp::ScreenedProjection`]'s screening (which rows can bind,
//! every other row checked at the answer) applies to the QP; clarabel solves the QP as written
//! on the working rows (the whitened rows carry P's conditioning, up to 10⁶ here, and make
//! clarabel call barely feasible problems infeasible), and `y = Lᵀ x` maps its answers.

use cgd_trajectory::FREE_POSITION_POINTS;
use nalgebra::{Cholesky, SMatrix, SVector, U5};

use crate::position::POSITION_VARIABLES;

const POINTS: usize = FREE_POSITION_POINTS;
type Block = SMatrix<f64, POINTS, POINTS>;
type PointVector = SVector<f64, POINTS>;

/// The whitening of one Hessian block.
pub(crate) struct Whitening {
    cholesky: Cholesky<f64, U5>,
}

impl Whitening {
    /// `None` when `block` has no Cholesky factor (not positive definite: a zero jerk weight
    /// and regulariser); the QP is then solved as given.
    pub(crate) fn new(block: &[[f64; POINTS]; POINTS]) -> Option<Self> {
        let h = Block::from_fn(|k, l| block[k][l]);
        h.cholesky().map(|cholesky| Self { cholesky })
    }

    /// `v` (variables point-major: `3k + axis`) with `map` applied in place to each axis's 5
    /// numbers.
    fn per_axis(v: &mut [f64], map: impl Fn(&mut PointVector)) {
        for axis in 0..3 {
            let mut part = PointVector::from_fn(|k, _| v[3 * k + axis]);
            map(&mut part);
            for k in 0..POINTS {
                v[3 * k + axis] = part[k];
            }
        }
    }

    /// `v ← L⁻¹ v` per axis.
    fn forward(&self, v: &mut [f64]) {
        let l = self.cholesky.l_dirty();
        Self::per_axis(v, |part| {
            l.solve_lower_triangular_mut(part);
        });
    }

    /// The projection's target `y₀ = −L⁻¹ q`.
    pub(crate) fn target(&self, q: &[f64; POSITION_VARIABLES]) -> [f64; POSITION_VARIABLES] {
        let mut y = q.map(|v| -v);
        self.forward(&mut y);
        y
    }

    /// Rows `a` (dense, `POSITION_VARIABLES` each) whitened in place: `a ← L⁻¹ a` per axis.
    pub(crate) fn rows(&self, a: &mut [f64]) {
        for row in a.chunks_exact_mut(POSITION_VARIABLES) {
            self.forward(row);
        }
    }

    /// The projection's variables from the QP's: `y = Lᵀ x` per axis.
    pub(crate) fn whiten(&self, x: &[f64]) -> Vec<f64> {
        let mut y = x.to_vec();
        let l = self.cholesky.l();
        Self::per_axis(&mut y, |part| *part = l.tr_mul(part));
        y
    }

    /// The QP's variables from the projection's: `x = L⁻ᵀ y` per axis.
    pub(crate) fn unwhiten(&self, y: &[f64]) -> [f64; POSITION_VARIABLES] {
        let mut x = [0.0; POSITION_VARIABLES];
        x.copy_from_slice(&y[..POSITION_VARIABLES]);
        let l = self.cholesky.l_dirty();
        Self::per_axis(&mut x, |part| {
            l.tr_solve_lower_triangular_mut(part);
        });
        x
    }
}

/// Dense row-major rows (`POSITION_VARIABLES` columns) as compressed columns, exact zeros
/// left out: `(colptr, rowval, nzval)`.
pub(crate) fn compressed_columns(a: &[f64]) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let n = POSITION_VARIABLES;
    let rows = a.len() / n;
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(a.len() / 2);
    let mut nzval = Vec::with_capacity(a.len() / 2);
    colptr.push(0);
    for col in 0..n {
        for row in 0..rows {
            let value = a[row * n + col];
            if value != 0.0 {
                rowval.push(row);
                nzval.push(value);
            }
        }
        colptr.push(rowval.len());
    }
    (colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// `(L⁻¹ a)·(Lᵀ x) = a·x` and `½ ‖Lᵀx − y₀‖² = ½ xᵀPx + qᵀx + const`: the change of
        /// variables keeps every row and the objective (up to its constant).
        #[test]
        fn whitening_keeps_rows_and_objective(
            g in proptest::collection::vec(-1.0f64..1.0, 25),
            q in proptest::collection::vec(-3.0f64..3.0, 15),
            a in proptest::collection::vec(-2.0f64..2.0, 15),
            x in proptest::collection::vec(-2.0f64..2.0, 15),
        ) {
            let mut block = [[0.0; POINTS]; POINTS];
            for k in 0..POINTS {
                for l in 0..POINTS {
                    block[k][l] = (0..POINTS).map(|j| g[k * 5 + j] * g[l * 5 + j]).sum::<f64>();
                }
                block[k][k] += 0.1;
            }
            let whitening = Whitening::new(&block).unwrap();
            let y = whitening.whiten(&x);
            let back = whitening.unwhiten(&y);
            for j in 0..POSITION_VARIABLES {
                prop_assert!((back[j] - x[j]).abs() < 1e-9, "{j}: {} vs {}", back[j], x[j]);
            }
            let mut row = a.clone();
            whitening.rows(&mut row);
            let ax: f64 = a.iter().zip(&x).map(|(a, x)| a * x).sum();
            let wy: f64 = row.iter().zip(&y).map(|(w, y)| w * y).sum();
            prop_assert!((ax - wy).abs() < 1e-9 * (1.0 + ax.abs()), "{ax} vs {wy}");
            let q: [f64; POSITION_VARIABLES] = std::array::from_fn(|j| q[j]);
            let target = whitening.target(&q);
            let objective = |x: &[f64], y: &[f64]| {
                let mut quadratic = 0.0;
                for axis in 0..3 {
                    for k in 0..POINTS {
                        for l in 0..POINTS {
                            quadratic += 0.5 * x[3 * k + axis] * block[k][l] * x[3 * l + axis];
                        }
                    }
                }
                let linear: f64 = q.iter().zip(x).map(|(q, x)| q * x).sum();
                let projected: f64 = y.iter().zip(&target).map(|(y, t)| 0.5 * (y - t).powi(2)).sum();
                projected - (quadratic + linear)
            };
            // the difference is the same constant at x and at 0
            let zero = [0.0; POSITION_VARIABLES];
            let (at_x, at_zero) = (objective(&x, &y), objective(&zero, &zero));
            prop_assert!((at_x - at_zero).abs() < 1e-8 * (1.0 + at_zero.abs()), "{at_x} vs {at_zero}");
        }
    }

    #[test]
    fn a_semidefinite_block_has_no_whitening() {
        let mut block = [[0.0; POINTS]; POINTS];
        block[POINTS - 1][POINTS - 1] = 2.0;
        assert!(Whitening::new(&block).is_none());
    }

    #[test]
    fn compressed_columns_leave_zeros_out() {
        let mut a = vec![0.0; 2 * POSITION_VARIABLES];
        a[3] = 1.5; // row 0, col 3
        a[POSITION_VARIABLES + 3] = -2.0; // row 1, col 3
        a[POSITION_VARIABLES + 14] = 4.0; // row 1, col 14
        let (colptr, rowval, nzval) = compressed_columns(&a);
        assert_eq!(colptr.len(), POSITION_VARIABLES + 1);
        assert_eq!(colptr[3..5], [0, 2]);
        assert_eq!(rowval, vec![0, 1, 1]);
        assert_eq!(nzval, vec![1.5, -2.0, 4.0]);
    }
}
