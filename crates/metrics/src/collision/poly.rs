//! Small dense real polynomials in the power basis, stored inline (at most
//! [`MAX_COEFFICIENTS`] coefficients, so no allocation), and a real-root finder on a closed
//! interval, for the exact collision test of [`super`].
//!
//! One file, though over 600 lines: the polynomial type, its root finder and their property
//! tests (about a quarter of the file) belong together.
//!
//! The root finder is recursive: the real roots of the derivative split `[a, b]` into pieces on
//! which the polynomial is monotone ([`MonotonePieces`]); a piece whose end values have strictly
//! opposite signs holds exactly one root, located by safeguarded Newton iteration inside a
//! shrinking bracket until the bracket is at most [`ROOT_TOLERANCE`] wide (or no floating-point
//! number lies strictly inside it). A piece end whose value is zero within the rounding-error
//! bound of Horner's rule counts as a root itself, so a double root (a tangency) is reported
//! once, at the critical point, instead of being lost between two same-signed piece ends.
//!
//! "Exact" therefore means: every sign change of the polynomial *as evaluated in floating point*
//! is found to within [`ROOT_TOLERANCE`]; near a root of multiplicity `k` the computed and the
//! true root can differ by about `(rounding error / |p^(k)|)^(1/k)`, as for any method.

use std::ops::{Add, Neg, Sub};

/// Capacity of a [`Poly`]: degree at most 7, enough for the squared distance between two
/// cubics (degree 6). Kept small because every polynomial lives on the stack and is copied.
pub const MAX_COEFFICIENTS: usize = 8;
/// Highest degree a [`Poly`] can hold.
pub const MAX_DEGREE: usize = MAX_COEFFICIENTS - 1;
/// Width (in the polynomial's variable) below which a root's bracket counts as converged.
pub const ROOT_TOLERANCE: f64 = 1e-12;
/// Capacity of [`Roots`]: the finder reports at most `2 n − 1` roots for degree `n` (each piece
/// end at most once, each piece interior at most once but only between two non-zero ends).
pub const MAX_ROOTS: usize = 2 * MAX_COEFFICIENTS;
/// Iteration cap of one bracketed solve (bisection alone halves a bracket of 1e3 down to
/// 1e-12 in 50 steps), so a NaN or a pathological input can never loop for long.
const MAX_BRACKET_ITERATIONS: usize = 200;

/// `BINOMIAL[n][k]` = C(n, k) for `n < MAX_COEFFICIENTS`, built at compile time.
const BINOMIAL: [[f64; MAX_COEFFICIENTS]; MAX_COEFFICIENTS] = {
    let mut table = [[0.0; MAX_COEFFICIENTS]; MAX_COEFFICIENTS];
    let mut n = 0;
    while n < MAX_COEFFICIENTS {
        table[n][0] = 1.0;
        let mut k = 1;
        while k <= n {
            table[n][k] = table[n - 1][k - 1] + table[n - 1][k];
            k += 1;
        }
        n += 1;
    }
    table
};

/// A real polynomial `Σ c_k x^k` with at most [`MAX_COEFFICIENTS`] coefficients; trailing
/// (highest-order) exact zeros are trimmed, so `coefficients().len() − 1` is the degree.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Poly {
    coefficients: [f64; MAX_COEFFICIENTS],
    len: usize,
}

impl Default for Poly {
    fn default() -> Self {
        Self::ZERO
    }
}

impl Poly {
    pub const ZERO: Poly = Poly {
        coefficients: [0.0; MAX_COEFFICIENTS],
        len: 0,
    };

    pub fn constant(value: f64) -> Self {
        let mut p = Self::ZERO;
        p.coefficients[0] = value;
        p.len = 1;
        p.trimmed()
    }

    /// `coefficients[k]` multiplies `x^k`; `None` when the trimmed degree exceeds [`MAX_DEGREE`].
    pub fn from_coefficients(coefficients: &[f64]) -> Option<Self> {
        let mut len = coefficients.len();
        while len > 0 && coefficients[len - 1] == 0.0 {
            len -= 1;
        }
        if len > MAX_COEFFICIENTS {
            return None;
        }
        let mut p = Self::ZERO;
        p.coefficients[..len].copy_from_slice(&coefficients[..len]);
        p.len = len;
        Some(p)
    }

