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

/// Why an output could not be written, or an EXR read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output's file system entry could not be inspected (or its symlink read).
    #[error("cannot write the output {}: {source}", .path.display())]
    Inspect {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the output {}: too many levels of symlinks", .path.display())]
    SymlinkLoop { path: PathBuf },
    #[error("cannot write the output {}: it is a directory (give a file name)", .path.display())]
    Directory { path: PathBuf },
    #[error("cannot write the output {}: it is not a regular file (a device, FIFO or socket); lodestar writes only regular files", .path.display())]
    NotRegularFile { path: PathBuf },
    /// The file the symlink `link` names is refused.
    #[error("{source} (the symlink {} names it)", .link.display())]
    ViaSymlink {
        link: PathBuf,
        #[source]
        source: Box<OutputError>,
    },
    /// The output's folder does not take a file.
    #[error("cannot write the output {}: {source}", .path.display())]
    Unwritable {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An output (`what` names its flag or setting) is refused.
    #[error("{what}: {source}")]
    Named {
        what: String,
        #[source]
        source: Box<OutputError>,
    },
    /// Two outputs of one render name the same file.
    #[error("{what} and {other} are the same file ({}): one would overwrite the other; give them different paths", .path.display())]
    SameFile {
        what: String,
        other: String,
        path: PathBuf,
    },
    /// Writing the file failed (nothing was put in its place).
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("internal error: PNG buffer size")]
    PngBuffer,
    #[error("cannot read EXR {}: {source}", .path.display())]
    ReadExr {
        path: PathBuf,
        #[source]
        source: exr::error::Error,
    },
    #[error("{}: the EXR has no R, G and B channels", .path.display())]
    NoRgbChannels { path: PathBuf },
    #[error("{}: the EXR's header claims {width}×{height} pixels, above the limit of 32768×32768", .path.display())]
    ExrTooLarge {
        path: PathBuf,
        width: u64,
        height: u64,
    },
    /// Decoding the EXR would not fit in memory.
    #[error(transparent)]
    Memory(#[from] crate::memory::MemoryError),
}

/// A temporary path beside `path` for write-then-rename.
fn temp_beside(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "out".into());
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Where a write to `path` lands, decided deliberately before anything is written: a path
/// that does not exist yet, or a regular file, is itself; a symlink is followed to the regular
/// file (or the missing file in an existing folder) it names, so the link stays a link; a
/// directory, a device, a FIFO or a socket (`/dev/null`, say) is refused — a temporary file
/// renamed over it would replace it, so lodestar never writes there.
pub fn output_target(path: &Path) -> Result<PathBuf, OutputError> {
    follow_output(path, 0)
}

/// [`output_target`] after `links` symlinks.
fn follow_output(path: &Path, links: u32) -> Result<PathBuf, OutputError> {
    let inspect = |source| OutputError::Inspect {
        path: path.to_path_buf(),
        source,
    };
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(path.to_path_buf()),
        Err(e) => return Err(inspect(e)),
    };
    if meta.file_type().is_symlink() {
        let link = std::fs::read_link(path).map_err(inspect)?;
        let resolved = match path.parent() {
            Some(dir) if link.is_relative() => dir.join(link),
            _ => link,
        };
        if links >= 32 {
            return Err(OutputError::SymlinkLoop {
                path: path.to_path_buf(),
            });
        }
        return follow_output(&resolved, links + 1).map_err(|e| OutputError::ViaSymlink {
            link: path.to_path_buf(),
            source: Box::new(e),
        });
    }
    if meta.is_dir() {
        return Err(OutputError::Directory {
            path: path.to_path_buf(),
        });
    }
    if !meta.is_file() {
        return Err(OutputError::NotRegularFile {
            path: path.to_path_buf(),
        });
    }
    Ok(path.to_path_buf())
}

/// Writes `path` whole or not at all: `write` fills a temporary file beside it (in the same
/// folder, so the rename stays on one file system), which is flushed, synced to disk and renamed
/// over `path` (over the file a symlink names, see [`output_target`]; never over a directory
/// or a special file). On any error the temporary file is removed and `path` keeps what it
/// held. The caller words the error (naming `path`).
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let path = &output_target(path).map_err(std::io::Error::other)?;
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

