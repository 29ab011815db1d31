//! Safety by construction: the Bézier hulls of a trajectory's segments, obstacles swept over
//! time intervals, separating planes between them, and the certificate that records the
//! planes of a plan so that anyone can check it (`cgd check`). The expert's SCP and the
//! sampler's safe QP both keep a plan on the far side of these planes, which makes it
//! collision-free at every instant relative to the obstacles' predicted paths.

pub mod certificate;
pub mod hull;
pub mod planes;

use cgd_scenario::Obstacle;
use nalgebra::Vector3;

pub use certificate::{
    far_plane, verify, AssumedGrowth, Certificate, CertificateError, FarPlane, ObstacleTrack,
    SegmentPlane, BEZIER_HULL, FAR_GAP_M,
};
pub use hull::{bezier_matrix, segment_hull_pinned, segment_hulls};
pub use planes::{best_direction, directions, AxisBox, ObstacleSweep, SEGMENTS};

/// Picks a separating plane for every (obstacle, segment) pair of a candidate trajectory.
#[derive(Clone, Debug)]
pub struct PlaneFinder {
    obstacles: Vec<Obstacle>,
    sweeps: Vec<ObstacleSweep>,
    tracks: Vec<ObstacleTrack>,
    margin_m: f64,
}

/// One chosen plane and how far the candidate's Bézier points already clear it (m; negative
/// when some point is on the obstacle's side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChosenPlane {
    pub plane: SegmentPlane,
    pub clearance_m: f64,
}

impl PlaneFinder {
    /// `sweep_samples_per_segment` bounds each obstacle's sweep while choosing the normal;
    /// the offset of the chosen plane is then the exact support. `margin_m` is what the
    /// trajectory must keep beyond a plane.
    pub fn new(obstacles: &[Obstacle], sweep_samples_per_segment: usize, margin_m: f64) -> Self {
        Self {
            obstacles: obstacles.to_vec(),
            sweeps: obstacles
                .iter()
                .map(|o| ObstacleSweep::new(o, sweep_samples_per_segment))
                .collect(),
            tracks: obstacles.iter().map(ObstacleTrack::new).collect(),
            margin_m,
        }
    }

    pub fn margin_m(&self) -> f64 {
        self.margin_m
    }

    pub fn obstacle_count(&self) -> usize {
        self.tracks.len()
    }

    /// The obstacles the planes separate from.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// For each obstacle (outer) and segment (inner): the normal among [`directions`] that
    /// best separates the segment's Bézier points from the obstacle's swept box (keeping the
    /// points fixed by the start state `margin_m` clear where any normal can), with the exact
    /// support over the segment's interval as its offset.
    pub fn planes(
        &self,
        q: &[Vector3<f64>; cgd_trajectory::POSITION_CONTROL_POINTS],
        t_final_s: f64,
    ) -> Vec<ChosenPlane> {
        let hulls = segment_hulls(q);
        let pinned = segment_hull_pinned();
        let h = t_final_s / SEGMENTS as f64;
        let normals = directions();
        let mut out = Vec::with_capacity(self.tracks.len() * SEGMENTS);
        for (o, (sweep, track)) in self.sweeps.iter().zip(&self.tracks).enumerate() {
            let boxes = sweep.segment_boxes(t_final_s);
            for s in 0..SEGMENTS {
                let mut points = [Vector3::zeros(); 4];
                let mut count = 0;
                for (i, point) in hulls[s].iter().enumerate() {
                    if pinned[s][i] {
                        points[count] = *point;
                        count += 1;
                    }
                }
                let mut next = count;
                for (i, point) in hulls[s].iter().enumerate() {
                    if !pinned[s][i] {
                        points[next] = *point;
                        next += 1;
                    }
                }
                let normal =
                    normals[best_direction(&points, count, &boxes[s], self.margin_m, None)];
                // the exact support, nudged outward so that a verifier rounding differently
                // still finds the box on its side
                let offset = track.support(&normal, s as f64 * h, (s + 1) as f64 * h) + 1e-9;
                let clearance_m = hulls[s]
                    .iter()
                    .map(|b| normal.dot(b) - offset)
                    .fold(f64::INFINITY, f64::min);
                out.push(ChosenPlane {
                    plane: SegmentPlane {
                        obstacle: o,
                        segment: s,
                        normal: [normal.x, normal.y, normal.z],
                        offset,
                    },
                    clearance_m,
                });
            }
        }
        out
    }
}

/// A certificate for an existing trajectory, when one of [`PlaneFinder`]'s planes separates
/// every segment from every obstacle (verified by [`verify`] before it is returned); `None`
/// when some segment has no such plane among the candidate normals. An obstacle the plan
/// cannot reach (its bound apart from the plan's control points: the broad phase) gets one
/// far plane instead of seven.
pub fn certify(
    position: &cgd_trajectory::BSpline<3>,
    obstacles: &[Obstacle],
    sweep_samples_per_segment: usize,
) -> Option<Certificate> {
    let t_final_s = position.t_final_s();
    let all: Vec<(usize, cgd_scenario::Aabb)> = obstacles
        .iter()
        .enumerate()
        .map(|(o, obstacle)| (o, obstacle.bound_until(t_final_s)))
        .collect();
    let empty = Certificate::new(Vec::new(), &[]);
    extend_certificate(
        &empty,
        &[],
        &[],
        &all,
        position,
        obstacles,
        sweep_samples_per_segment,
    )
}

