//! # lodestar
//!
//! A CPU offline renderer for glTF 2.0 scenes: a physically based unidirectional path tracer
//! with next-event estimation, multiple importance sampling and Russian roulette.
//!
//! Data flows one way (see `ARCHITECTURE.md` in the shared docs):
//!
//! ```text
//! config ─► scene (glTF → Scene) ─► accel (BVH) ─► render driver ─► integrator ─► film ─► output
//! ```
//!
//! | module | what it is |
//! |---|---|
//! | [`config`] | TOML settings, defaults, layering, `--set` overrides (the only TOML-aware code) |
//! | [`scene`] | meshes, materials, textures, cameras, lights, environment; [`scene::gltf`] is the only glTF-aware code |
//! | [`accel`] | the CWBVH (the only obvhs-aware code), robust ray offsets |
//! | [`color`] | the luminance of linear Rec.709 RGB |
//! | [`sampling`] | per-sample random streams, warps, tabulated distributions (and, with `test-support`, chi-square tests) |
//! | [`bsdf`] | the glTF metallic-roughness BSDF with transmission |
//! | [`light`] | area, punctual and environment lights; light selection |
//! | [`guiding`] | path guiding: vMF mixtures fitted by on-line EM in an adaptive spatial tree (knows no BSDF) |
//! | [`integrator`] | the path tracer (`bsdf`, `nee`, `mis`), termination policies, path recording |
//! | [`film`] | per-pixel statistics (order-independent sums) and AOVs; EXR/PNG output |
//! | [`memory`] | checks that an input-sized allocation (a film, an EXR) fits before it is made |
//! | [`render`] | the driver: passes, budgets, threads, progress, interruption, stats |
//! | [`checkpoint`] | the saved render state (checkpoints and shards), with a CRC-32 of its body |
//! | [`shard`] | render farms: shards of a render's sample indices, and their exact merge |
//! | [`compare`] | error metrics, reference renders, equal-time comparisons, plots, reports |
//!
//! ## Errors
//!
//! Every module that reads input returns its own error type (`thiserror`), whose variants carry
//! the facts — the file, the key or object, what was expected, the io or parse error as the
//! `source` — and whose text is the one-line message the command line prints:
//! [`config::ConfigError`], [`scene::LoadError`] (with [`scene::LoadErrorKind`]),
//! [`scene::NoSuchCamera`], [`checkpoint::CheckpointError`], [`shard::ShardError`],
//! [`shard::MergeError`], [`film::output::OutputError`], [`memory::MemoryError`],
//! [`render::PrepareError`], [`render::WriteError`] and [`compare::CompareError`]. Errors
//! of a module below are wrapped (or passed through unchanged), never flattened to text.

// `!(x > 0.0)` is deliberate throughout: unlike `x <= 0.0` it also rejects NaN, which is how
// invalid values are stopped at their source.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod accel;
pub mod bsdf;
pub mod checkpoint;
pub mod color;
pub mod compare;
pub mod config;
pub mod film;
/// Path guiding: a learnt spatio-directional model of incident light (vMF mixtures in a kd-tree).
pub mod guiding;
pub mod integrator;
pub mod light;
pub mod memory;
pub mod render;
pub mod sampling;
pub mod scene;
pub mod shard;
