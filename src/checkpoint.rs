//! Checkpoints: the full render state — film sums, squared sums, sample counts, the adaptive
//! sampler's state, the seed and every setting — in one file, written atomically (to a
//! temporary file in the same folder, then renamed), so a crash never leaves a truncated
//! checkpoint. Resuming continues exactly where the render stopped: each pixel's samples are
//! a function of the seed and their sample indices and its sums are order-independent, so a
//! resumed render with a sample budget is bit-identical to an uninterrupted one. A render
//! shard (`render.shard`) is written in this format too, and `lodestar merge` reads it.
//!
//! The format: a magic line, a length-prefixed JSON header (read with serde: a format
//! version, the image size, the driver state, any learner's state, the scene's fingerprint, a
//! CRC-32 of the pixel records, and the config as TOML text), then the pixel records as
//! little-endian numbers — the film is tens to hundreds of megabytes of plain numbers, which a
//! text format would bloat tenfold. A checkpoint of another format version, or from another
//! program, is refused with a clear error; so is one whose records do not match their CRC.

use crate::config::Config;
use crate::film::exact::ExactSum;
use crate::film::{Film, Pixel};
use glam::DVec3;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 16] = b"LODESTAR-CKPT-1\n";
/// One pixel record: seven order-independent sums (radiance, squares, depth: an `i32` top bin
/// and three `i64` bins each), the adaptive state (three + two `f64`), two `u32` counts and six
/// `i64` fixed-point AOV sums.
const EXACT_BYTES: usize = 4 + 3 * 8;
const PIXEL_BYTES: usize = 7 * EXACT_BYTES + 5 * 8 + 2 * 4 + 6 * 8;

/// The header's format version; bumped whenever the header or the pixel records change.
/// 3: order-independent sums in the records, a CRC-32 of the body, the scene's fingerprint and
/// the stop reason in the header.
pub const FORMAT_VERSION: u32 = 3;

/// Why a checkpoint could not be written or read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read the checkpoint {}: {source}", .path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the checkpoint {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the checkpoint {}: {source}", .path.display())]
    WriteHeader {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// The file is not a checkpoint, or a damaged one.
    #[error("{}: not a valid lodestar checkpoint ({defect})", .path.display())]
    Invalid { path: PathBuf, defect: Defect },
    /// A checkpoint of another format version (`None`: the unversioned first format).
    #[error("{}: a checkpoint of format version {} — this lodestar reads version {FORMAT_VERSION}; resume it with the lodestar that wrote it, or start a new render", .path.display(), .found.map_or("1 (unversioned)".to_string(), |v| v.to_string()))]
    Version { path: PathBuf, found: Option<u64> },
    /// The stored settings (or the settings to store) are refused.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
}

/// What is wrong inside a file that is not a valid checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum Defect {
    #[error("wrong magic")]
    Magic,
    #[error("truncated header")]
    TruncatedHeader,
    #[error("header is not UTF-8")]
    HeaderNotUtf8,
    #[error("header is not JSON")]
    HeaderNotJson,
    #[error("header: {0}")]
    Header(#[source] serde_json::Error),
    /// The pixel records are not the size the header's film needs.
    #[error(
        "pixel data of {found} bytes where a {width}×{height} film has {expected} — a truncated file?"
    )]
    BodySize {
        found: usize,
        expected: usize,
        width: u32,
        height: u32,
    },
    #[error("the pixel data's CRC-32 is {found} but the header says {header}: the file is corrupt")]
    Crc { found: String, header: String },
    #[error("pixel {0} holds an impossible sum")]
    ImpossibleSum(usize),
    #[error("the stage weights hold a non-finite value")]
    StageState,
}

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
    /// Why the render stopped, in a checkpoint written at its end (`render::StopReason`'s
    /// text); empty in one written while it ran.
    #[serde(default)]
    pub stop_reason: String,
}

/// The JSON header.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    version: u32,
    width: u32,
    height: u32,
    driver: DriverState,
    /// [`crate::scene::Scene::fingerprint`] of the scene rendered.
    scene: String,
    /// CRC-32 of the pixel records (8 hex digits).
    body_crc32: String,
    /// The render's settings as TOML text.
    config: String,
    /// Rays traced per pixel ([`Pixel::rays`], adaptive sampling's cost measure), row-major;
    /// empty when no pixel traced any (older checkpoints: the costs restart from zero, which
    /// the allocation reads as "mean cost").
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    rays: Vec<u64>,
    /// The closed stages of a render that weights its stages ([`crate::film::stages`]); when
    /// present, the body holds each pixel's stage state after the pixel records.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    stages: Option<Vec<crate::film::stages::StageRecord>>,
}

/// Everything a checkpoint holds.
pub struct Checkpoint {
    pub config: Config,
    pub film: Film,
    pub state: DriverState,
    /// The scene's fingerprint.
    pub scene: String,
}

