//! Render farms: one render split into N shards of its sample indices, rendered anywhere
//! (Slurm array tasks, Kubernetes Indexed Job pods, a shell loop) and merged exactly.
//!
//! Shard I of N renders, in every pixel, the sample indices i ≡ I (mod N) below the configured
//! spp (without a sample limit, as many of them as its time budget allows). A sample is a
//! function of the seed, the pixel and its index alone, and the film's sums are
//! order-independent ([`crate::film::exact`]), so the shards' films merged are bit for bit the
//! film of the unsharded render — for any N and any spp, whether N divides it or not. Shards
//! are written in the checkpoint format ([`crate::checkpoint`]): a shard that was stopped can
//! be resumed, and [`merge`] checks that its shards are of one scene and one set of settings,
//! cover every index once and were finished.
//!
//! What is exact and what is not:
//! - fixed spp, uniform sampling (guiding and adjoint roulette off): bit-identical;
//! - time budgets (`--time` per shard): each shard renders its own indices for as long as it
//!   may; the merge is unbiased (every sample counts alike) but depends on the timing;
//! - adaptive sampling: each shard is an adaptive render of its own indices with 1/N of the
//!   sample budget, deciding on its own samples (no pilot map is shared); the merge is a sum of
//!   such renders, not the unsharded adaptive render;
//! - guiding and adjoint roulette: each shard trains its own field on its own samples, so each
//!   shard is unbiased and so is their merge (tested statistically), but not bit-identical.

use crate::checkpoint::{Checkpoint, CheckpointError, read_checkpoint};
use crate::config::Config;
use crate::film::Film;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A shard that cannot be named: a bad `"I/N"`, or a bad task index in the environment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    #[error("expected \"I/N\" with 0 ≤ I < N (e.g. \"0/4\"), got \"{text}\"")]
    Spec { text: String },
    #[error("--shard-index-env {var}: the environment variable {var} is not set")]
    EnvUnset { var: String },
    #[error("--shard-index-env {var}: {var} = \"{value}\" is not a shard index (0, 1, …)")]
    EnvNotIndex { var: String, value: String },
    #[error("--shard-index-env {var}: {var} = {index}, but shards are numbered 0 to {} of --shard-count {count} (Slurm: --array=0-{})", .count.saturating_sub(1), .count.saturating_sub(1))]
    EnvOutOfRange { var: String, index: u32, count: u32 },
}

/// Why shard files cannot be merged. Every variant about a file names it (and, where it is
/// compared with one, the first shard given).
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("merge: give the shard files to merge")]
    NoFiles,
    /// A shard file that is not a readable checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The shard's stored `render.shard` is not one.
    #[error("{}: {source}", .path.display())]
    BadShard {
        path: PathBuf,
        #[source]
        source: ShardError,
    },
    #[error("{} is a shard of another scene than {} (scene fingerprints {scene} and {first_scene})", .path.display(), .first.display())]
    OtherScene {
        path: PathBuf,
        first: PathBuf,
        scene: String,
        first_scene: String,
    },
    #[error("{} is {}×{} but {} is {}×{}", .path.display(), .size.0, .size.1, .first.display(), .first_size.0, .first_size.1)]
    OtherSize {
        path: PathBuf,
        first: PathBuf,
        size: (u32, u32),
        first_size: (u32, u32),
    },
    /// The settings differ: `differences` are `key = a vs b` lines.
    #[error("{} was rendered with other settings than {}: {}", .path.display(), .first.display(), .differences.join("; "))]
    OtherSettings {
        path: PathBuf,
        first: PathBuf,
        differences: Vec<String>,
    },
    #[error("{} is shard {shard} but {} is shard {first_shard}: shards of different splits overlap", .path.display(), .first.display())]
    OtherSplit {
        path: PathBuf,
        first: PathBuf,
        shard: Shard,
        first_shard: Shard,
    },
    #[error("{} and {} are both shard {shard}: their samples overlap", .path.display(), .other.display())]
    Overlap {
        path: PathBuf,
        other: PathBuf,
        shard: Shard,
    },
    /// A shard that was stopped early or is short of samples (`why`), without
    /// `--allow-partial`.
    #[error("{} (shard {shard}) {why}; resume it with `lodestar render --resume {}`, or merge with --allow-partial", .path.display(), .path.display())]
    Unfinished {
        path: PathBuf,
        shard: Shard,
        why: String,
    },
    /// Shards of the split absent, without `--allow-partial`.
    #[error("missing shard(s) {} of {count} (or merge what there is with --allow-partial)", .missing.iter().map(|i| format!("{i}/{count}")).collect::<Vec<_>>().join(", "))]
    Missing { missing: Vec<u32>, count: u32 },
    /// A pixel's merged statistics would overflow.
    #[error("{}: {source}", .path.display())]
    Pixel {
        path: PathBuf,
        #[source]
        source: crate::film::SampleOverflow,
    },
    /// The shards' settings cannot be compared.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
}

