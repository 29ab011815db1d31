//! The world of one episode, in world coordinates: start, goal, limits and every obstacle with
//! its true path over the whole episode — one clamped uniform cubic B-spline per obstacle over
//! `[0, T]` (T = timeout + the 10 s prediction horizon + 1 s), least-squares fitted
//! ([`fit_long_path`]) to the family curve when the world is drawn ([`draw_world`]).
//!
//! Placement: the family's unit curve `f(s)` (s = phase + 2π t / period) is scaled by the
//! amplitude and mapped onto (sideways, up, along) axes of the start→goal line, then shifted
//! so that the centre is exactly at the drawn meeting point (on the line, or offset sideways)
//! at the drawn crossing time: every moving obstacle crosses the straight path. A
//! `[world.forest]` adds its boxes after these ([`forest`]).

use cgd_scenario::Obstacle;
use cgd_trajectory::{BSpline, InitialState, Limits};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{Family, ObstacleConfig, WorldConfig};
use crate::SimError;

pub mod forest;

/// The 10 s horizon of a predicted path (the planners' obstacle format).
pub const PREDICTION_HORIZON_S: f64 = cgd_scenario::OBSTACLE_PATH_HORIZON_S;

/// Draws per episode before a world whose start or goal keeps meeting an obstacle is refused.
pub const MAX_DRAWS: usize = 100;

/// One episode's world.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    pub start: InitialState,
    pub goal: Vector3<f64>,
    pub limits: Limits,
    /// Boxes axis-aligned in the world; `path` spans the whole episode.
    pub obstacles: Vec<Obstacle>,
    /// The family each obstacle was drawn from.
    pub families: Vec<Family>,
}

impl World {
    /// Refuses a world whose start lies inside a box at time 0 (field `world.start`) or whose
    /// goal does (`world.goal`); `source` names the config.
    pub fn validate(&self, source: &str) -> Result<(), SimError> {
        for (i, o) in self.obstacles.iter().enumerate() {
            if o.contains(&self.start.position, 0.0) {
                return Err(SimError::World {
                    source_name: source.to_string(),
                    field: "world.start".into(),
                    reason: format!("the start lies inside the box of world.obstacles[{i}]"),
                });
            }
            if o.contains(&self.goal, 0.0) {
                return Err(SimError::World {
                    source_name: source.to_string(),
                    field: "world.goal".into(),
                    reason: format!("the goal lies inside the box of world.obstacles[{i}]"),
                });
            }
        }
        Ok(())
    }

    /// Whether the start is clear of every box over the first second and the goal over the
    /// whole episode (sampled every 0.05 s): what a drawn world must satisfy.
    fn is_clear(&self, episode_s: f64) -> bool {
        self.obstacles
            .iter()
            .all(|o| keeps_clear(o, &self.start.position, &self.goal, episode_s))
    }
}

/// Whether `o` keeps off `start` over the first second and off `goal` over `[0, episode_s]`
/// (sampled every 0.05 s).
fn keeps_clear(o: &Obstacle, start: &Vector3<f64>, goal: &Vector3<f64>, episode_s: f64) -> bool {
    let steps = (episode_s / 0.05).ceil() as usize;
    (0..=20).all(|k| !o.contains(start, k as f64 * 0.05))
        && (0..=steps).all(|k| !o.contains(goal, k as f64 * 0.05))
}

/// The start→goal line's frame: (along, sideways, up) unit vectors (along: +x for a zero
/// line; sideways: horizontal, +y for a vertical line).
fn line_frame(start: &Vector3<f64>, goal: &Vector3<f64>) -> [Vector3<f64>; 3] {
    let line = goal - start;
    let along = if line.norm() > 1e-9 {
        line.normalize()
    } else {
        Vector3::x()
    };
    let side = {
        let s = along.cross(&Vector3::z());
        if s.norm() > 1e-9 {
            s.normalize()
        } else {
            Vector3::y()
        }
    };
    let up = side.cross(&along);
    [along, side, up]
}