/// The certificate of `position` against every obstacle of `obstacles`, from `local`, a
/// certificate against some of them (`local_indices[k]`: the index in `obstacles` of its
/// obstacle `k`): its planes renumbered, the far planes `given` (made for a box that holds the
/// plan's control points, as [`far_plane`] makes them), and for each obstacle of `others` (its
/// index and a box that holds it over `[0, t_f]`, such as [`Obstacle::bound_until`]) a far
/// plane where the plan cannot reach that box, [`PlaneFinder`]'s planes where it can. Verified against every
/// obstacle before it is returned; `None` when some segment has no plane.
pub fn extend_certificate(
    local: &Certificate,
    local_indices: &[usize],
    given: &[FarPlane],
    others: &[(usize, cgd_scenario::Aabb)],
    position: &cgd_trajectory::BSpline<3>,
    obstacles: &[Obstacle],
    sweep_samples_per_segment: usize,
) -> Option<Certificate> {
    let q = certificate::position_points(position)?;
    let t_final_s = position.t_final_s();
    let (mut planes, far, reachable) =
        with_far_planes(local, local_indices, given, others, &q, obstacles)?;
    if !reachable.is_empty() {
        let near: Vec<Obstacle> = reachable.iter().map(|&o| obstacles[o].clone()).collect();
        let finder = PlaneFinder::new(&near, sweep_samples_per_segment, 0.0);
        planes.extend(
            finder
                .planes(&q, t_final_s)
                .into_iter()
                .map(|p| SegmentPlane {
                    obstacle: reachable[p.plane.obstacle],
                    ..p.plane
                }),
        );
    }
    let certificate = Certificate::with_far(planes, far, obstacles);
    verify(&certificate, position, obstacles).ok()?;
    Some(certificate)
}

/// [`extend_certificate`] when every obstacle of `others` gets a far plane, without the
/// check: each such plane lies in the gap between the plan's control-point box and a box that
/// holds the obstacle over `[0, t_f]`, so it separates them by construction (and `local` was
/// checked when it was made). `None` when the plan may reach one of them: then
/// [`extend_certificate`] is the way. [`verify`] checks the result like any other.
pub fn extend_with_far_planes(
    local: &Certificate,
    local_indices: &[usize],
    given: &[FarPlane],
    others: &[(usize, cgd_scenario::Aabb)],
    position: &cgd_trajectory::BSpline<3>,
    obstacles: &[Obstacle],
) -> Option<Certificate> {
    let q = certificate::position_points(position)?;
    let (planes, far, reachable) =
        with_far_planes(local, local_indices, given, others, &q, obstacles)?;
    reachable
        .is_empty()
        .then(|| Certificate::with_far(planes, far, obstacles))
}

/// The planes of `local` renumbered, `given`, and a far plane for each obstacle of `others`
/// the plan's control points `q` cannot reach; those it may reach are returned apart. `None`
/// when an index names no obstacle.
fn with_far_planes(
    local: &Certificate,
    local_indices: &[usize],
    given: &[FarPlane],
    others: &[(usize, cgd_scenario::Aabb)],
    q: &[Vector3<f64>],
    obstacles: &[Obstacle],
) -> Option<(Vec<SegmentPlane>, Vec<FarPlane>, Vec<usize>)> {
    let (planes, mut far) = renumbered(local, local_indices, given.len() + others.len())?;
    far.extend_from_slice(given);
    let plan = cgd_scenario::Aabb::of_points(q.iter());
    let mut reachable: Vec<usize> = Vec::new();
    for &(o, bound) in others {
        obstacles.get(o)?;
        match far_plane(o, &plan, &bound) {
            Some(plane) => far.push(plane),
            None => reachable.push(o),
        }
    }
    Some((planes, far, reachable))
}

/// The planes of `local` with their obstacles renumbered by `local_indices` (`None` when one
/// names an obstacle beyond them), room left for `more` far planes.
fn renumbered(
    local: &Certificate,
    local_indices: &[usize],
    more: usize,
) -> Option<(Vec<SegmentPlane>, Vec<FarPlane>)> {
    let renumber = |k: usize| local_indices.get(k).copied();
    let planes = local
        .planes
        .iter()
        .map(|plane| {
            Some(SegmentPlane {
                obstacle: renumber(plane.obstacle)?,
                ..*plane
            })
        })
        .collect::<Option<Vec<_>>>()?;
    let mut far: Vec<FarPlane> = Vec::with_capacity(local.far.len() + more);
    for plane in &local.far {
        far.push(FarPlane {
            obstacle: renumber(plane.obstacle)?,
            ..*plane
        });
    }
    Some((planes, far))
}