    fn trimmed(mut self) -> Self {
        while self.len > 0 && self.coefficients[self.len - 1] == 0.0 {
            self.len -= 1;
        }
        self
    }

    /// The coefficients from `x^0` up to the leading non-zero one (empty for the zero polynomial).
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients[..self.len]
    }

    pub fn is_zero(&self) -> bool {
        self.len == 0
    }

    /// The degree (0 for constants and for the zero polynomial).
    pub fn degree(&self) -> usize {
        self.len.saturating_sub(1)
    }

    pub fn is_finite(&self) -> bool {
        self.coefficients().iter().all(|c| c.is_finite())
    }

    /// Horner evaluation.
    pub fn eval(&self, x: f64) -> f64 {
        self.coefficients()
            .iter()
            .rev()
            .fold(0.0, |acc, &c| acc * x + c)
    }

    /// Value and first derivative at `x`, in one Horner pass.
    pub fn eval_with_derivative(&self, x: f64) -> (f64, f64) {
        let mut value = 0.0;
        let mut slope = 0.0;
        for &c in self.coefficients().iter().rev() {
            slope = slope * x + value;
            value = value * x + c;
        }
        (value, slope)
    }

    /// A bound on the rounding error of [`Poly::eval`] at `x`: `γ_{2n} Σ |c_k| |x|^k`
    /// (Higham, Accuracy and Stability of Numerical Algorithms, §5.1), doubled for safety.
    pub fn eval_error_bound(&self, x: f64) -> f64 {
        let n = self.len as f64;
        let absolute = self
            .coefficients()
            .iter()
            .rev()
            .fold(0.0, |acc, &c| acc * x.abs() + c.abs());
        4.0 * n * f64::EPSILON * absolute
    }

    pub fn derivative(&self) -> Self {
        let mut d = Self::ZERO;
        for k in 1..self.len {
            d.coefficients[k - 1] = self.coefficients[k] * k as f64;
        }
        d.len = self.len.saturating_sub(1);
        d.trimmed()
    }

    pub fn scale(&self, factor: f64) -> Self {
        let mut p = *self;
        for c in &mut p.coefficients[..p.len] {
            *c *= factor;
        }
        p.trimmed()
    }

    pub fn add_constant(&self, value: f64) -> Self {
        let mut p = *self;
        p.coefficients[0] += value;
        p.len = p.len.max(1);
        p.trimmed()
    }

    /// The product; `None` when its degree would exceed [`MAX_DEGREE`].
    pub fn mul(&self, other: &Poly) -> Option<Self> {
        if self.is_zero() || other.is_zero() {
            return Some(Self::ZERO);
        }
        let len = self.len + other.len - 1;
        if len > MAX_COEFFICIENTS {
            return None;
        }
        let mut p = Self::ZERO;
        for (i, &a) in self.coefficients().iter().enumerate() {
            for (j, &b) in other.coefficients().iter().enumerate() {
                p.coefficients[i + j] += a * b;
            }
        }
        p.len = len;
        Some(p.trimmed())
    }

    /// `q(x) = p(x + delta)` (Taylor shift by repeated synthetic division, `O(n²)`).
    pub fn shifted(&self, delta: f64) -> Self {
        let mut p = *self;
        let n = p.len;
        for k in 0..n.saturating_sub(1) {
            for j in (k..n - 1).rev() {
                p.coefficients[j] += delta * p.coefficients[j + 1];
            }
        }
        p.trimmed()
    }

    /// An enclosure `(low, high)` of the values on `[0, length]`: the extreme Bernstein
    /// coefficients of the polynomial on that interval (convex-hull property), widened by a
    /// bound on their rounding error. Cheap (`O(n²)`), and tight when the interval is short.
    pub fn range_on(&self, length: f64) -> (f64, f64) {
        let n = self.degree();
        if self.is_zero() {
            return (0.0, 0.0);
        }
        // a_k = c_k L^k: the polynomial in u = x / L on [0, 1]
        let mut scaled = [0.0; MAX_COEFFICIENTS];
        let mut power = 1.0;
        for (k, &c) in self.coefficients().iter().enumerate() {
            scaled[k] = c * power;
            power *= length;
        }
        // b_j = Σ_{k ≤ j} C(j, k) / C(n, k) a_k
        for (k, a) in scaled[..=n].iter_mut().enumerate() {
            *a /= BINOMIAL[n][k];
        }
        let mut low = f64::INFINITY;
        let mut high = f64::NEG_INFINITY;
        for row in &BINOMIAL[..=n] {
            let b: f64 = row
                .iter()
                .zip(&scaled)
                .take(n + 1)
                .map(|(c, a)| c * a)
                .sum();
            low = low.min(b);
            high = high.max(b);
        }
        let magnitude: f64 = (0..=n).map(|k| (scaled[k] * BINOMIAL[n][k]).abs()).sum();
        let margin = 8.0 * (n as f64 + 2.0) * f64::EPSILON * magnitude;
        (low - margin, high + margin)
    }

    /// Every real root in `[a, b]`, ascending (see the module doc for what is reported and to
    /// what tolerance). The zero polynomial and non-zero constants report none; so does an empty
    /// or NaN interval.
    pub fn real_roots_in(&self, a: f64, b: f64) -> Roots {
        let mut roots = Roots::new();
        if a.is_nan() || b.is_nan() || a > b || self.len < 2 {
            return roots;
        }
        if self.len == 2 {
            let x = -self.coefficients[0] / self.coefficients[1];
            if x >= a && x <= b {
                roots.push(x);
            }
            return roots;
        }
        self.monotone_pieces(a, b).level_crossings(self, 0.0)
    }

    /// `a`, the critical points strictly inside `(a, b)` (the roots of the derivative) and `b`,
    /// with the values there: between consecutive points the polynomial is monotone.
    pub fn monotone_pieces(&self, a: f64, b: f64) -> MonotonePieces {
        let mut pieces = MonotonePieces {
            points: Roots::new(),
            values: [0.0; MAX_ROOTS],
            error_bounds: [0.0; MAX_ROOTS],
        };
        if a.is_nan() || b.is_nan() || a > b {
            return pieces;
        }
        pieces.points.push(a);
        if self.len > 2 {
            for &c in self.derivative().real_roots_in(a, b).as_slice() {
                if c > a && c < b && pieces.points.last().is_some_and(|last| c > last) {
                    pieces.points.push(c);
                }
            }
        }
        if b > a {
            pieces.points.push(b);
        }
        for (k, &x) in pieces.points.as_slice().iter().enumerate() {
            pieces.values[k] = self.eval(x);
            pieces.error_bounds[k] = self.eval_error_bound(x);
        }
        pieces
    }
}