/// The family's unit curve (components: sideways, up, along), radius about 1.
pub fn unit_curve(family: Family, s: f64) -> Vector3<f64> {
    match family {
        Family::Trefoil => {
            Vector3::new(
                s.sin() + 2.0 * (2.0 * s).sin(),
                s.cos() - 2.0 * (2.0 * s).cos(),
                -(3.0 * s).sin(),
            ) / 3.0
        }
        Family::FigureEight => Vector3::new(s.sin(), 0.5 * (2.0 * s).sin(), 0.0),
        Family::Square => {
            // once around the square of half-side 1 per 2π, at constant speed
            let u = (s / std::f64::consts::TAU).rem_euclid(1.0) * 4.0;
            let (edge, f) = (u.floor() as usize, u - u.floor());
            let w = 2.0 * f - 1.0;
            match edge {
                0 => Vector3::new(w, -1.0, 0.0),
                1 => Vector3::new(1.0, w, 0.0),
                2 => Vector3::new(-w, 1.0, 0.0),
                _ => Vector3::new(-1.0, -w, 0.0),
            }
        }
        Family::Epitrochoid => {
            // R = 3, r = 1, d = 0.5
            Vector3::new(
                4.0 * s.cos() - 0.5 * (4.0 * s).cos(),
                4.0 * s.sin() - 0.5 * (4.0 * s).sin(),
                0.0,
            ) / 4.5
        }
        Family::Static => Vector3::zeros(),
    }
}

/// Least-squares fit of a clamped uniform cubic B-spline over `[0, t_total_s]` with one
/// segment per `segment_s` (at least 7) to `path`, sampled four times per segment (the
/// normal equations, Cholesky). Straight lines are reproduced exactly.
pub fn fit_long_path(
    path: impl Fn(f64) -> Vector3<f64>,
    t_total_s: f64,
    segment_s: f64,
) -> Result<BSpline<3>, SimError> {
    LongPathFit::new(t_total_s, segment_s)?.fit(path)
}

/// [`fit_long_path`] with its normal equations factored once: every path fitted over the same
/// `[0, t_total_s]` and segments shares them (a forest's hundreds of boxes), and each fit
/// gives exactly the control points [`fit_long_path`] gives.
pub struct LongPathFit {
    t_total_s: f64,
    /// Per sample: its time, the first control point it touches and the 4 non-zero basis
    /// values.
    samples: Vec<(f64, usize, [f64; 4])>,
    cholesky: nalgebra::Cholesky<f64, nalgebra::Dyn>,
    n: usize,
}

const LONG_PATH_DEGREE: usize = 3;

fn spline_error(e: cgd_trajectory::TrajectoryError) -> SimError {
    SimError::Fit(e.to_string())
}

impl LongPathFit {
    /// The basis samples and the factored normal equations of the fit over `[0, t_total_s]`.
    pub fn new(t_total_s: f64, segment_s: f64) -> Result<LongPathFit, SimError> {
        let degree = LONG_PATH_DEGREE;
        let segments = ((t_total_s / segment_s).ceil() as usize).max(7);
        let n = segments + degree;
        let count = 4 * segments + 1;
        let mut unit =
            BSpline::new(degree, t_total_s, vec![Vector3::zeros(); n]).map_err(spline_error)?;
        let mut normal = DMatrix::<f64>::zeros(n, n);
        let h = t_total_s / segments as f64;
        let mut samples = Vec::with_capacity(count);
        for k in 0..count {
            let t = t_total_s * k as f64 / (count - 1) as f64;
            let segment = ((t / h) as usize).min(segments - 1);
            let mut basis = [0.0; 4];
            // the 4 basis functions that are non-zero on this segment: control points segment..=segment+3
            for (b, value) in basis.iter_mut().enumerate() {
                let j = segment + b;
                unit.control_points_mut()[j] = Vector3::new(1.0, 0.0, 0.0);
                *value = unit.value(t).x;
                unit.control_points_mut()[j] = Vector3::zeros();
            }
            for a in 0..4 {
                for b in 0..4 {
                    normal[(segment + a, segment + b)] += basis[a] * basis[b];
                }
            }
            samples.push((t, segment, basis));
        }
        let cholesky = normal
            .cholesky()
            .ok_or_else(|| SimError::Fit("the fit's normal equations are singular".into()))?;
        Ok(LongPathFit {
            t_total_s,
            samples,
            cholesky,
            n,
        })
    }

