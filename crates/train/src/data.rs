//! Training data: one [`Example`] per scenario (observation, demonstrations, costs), its
//! normalisation and checks, the DDPM's clipping-coverage check, and the seeded
//! train/validation split.

use cgd_models::layout::{observation_goal_m, ACTION_DIM, OBSERVATION_DIM};
use cgd_models::{Normalizer, StudentKind};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::error::TrainError;

/// Most demonstrations a scenario may carry.
pub const MAX_DEMONSTRATIONS: usize = 6;

/// One training scenario, in physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    /// The observation (43 values).
    pub observation: Vec<f32>,
    /// Expert demonstrations (each 22 values), sorted by expert cost, best first, 1..=6.
    pub demonstrations: Vec<Vec<f32>>,
    /// The expert's cost J of each demonstration (docs/cost.md#cost), in the same order.
    pub costs: Vec<f64>,
}

/// The examples normalised, with the demonstrations kept per scenario.
pub(crate) struct Prepared {
    pub(crate) observations: Vec<Vec<f32>>,
    pub(crate) demonstrations: Vec<Vec<Vec<f32>>>,
}

pub(crate) fn prepare(
    examples: &[Example],
    normalizer: &Normalizer,
    max_cost_ratio: Option<f64>,
) -> Result<Prepared, TrainError> {
    if examples.is_empty() {
        return Err(TrainError::Data {
            reason: "no examples".into(),
        });
    }
    let mut observations = Vec::with_capacity(examples.len());
    let mut demonstrations = Vec::with_capacity(examples.len());
    for (i, e) in examples.iter().enumerate() {
        if e.observation.len() != OBSERVATION_DIM {
            return Err(TrainError::Data {
                reason: format!(
                    "example {i}: observation has {} values",
                    e.observation.len()
                ),
            });
        }
        if e.demonstrations.is_empty() || e.demonstrations.len() > MAX_DEMONSTRATIONS {
            return Err(TrainError::Data {
                reason: format!(
                    "example {i}: {} demonstrations (need 1..={MAX_DEMONSTRATIONS})",
                    e.demonstrations.len()
                ),
            });
        }
        if e.costs.len() != e.demonstrations.len() {
            return Err(TrainError::Data {
                reason: format!(
                    "example {i}: {} costs for {} demonstrations",
                    e.costs.len(),
                    e.demonstrations.len()
                ),
            });
        }
        let finite = e
            .observation
            .iter()
            .chain(e.demonstrations.iter().flatten())
            .all(|v| v.is_finite())
            && e.costs.iter().all(|c| c.is_finite());
        if !finite {
            return Err(TrainError::Data {
                reason: format!("example {i}: NaN or infinity"),
            });
        }
        observations.push(normalizer.normalize_observation(&e.observation)?);
        let goal_m = observation_goal_m(&e.observation);
        let best_cost = e.costs.iter().copied().fold(f64::INFINITY, f64::min);
        if max_cost_ratio.is_some() && best_cost <= 0.0 {
            return Err(TrainError::Data {
                reason: format!(
                    "example {i}: best cost {best_cost} (a cost ratio needs positive costs)"
                ),
            });
        }
        let mut demos = Vec::new();
        for (j, (d, &cost)) in e.demonstrations.iter().zip(&e.costs).enumerate() {
            if d.len() != ACTION_DIM {
                return Err(TrainError::Data {
                    reason: format!("example {i} demonstration {j}: {} values", d.len()),
                });
            }
            let kept = max_cost_ratio.is_none_or(|ratio| cost <= ratio * best_cost);
            if kept {
                demos.push(normalizer.normalize_action(d, goal_m)?);
            }
        }
        demonstrations.push(demos);
    }
    Ok(Prepared {
        observations,
        demonstrations,
    })
}

/// Largest fraction of a block's normalised demonstration values that may lie outside the
/// DDPM's x̂0 clipping range (a handful of outliers is tolerated, a mis-sized range is not).
pub const CLIP_COVERAGE_TOLERANCE: f64 = 1e-3;

/// For a DDPM whose scheduler clips x̂0 to ±r: the normalised demonstration values must lie
/// inside ±r (all but [`CLIP_COVERAGE_TOLERANCE`] of each block), or the sampler can never
/// produce them (a yaw clipped at ±π where the expert turned to 3.8 rad is 38° off, the whole
/// camera half-angle). The error names the normaliser field of the offending block and the
/// half range that would cover the data.
pub(crate) fn check_clip_coverage(
    kind: StudentKind,
    config: &TrainConfig,
    data: &Prepared,
) -> Result<(), TrainError> {
    let Some(clip) = config.scheduler.clip_sample_range else {
        return Ok(());
    };
    if kind != StudentKind::Ddpm {
        return Ok(());
    }
    for block in config.normalizer.action_blocks() {
        let values = data
            .demonstrations
            .iter()
            .flatten()
            .flat_map(|d| d[block.indices.clone()].iter().map(|v| v.abs()));
        let (mut outside, mut total, mut largest) = (0usize, 0usize, 0.0f32);
        for v in values {
            total += 1;
            largest = largest.max(v);
            if v > clip {
                outside += 1;
            }
        }
        let fraction = outside as f64 / total.max(1) as f64;
        if fraction > CLIP_COVERAGE_TOLERANCE {
            let (half_range, unit) = (block.half_range, block.unit);
            return Err(TrainError::InvalidConfig {
                field: block.half_range_field.into(),
                reason: format!(
                    "{half_range} {unit} puts {outside} of {total} demonstration values \
                     ({:.2} %) outside ±{clip} after normalisation, where the DDPM's x̂0 \
                     clipping (scheduler.clip_sample_range = {clip}) can never reach them; \
                     raise it to at least {:.3} {unit}",
                    100.0 * fraction,
                    half_range * largest / clip,
                ),
            });
        }
    }
    Ok(())
}

/// Deterministic train/validation split of scenario indices.
pub fn split_indices(
    count: usize,
    validation_fraction: f64,
    seed: u64,
) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..count).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    order.shuffle(&mut rng);
    let mut n_valid = (count as f64 * validation_fraction).round() as usize;
    if validation_fraction > 0.0 && count >= 2 {
        n_valid = n_valid.clamp(1, count - 1);
    } else {
        n_valid = n_valid.min(count.saturating_sub(1));
    }
    let valid = order[count - n_valid..].to_vec();
    let train = order[..count - n_valid].to_vec();
    (train, valid)
}
