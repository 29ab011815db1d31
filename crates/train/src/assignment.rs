//! Deep-PANTHER's assignment between expert demonstrations and the MLP's heads.
//!
//! As in Deep-PANTHER's training code (jtorde's fork of `imitation`, `bc.py`): the cost of
//! pairing demonstration *i* with head *j* is the mean squared error of their position
//! control points; demonstrations that repeat an earlier one (position MSE < 1e-7) are
//! dropped first, the optimal assignment (Hungarian / linear sum assignment) pairs every
//! remaining demonstration with a distinct head, and only the matched pairs enter the loss,
//! divided by the number of matched pairs. Heads left unmatched get no gradient. Deep-PANTHER's
//! expert always returns as many trajectories as the student has heads (padding with
//! repeats); where a scenario here has more distinct demonstrations than heads, the best
//! `heads` of them (they are sorted by expert cost) are kept. The assignment uses
//! `pathfinding`'s Kuhn–Munkres on fixed-point integer costs.

use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;

use cgd_models::layout::{ACTION_DIM, ACT_POSITION, POSITION_VALUES};

use crate::error::TrainError;

/// Position MSE below which two demonstrations count as the same one.
pub const REPEAT_THRESHOLD: f32 = 1e-7;
/// Fixed-point scale of the integer costs.
const COST_SCALE: f64 = 1e9;
/// Costs are clamped to this before conversion, so sums cannot overflow.
const COST_CAP: f64 = 1e6;

/// Mean squared error between the position control points of two actions.
pub fn position_cost(a: &[f32], b: &[f32]) -> f32 {
    let r = ACT_POSITION..ACT_POSITION + POSITION_VALUES;
    a[r.clone()]
        .iter()
        .zip(&b[r])
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        / POSITION_VALUES as f32
}

/// Indices of the demonstrations that enter the loss: repeats dropped, at most `heads` kept,
/// best (first) first.
pub fn distinct_demonstrations(demonstrations: &[Vec<f32>], heads: usize) -> Vec<usize> {
    let mut kept: Vec<usize> = Vec::new();
    for (i, d) in demonstrations.iter().enumerate() {
        if kept.len() == heads {
            break;
        }
        if kept
            .iter()
            .all(|&k| position_cost(&demonstrations[k], d) >= REPEAT_THRESHOLD)
        {
            kept.push(i);
        }
    }
    kept
}

/// Optimal assignment of rows to distinct columns of `cost` (`rows ≤ cols`, row-major):
/// returns the column of each row.
pub fn assign(cost: &[f32], rows: usize, cols: usize) -> Result<Vec<usize>, TrainError> {
    if rows > cols || cost.len() != rows * cols {
        return Err(TrainError::input(
            "assignment cost matrix",
            format!("{rows}×{cols} with {} values", cost.len()),
        ));
    }
    if rows == 0 {
        return Ok(Vec::new());
    }
    let values: Vec<i64> = cost
        .iter()
        .map(|&c| {
            let c = if c.is_finite() {
                (c as f64).clamp(0.0, COST_CAP)
            } else {
                COST_CAP
            };
            (c * COST_SCALE).round() as i64
        })
        .collect();
    let matrix = Matrix::from_vec(rows, cols, values)
        .map_err(|e| TrainError::input("assignment cost matrix", format!("{e:?}")))?;
    let (_, columns) = kuhn_munkres_min(&matrix);
    Ok(columns)
}

/// Matches the kept demonstrations (normalised, each `ACTION_DIM`) to the heads' outputs
/// (`heads × ACTION_DIM`): returns `(demonstration index, head index)` pairs.
pub fn match_demonstrations(
    demonstrations: &[Vec<f32>],
    head_outputs: &[f32],
    heads: usize,
) -> Result<Vec<(usize, usize)>, TrainError> {
    if head_outputs.len() != heads * ACTION_DIM {
        return Err(TrainError::input(
            "head outputs",
            format!("expected {} values", heads * ACTION_DIM),
        ));
    }
    let kept = distinct_demonstrations(demonstrations, heads);
    let mut cost = Vec::with_capacity(kept.len() * heads);
    for &d in &kept {
        for h in 0..heads {
            cost.push(position_cost(
                &demonstrations[d],
                &head_outputs[h * ACTION_DIM..(h + 1) * ACTION_DIM],
            ));
        }
    }
    let columns = assign(&cost, kept.len(), heads)?;
    Ok(kept.into_iter().zip(columns).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_force(cost: &[f32], rows: usize, cols: usize) -> f64 {
        fn rec(cost: &[f32], rows: usize, cols: usize, row: usize, used: &mut Vec<bool>) -> f64 {
            if row == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for c in 0..cols {
                if !used[c] {
                    used[c] = true;
                    best = best
                        .min(cost[row * cols + c] as f64 + rec(cost, rows, cols, row + 1, used));
                    used[c] = false;
                }
            }
            best
        }
        rec(cost, rows, cols, 0, &mut vec![false; cols])
    }

    proptest! {
        #[test]
        fn hungarian_matches_brute_force(cols in 1usize..=6, rows_frac in 0.0f64..=1.0, seed in any::<u64>()) {
            let rows = ((cols as f64 * rows_frac).round() as usize).clamp(1, cols);
            let mut s = seed | 1;
            let cost: Vec<f32> = (0..rows * cols).map(|_| {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                (s % 10_000) as f32 / 1000.0
            }).collect();
            let cols_of = assign(&cost, rows, cols).unwrap();
            let mut seen = vec![false; cols];
            for &c in &cols_of { prop_assert!(!seen[c]); seen[c] = true; }
            let total: f64 = cols_of.iter().enumerate().map(|(r, &c)| cost[r * cols + c] as f64).sum();
            let best = brute_force(&cost, rows, cols);
            prop_assert!((total - best).abs() < 1e-4, "hungarian {} brute {}", total, best);
        }
    }

    #[test]
    fn repeats_are_dropped_and_excess_capped() {
        let a = vec![0.1; ACTION_DIM];
        let mut b = vec![0.1; ACTION_DIM];
        b[0] = 0.5;
        let demos = vec![a.clone(), a.clone(), b.clone(), vec![-0.9; ACTION_DIM]];
        assert_eq!(distinct_demonstrations(&demos, 8), vec![0, 2, 3]);
        assert_eq!(distinct_demonstrations(&demos, 2), vec![0, 2]);
        let mut heads = vec![0.0; 3 * ACTION_DIM];
        heads[ACTION_DIM..2 * ACTION_DIM].copy_from_slice(&b);
        heads[2 * ACTION_DIM..].copy_from_slice(&a);
        let pairs = match_demonstrations(&demos, &heads, 3).unwrap();
        assert_eq!(pairs[0], (0, 2));
        assert_eq!(pairs[1], (2, 1));
        assert!(assign(&[0.0; 6], 3, 2).is_err());
    }
}