    /// The least-squares spline of `path`.
    pub fn fit(&self, path: impl Fn(f64) -> Vector3<f64>) -> Result<BSpline<3>, SimError> {
        let n = self.n;
        let mut rhs = [
            DVector::<f64>::zeros(n),
            DVector::zeros(n),
            DVector::zeros(n),
        ];
        for (t, segment, basis) in &self.samples {
            let target = path(*t);
            for a in 0..4 {
                for axis in 0..3 {
                    rhs[axis][segment + a] += basis[a] * target[axis];
                }
            }
        }
        let mut points = vec![Vector3::zeros(); n];
        for (axis, r) in rhs.iter().enumerate() {
            let solution = self.cholesky.solve(r);
            for (p, v) in points.iter_mut().zip(solution.iter()) {
                p[axis] = *v;
            }
        }
        if points.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(SimError::Fit("non-finite control point".into()));
        }
        BSpline::new(LONG_PATH_DEGREE, self.t_total_s, points).map_err(spline_error)
    }
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Draws the world of episode `index` (family `families[index mod len]`) from `seed`, with
/// obstacle paths over `[0, episode_s]`. Draws whose start or goal meets a box are redrawn
/// from the same stream, up to [`MAX_DRAWS`] times; then the world is refused with the field.
/// A `[world.forest]`'s boxes follow the listed ones, from their own stream of `seed`
/// ([`forest`]), so the listed ones are drawn as without it.
pub fn draw_world(
    config: &WorldConfig,
    index: usize,
    seed: u64,
    episode_s: f64,
    segment_s: f64,
    source: &str,
) -> Result<World, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5151_c0de);
    let start = Vector3::from(config.start);
    let goal = Vector3::from(config.goal);
    let mut last_error = None;
    for _ in 0..MAX_DRAWS {
        let mut obstacles = Vec::with_capacity(config.obstacles.len());
        let mut families = Vec::with_capacity(config.obstacles.len());
        for o in &config.obstacles {
            let family = o.families[index % o.families.len()];
            obstacles.push(draw_obstacle(
                o, family, &start, &goal, &mut rng, episode_s, segment_s,
            )?);
            families.push(family);
        }
        let world = World {
            start: InitialState {
                position: start,
                velocity: Vector3::zeros(),
                acceleration: Vector3::zeros(),
                yaw: config.start_yaw_rad,
                yaw_rate: 0.0,
            },
            goal,
            limits: config.limits,
            obstacles,
            families,
        };
        match world.validate(source) {
            Ok(()) if world.is_clear(episode_s) => {
                let mut world = world;
                if let Some(f) = &config.forest {
                    forest::draw_forest(f, &mut world, seed, episode_s, segment_s, source)?;
                }
                return Ok(world);
            }
            Ok(()) => {}
            Err(e) => last_error = Some(e),
        }
    }
    Err(last_error.unwrap_or_else(|| SimError::World {
        source_name: source.to_string(),
        field: "world.obstacles".into(),
        reason: format!(
            "no draw in {MAX_DRAWS} keeps the start (first second) and the goal (whole episode) clear of every box: widen the ranges"
        ),
    }))
}

