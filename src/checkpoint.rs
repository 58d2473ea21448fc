//! Checkpoints: the full render state — film sums, squared sums, sample counts, the adaptive
//! sampler's state, the seed and every setting — in one file, written atomically (to a
//! temporary file in the same folder, then renamed), so a crash never leaves a truncated
//! checkpoint. Resuming continues exactly where the render stopped: because each pixel adds
//! its samples in sample-index order, a resumed render with a sample budget is bit-identical
//! to an uninterrupted one.
//!
//! The format: a magic line, a length-prefixed JSON header (read with serde: a format
//! version, the image size, the driver state, any learner's state, and the config as TOML
//! text), then the pixel records as little-endian numbers — the film is tens to hundreds of
//! megabytes of plain numbers, which a text format would bloat tenfold. A checkpoint of another
//! format version, or from another program, is refused with a clear error.

use crate::config::Config;
use crate::film::{Film, Pixel};
use glam::{DVec3, Vec3};
use std::io::{Read, Write};
use std::path::Path;

const MAGIC: &[u8; 16] = b"LODESTAR-CKPT-1\n";
const PIXEL_BYTES: usize = 12 * 8 + 2 * 4 + 7 * 4;

/// The header's format version; bumped whenever the header or the pixel records change.
pub const FORMAT_VERSION: u32 = 2;

/// Driver state that a resumed render needs besides the film.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverState {
    /// Adaptive passes completed (the allocation's rounding hash depends on it).
    pub passes: u32,
    /// Active pixels of the last adaptive plan (sizes the next pass's budget).
    pub last_active: u64,
    /// Render seconds spent so far.
    pub seconds: f64,
    /// Samples per pixel of the next uniform pass (the training schedule's position; 0: 1).
    #[serde(default)]
    pub pass_spp: u32,
    /// The learner's state (path guiding's field, …), if the render had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learner: Option<serde_json::Value>,
}

/// The JSON header.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    version: u32,
    width: u32,
    height: u32,
    driver: DriverState,
    /// The render's settings as TOML text.
    config: String,
}