fn put_exact(bytes: &mut Vec<u8>, s: &ExactSum) {
    let (top, bins) = s.to_parts();
    bytes.extend_from_slice(&top.to_le_bytes());
    for b in bins {
        bytes.extend_from_slice(&b.to_le_bytes());
    }
}

/// Writes a checkpoint of `film` (of the scene with fingerprint `scene`) atomically.
pub fn write(
    path: &Path,
    config: &Config,
    film: &Film,
    state: &DriverState,
    scene: &str,
) -> Result<(), CheckpointError> {
    let mut body = Vec::with_capacity(film.pixels.len() * PIXEL_BYTES);
    for p in &film.pixels {
        for s in p.sum.iter().chain(&p.sum_sq).chain([&p.depth]) {
            put_exact(&mut body, s);
        }
        for c in p.sum_even.to_array() {
            body.extend_from_slice(&c.to_le_bytes());
        }
        body.extend_from_slice(&p.lum_mean.to_le_bytes());
        body.extend_from_slice(&p.lum_m2.to_le_bytes());
        body.extend_from_slice(&p.count.to_le_bytes());
        body.extend_from_slice(&p.invalid.to_le_bytes());
        for v in p.albedo.iter().chain(&p.normal) {
            body.extend_from_slice(&v.to_le_bytes());
        }
    }
    if let Some(st) = &film.stages {
        body.extend_from_slice(&st.to_bytes());
    }
    let header = Header {
        version: FORMAT_VERSION,
        width: film.width,
        height: film.height,
        driver: state.clone(),
        scene: scene.to_string(),
        body_crc32: format!("{:08x}", crc32fast::hash(&body)),
        config: config.to_toml_string()?,
        rays: if film.pixels.iter().any(|p| p.rays > 0) {
            film.pixels.iter().map(|p| p.rays).collect()
        } else {
            Vec::new()
        },
        stages: film.stages.as_ref().map(|s| s.closed.clone()),
    };
    let header = serde_json::to_string(&header).map_err(|source| CheckpointError::WriteHeader {
        path: path.to_path_buf(),
        source,
    })?;
    crate::film::output::write_atomically(path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&(header.len() as u64).to_le_bytes())?;
        w.write_all(header.as_bytes())?;
        w.write_all(&body)
    })
    .map_err(|source| CheckpointError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The settings stored in a checkpoint, as TOML text (a config layer).
pub fn read_config_text(path: &Path) -> Result<String, CheckpointError> {
    Ok(read_checkpoint(path)?.config.to_toml_string()?)
}

/// Reads a checkpoint: (config, film, driver state).
pub fn read(path: &Path) -> Result<(Config, Film, DriverState), CheckpointError> {
    let c = read_checkpoint(path)?;
    Ok((c.config, c.film, c.state))
}

/// Reads a checkpoint, checking its format version, its size and its body's CRC-32.
pub fn read_checkpoint(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| CheckpointError::Read {
            path: path.to_path_buf(),
            source,
        })?;
    let bad = |defect| CheckpointError::Invalid {
        path: path.to_path_buf(),
        defect,
    };
    if bytes.len() < 24 || &bytes[..16] != MAGIC {
        return Err(bad(Defect::Magic));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[16..24]);
    let hlen = u64::from_le_bytes(len) as usize;
    let header = bytes
        .get(24..24usize.saturating_add(hlen))
        .ok_or_else(|| bad(Defect::TruncatedHeader))?;
    let header = std::str::from_utf8(header).map_err(|_| bad(Defect::HeaderNotUtf8))?;
    // The version first, so an old or newer checkpoint says so rather than "bad header".
    let version = serde_json::from_str::<serde_json::Value>(header)
        .map_err(|_| bad(Defect::HeaderNotJson))?
        .get("version")
        .and_then(|v| v.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(CheckpointError::Version {
            path: path.to_path_buf(),
            found: version,
        });
    }
    let header: Header = serde_json::from_str(header).map_err(|e| bad(Defect::Header(e)))?;
    let (w, h) = (header.width, header.height);
    let n = w as usize * h as usize;
    let body = &bytes[24 + hlen..];
    let record = PIXEL_BYTES
        + if header.stages.is_some() {
            crate::film::stages::Stages::PIXEL_BYTES
        } else {
            0
        };
    if body.len() != n.saturating_mul(record) {
        return Err(bad(Defect::BodySize {
            found: body.len(),
            expected: n.saturating_mul(record),
            width: w,
            height: h,
        }));
    }
    let crc = format!("{:08x}", crc32fast::hash(body));
    if crc != header.body_crc32 {
        return Err(bad(Defect::Crc {
            found: crc,
            header: header.body_crc32,
        }));
    }
    let config = Config::from_toml_str(&header.config, &path.display().to_string())?;
    let mut film = Film::new(w, h);
    for (i, p) in film.pixels.iter_mut().enumerate() {
        *p = read_pixel(&body[i * PIXEL_BYTES..(i + 1) * PIXEL_BYTES])
            .ok_or_else(|| bad(Defect::ImpossibleSum(i)))?;
    }
    if let Some(closed) = header.stages {
        let st = crate::film::stages::Stages::from_bytes(&body[n * PIXEL_BYTES..], w, closed)
            .filter(|s| s.pixels.len() == n)
            .ok_or_else(|| bad(Defect::StageState))?;
        film.stages = Some(Box::new(st));
    }
    // Per-pixel ray counts (adaptive cost state): kept only when they match the film.
    if header.rays.len() == film.pixels.len() {
        for (p, &r) in film.pixels.iter_mut().zip(&header.rays) {
            p.rays = r;
        }
    }
    Ok(Checkpoint {
        config,
        film,
        state: header.driver,
        scene: header.scene,
    })
}