fn draw_obstacle(
    o: &ObstacleConfig,
    family: Family,
    start: &Vector3<f64>,
    goal: &Vector3<f64>,
    rng: &mut ChaCha8Rng,
    episode_s: f64,
    segment_s: f64,
) -> Result<Obstacle, SimError> {
    let line = goal - start;
    let [along, side, up] = line_frame(start, goal);
    let side_m = uniform(rng, o.side_m) + 2.0 * o.uav_radius_m;
    let fraction = uniform(rng, o.crossing_fraction);
    let offset_angle = rng.random_range(0.0..std::f64::consts::TAU);
    let offset = uniform(rng, o.crossing_offset_m);
    let meeting =
        start + line * fraction + (side * offset_angle.cos() + up * offset_angle.sin()) * offset;
    let t_cross = uniform(rng, o.crossing_time_s);
    let amplitude = uniform(rng, o.amplitude_m);
    let period = uniform(rng, o.period_s);
    let phase = rng.random_range(0.0..std::f64::consts::TAU);
    let omega = std::f64::consts::TAU / period;
    let world_of = move |u: Vector3<f64>| side * u.x + up * u.y + along * u.z;
    let at_cross = world_of(unit_curve(family, phase + omega * t_cross)) * amplitude;
    let center = move |t: f64| {
        meeting + world_of(unit_curve(family, phase + omega * t)) * amplitude - at_cross
    };
    let path = if family == Family::Static {
        BSpline::new(3, episode_s, vec![meeting; 8]).map_err(|e| SimError::Fit(e.to_string()))?
    } else {
        fit_long_path(center, episode_s, segment_s)?
    };
    Ok(Obstacle {
        inflated_size: Vector3::repeat(side_m),
        path,
        growth: cgd_scenario::Growth::NONE,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fit as it was written before its normal equations were shared (one function, the
    /// matrix and the right-hand sides accumulated together).
    fn direct_fit(
        path: impl Fn(f64) -> Vector3<f64>,
        t_total_s: f64,
        segment_s: f64,
    ) -> Result<BSpline<3>, SimError> {
        let degree = 3;
        let segments = ((t_total_s / segment_s).ceil() as usize).max(7);
        let n = segments + degree;
        let samples = 4 * segments + 1;
        let spline_error = |e: cgd_trajectory::TrajectoryError| SimError::Fit(e.to_string());
        let mut unit =
            BSpline::new(degree, t_total_s, vec![Vector3::zeros(); n]).map_err(spline_error)?;
        let mut normal = DMatrix::<f64>::zeros(n, n);
        let mut rhs = [
            DVector::<f64>::zeros(n),
            DVector::zeros(n),
            DVector::zeros(n),
        ];
        let h = t_total_s / segments as f64;
        let mut basis = [0.0; 4];
        for k in 0..samples {
            let t = t_total_s * k as f64 / (samples - 1) as f64;
            let segment = ((t / h) as usize).min(segments - 1);
            // the 4 basis functions that are non-zero on this segment: control points segment..=segment+3
            for (b, value) in basis.iter_mut().enumerate() {
                let j = segment + b;
                unit.control_points_mut()[j] = Vector3::new(1.0, 0.0, 0.0);
                *value = unit.value(t).x;
                unit.control_points_mut()[j] = Vector3::zeros();
            }
            let target = path(t);
            for a in 0..4 {
                for b in 0..4 {
                    normal[(segment + a, segment + b)] += basis[a] * basis[b];
                }
                for axis in 0..3 {
                    rhs[axis][segment + a] += basis[a] * target[axis];
                }
            }
        }
        let cholesky = normal
            .cholesky()
            .ok_or_else(|| SimError::Fit("the fit's normal equations are singular".into()))?;
        let mut points = vec![Vector3::zeros(); n];
        for (axis, r) in rhs.iter().enumerate() {
            let solution = cholesky.solve(r);
            for (p, v) in points.iter_mut().zip(solution.iter()) {
                p[axis] = *v;
            }
        }
        if points.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(SimError::Fit("non-finite control point".into()));
        }
        BSpline::new(degree, t_total_s, points).map_err(spline_error)
    }

    #[test]
    fn the_shared_fit_gives_the_direct_fits_control_points_bit_for_bit() {
        for (t_total_s, segment_s) in [(31.0, 0.25), (71.0, 0.25), (5.0, 1.0), (131.0, 0.3)] {
            let shared = LongPathFit::new(t_total_s, segment_s).unwrap();
            for phase in [0.0, 1.3, 4.0] {
                let curve = |t: f64| unit_curve(Family::Trefoil, phase + 0.7 * t) * 0.9;
                let a = shared.fit(curve).unwrap();
                let b = direct_fit(curve, t_total_s, segment_s).unwrap();
                assert_eq!(
                    a.control_points(),
                    b.control_points(),
                    "{t_total_s} {phase}"
                );
                assert_eq!(a, fit_long_path(curve, t_total_s, segment_s).unwrap());
            }
        }
    }

    #[test]
    fn long_fit_reproduces_lines_and_follows_curves() {
        let line =
            fit_long_path(|t| Vector3::new(1.0 + 0.3 * t, -0.2 * t, 0.5), 50.0, 0.25).unwrap();
        for k in 0..=500 {
            let t = k as f64 * 0.1;
            let want = Vector3::new(1.0 + 0.3 * t, -0.2 * t, 0.5);
            assert!((line.value(t) - want).norm() < 1e-9, "{t}");
        }
        let curve = |t: f64| unit_curve(Family::Trefoil, 1.0 + t) * 1.2;
        let fit = fit_long_path(curve, 50.0, 0.25).unwrap();
        let worst = (0..=5000)
            .map(|k| (fit.value(k as f64 * 0.01) - curve(k as f64 * 0.01)).norm())
            .fold(0.0, f64::max);
        assert!(worst < 2e-3, "{worst}");
    }
}
