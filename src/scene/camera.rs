//! The cameras of glTF, looking down their local −Z: the pinhole perspective camera (`yfov`
//! vertical, the image's aspect ratio horizontally) and the orthographic one (`xmag`, `ymag`:
//! half the width and height of the view in scene units, as the spec's projection matrix
//! reads them).

use glam::{Mat4, Vec2, Vec3};

#[derive(Clone, Debug)]
pub struct Camera {
    pub name: String,
    /// Camera-to-world transform (rigid; scale removed).
    pub origin: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    pub forward: Vec3,
    /// Vertical field of view in radians (perspective cameras); read it with [`Camera::yfov`].
    yfov: f32,
    /// tan(yfov / 2), computed once rather than per camera ray.
    tan_half: f32,
    /// `Some((xmag, ymag))` for an orthographic camera: parallel rays along `forward` from a
    /// rectangle of half extents xmag × ymag around `origin` (`yfov` is then unused).
    pub orthographic: Option<Vec2>,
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
            tan_half: (0.5 * yfov).tan(),
            orthographic: None,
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
            tan_half: (0.5 * yfov).tan(),
            orthographic: None,
        }
    }

    /// Vertical field of view in radians (perspective cameras).
    pub fn yfov(&self) -> f32 {
        self.yfov
    }

    /// The same camera with an orthographic projection of half extents `mag` = (xmag, ymag).
    pub fn with_orthographic(self, mag: Vec2) -> Self {
        Self {
            orthographic: Some(mag),
            ..self
        }
    }

    /// Primary ray (origin, direction) through film position `p` in pixels (x right, y down).
    #[inline]
    pub fn generate_ray(&self, p: Vec2, width: u32, height: u32) -> (Vec3, Vec3) {
        if let Some(mag) = self.orthographic {
            let sx = (2.0 * p.x / width as f32 - 1.0) * mag.x;
            let sy = (1.0 - 2.0 * p.y / height as f32) * mag.y;
            return (self.origin + self.right * sx + self.up * sy, self.forward);
        }
        let tan_half = self.tan_half;
        let aspect = width as f32 / height as f32;
        let sx = (2.0 * p.x / width as f32 - 1.0) * tan_half * aspect;
        let sy = (1.0 - 2.0 * p.y / height as f32) * tan_half;
        let d = (self.forward + self.right * sx + self.up * sy).normalize();
        (self.origin, d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An orthographic camera's rays are parallel and a pixel covers 2·xmag/width by
    /// 2·ymag/height of the view plane.
    #[test]
    fn orthographic_pixel_footprint() {
        let cam = Camera::look_at("o".into(), Vec3::ZERO, Vec3::NEG_Z, Vec3::Y, 1.0)
            .with_orthographic(Vec2::new(3.0, 1.0));
        let (o0, d0) = cam.generate_ray(Vec2::new(0.0, 0.0), 60, 40);
        let (o1, d1) = cam.generate_ray(Vec2::new(1.0, 1.0), 60, 40);
        assert_eq!(d0, Vec3::NEG_Z);
        assert_eq!(d1, Vec3::NEG_Z);
        assert!((o0 - Vec3::new(-3.0, 1.0, 0.0)).length() < 1e-6, "{o0}");
        let step = o1 - o0;
        assert!((step.x - 6.0 / 60.0).abs() < 1e-6 && (step.y + 2.0 / 40.0).abs() < 1e-6);
    }
}