/// One shard of a render's sample indices: those ≡ `index` (mod `count`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// The whole render.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// `"I/N"` with 0 ≤ I < N; `""` is the whole render.
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        let text = text.trim();
        if text.is_empty() {
            return Ok(Self::WHOLE);
        }
        let bad = || ShardError::Spec {
            text: text.to_string(),
        };
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse::<u32>().map_err(|_| bad())?,
            n.trim().parse::<u32>().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    /// Shard I of `count`, with I read from the environment variable `var` (a job
    /// scheduler's task index: `SLURM_ARRAY_TASK_ID`, `JOB_COMPLETION_INDEX`, …).
    pub fn from_env(var: &str, count: u32) -> Result<Self, ShardError> {
        let value = std::env::var(var).map_err(|_| ShardError::EnvUnset {
            var: var.to_string(),
        })?;
        let index = value
            .trim()
            .parse::<u32>()
            .map_err(|_| ShardError::EnvNotIndex {
                var: var.to_string(),
                value: value.clone(),
            })?;
        if count == 0 || index >= count {
            return Err(ShardError::EnvOutOfRange {
                var: var.to_string(),
                index,
                count,
            });
        }
        Ok(Self { index, count })
    }

    pub fn is_whole(&self) -> bool {
        self.count == 1
    }

    /// The global sample index of this shard's `k`-th sample of a pixel.
    #[inline]
    pub fn sample_index(&self, k: u32) -> u32 {
        self.index + self.count * k
    }

    /// How many of the indices below `spp` are this shard's.
    pub fn share(&self, spp: u32) -> u32 {
        if spp > self.index {
            (spp - self.index).div_ceil(self.count)
        } else {
            0
        }
    }

    /// The shard file's default path beside the image `out`: `NAME.shard-I-of-N.ckpt`.
    pub fn default_path(&self, out: &Path) -> PathBuf {
        let stem = out
            .file_stem()
            .map_or("render".into(), |s| s.to_string_lossy().to_string());
        out.with_file_name(format!(
            "{stem}.shard-{}-of-{}.ckpt",
            self.index, self.count
        ))
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The outcome of [`merge`].
pub struct Merged {
    /// The shards' settings (as one render's, with `render.shard` cleared).
    pub config: Config,
    pub film: Film,
    /// Shards merged, and of how many.
    pub shards: usize,
    pub of: u32,
    /// What `--allow-partial` let through (missing or unfinished shards), one line each.
    pub partial: Vec<String>,
}

/// Settings that may differ between the shards of one render: the shard itself, threads,
/// time budgets (they change how many samples, not which estimator), where the scene file was
/// read from (the fingerprint compares what was loaded) and the shard's own output paths.
fn comparable(config: &Config) -> Config {
    let mut c = config.clone();
    c.render.shard.clear();
    c.render.threads = 0;
    c.render.time = 0.0;
    c.scene.file.clear();
    c.output.file.clear();
    c.output.stats.clear();
    c.output.spp_map.clear();
    c
}

/// Why a shard is not finished, if it is not: stopped early (interrupted, failed, or written
/// while it ran) or, with a fixed spp and uniform sampling, short of its samples.
fn unfinished(c: &Checkpoint, shard: Shard) -> Option<String> {
    let stop = c.state.stop_reason.as_str();
    if stop.is_empty() {
        return Some("was written while it rendered (a periodic checkpoint)".into());
    }
    if stop == "interrupted" || stop == "worker failure" {
        return Some(format!("stopped early ({stop})"));
    }
    let r = &c.config.render;
    if r.spp > 0 && r.time == 0.0 && !c.config.adaptive.enabled {
        let want = shard.share(r.spp);
        if let Some(p) = c.film.pixels.iter().find(|p| p.next_index() != want) {
            return Some(format!(
                "holds {} of its {want} samples per pixel",
                p.next_index()
            ));
        }
    }
    None
}

/// What every other shard is compared with: the first one's.
struct Baseline {
    path: PathBuf,
    shard: Shard,
    settings: Config,
    scene: String,
    size: (u32, u32),
}

/// Reads the shard files at `paths`, checks that they are shards of one render (same scene,
/// size and settings; one split; no shard twice; every shard present and finished — the last
/// two waived by `allow_partial`) and merges their films. Nothing is written.
pub fn merge(paths: &[PathBuf], allow_partial: bool) -> Result<Merged, MergeError> {
    if paths.is_empty() {
        return Err(MergeError::NoFiles);
    }
    let mut shards: BTreeMap<u32, (PathBuf, Checkpoint)> = BTreeMap::new();
    let mut first: Option<Baseline> = None;
    let mut partial = Vec::new();
    for path in paths {
        let c = read_checkpoint(path)?;
        let shown = path.display();
        let shard =
            Shard::parse(&c.config.render.shard).map_err(|source| MergeError::BadShard {
                path: path.clone(),
                source,
            })?;
        let size = (c.film.width, c.film.height);
        match &first {
            None => {
                first = Some(Baseline {
                    path: path.clone(),
                    shard,
                    settings: comparable(&c.config),
                    scene: c.scene.clone(),
                    size,
                })
            }
            Some(b) => {
                if c.scene != b.scene {
                    return Err(MergeError::OtherScene {
                        path: path.clone(),
                        first: b.path.clone(),
                        scene: c.scene.clone(),
                        first_scene: b.scene.clone(),
                    });
                }
                if size != b.size {
                    return Err(MergeError::OtherSize {
                        path: path.clone(),
                        first: b.path.clone(),
                        size,
                        first_size: b.size,
                    });
                }
                let differences = b.settings.differences(&comparable(&c.config))?;
                if !differences.is_empty() {
                    return Err(MergeError::OtherSettings {
                        path: path.clone(),
                        first: b.path.clone(),
                        differences,
                    });
                }
                if shard.count != b.shard.count {
                    return Err(MergeError::OtherSplit {
                        path: path.clone(),
                        first: b.path.clone(),
                        shard,
                        first_shard: b.shard,
                    });
                }
            }
        }
        if let Some((other, _)) = shards.get(&shard.index) {
            return Err(MergeError::Overlap {
                path: path.clone(),
                other: other.clone(),
                shard,
            });
        }
        if let Some(why) = unfinished(&c, shard) {
            if !allow_partial {
                return Err(MergeError::Unfinished {
                    path: path.clone(),
                    shard,
                    why,
                });
            }
            partial.push(format!("{shown} (shard {shard}) {why}"));
        }
        shards.insert(shard.index, (path.clone(), c));
    }
    let Some(Baseline {
        shard: s0,
        size: (w, h),
        ..
    }) = first
    else {
        return Err(MergeError::NoFiles);
    };
    let missing: Vec<u32> = (0..s0.count).filter(|i| !shards.contains_key(i)).collect();
    if !missing.is_empty() {
        if !allow_partial {
            return Err(MergeError::Missing {
                missing,
                count: s0.count,
            });
        }
        let names: Vec<String> = missing
            .iter()
            .map(|i| format!("{i}/{}", s0.count))
            .collect();
        partial.push(format!("missing shard(s) {}", names.join(", ")));
    }
    let mut film = Film::new(w, h);
    let mut config = None;
    for (path, c) in shards.values() {
        for (a, b) in film.pixels.iter_mut().zip(&c.film.pixels) {
            a.merge(b).map_err(|source| MergeError::Pixel {
                path: path.clone(),
                source,
            })?;
        }
        config.get_or_insert_with(|| c.config.clone());
    }
    let mut config = config.ok_or(MergeError::NoFiles)?;
    config.render.shard.clear();
    Ok(Merged {
        config,
        film,
        shards: shards.len(),
        of: s0.count,
        partial,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_share() {
        assert_eq!(Shard::parse("").unwrap(), Shard::WHOLE);
        assert_eq!(Shard::parse(" 2/7 ").unwrap(), Shard { index: 2, count: 7 });
        for bad in ["7/7", "1/0", "a/3", "3", "-1/4", "1/2/3"] {
            let e = Shard::parse(bad).unwrap_err();
            assert_eq!(
                e,
                ShardError::Spec {
                    text: bad.to_string()
                }
            );
            let e = e.to_string();
            assert!(e.contains("I/N") && e.contains(bad), "{e}");
        }
        // The shares of N shards cover spp exactly, for N dividing spp or not.
        for n in [1u32, 2, 3, 7] {
            for spp in [0u32, 1, 5, 10, 11, 64] {
                let total: u32 = (0..n)
                    .map(|i| Shard { index: i, count: n }.share(spp))
                    .sum();
                assert_eq!(total, spp, "{n} shards of {spp}");
                let s = Shard {
                    index: n - 1,
                    count: n,
                };
                let k = s.share(spp);
                assert!(k == 0 || s.sample_index(k - 1) < spp);
            }
        }
        assert_eq!(
            Shard { index: 3, count: 4 }.default_path(Path::new("out/room.exr")),
            Path::new("out/room.shard-3-of-4.ckpt")
        );
    }
}