impl Add for Poly {
    type Output = Poly;
    fn add(self, other: Poly) -> Poly {
        let mut p = self;
        p.len = self.len.max(other.len);
        for k in 0..other.len {
            p.coefficients[k] += other.coefficients[k];
        }
        p.trimmed()
    }
}

impl Sub for Poly {
    type Output = Poly;
    fn sub(self, other: Poly) -> Poly {
        self + (-other)
    }
}

impl Neg for Poly {
    type Output = Poly;
    fn neg(self) -> Poly {
        self.scale(-1.0)
    }
}

/// A short ascending list of abscissae (roots or piece ends), stored inline.
#[derive(Clone, Copy, Debug)]
pub struct Roots {
    values: [f64; MAX_ROOTS],
    len: usize,
}

impl Default for Roots {
    fn default() -> Self {
        Self::new()
    }
}

impl Roots {
    pub fn new() -> Self {
        Self {
            values: [0.0; MAX_ROOTS],
            len: 0,
        }
    }

    /// Appends `x`; the finder's counting bound keeps it below capacity for every degree a
    /// [`Poly`] can hold (a push beyond capacity is dropped, and trips a debug assertion).
    fn push(&mut self, x: f64) {
        debug_assert!(self.len < MAX_ROOTS, "root buffer full");
        if self.len < MAX_ROOTS {
            self.values[self.len] = x;
            self.len += 1;
        }
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn last(&self) -> Option<f64> {
        self.as_slice().last().copied()
    }
}

/// The monotone pieces of one polynomial on `[a, b]` ([`Poly::monotone_pieces`]): finding where
/// the polynomial crosses any level then costs one bracketed solve per crossing, so the pieces of
/// `r(τ)` serve the levels `+h`, `−h` and `0` alike.
#[derive(Clone, Copy, Debug)]
pub struct MonotonePieces {
    points: Roots,
    values: [f64; MAX_ROOTS],
    error_bounds: [f64; MAX_ROOTS],
}

impl MonotonePieces {
    /// `a`, the interior critical points, `b`, ascending.
    pub fn points(&self) -> &[f64] {
        self.points.as_slice()
    }

