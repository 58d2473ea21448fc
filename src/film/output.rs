//! Writing the film: an OpenEXR file (linear Rec.709 RGB in f32, plus requested AOV channels)
//! and a tone-mapped sRGB PNG preview. Both are written to a temporary file in the target's
//! folder and renamed into place, so a failure never leaves a truncated file over a good one.

use super::Film;
use crate::scene::texture::linear_to_srgb;
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};

/// Extra channels for the EXR.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Aov {
    /// Samples taken in each pixel (`spp`).
    Spp,
    /// Per-channel variance of the pixel estimate (`variance.R/G/B`).
    Variance,
    /// The adaptive sampler's per-pixel error estimate (`error`), with the estimator the
    /// render used (`variance` when not adaptive).
    Error,
    /// Samples rejected as NaN, infinite or negative in each pixel (`invalid`).
    Invalid,
    /// First-hit albedo estimate (`albedo.R/G/B`).
    Albedo,
    /// First-hit shading normal, world space (`normal.X/Y/Z`).
    Normal,
    /// Distance from the camera to the first hit, 0 for misses (`depth.Z`).
    Depth,
}

/// Tone-mapping operators for the PNG preview.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Tonemap {
    /// Clamp to [0, 1].
    None,
    /// x / (1 + x) on each channel.
    Reinhard,
    /// Narkowicz's fit of the ACES filmic curve.
    Aces,
}

impl Tonemap {
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        let x = x.max(0.0);
        match self {
            Tonemap::None => x.min(1.0),
            Tonemap::Reinhard => x / (1.0 + x),
            Tonemap::Aces => {
                ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0)
            }
        }
    }
}

