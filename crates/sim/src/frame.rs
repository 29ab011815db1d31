//! The agent frame of one replanning instant: the world translated to the UAV's position `p`
//! and rotated by an angle `φ` about z. Points map as `R(φ)ᵀ (x − p)`, vectors as `R(φ)ᵀ v`;
//! both maps are affine, so a B-spline maps by mapping its control points, and a trajectory
//! planned in the agent frame returns to the world exactly ([`AgentFrame::trajectory_to_world`],
//! with `φ` added to every yaw control point).
//!
//! The loop plans in the world-aligned frame ([`AgentFrame::world_aligned`]): `φ` is the
//! multiple of 90° nearest the UAV's yaw `ψ`, with the exact cosine and sine (0, ±1). Such a
//! rotation only permutes and negates the x and y axes, so a vector within per-axis limits in
//! the frame is within them in the world (and back), and an axis-aligned world box is an
//! axis-aligned box of the same (permuted) side lengths in the frame: the world's per-axis
//! limits and boxes carry over exactly, with no rounding and no bounding-box inflation. The
//! UAV's yaw relative to the frame, `ψ − φ`, lies within ±45°.

use cgd_trajectory::{BSpline, Trajectory};
use nalgebra::{Vector1, Vector3};

/// One agent frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentFrame {
    pub origin_m: Vector3<f64>,
    pub yaw_rad: f64,
    cos: f64,
    sin: f64,
}

impl AgentFrame {
    pub fn new(origin_m: Vector3<f64>, yaw_rad: f64) -> Self {
        let (sin, cos) = yaw_rad.sin_cos();
        Self {
            origin_m,
            yaw_rad,
            cos,
            sin,
        }
    }

    /// The world-aligned frame at `origin_m` for a UAV whose yaw is `yaw_rad`: turned by the
    /// multiple `k · 90°` nearest `yaw_rad` (`yaw_rad − k · 90°` within ±45°; `k` is not
    /// wrapped, so a continuous yaw beyond ±180° keeps its turns), with the exact cosine and
    /// sine of a quarter turn. A non-finite yaw gives the unturned frame.
    pub fn world_aligned(origin_m: Vector3<f64>, yaw_rad: f64) -> Self {
        let quarters = (yaw_rad / std::f64::consts::FRAC_PI_2).round();
        let quarters = if quarters.is_finite() { quarters } else { 0.0 };
        let (cos, sin) = match quarters.rem_euclid(4.0) as u8 {
            1 => (0.0, 1.0),
            2 => (-1.0, 0.0),
            3 => (0.0, -1.0),
            _ => (1.0, 0.0),
        };
        Self {
            origin_m,
            yaw_rad: quarters * std::f64::consts::FRAC_PI_2,
            cos,
            sin,
        }
    }

