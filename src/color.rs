//! Colour: the luminance of linear Rec.709 RGB, the renderer's working space. One definition
//! for every part that weighs colours by brightness — light powers, BSDF lobe choices, the
//! environment map's sampling table, the film's adaptive statistics, the comparison metrics.

use glam::{DVec3, Vec3};

/// Luminance Y of linear Rec.709 RGB (the ITU-R BT.709 weights 0.2126, 0.7152, 0.0722).
#[inline]
pub fn luminance(c: Vec3) -> f32 {
    c.dot(Vec3::new(0.2126, 0.7152, 0.0722))
}

/// [`luminance`] in double precision (the weights as `f64`), for statistics over many samples
/// or pixels.
#[inline]
pub fn luminance_f64(c: DVec3) -> f64 {
    c.dot(DVec3::new(0.2126, 0.7152, 0.0722))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_rec709_and_the_two_forms_agree() {
        assert!((luminance(Vec3::ONE) - 1.0).abs() < 1e-6);
        assert!((luminance_f64(DVec3::ONE) - 1.0).abs() < 1e-12);
        assert_eq!(luminance(Vec3::Y), 0.7152);
        assert_eq!(luminance_f64(DVec3::Z), 0.0722);
        let c = Vec3::new(0.3, 2.5, 0.01);
        assert!((luminance(c) as f64 - luminance_f64(c.as_dvec3())).abs() < 1e-6);
    }
}
