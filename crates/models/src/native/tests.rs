//! Tests of the native engine's kernels: group norm and Mish against plain loops to the bit,
//! exp within a few ulp, and every kernel length.

use super::*;
use proptest::prelude::*;

/// Mish in f64, the reference.
fn mish_f64(x: f64) -> f64 {
    x * (x.exp().ln_1p()).tanh()
}

/// The group norm + mish as one plain loop per batch row and group (what the kernel's
/// side-by-side sums must equal to the bit).
fn group_norm_mish_reference(norm: &NativeGroupNorm, x: &mut [f32], batch: usize, h: usize) {
    let per_group = norm.channels / norm.groups;
    let count = (per_group * h) as f32;
    for b in 0..batch {
        for g in 0..norm.groups {
            let mut sum = 0.0f32;
            for c in g * per_group..(g + 1) * per_group {
                sum += x[(c * batch + b) * h..(c * batch + b + 1) * h]
                    .iter()
                    .sum::<f32>();
            }
            let mean = sum / count;
            let mut sq = 0.0f32;
            for c in g * per_group..(g + 1) * per_group {
                for v in &x[(c * batch + b) * h..(c * batch + b + 1) * h] {
                    let d = v - mean;
                    sq += d * d;
                }
            }
            let inv = 1.0 / (sq / count + norm.epsilon).sqrt();
            for c in g * per_group..(g + 1) * per_group {
                let (ga, be) = (norm.gamma[c], norm.beta[c]);
                for v in &mut x[(c * batch + b) * h..(c * batch + b + 1) * h] {
                    *v = (*v - mean) * inv * ga + be;
                }
            }
        }
    }
    for v in x.iter_mut() {
        *v = mish(*v);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn group_norm_mish_equals_the_plain_loop_to_the_bit(
        groups in 1usize..5,
        per_group in 1usize..5,
        batch in 1usize..10,
        h in 1usize..9,
        seed in 0usize..1000,
    ) {
        let channels = groups * per_group;
        let norm = NativeGroupNorm {
            channels,
            groups,
            epsilon: 1e-5,
            gamma: (0..channels).map(|c| 0.5 + 0.1 * c as f32).collect(),
            beta: (0..channels).map(|c| 0.05 * c as f32 - 0.1).collect(),
        };
        let x: Vec<f32> = (0..channels * batch * h)
            .map(|i| (((i * 7919 + seed * 104_729) % 2001) as f32 / 1000.0 - 1.0) * 3.0)
            .collect();
        let (mut got, mut want) = (x.clone(), x);
        norm.forward_mish_in_place(&mut got, batch, h);
        group_norm_mish_reference(&norm, &mut want, batch, h);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&got), bits(&want));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    #[test]
    fn exp_is_within_a_few_ulp(x in -87.0f32..88.0) {
        let want = (x as f64).exp();
        let got = exp_f32(x) as f64;
        prop_assert!(((got - want) / want).abs() < 4.0 * f32::EPSILON as f64, "{x}: {got} vs {want}");
    }

    #[test]
    fn mish_matches_the_f64_reference(x in -90.0f32..90.0) {
        let want = mish_f64(x as f64);
        let got = mish(x) as f64;
        prop_assert!(
            // below x = −87 (e^x clamped there) both are under 1e-35 in size
            (got - want).abs() <= 4.0 * f32::EPSILON as f64 * want.abs() + 1e-35,
            "{x}: {got} vs {want}"
        );
    }
}

#[test]
fn kernels_agree_with_plain_loops_on_every_length() {
    for n in [1usize, 3, 8, 15, 16, 17, 40] {
        let values: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin() * 30.0).collect();
        let mut got = values.clone();
        mish_in_place(&mut got);
        for (g, v) in got.iter().zip(&values) {
            assert_eq!(*g, mish(*v));
        }
        let mut sum = values.clone();
        add_in_place(&mut sum, &values);
        assert!(sum.iter().zip(&values).all(|(s, v)| *s == v + v));
    }
    // a product with every block shape: 4-row and 1-row blocks, 16/8/1 columns
    for (rows, r_dim, n) in [(9usize, 7usize, 27usize), (4, 3, 16), (1, 5, 9), (6, 2, 8)] {
        let w: Vec<f32> = (0..rows * r_dim).map(|i| (i as f32 * 0.11).cos()).collect();
        let col: Vec<f32> = (0..r_dim * n).map(|i| (i as f32 * 0.23).sin()).collect();
        let bias: Vec<f32> = (0..rows).map(|i| i as f32 * 0.5).collect();
        let mut out = vec![0.0; rows * n];
        matmul_rows(&w, r_dim, &col, n, &bias, &mut out);
        for o in 0..rows {
            for j in 0..n {
                let mut want = bias[o];
                for r in 0..r_dim {
                    want += w[o * r_dim + r] * col[r * n + j];
                }
                // the same sums in the same order: equal to the last bit
                assert_eq!(out[o * n + j], want, "{rows}×{r_dim}×{n} at {o},{j}");
            }
        }
    }
}