    /// `R(ψ)ᵀ v`.
    pub fn vector_to_agent(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x + self.sin * v.y,
            -self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    /// `R(ψ) v`.
    pub fn vector_to_world(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x - self.sin * v.y,
            self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    pub fn point_to_agent(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.vector_to_agent(&(x - self.origin_m))
    }

    pub fn point_to_world(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.vector_to_world(x) + self.origin_m
    }

    /// A world path (e.g. a predicted obstacle centre) in the agent frame.
    pub fn path_to_agent(&self, path: &BSpline<3>) -> BSpline<3> {
        let mut out = path.clone();
        for p in out.control_points_mut() {
            *p = self.point_to_agent(p);
        }
        out
    }

    /// A trajectory planned in this frame, in the world (same time axis).
    pub fn trajectory_to_world(&self, trajectory: &Trajectory) -> Trajectory {
        let mut out = trajectory.clone();
        for p in out.position.control_points_mut() {
            *p = self.point_to_world(p);
        }
        for y in out.yaw.control_points_mut() {
            *y = Vector1::new(y[0] + self.yaw_rad);
        }
        out
    }

    /// Side lengths, in this frame, of the axis-aligned bounding box of a world box.
    pub fn bounding_size(&self, size: &Vector3<f64>) -> Vector3<f64> {
        let (c, s) = (self.cos.abs(), self.sin.abs());
        Vector3::new(c * size.x + s * size.y, s * size.x + c * size.y, size.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_rotation() {
        let f = AgentFrame::new(Vector3::new(1.0, 2.0, 3.0), 0.7);
        let x = Vector3::new(-0.4, 5.0, 1.5);
        assert!((f.point_to_world(&f.point_to_agent(&x)) - x).norm() < 1e-12);
        let g = AgentFrame::new(Vector3::zeros(), std::f64::consts::FRAC_PI_2);
        assert!((g.vector_to_agent(&Vector3::y()) - Vector3::x()).norm() < 1e-12);
        let b = AgentFrame::new(Vector3::zeros(), std::f64::consts::FRAC_PI_4)
            .bounding_size(&Vector3::repeat(1.0));
        assert!((b.x - std::f64::consts::SQRT_2).abs() < 1e-12 && (b.z - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_world_aligned_frame_is_the_nearest_quarter_turn() {
        use std::f64::consts::FRAC_PI_2;
        for (yaw, quarters) in [
            (0.0, 0.0),
            (0.7, 0.0),
            (-0.7, 0.0),
            (0.8, 1.0),
            (3.0, 2.0),
            (-2.0, -1.0),
            (7.0, 4.0),
            (f64::NAN, 0.0),
        ] {
            let f = AgentFrame::world_aligned(Vector3::zeros(), yaw);
            assert_eq!(f.yaw_rad, quarters * FRAC_PI_2, "{yaw}");
        }
        let f = AgentFrame::world_aligned(Vector3::zeros(), FRAC_PI_2);
        assert_eq!(f.vector_to_agent(&Vector3::y()), Vector3::x());
        assert_eq!(f.vector_to_world(&Vector3::x()), Vector3::y());
    }

    proptest::proptest! {
        /// In the world-aligned frame of any yaw, per-axis limits and axis-aligned boxes carry
        /// over exactly: the components of a vector are those of its world image, permuted and
        /// negated (bit for bit), and a box's side lengths are the world's, permuted.
        #[test]
        fn the_world_aligned_frame_permutes_axes_exactly(
            yaw in -20.0f64..20.0,
            v in proptest::array::uniform3(-10.0f64..10.0),
            size in proptest::array::uniform3(0.0f64..5.0),
            origin in proptest::array::uniform3(-100.0f64..100.0),
        ) {
            let f = AgentFrame::world_aligned(Vector3::from(origin), yaw);
            proptest::prop_assert!((yaw - f.yaw_rad).abs() <= std::f64::consts::FRAC_PI_4 + 1e-12);
            let v = Vector3::from(v);
            let sorted = |x: &Vector3<f64>| {
                let mut a = [x.x.abs(), x.y.abs()];
                a.sort_by(f64::total_cmp);
                (a, x.z)
            };
            let agent = f.vector_to_agent(&v);
            let back = f.vector_to_world(&agent);
            proptest::prop_assert_eq!(back, v);
            proptest::prop_assert_eq!(sorted(&agent), sorted(&v));
            // per-axis limited in the frame (at any limit) => per-axis limited in the world
            let limit = agent.iter().fold(0.0f64, |m, c| m.max(c.abs()));
            proptest::prop_assert!(v.iter().all(|c| c.abs() <= limit));
            let size = Vector3::from(size);
            let boxed = f.bounding_size(&size);
            proptest::prop_assert_eq!(sorted(&boxed), sorted(&size));
            // the box's corners map onto the corners of the frame's box, exactly
            let centre = Vector3::new(3.0, -2.0, 1.0);
            let c = f.point_to_agent(&centre);
            for sx in [-0.5, 0.5] {
                for sy in [-0.5, 0.5] {
                    let corner = centre + Vector3::new(sx * size.x, sy * size.y, 0.5 * size.z);
                    let d = (f.point_to_agent(&corner) - c).abs();
                    proptest::prop_assert!((d - 0.5 * boxed).norm() <= 1e-12 * (1.0 + size.norm()));
                }
            }
        }
    }
}