/// One pixel record (`None` if a sum's top bin is out of range).
fn read_pixel(r: &[u8]) -> Option<Pixel> {
    let mut at = 0usize;
    let mut take = |n: usize| {
        let s = &r[at..at + n];
        at += n;
        s
    };
    let mut exact = [ExactSum::default(); 7];
    for e in &mut exact {
        let top = i32::from_le_bytes(take(4).try_into().ok()?);
        let mut bins = [0i64; 3];
        for b in &mut bins {
            *b = i64::from_le_bytes(take(8).try_into().ok()?);
        }
        *e = ExactSum::from_parts(top, bins)?;
    }
    let mut f64s = [0f64; 5];
    for v in &mut f64s {
        *v = f64::from_le_bytes(take(8).try_into().ok()?);
    }
    let count = u32::from_le_bytes(take(4).try_into().ok()?);
    let invalid = u32::from_le_bytes(take(4).try_into().ok()?);
    let mut aov = [0i64; 6];
    for v in &mut aov {
        *v = i64::from_le_bytes(take(8).try_into().ok()?);
    }
    Some(Pixel {
        sum: [exact[0], exact[1], exact[2]],
        sum_sq: [exact[3], exact[4], exact[5]],
        depth: exact[6],
        sum_even: DVec3::new(f64s[0], f64s[1], f64s[2]),
        lum_mean: f64s[3],
        lum_m2: f64s[4],
        count,
        invalid,
        albedo: [aov[0], aov[1], aov[2]],
        normal: [aov[3], aov[4], aov[5]],
        rays: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use glam::{DVec3, Vec3};

    fn film() -> Film {
        let mut f = Film::new(3, 2);
        f.pixels[4].add(Vec3::new(0.5, 0.25, 1.0), Vec3::ONE, Vec3::Z, 2.0);
        f.pixels[4].rays = 5;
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
            stop_reason: "sample budget reached".into(),
        };
        write(&path, &Config::default(), &film(), &state, "0123abcd").unwrap();
        let c = read_checkpoint(&path).unwrap();
        assert_eq!(c.state, state);
        assert_eq!(c.scene, "0123abcd");
        let (a, b) = (&c.film.pixels[4], &film().pixels[4]);
        assert_eq!((a.sum, a.sum_sq, a.depth), (b.sum, b.sum_sq, b.depth));
        assert_eq!((a.albedo, a.normal, a.count), (b.albedo, b.normal, 1));
        // The adaptive cost state (rays per pixel) too.
        let rays: Vec<u64> = c.film.pixels.iter().map(|p| p.rays).collect();
        assert_eq!(rays, [0, 0, 0, 0, 5, 0]);
    }

    /// A film's stage weights (`film::stages`) round-trip; a checkpoint whose stage records
    /// hold a non-finite value is refused with an error naming the file and the stage state,
    /// and one whose header names stages but whose body lacks them by its size.
    #[test]
    fn stage_weights_round_trip_and_bad_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.ckpt");
        let mut f = film();
        let tally = f.tally();
        f.start_stages(&tally);
        f.pixels[1].add(Vec3::splat(2.0), Vec3::ONE, Vec3::Z, 1.0);
        let st = f.stages.as_mut().unwrap();
        st.pixels[1].weighted_sum = DVec3::new(1.0, 2.0, 3.0);
        st.pixels[1].weight = 0.5;
        st.closed.push(crate::film::stages::StageRecord {
            spp: 4.0,
            variance: [2.0, 3.0],
        });
        write(&path, &Config::default(), &f, &DriverState::default(), "s").unwrap();
        let c = read_checkpoint(&path).unwrap();
        assert_eq!(c.film.stages, f.stages);
        assert_eq!(c.film.estimate(), f.estimate());
        // The header names stages, the body lacks their records: refused by its size.
        let bytes = std::fs::read(&path).unwrap();
        let cut = bytes.len() - 6 * crate::film::stages::Stages::PIXEL_BYTES;
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let e = read_checkpoint(&path).err().expect("refused").to_string();
        assert!(e.contains("s.ckpt"), "{e}");
        assert!(matches!(
            read_checkpoint(&path),
            Err(CheckpointError::Invalid {
                defect: Defect::BodySize { .. },
                ..
            })
        ));
        // Without stages the body holds none and the film reads back without them.
        write(
            &path,
            &Config::default(),
            &film(),
            &DriverState::default(),
            "s",
        )
        .unwrap();
        assert!(read_checkpoint(&path).unwrap().film.stages.is_none());
        // A NaN in the stage state (a consistent CRC: written so).
        f.stages.as_mut().unwrap().pixels[2].weight = f64::NAN;
        write(&path, &Config::default(), &f, &DriverState::default(), "s").unwrap();
        let e = read_checkpoint(&path).err().expect("refused").to_string();
        assert!(e.contains("s.ckpt") && e.contains("stage weights"), "{e}");
    }

    /// Issue 17 item 9: a checkpoint whose pixel body was changed (one byte flipped anywhere
    /// in it) is refused by its CRC-32, with an error naming the file; so is one cut short.
    #[test]
    fn corrupt_or_truncated_bodies_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.ckpt");
        write(
            &path,
            &Config::default(),
            &film(),
            &DriverState::default(),
            "",
        )
        .unwrap();
        let good = std::fs::read(&path).unwrap();
        let body_start = good.len() - 6 * PIXEL_BYTES;
        for offset in [body_start, body_start + 4 * PIXEL_BYTES + 9, good.len() - 1] {
            let mut bad = good.clone();
            bad[offset] ^= 0x10;
            std::fs::write(&path, &bad).unwrap();
            let e = read(&path).expect_err("a corrupt body must be refused");
            assert!(
                matches!(&e, CheckpointError::Invalid { path: p, defect: Defect::Crc { .. } } if *p == path),
                "{e:?}"
            );
            let e = e.to_string();
            assert!(e.contains("c.ckpt") && e.contains("corrupt"), "{e}");
        }
        std::fs::write(&path, &good[..good.len() - 100]).unwrap();
        let e = read(&path).expect_err("a truncated body must be refused");
        match &e {
            CheckpointError::Invalid {
                path: p,
                defect:
                    Defect::BodySize {
                        found,
                        expected,
                        width: 3,
                        height: 2,
                    },
            } => {
                assert_eq!(p, &path);
                assert_eq!(
                    (*found, *expected),
                    (6 * PIXEL_BYTES - 100, 6 * PIXEL_BYTES)
                );
            }
            other => panic!("a truncated body gave {other:?}"),
        }
        assert!(e.to_string().contains("truncated"), "{e}");
        // Cut inside the header, or before the header length: the other defects.
        std::fs::write(&path, &good[..40]).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            matches!(
                e,
                CheckpointError::Invalid {
                    defect: Defect::TruncatedHeader,
                    ..
                }
            ),
            "{e:?}"
        );
        std::fs::write(&path, &good[..20]).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            matches!(
                e,
                CheckpointError::Invalid {
                    defect: Defect::Magic,
                    ..
                }
            ),
            "{e:?}"
        );
        let e = read(&dir.path().join("absent.ckpt")).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::Read { source, .. } if source.kind() == std::io::ErrorKind::NotFound),
            "{e:?}"
        );
        std::fs::write(&path, &good).unwrap();
        assert!(read(&path).is_ok());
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
            matches!(e, CheckpointError::Version { found: None, .. }),
            "{e:?}"
        );
        let e = e.to_string();
        assert!(
            e.contains("format version 1") && e.contains("old.ckpt"),
            "{e}"
        );
        std::fs::write(&path, header(r#"{"version":99}"#)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            matches!(
                e,
                CheckpointError::Version {
                    found: Some(99),
                    ..
                }
            ),
            "{e:?}"
        );
        let e = e.to_string();
        assert!(e.contains("format version 99"), "{e}");
        // A checkpoint of the previous format (version 2, no body hash) is refused by version.
        std::fs::write(&path, header(r#"{"version":2,"width":1,"height":1}"#)).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(
            e.contains("format version 2") && e.contains("reads version 3"),
            "{e}"
        );
        let odd = format!(
            r#"{{"version":{FORMAT_VERSION},"width":1,"height":1,"config":"","scene":"","body_crc32":"","driver":{{"passes":0,"last_active":0,"seconds":0,"colour":1}}}}"#
        );
        std::fs::write(&path, header(&odd)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            matches!(
                e,
                CheckpointError::Invalid {
                    defect: Defect::Header(_),
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("colour"), "{e}");
    }
}
