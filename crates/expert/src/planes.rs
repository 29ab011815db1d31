//! The expert's homotopy classes: which separating-plane normals keep a path on one side
//! (left, right, over, under, ...) of the observed obstacle. The planes themselves live in
//! `cgd-safety`.

use cgd_safety::planes::directions;
use nalgebra::Vector3;

/// The normals of one homotopy class: those pointing mostly along or against the travel
/// direction `along` (|lateral part| < `along_tolerance`), or whose lateral part lies within
/// `half_angle_rad` of the lateral direction `side` of the pass.
pub fn homotopy_mask(
    along: &Vector3<f64>,
    side: &Vector3<f64>,
    half_angle_rad: f64,
    along_tolerance: f64,
) -> Vec<bool> {
    let cos_half = half_angle_rad.cos();
    directions()
        .iter()
        .map(|n| {
            let lateral = n - along * n.dot(along);
            let norm = lateral.norm();
            norm < along_tolerance || lateral.dot(side) >= cos_half * norm
        })
        .collect()
}
