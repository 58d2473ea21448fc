//! The pinhole perspective camera of glTF (`yfov` vertical, looking down its local −Z).

use glam::{Mat4, Vec2, Vec3};

#[derive(Clone, Debug)]
pub struct Camera {
    pub name: String,
    /// Camera-to-world transform (rigid; scale removed).
    pub origin: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    pub forward: Vec3,
    /// Vertical field of view in radians.
    pub yfov: f32,
}

impl Camera {
    /// From a node's world transform and a vertical field of view.
    pub fn from_transform(name: String, m: Mat4, yfov: f32) -> Self {
        let origin = m.w_axis.truncate();
        let forward = (-m.z_axis.truncate()).normalize_or(Vec3::NEG_Z);
        let up0 = m.y_axis.truncate();
        let right = forward.cross(up0).normalize_or(Vec3::X);
        let up = right.cross(forward);
        Self {
            name,
            origin,
            right,
            up,
            forward,
            yfov,
        }
    }

    /// A camera at `eye` looking at `target`.
    pub fn look_at(name: String, eye: Vec3, target: Vec3, up: Vec3, yfov: f32) -> Self {
        let forward = (target - eye).normalize_or(Vec3::NEG_Z);
        let right = forward.cross(up).normalize_or(Vec3::X);
        let up = right.cross(forward);
        Self {
            name,
            origin: eye,
            right,
            up,
            forward,
            yfov,
        }
    }

    /// Primary ray direction through film position `p` in pixels (x right, y down).
    #[inline]
    pub fn generate_ray(&self, p: Vec2, width: u32, height: u32) -> (Vec3, Vec3) {
        let tan_half = (0.5 * self.yfov).tan();
        let aspect = width as f32 / height as f32;
        let sx = (2.0 * p.x / width as f32 - 1.0) * tan_half * aspect;
        let sy = (1.0 - 2.0 * p.y / height as f32) * tan_half;
        let d = (self.forward + self.right * sx + self.up * sy).normalize();
        (self.origin, d)
    }
}