/// A temporary path beside `path` for write-then-rename.
fn temp_beside(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Writes `path` whole or not at all: `write` fills a temporary file beside it (in the same
/// folder, so the rename stays on one file system), which is flushed, synced to disk and renamed
/// over `path`. On any error the temporary file is removed and `path` keeps what it held. The
/// caller words the error (naming `path`).
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let tmp = temp_beside(path);
    let result = File::create(&tmp)
        .and_then(|f| {
            let mut w = BufWriter::new(f);
            write(&mut w)?;
            w.flush()?;
            w.get_ref().sync_all()
        })
        .and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Checks that `path` can be written, before hours of rendering are spent on it.
pub fn check_writable(path: &Path) -> Result<(), String> {
    let tmp = temp_beside(path);
    std::fs::write(&tmp, b"")
        .map_err(|e| format!("cannot write the output {}: {e}", path.display()))?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Writes the film's mean radiance plus `aovs` to an EXR file.
pub fn write_exr(
    film: &Film,
    aovs: &[Aov],
    estimator: super::adaptive::ErrorEstimator,
    path: &Path,
) -> Result<(), String> {
    use exr::prelude::*;
    let (w, h) = (film.width as usize, film.height as usize);
    let mut channels: Vec<AnyChannel<FlatSamples>> = Vec::new();
    let mut push = |name: &str, f: &dyn Fn(&super::Pixel) -> f32| {
        let data: Vec<f32> = film.pixels.iter().map(f).collect();
        channels.push(AnyChannel::new(name, FlatSamples::F32(data)));
    };
    push("R", &|p| p.mean().x);
    push("G", &|p| p.mean().y);
    push("B", &|p| p.mean().z);
    for aov in aovs {
        match aov {
            Aov::Spp => push("spp", &|p| p.count as f32),
            Aov::Invalid => push("invalid", &|p| p.invalid as f32),
            Aov::Error => push("error", &|p| super::adaptive::pixel_error(p, estimator)),
            Aov::Variance => {
                push("variance.R", &|p| p.variance_of_mean().x);
                push("variance.G", &|p| p.variance_of_mean().y);
                push("variance.B", &|p| p.variance_of_mean().z);
            }
            Aov::Albedo => {
                push("albedo.R", &|p| p.first_hit().0.x);
                push("albedo.G", &|p| p.first_hit().0.y);
                push("albedo.B", &|p| p.first_hit().0.z);
            }
            Aov::Normal => {
                push("normal.X", &|p| p.first_hit().1.x);
                push("normal.Y", &|p| p.first_hit().1.y);
                push("normal.Z", &|p| p.first_hit().1.z);
            }
            Aov::Depth => push("depth.Z", &|p| p.first_hit().2),
        }
    }
    let layer = Layer::new(
        (w, h),
        LayerAttributes::named("lodestar"),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let image = Image::from_layer(layer);
    write_atomically(path, |w| {
        image.write().to_buffered(w).map_err(std::io::Error::other)
    })
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Saves 8-bit RGB bytes as a PNG, atomically.
fn save_rgb_png(width: u32, height: u32, bytes: Vec<u8>, path: &Path) -> Result<(), String> {
    let img =
        image::RgbImage::from_raw(width, height, bytes).ok_or("internal error: PNG buffer size")?;
    write_atomically(path, |w| {
        img.write_to(w, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Writes a tone-mapped 8-bit sRGB PNG preview.
pub fn write_png(film: &Film, exposure: f32, tonemap: Tonemap, path: &Path) -> Result<(), String> {
    let scale = 2f32.powf(exposure);
    let mut bytes = Vec::with_capacity(film.pixels.len() * 3);
    for p in &film.pixels {
        let c: Vec3 = p.mean() * scale;
        for v in [c.x, c.y, c.z] {
            let v = if v.is_finite() { v } else { 0.0 };
            bytes.push((linear_to_srgb(tonemap.apply(v)) * 255.0 + 0.5).clamp(0.0, 255.0) as u8);
        }
    }
    save_rgb_png(film.width, film.height, bytes, path)
}

/// Reads the RGB channels of an EXR (for references and environment maps):
/// (width, height, row-major RGB).
pub fn read_exr_rgb(path: &Path) -> Result<(usize, usize, Vec<Vec3>), String> {
    use exr::prelude::*;
    let image = read_first_flat_layer_from_file(path)
        .map_err(|e| format!("cannot read EXR {}: {e}", path.display()))?;
    let layer = &image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let find = |name: &str| {
        layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == name)
    };
    let (Some(r), Some(g), Some(b)) = (find("R"), find("G"), find("B")) else {
        return Err(format!(
            "{}: the EXR has no R, G and B channels",
            path.display()
        ));
    };
    let rv: Vec<f32> = r.sample_data.values_as_f32().collect();
    let gv: Vec<f32> = g.sample_data.values_as_f32().collect();
    let bv: Vec<f32> = b.sample_data.values_as_f32().collect();
    let px = (0..w * h).map(|i| Vec3::new(rv[i], gv[i], bv[i])).collect();
    Ok((w, h, px))
}

/// A false-colour PNG of the per-pixel sample counts (dark blue = fewest, yellow = most, on a
/// linear scale from 0 to the maximum count).
pub fn write_spp_map(film: &Film, path: &Path) -> Result<(), String> {
    let max = film
        .pixels
        .iter()
        .map(|p| p.count)
        .max()
        .unwrap_or(0)
        .max(1) as f32;
    let mut bytes = Vec::with_capacity(film.pixels.len() * 3);
    for p in &film.pixels {
        let c = false_colour(p.count as f32 / max);
        bytes.extend_from_slice(&c);
    }
    save_rgb_png(film.width, film.height, bytes, path)
}

/// A perceptually ordered colour ramp (piecewise-linear through viridis-like key colours).
pub fn false_colour(t: f32) -> [u8; 3] {
    const KEYS: [[f32; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    } * (KEYS.len() - 1) as f32;
    let i = (t.floor() as usize).min(KEYS.len() - 2);
    let f = t - i as f32;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (KEYS[i][c] * (1.0 - f) + KEYS[i + 1][c] * f).round() as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that succeeds replaces the file; one that fails leaves the old one — and no
    /// temporary file either way.
    #[test]
    fn atomic_writes_replace_whole_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bin");
        write_atomically(&path, |w| w.write_all(b"first")).unwrap();
        write_atomically(&path, |w| w.write_all(b"second")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let e = write_atomically(&path, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "disk full");
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let e = write_atomically(&dir.path().join("missing/b.bin"), |w| w.write_all(b"x"));
        assert!(e.is_err());
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["a.bin"]);
    }
}
