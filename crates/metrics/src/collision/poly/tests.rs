//! Tests of the polynomial helper: arithmetic, roots (single, repeated, none in range) against
//! known factors and random cubics and quintics, and inputs that never loop.

use super::*;
use proptest::prelude::*;

fn from_roots(roots: &[f64], lead: f64) -> Poly {
    roots.iter().fold(Poly::constant(lead), |p, &r| {
        p.mul(&Poly::from_coefficients(&[-r, 1.0]).unwrap())
            .unwrap()
    })
}

#[test]
fn basic_arithmetic() {
    let p = Poly::from_coefficients(&[1.0, -2.0, 3.0, 0.0, 0.0]).unwrap();
    assert_eq!(p.degree(), 2);
    assert_eq!(p.eval(2.0), 9.0);
    assert_eq!(p.eval_with_derivative(2.0), (9.0, 10.0));
    assert_eq!(p.derivative().coefficients(), &[-2.0, 6.0]);
    let q = p.shifted(1.0); // p(x + 1) = 3x² + 4x + 2
    assert_eq!(q.coefficients(), &[2.0, 4.0, 3.0]);
    assert!((p - p).is_zero());
    assert_eq!((p + Poly::constant(-1.0)).coefficients(), &[0.0, -2.0, 3.0]);
    assert_eq!(p.mul(&p).unwrap().degree(), 4);
    let big = Poly::from_coefficients(&[1.0; 5]).unwrap();
    assert!(big.mul(&big).is_none());
    assert!(Poly::from_coefficients(&[1.0; MAX_COEFFICIENTS + 1]).is_none());
    assert!(Poly::from_coefficients(&[1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).is_some());
    // the Bernstein enclosure of x³ − x on [0, 2] holds its range [−0.385, 6]
    let cubic = Poly::from_coefficients(&[0.0, -1.0, 0.0, 1.0]).unwrap();
    let (low, high) = cubic.range_on(2.0);
    assert!(
        low <= -2.0 / (3.0 * 3f64.sqrt()) && high >= 6.0,
        "{low} {high}"
    );
    let (low, high) = p.range_on(1.0);
    // p on [0, 1]: min 2/3 at 1/3, max 2 at 1
    assert!(low <= 2.0 / 3.0 && (2.0..2.0 + 1e-12).contains(&high));
}

#[test]
fn roots_of_products_of_linear_factors() {
    let p = from_roots(&[-1.5, 0.25, 2.0], 2.0);
    let roots = p.real_roots_in(-10.0, 10.0);
    assert_eq!(roots.len(), 3);
    for (found, want) in roots.as_slice().iter().zip([-1.5, 0.25, 2.0]) {
        assert!((found - want).abs() < 1e-12, "{found} vs {want}");
    }
    // only the roots inside the interval, endpoints included
    let inside = p.real_roots_in(0.25, 1.0);
    assert_eq!(inside.len(), 1);
    assert!((inside.as_slice()[0] - 0.25).abs() < 1e-12);
    assert!(p.real_roots_in(2.1, 5.0).is_empty());
    // close but distinct roots (a root 1e-6 from its neighbour is conditioned ~1e-10)
    let close = from_roots(&[1.0, 1.0 + 1e-6, 3.0], -0.5);
    let roots = close.real_roots_in(0.0, 4.0);
    assert_eq!(roots.len(), 3);
    assert!((roots.as_slice()[0] - 1.0).abs() < 1e-9);
    assert!((roots.as_slice()[1] - (1.0 + 1e-6)).abs() < 1e-9);
}

#[test]
fn double_and_triple_roots_are_found_once() {
    // (x − 1)² (x − 2): tangency at 1
    let p = from_roots(&[1.0, 1.0, 2.0], 1.0);
    let roots = p.real_roots_in(-5.0, 5.0);
    assert_eq!(roots.len(), 2, "{:?}", roots.as_slice());
    assert!((roots.as_slice()[0] - 1.0).abs() < 1e-7);
    assert!((roots.as_slice()[1] - 2.0).abs() < 1e-12);
    // (x − 0.3)² (x + 2)²: two tangencies, no sign change at all
    let p = from_roots(&[0.3, 0.3, -2.0, -2.0], 1.0);
    let roots = p.real_roots_in(-5.0, 5.0);
    assert_eq!(roots.len(), 2, "{:?}", roots.as_slice());
    assert!((roots.as_slice()[0] + 2.0).abs() < 1e-7);
    assert!((roots.as_slice()[1] - 0.3).abs() < 1e-7);
    // (x − 0.5)³
    let p = from_roots(&[0.5, 0.5, 0.5], 1.0);
    let roots = p.real_roots_in(-1.0, 1.0);
    assert!(
        !roots.is_empty() && roots.len() <= 2,
        "{:?}",
        roots.as_slice()
    );
    assert!(roots.as_slice().iter().all(|r| (r - 0.5).abs() < 1e-5));
}

#[test]
fn cubic_without_real_roots_in_range() {
    // x³ + x + 11 has one real root near −2.11; none in [−2, 5]
    let p = Poly::from_coefficients(&[11.0, 1.0, 0.0, 1.0]).unwrap();
    assert!(p.real_roots_in(-2.0, 5.0).is_empty());
    let roots = p.real_roots_in(-5.0, 5.0);
    assert_eq!(roots.len(), 1);
    assert!(p.eval(roots.as_slice()[0]).abs() < 1e-10);
    // (x² + 1)(x² + 4): no real root anywhere
    let p = Poly::from_coefficients(&[4.0, 0.0, 5.0, 0.0, 1.0]).unwrap();
    assert!(p.real_roots_in(-100.0, 100.0).is_empty());
    assert!(Poly::ZERO.real_roots_in(0.0, 1.0).is_empty());
    assert!(Poly::constant(3.0).real_roots_in(0.0, 1.0).is_empty());
}

#[test]
fn nan_never_loops() {
    let p = Poly::from_coefficients(&[f64::NAN, 1.0, 2.0, 1.0]).unwrap();
    let _ = p.real_roots_in(0.0, 1.0);
    let q = Poly::from_coefficients(&[-1.0, 1.0, 2.0, 1.0]).unwrap();
    assert!(q.real_roots_in(f64::NAN, 1.0).is_empty());
    let _ = q.real_roots_in(0.0, f64::INFINITY);
    let _ = q.real_roots_in(f64::NEG_INFINITY, f64::INFINITY);
}

proptest! {
    #[test]
    fn random_cubics_and_quintics(
        roots in proptest::collection::vec(-3.0..3.0f64, 1..=5),
        lead in prop_oneof![-4.0..-0.1f64, 0.1..4.0f64],
        a in -4.0..0.0f64,
        b in 0.0..4.0f64,
    ) {
        let p = from_roots(&roots, lead);
        let found = p.real_roots_in(a, b);
        let mut want: Vec<f64> = roots.iter().copied().filter(|r| *r >= a && *r <= b).collect();
        want.sort_by(f64::total_cmp);
        // every root found is a root, every root inside is found (clusters closer than
        // 1e-4 may merge into one tangency)
        for &x in found.as_slice() {
            prop_assert!(want.iter().any(|r| (r - x).abs() < 1e-4) || p.eval(x).abs() < 1e-9,
                "spurious {x} for {roots:?}");
        }
        for &r in &want {
            let isolated = roots.iter().filter(|s| (*s - r).abs() < 1e-3).count() == 1
                && (r - a).abs() > 1e-9 && (r - b).abs() > 1e-9;
            if isolated {
                // a root is only as well defined as rounding allows: |δx| ≈ |δp| / |p'(r)|
                // with |δp| the evaluation's rounding bound (clustered roots make p' small)
                let slope = p.derivative().eval(r).abs();
                let tolerance = 1e-10f64.max(p.eval_error_bound(r) / slope.max(1e-300));
                prop_assert!(found.as_slice().iter().any(|x| (x - r).abs() < tolerance),
                    "missed {r} (tolerance {tolerance:e}) in {:?} for {roots:?}", found.as_slice());
            }
        }
        let sorted = found.as_slice().windows(2).all(|w| w[0] <= w[1]);
        prop_assert!(sorted);
    }
}