    /// The polynomial's value at each of [`MonotonePieces::points`].
    pub fn values(&self) -> &[f64] {
        &self.values[..self.points.len()]
    }

    /// The exact range of the polynomial on `[a, b]` (up to the critical points' tolerance):
    /// `(min, max)` of the values at the piece ends; `(+∞, −∞)` for an empty interval.
    pub fn range(&self) -> (f64, f64) {
        self.values()
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }

    /// Every `x` in `[a, b]` where `poly(x) = level`, ascending; `poly` must be the polynomial
    /// these pieces were built from. A piece end whose value is within rounding error of `level`
    /// is reported as a crossing (a tangency or a root at the end), and then neither adjacent
    /// piece is searched (a monotone piece has no other root).
    pub fn level_crossings(&self, poly: &Poly, level: f64) -> Roots {
        let mut out = Roots::new();
        let n = self.points.len();
        let points = self.points.as_slice();
        let level_error = level.abs() * f64::EPSILON;
        let shifted = |k: usize| self.values[k] - level;
        let is_zero = |k: usize| shifted(k).abs() <= self.error_bounds[k] + level_error;
        for k in 0..n {
            let zero_here = is_zero(k);
            if zero_here {
                out.push(points[k]);
            }
            if k + 1 < n && !zero_here && !is_zero(k + 1) {
                let (v_low, v_high) = (shifted(k), shifted(k + 1));
                if (v_low < 0.0) != (v_high < 0.0) {
                    out.push(refine_root(
                        poly,
                        level,
                        points[k],
                        points[k + 1],
                        v_low,
                        v_high,
                    ));
                }
            }
        }
        out
    }
}

/// The root of `poly − level` in `[low, high]`, where `poly − level` is monotone with values
/// `value_low` and `value_high` of strictly opposite signs at the ends: safeguarded Newton
/// (Numerical Recipes' `rtsafe` rule: bisection whenever the Newton point leaves the bracket or
/// the step does not at least halve the one before last) until the bracket is at most
/// [`ROOT_TOLERANCE`] wide. Once a Newton step is below a quarter of the tolerance, the next
/// iterate steps a quarter tolerance past the Newton target, so the far side of the bracket
/// closes in too and the result is certified by a sign change, not only by a small step.
fn refine_root(
    poly: &Poly,
    level: f64,
    mut low: f64,
    mut high: f64,
    value_low: f64,
    value_high: f64,
) -> f64 {
    // orientation: sign * (poly − level) is negative at `low`, positive at `high`
    let sign = if value_low < 0.0 { 1.0 } else { -1.0 };
    // start from the secant (regula falsi) point, inside the bracket
    let secant = low - value_low * (high - low) / (value_high - value_low);
    let mut x = if secant > low && secant < high {
        secant
    } else {
        0.5 * (low + high)
    };
    let mut step = high - low;
    let mut step_before = step;
    for _ in 0..MAX_BRACKET_ITERATIONS {
        let (value, slope) = poly.eval_with_derivative(x);
        let value = value - level;
        let oriented = sign * value;
        if oriented == 0.0 {
            return x;
        }
        if oriented < 0.0 {
            low = x;
        } else {
            high = x;
        }
        let width = high - low;
        if width.is_nan() || width <= ROOT_TOLERANCE {
            break;
        }
        let newton = x - value / slope;
        let newton_ok =
            newton > low && newton < high && (2.0 * value).abs() <= (step_before * slope).abs();
        step_before = step;
        let mut next = 0.5 * (low + high);
        if newton_ok {
            next = newton;
            let newton_step = newton - x;
            if newton_step.abs() < 0.25 * ROOT_TOLERANCE {
                let past = newton + newton_step.signum() * 0.25 * ROOT_TOLERANCE;
                if past > low && past < high {
                    next = past;
                }
            }
        }
        if !(next > low && next < high) {
            // no floating-point number strictly inside the bracket
            break;
        }
        step = next - x;
        x = next;
    }
    0.5 * (low + high)
}

#[cfg(test)]
mod tests;