/// Checks that `path` can be written — a regular file or a new one, in a folder that exists
/// and takes files — before hours of rendering are spent on it.
pub fn check_writable(path: &Path) -> Result<(), OutputError> {
    let target = output_target(path)?;
    let tmp = temp_beside(&target);
    std::fs::write(&tmp, b"").map_err(|source| OutputError::Unwritable {
        path: path.to_path_buf(),
        source,
    })?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Checks a render's output files before it starts: each one writable ([`check_writable`]),
/// and no two of them the same file (the EXR, its PNG preview, the stats, the spp map, the
/// checkpoint), which would silently overwrite each other. `outputs` are (what, path) pairs,
/// `what` naming the flag or setting for the message.
pub fn check_outputs(outputs: &[(&str, PathBuf)]) -> Result<(), OutputError> {
    let mut seen: Vec<(&str, PathBuf)> = Vec::new();
    for (what, path) in outputs {
        check_writable(path).map_err(|e| OutputError::Named {
            what: what.to_string(),
            source: Box::new(e),
        })?;
        let key = same_file_key(&output_target(path)?);
        if let Some((other, _)) = seen.iter().find(|(_, k)| *k == key) {
            return Err(OutputError::SameFile {
                what: what.to_string(),
                other: other.to_string(),
                path: path.clone(),
            });
        }
        seen.push((what, key));
    }
    Ok(())
}

/// A path that names the same file as every other spelling of it: the folder made absolute
/// and canonical (it exists: [`check_writable`] wrote into it), the file name kept.
fn same_file_key(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::canonicalize(&dir).unwrap_or(dir).join(name)
}

/// Writes the film's image ([`Film::estimate`]) plus `aovs` to an EXR file.
pub fn write_exr(
    film: &Film,
    aovs: &[Aov],
    estimator: super::adaptive::ErrorEstimator,
    path: &Path,
) -> Result<(), OutputError> {
    use exr::prelude::*;
    let (w, h) = (film.width as usize, film.height as usize);
    let mut channels: Vec<AnyChannel<FlatSamples>> = Vec::new();
    let image = film.estimate();
    for (c, name) in ["R", "G", "B"].into_iter().enumerate() {
        let data: Vec<f32> = image.iter().map(|v| v[c]).collect();
        channels.push(AnyChannel::new(name, FlatSamples::F32(data)));
    }
    let mut push = |name: &str, f: &dyn Fn(&super::Pixel) -> f32| {
        let data: Vec<f32> = film.pixels.iter().map(f).collect();
        channels.push(AnyChannel::new(name, FlatSamples::F32(data)));
    };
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
        // Increasing tile order: the file's bytes are then a function of the pixels (the
        // default, unspecified order writes tiles as the parallel compressor finishes them,
        // so two identical renders gave different files).
        Encoding {
            line_order: exr::meta::attribute::LineOrder::Increasing,
            ..Encoding::FAST_LOSSLESS
        },
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    let image = Image::from_layer(layer);
    write_atomically(path, |w| {
        image.write().to_buffered(w).map_err(std::io::Error::other)
    })
    .map_err(|source| OutputError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Saves 8-bit RGB bytes as a PNG, atomically.
pub(crate) fn save_rgb_png(
    width: u32,
    height: u32,
    bytes: Vec<u8>,
    path: &Path,
) -> Result<(), OutputError> {
    let img = image::RgbImage::from_raw(width, height, bytes).ok_or(OutputError::PngBuffer)?;
    write_atomically(path, |w| {
        img.write_to(w, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
    .map_err(|source| OutputError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes a tone-mapped 8-bit sRGB PNG preview.
pub fn write_png(
    film: &Film,
    exposure: f32,
    tonemap: Tonemap,
    path: &Path,
) -> Result<(), OutputError> {
    let scale = 2f32.powf(exposure);
    let mut bytes = Vec::with_capacity(film.pixels.len() * 3);
    for p in film.estimate() {
        let c: Vec3 = p * scale;
        for v in [c.x, c.y, c.z] {
            let v = if v.is_finite() { v } else { 0.0 };
            bytes.push((linear_to_srgb(tonemap.apply(v)) * 255.0 + 0.5).clamp(0.0, 255.0) as u8);
        }
    }
    save_rgb_png(film.width, film.height, bytes, path)
}

/// Reads the RGB channels of an EXR (for references and environment maps):
/// (width, height, row-major RGB).
pub fn read_exr_rgb(path: &Path) -> Result<(usize, usize, Vec<Vec3>), OutputError> {
    use exr::prelude::*;
    check_exr_size(path)?;
    let image = read_first_flat_layer_from_file(path).map_err(|source| OutputError::ReadExr {
        path: path.to_path_buf(),
        source,
    })?;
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
        return Err(OutputError::NoRgbChannels {
            path: path.to_path_buf(),
        });
    };
    let rv: Vec<f32> = r.sample_data.values_as_f32().collect();
    let gv: Vec<f32> = g.sample_data.values_as_f32().collect();
    let bv: Vec<f32> = b.sample_data.values_as_f32().collect();
    let px = (0..w * h).map(|i| Vec3::new(rv[i], gv[i], bv[i])).collect();
    Ok((w, h, px))
}

/// The largest EXR read, in pixels: the largest image lodestar renders (32768²).
pub const MAX_EXR_PIXELS: u64 = 32768 * 32768;

/// Checks the size an EXR's header claims before its pixels are allocated: at most
/// [`MAX_EXR_PIXELS`], and what decoding needs must fit in memory.
pub fn check_exr_size(path: &Path) -> Result<(), OutputError> {
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|source| {
        OutputError::ReadExr {
            path: path.to_path_buf(),
            source,
        }
    })?;
    for h in &meta.headers {
        let (w, hh) = (h.layer_size.width() as u64, h.layer_size.height() as u64);
        let pixels = w.saturating_mul(hh);
        let what = format!(
            "{}: the EXR's header claims {w}×{hh} pixels",
            path.display()
        );
        if pixels > MAX_EXR_PIXELS {
            return Err(OutputError::ExrTooLarge {
                path: path.to_path_buf(),
                width: w,
                height: hh,
            });
        }
        // Each channel decoded as f32, then copied into RGB: about 3 × 4 bytes per value.
        let channels = h.channels.list.len() as u64;
        crate::memory::check_fits(pixels * channels.max(3) * 12, &what)?;
    }
    Ok(())
}

/// A false-colour PNG of the per-pixel sample counts (dark blue = fewest, yellow = most, on a
/// linear scale from 0 to the maximum count), with a legend strip below the image: the ramp
/// from 0 (left) to the maximum (right) with ticks at every quarter. Returns the maximum count,
/// the legend's right end, for the caller to print.
pub fn write_spp_map(film: &Film, path: &Path) -> Result<u32, OutputError> {
    let max_count = film.pixels.iter().map(|p| p.count).max().unwrap_or(0);
    let max = max_count.max(1) as f32;
    let (w, h) = (film.width, film.height);
    let strip = legend_height(h);
    let mut bytes = Vec::with_capacity((w * (h + strip)) as usize * 3);
    for p in &film.pixels {
        let c = false_colour(p.count as f32 / max);
        bytes.extend_from_slice(&c);
    }
    bytes.extend(legend_strip(w, strip));
    save_rgb_png(w, h + strip, bytes, path)?;
    Ok(max_count)
}

/// Rows of the spp map's legend strip for an image `h` rows high (0 for tiny images).
fn legend_height(h: u32) -> u32 {
    if h < 16 { 0 } else { (h / 16).clamp(6, 32) }
}

/// The legend: a white separator row, then the ramp left to right with dark ticks at 0, ¼,
/// ½, ¾ and 1 of the maximum in its lower half.
fn legend_strip(w: u32, rows: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity((w * rows) as usize * 3);
    let ticks: Vec<u32> = (0..=4).map(|k| (k * (w - 1)) / 4).collect();
    for y in 0..rows {
        for x in 0..w {
            let c = if y == 0 {
                [255, 255, 255]
            } else if y >= rows / 2 && ticks.contains(&x) {
                [0, 0, 0]
            } else {
                false_colour(x as f32 / (w - 1).max(1) as f32)
            };
            out.extend_from_slice(&c);
        }
    }
    out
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

    /// The spp map carries its legend: below the image, the ramp from the colour of 0 samples
    /// to that of the maximum, with ticks; the maximum comes back for the caller to print.
    #[test]
    fn spp_map_has_a_legend() {
        let mut film = Film::new(64, 32);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            for _ in 0..(i % 5) {
                p.add(Vec3::ONE, Vec3::ONE, Vec3::Z, 1.0);
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("spp.png");
        assert_eq!(write_spp_map(&film, &path).unwrap(), 4);
        let img = image::open(&path).unwrap().to_rgb8();
        let strip = legend_height(32);
        assert_eq!((img.width(), img.height()), (64, 32 + strip));
        let y = 32 + 1;
        assert_eq!(img.get_pixel(1, y).0, false_colour(1.0 / 63.0));
        assert_eq!(img.get_pixel(62, y).0, false_colour(62.0 / 63.0));
        assert_eq!(img.get_pixel(0, 32 + strip - 1).0, [0, 0, 0], "a tick at 0");
        assert_eq!(
            img.get_pixel(63, 32 + strip - 1).0,
            [0, 0, 0],
            "a tick at the maximum"
        );
    }

    /// An EXR's bytes are a function of the film: tiles in increasing order, whatever order
    /// the parallel compressor finishes them in (before, a 512² render written twice gave
    /// different files three times out of three).
    #[test]
    fn exr_bytes_are_deterministic() {
        let mut film = Film::new(512, 300);
        for (i, p) in film.pixels.iter_mut().enumerate() {
            let v = ((i * 2654435761) % 1000) as f32 / 100.0;
            p.add(Vec3::new(v, 0.5 * v, 0.1), Vec3::ONE, Vec3::Z, 1.0);
        }
        let dir = tempfile::tempdir().unwrap();
        let est = super::super::adaptive::ErrorEstimator::Variance;
        let bytes: Vec<Vec<u8>> = (0..4)
            .map(|k| {
                let path = dir.path().join(format!("{k}.exr"));
                write_exr(&film, &[Aov::Variance, Aov::Albedo], est, &path).unwrap();
                std::fs::read(&path).unwrap()
            })
            .collect();
        assert!(bytes.iter().all(|b| *b == bytes[0]));
        let meta = exr::meta::MetaData::read_from_file(dir.path().join("0.exr"), false).unwrap();
        assert_eq!(
            meta.headers[0].line_order,
            exr::meta::attribute::LineOrder::Increasing
        );
    }

    /// Refused outputs come back as variants naming the path (and, through a symlink or for
    /// a named flag, what led there); the text is unchanged.
    #[test]
    fn output_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let e = check_writable(dir.path()).unwrap_err();
        assert!(
            matches!(&e, OutputError::Directory { path } if path == dir.path()),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!(
                "cannot write the output {}: it is a directory (give a file name)",
                dir.path().display()
            )
        );
        let link = dir.path().join("link.exr");
        std::os::unix::fs::symlink(dir.path(), &link).unwrap();
        let e = check_writable(&link).unwrap_err();
        match &e {
            OutputError::ViaSymlink { link: l, source } => {
                assert_eq!(l, &link);
                assert!(
                    matches!(**source, OutputError::Directory { .. }),
                    "{source:?}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(
            e.to_string()
                .ends_with(&format!("(the symlink {} names it)", link.display()))
        );
        let a = dir.path().join("a.exr");
        let e = check_outputs(&[("--out", a.clone()), ("--stats", a.clone())]).unwrap_err();
        assert!(
            matches!(&e, OutputError::SameFile { what, other, path } if what == "--stats" && other == "--out" && *path == a),
            "{e:?}"
        );
        let e = check_outputs(&[("--out", dir.path().join("missing/x.exr"))]).unwrap_err();
        assert!(
            matches!(&e, OutputError::Named { what, source } if what == "--out" && matches!(**source, OutputError::Unwritable { .. })),
            "{e:?}"
        );
        let e = read_exr_rgb(&dir.path().join("none.exr")).unwrap_err();
        assert!(matches!(e, OutputError::ReadExr { .. }), "{e:?}");
    }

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
