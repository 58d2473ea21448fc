//! Triangle geometry in world space: shared vertex arrays and triangles that index them.

use glam::{Vec2, Vec3, Vec4};

/// Per-triangle flags.
pub mod flags {
    /// The vertices carry shading normals.
    pub const NORMALS: u32 = 1;
    /// The vertices carry TEXCOORD_0.
    pub const UVS: u32 = 2;
    /// The vertices carry tangents (xyz, w = bitangent sign).
    pub const TANGENTS: u32 = 4;
    /// The material is alpha-masked or alpha-blended: intersection must test its alpha.
    pub const MASKED: u32 = 8;
    /// The vertices carry TEXCOORD_1 (in [`super::Mesh::uvs1`]).
    pub const UVS1: u32 = 16;
}

/// One triangle: three vertex indices, its material, and [`flags`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Triangle {
    pub v: [u32; 3],
    pub material: u32,
    pub flags: u32,
}

/// All geometry of a scene. Vertex attributes that a primitive lacks are stored as zeros and
/// flagged absent on its triangles, so one array layout serves every primitive.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    /// TEXCOORD_1, one per vertex when any material reads it, else empty.
    pub uvs1: Vec<Vec2>,
    pub tangents: Vec<Vec4>,
    pub triangles: Vec<Triangle>,
}

impl Mesh {
    #[inline]
    pub fn vertices(&self, tri: usize) -> [Vec3; 3] {
        let t = &self.triangles[tri];
        [
            self.positions[t.v[0] as usize],
            self.positions[t.v[1] as usize],
            self.positions[t.v[2] as usize],
        ]
    }

    /// The TEXCOORD sets of triangle `tri` interpolated at barycentrics `b` (zero where the
    /// vertices lack them).
    #[inline]
    pub fn uvs_at(&self, tri: usize, b: Vec2) -> [Vec2; 2] {
        let t = &self.triangles[tri];
        let w = [1.0 - b.x - b.y, b.x, b.y];
        let lerp = |uvs: &[Vec2]| {
            t.v.iter()
                .zip(w)
                .map(|(&i, w)| uvs[i as usize] * w)
                .sum::<Vec2>()
        };
        let uv0 = if t.flags & flags::UVS != 0 {
            lerp(&self.uvs)
        } else {
            Vec2::ZERO
        };
        let uv1 = if t.flags & flags::UVS1 != 0 {
            lerp(&self.uvs1)
        } else {
            Vec2::ZERO
        };
        [uv0, uv1]
    }

    /// Area of triangle `tri`.
    pub fn area(&self, tri: usize) -> f32 {
        let [a, b, c] = self.vertices(tri);
        0.5 * (b - a).cross(c - a).length()
    }

    /// Axis-aligned bounds of all vertices used by triangles.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for t in &self.triangles {
            for &i in &t.v {
                let p = self.positions[i as usize];
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        if self.triangles.is_empty() {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (lo, hi)
        }
    }

    /// Bytes held by the geometry arrays.
    pub fn memory_bytes(&self) -> usize {
        self.positions.capacity() * 12
            + self.normals.capacity() * 12
            + self.uvs.capacity() * 8
            + self.uvs1.capacity() * 8
            + self.tangents.capacity() * 16
            + self.triangles.capacity() * std::mem::size_of::<Triangle>()
    }
}