/// Writes a checkpoint atomically.
pub fn write(path: &Path, config: &Config, film: &Film, state: &DriverState) -> Result<(), String> {
    let header = Header {
        version: FORMAT_VERSION,
        width: film.width,
        height: film.height,
        driver: state.clone(),
        config: config.to_toml_string()?,
    };
    let header = serde_json::to_string(&header)
        .map_err(|e| format!("cannot write the checkpoint {}: {e}", path.display()))?;
    let mut bytes = Vec::with_capacity(64 + header.len() + film.pixels.len() * PIXEL_BYTES);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for p in &film.pixels {
        for v in [p.sum, p.sum_sq, p.sum_even] {
            for c in v.to_array() {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        bytes.extend_from_slice(&p.lum_mean.to_le_bytes());
        bytes.extend_from_slice(&p.lum_m2.to_le_bytes());
        // Two f64 slots reserved (keeps records 8-byte multiples for later fields).
        bytes.extend_from_slice(&0f64.to_le_bytes());
        bytes.extend_from_slice(&p.count.to_le_bytes());
        bytes.extend_from_slice(&p.invalid.to_le_bytes());
        for v in [p.albedo, p.normal] {
            for c in v.to_array() {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        bytes.extend_from_slice(&p.depth.to_le_bytes());
    }
    crate::film::output::write_atomically(path, |w| w.write_all(&bytes))
        .map_err(|e| format!("cannot write the checkpoint {}: {e}", path.display()))
}

/// The settings stored in a checkpoint, as TOML text (a config layer).
pub fn read_config_text(path: &Path) -> Result<String, String> {
    let (config, _, _) = read(path)?;
    config.to_toml_string()
}

/// Reads a checkpoint: (config, film, driver state).
pub fn read(path: &Path) -> Result<(Config, Film, DriverState), String> {
    let shown = path.display();
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| format!("cannot read the checkpoint {shown}: {e}"))?;
    let bad = |what: &str| format!("{shown}: not a valid lodestar checkpoint ({what})");
    if bytes.len() < 24 || &bytes[..16] != MAGIC {
        return Err(bad("wrong magic"));
    }
    let hlen =
        u64::from_le_bytes(bytes[16..24].try_into().map_err(|_| bad("header length"))?) as usize;
    let header = bytes
        .get(24..24 + hlen)
        .ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("header is not UTF-8"))?;
    // The version first, so an old or newer checkpoint says so rather than "bad header".
    let version = serde_json::from_str::<serde_json::Value>(header)
        .map_err(|_| bad("header is not JSON"))?
        .get("version")
        .and_then(|v| v.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(format!(
            "{shown}: a checkpoint of format version {} — this lodestar reads version {FORMAT_VERSION}; resume it with the lodestar that wrote it, or start a new render",
            version.map_or("1 (unversioned)".to_string(), |v| v.to_string())
        ));
    }
    let header: Header = serde_json::from_str(header).map_err(|e| bad(&format!("header: {e}")))?;
    let state = header.driver;
    let (w, h) = (header.width, header.height);
    let config_text = &header.config;
    let config = Config::from_toml_str(config_text, &shown.to_string())?;
    let n = w as usize * h as usize;
    let body = &bytes[24 + hlen..];
    if body.len() != n * PIXEL_BYTES {
        return Err(bad("pixel data has the wrong length — a truncated file?"));
    }
    let mut film = Film::new(w, h);
    for (i, p) in film.pixels.iter_mut().enumerate() {
        let r = &body[i * PIXEL_BYTES..(i + 1) * PIXEL_BYTES];
        let f64_at =
            |k: usize| f64::from_le_bytes(r[8 * k..8 * k + 8].try_into().unwrap_or([0; 8]));
        let tail = &r[12 * 8..];
        let u32_at =
            |k: usize| u32::from_le_bytes(tail[4 * k..4 * k + 4].try_into().unwrap_or([0; 4]));
        let f32_at = |k: usize| {
            f32::from_le_bytes(tail[8 + 4 * k..8 + 4 * k + 4].try_into().unwrap_or([0; 4]))
        };
        *p = Pixel {
            sum: DVec3::new(f64_at(0), f64_at(1), f64_at(2)),
            sum_sq: DVec3::new(f64_at(3), f64_at(4), f64_at(5)),
            sum_even: DVec3::new(f64_at(6), f64_at(7), f64_at(8)),
            lum_mean: f64_at(9),
            lum_m2: f64_at(10),
            count: u32_at(0),
            invalid: u32_at(1),
            albedo: Vec3::new(f32_at(0), f32_at(1), f32_at(2)),
            normal: Vec3::new(f32_at(3), f32_at(4), f32_at(5)),
            depth: f32_at(6),
        };
    }
    Ok((config, film, state))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn film() -> Film {
        let mut f = Film::new(3, 2);
        f.pixels[4].add(Vec3::new(0.5, 0.25, 1.0), Vec3::ONE, Vec3::Z, 2.0);
        f
    }

    /// The driver and learner state round-trip through the serde header; the film too.
    #[test]
    fn state_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.ckpt");
        let state = DriverState {
            passes: 7,
            last_active: 42,
            seconds: 1.5,
            pass_spp: 16,
            learner: Some(serde_json::json!({"field": [1, 2, 3]})),
        };
        write(&path, &Config::default(), &film(), &state).unwrap();
        let (_, f, s) = read(&path).unwrap();
        assert_eq!(s, state);
        assert_eq!(f.pixels[4].sum, film().pixels[4].sum);
        assert_eq!(f.pixels[4].count, 1);
    }

    /// A checkpoint of the unversioned first format, or of a future version, or with a header
    /// that names unknown fields, is refused with an error that says what it is — no panic.
    #[test]
    fn foreign_versions_are_refused_clearly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.ckpt");
        let header = |h: &str| {
            let mut b = MAGIC.to_vec();
            b.extend_from_slice(&(h.len() as u64).to_le_bytes());
            b.extend_from_slice(h.as_bytes());
            b
        };
        let v1 = r#"{"passes":0,"last_active":0,"seconds":0.0,"width":1,"height":1,"config":""}"#;
        std::fs::write(&path, header(v1)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            e.contains("format version 1") && e.contains("old.ckpt"),
            "{e}"
        );
        std::fs::write(&path, header(r#"{"version":99}"#)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(e.contains("format version 99"), "{e}");
        let odd = format!(
            r#"{{"version":{FORMAT_VERSION},"width":1,"height":1,"config":"","driver":{{"passes":0,"last_active":0,"seconds":0,"colour":1}}}}"#
        );
        std::fs::write(&path, header(&odd)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(e.contains("colour"), "{e}");
    }
}
