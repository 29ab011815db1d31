//! The agent frame of one replanning instant: the world translated to the UAV's position `p`
//! and rotated by its yaw `ψ` about z. Points map as `R(ψ)ᵀ (x − p)`, vectors as `R(ψ)ᵀ v`;
//! both maps are affine, so a B-spline maps by mapping its control points, and a trajectory
//! planned in the agent frame returns to the world exactly ([`AgentFrame::trajectory_to_world`],
//! with `ψ` added to every yaw control point).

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
}
