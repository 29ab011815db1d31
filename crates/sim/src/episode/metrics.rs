//! The flight's non-safety metrics ([`flight_metrics`]): path length, the exact jerk integral,
//! world-axis limit use and the camera cone.

use super::*;

/// Path length, jerk integral, limit use (world axes, exact) and FOV over the flown pieces.
pub(super) fn flight_metrics(
    world: &World,
    pieces: &[Piece],
    sample_s: f64,
    record: &mut EpisodeRecord,
) {
    let cos_half = FOV_HALF_ANGLE_DEG.to_radians().cos();
    let limits = &world.limits;
    let mut in_view = 0usize;
    let mut samples = 0usize;
    let mut previous: Option<Vector3<f64>> = None;
    for piece in pieces {
        let traj = &piece.trajectory;
        let flown_s = piece.t_end_s - piece.t_start_s;
        let j = traj.position.nth_derivative(3);
        // the world's limits hold per axis of the world
        let u = world_limit_use(traj, flown_s, limits);
        let r = &mut record.limit_use;
        r.velocity = r.velocity.max(u.velocity);
        r.acceleration = r.acceleration.max(u.acceleration);
        r.jerk = r.jerk.max(u.jerk);
        r.yaw_rate = r.yaw_rate.max(u.yaw_rate);
        // exact jerk integral: jerk is constant on each segment, zero while hovering
        let h = j.segment_duration_s();
        for (k, jk) in j.control_points().iter().enumerate() {
            let overlap = (flown_s.min((k + 1) as f64 * h) - k as f64 * h).max(0.0);
            record.jerk_integral += jk.norm_squared() * overlap;
        }
        let steps = (flown_s / sample_s).ceil().max(1.0) as usize;
        for s in 0..=steps {
            let tau = (s as f64 * sample_s).min(flown_s);
            let p = traj.position.value(tau);
            if let Some(q) = previous {
                record.path_length_m += (p - q).norm();
            }
            previous = Some(p);
            let world_t = piece.t_start_s + tau;
            let nearest = world
                .obstacles
                .iter()
                .map(|o| o.center_at(world_t) - p)
                .min_by(|x, y| x.norm().total_cmp(&y.norm()));
            if let Some(d) = nearest {
                let psi = traj.yaw.value(tau)[0];
                let n = d.norm();
                let cos = if n > 1e-9 {
                    (d.x * psi.cos() + d.y * psi.sin()) / n
                } else {
                    1.0
                };
                if cos >= cos_half {
                    in_view += 1;
                }
            }
            samples += 1;
        }
    }
    record.fov_fraction = in_view as f64 / samples.max(1) as f64;
}
