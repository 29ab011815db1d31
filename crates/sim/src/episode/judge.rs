//! The state on a committed plan ([`state_at`], [`hover`]) and the exact test that decides
//! whether a stretch of it is clear of the judged obstacles ([`judged_clear`]).

use super::*;
use cgd_metrics::scene_clear_window;

/// The UAV's state at `tau_s` on `trajectory`; beyond its end, hovering at the end point.
pub fn state_at(trajectory: &Trajectory, tau_s: f64) -> InitialState {
    let t_final = trajectory.t_final_s();
    if tau_s >= t_final {
        return InitialState {
            position: trajectory.position.value(t_final),
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw: trajectory.yaw.value(t_final)[0],
            yaw_rate: 0.0,
        };
    }
    let velocity = trajectory.position.derivative();
    InitialState {
        position: trajectory.position.value(tau_s),
        velocity: velocity.value(tau_s),
        acceleration: velocity.derivative().value(tau_s),
        yaw: trajectory.yaw.value(tau_s)[0],
        yaw_rate: trajectory.yaw.derivative().value(tau_s)[0],
    }
}

/// A trajectory of the standard shape (10 position, 9 yaw control points) that hovers at
/// `position` with `yaw` for `duration_s` (> 0).
pub fn hover(
    position: Vector3<f64>,
    yaw: f64,
    duration_s: f64,
) -> Result<Trajectory, cgd_trajectory::TrajectoryError> {
    Ok(Trajectory {
        position: BSpline::new(3, duration_s, vec![position; 10])?,
        yaw: BSpline::new(2, duration_s, vec![Vector1::new(yaw); 9])?,
    })
}

/// A stretch of a trajectory to judge: `position` has its time 0 at world time `start_s`; the
/// stretch is `[from_s, until_s]` in its own time (held at its end beyond `t_final`).
pub struct JudgedStretch<'a> {
    pub position: &'a BSpline<3>,
    pub start_s: f64,
    pub from_s: f64,
    pub until_s: f64,
}

/// Whether a stretch may be committed: clear, by the exact test, of every true path (exact
/// prediction: the planner was given the 10-point fits, which deviate from them by up to a
/// few cm) or of every predicted path (constant velocity, tracked: the drone knows nothing
/// better; `predicted` has its time 0 at `t_switch_s`). Never sampled.
pub fn judged_clear(
    world: &World,
    predicted: &[Obstacle],
    prediction: Prediction,
    t_switch_s: f64,
    stretch: &JudgedStretch<'_>,
) -> bool {
    let (judged, clock_s) = match prediction {
        Prediction::Exact => (&world.obstacles[..], stretch.start_s),
        Prediction::ConstantVelocity | Prediction::Tracked => {
            (predicted, stretch.start_s - t_switch_s)
        }
    };
    let window = CollisionWindow {
        obstacle_time_offset_s: clock_s,
        from_s: stretch.from_s,
        until_s: stretch.until_s,
    };
    scene_clear_window(stretch.position, judged, &window)
}
