//! The glTF 2.0 loader: the only code in lodestar that knows glTF. It turns a `.gltf`/`.glb`
//! file into a [`Scene`] in world space, and turns every problem in the file into an error that
//! names the file and the offending object.

use super::material::{AlphaMode, Material, TextureRef, UvMap};
use super::mesh::{Mesh, Triangle, flags};
use super::texture::{Texture, Wrap, srgb_to_linear};
use super::{Camera, LoadReport, PunctualLight, Scene};
use glam::{DMat4, DVec3, Mat3, Mat4, Vec2, Vec3, Vec4};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The extensions lodestar implements; a file may require these. Any other extension the file
/// uses is ignored, with a warning naming it.
const SUPPORTED_EXTENSIONS: &[&str] = &[
    "KHR_lights_punctual",
    "KHR_materials_emissive_strength",
    "KHR_materials_specular",
    "KHR_materials_transmission",
    "KHR_materials_ior",
    "KHR_materials_volume",
    "KHR_texture_transform",
    "KHR_mesh_quantization",
];

/// The texture-info extension read for every texture slot.
const TEXTURE_TRANSFORM: &str = "KHR_texture_transform";

/// Options of the loader that come from the config.
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Photometric-to-radiometric conversion for KHR_lights_punctual: lumens per watt.
    /// 683 lm/W is the luminous efficacy at 555 nm that defines the candela.
    pub lumens_per_watt: f32,
    /// Buffer URIs may name files outside the glTF's folder (`scene.allow_external_paths`).
    pub allow_external_paths: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self {
            lumens_per_watt: 683.0,
            allow_external_paths: false,
        }
    }
}

/// The largest emitted radiance accepted (per channel, after `emissiveStrength`).
pub const MAX_EMISSION: f32 = 1e30;

/// A glTF file that cannot be loaded: the file, and what is wrong with it. Shown as one line,
/// `FILE: what`.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", .path.display())]
pub struct LoadError {
    /// The glTF (`.gltf`/`.glb`) file.
    pub path: PathBuf,
    pub kind: LoadErrorKind,
}

/// What is wrong with a glTF file ([`LoadError`]).
#[derive(Debug, thiserror::Error)]
pub enum LoadErrorKind {
    #[error("cannot read the file: {0}")]
    Read(#[source] std::io::Error),
    #[error("not a valid glTF 2.0 file: {0}")]
    NotGltf(#[source] gltf::Error),
    /// Extensions the file requires that lodestar does not implement.
    #[error("the file requires extensions lodestar does not support: {} (supported: {})", .0.join(", "), SUPPORTED_EXTENSIONS.join(", "))]
    UnsupportedExtensions(Vec<String>),
    /// An external buffer file (`uri` as the glTF spells it) that cannot be read.
    #[error("buffer {index} ('{uri}'): {source}")]
    Buffer {
        index: usize,
        uri: String,
        #[source]
        source: BufferError,
    },
    /// A data-URI or GLB-chunk buffer the gltf crate cannot decode.
    #[error("cannot load buffer {index}: {source}")]
    EmbeddedBuffer {
        index: usize,
        #[source]
        source: gltf::Error,
    },
    /// A buffer shorter than its `byteLength`.
    #[error("{}: holds {len} bytes but its byteLength is {byte_length}", buffer_label(*.index, .uri.as_deref()))]
    ShortBuffer {
        index: usize,
        uri: Option<String>,
        len: usize,
        byte_length: usize,
    },
    /// A panic inside the gltf crate, caught.
    #[error("malformed glTF (the parser failed on inconsistent data)")]
    ParserPanic,
    /// Any other fault, in words naming the object at fault (mesh, accessor, material,
    /// texture, node, camera, light) and what was expected of it.
    #[error("{0}")]
    Invalid(String),
}

impl From<String> for LoadErrorKind {
    fn from(message: String) -> Self {
        Self::Invalid(message)
    }
}

impl From<&str> for LoadErrorKind {
    fn from(message: &str) -> Self {
        Self::Invalid(message.to_string())
    }
}

/// Why an external file that a buffer (or image) URI names is not read.
#[derive(Debug, thiserror::Error)]
pub enum BufferError {
    #[error("only relative file paths, file: and data: URIs are supported")]
    Scheme,
    #[error("malformed percent-escape in the URI")]
    BadEscape,
    /// The file (resolved against the glTF's folder) cannot be read.
    #[error("cannot read {}: {source}", .file.display())]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not a regular file (a directory, device, FIFO or socket); buffers are read only from regular files", .file.display())]
    NotRegularFile { file: PathBuf },
    #[error("{} is outside the glTF's folder {}; set scene.allow_external_paths = true to allow it", .file.display(), .folder.display())]
    OutsideFolder { file: PathBuf, folder: PathBuf },
}

/// `buffer I`, or `buffer I ('URI')` for an external one.
fn buffer_label(index: usize, uri: Option<&str>) -> String {
    match uri {
        Some(uri) => format!("buffer {index} ('{uri}')"),
        None => format!("buffer {index}"),
    }
}

/// Loads a glTF scene. Errors name `path` and the object at fault.
pub fn load(path: &Path, options: &LoadOptions) -> Result<Scene, LoadError> {
    // The gltf crate indexes buffers it has validated, but a crafted file can still reach a
    // panic inside it; turn any such panic into an error instead of losing the process.
    let result = std::panic::catch_unwind(|| load_inner(path, options));
    let kind = match result {
        Ok(Ok(scene)) => return Ok(scene),
        Ok(Err(kind)) => kind,
        Err(_) => LoadErrorKind::ParserPanic,
    };
    Err(LoadError {
        path: path.to_path_buf(),
        kind,
    })
}

/// Checks what the gltf crate (1.4) would panic on instead of reporting, found by
/// tests/fuzz.rs: its validation indexes a primitive's POSITION accessor before checking that
/// it exists, and `Image::source` unwraps an image's `mimeType` (required with a bufferView)
/// and `uri` (required without one).
fn precheck(root: &gltf::json::Root) -> Result<(), String> {
    for (i, image) in root.images.iter().enumerate() {
        match (&image.buffer_view, &image.uri) {
            (Some(v), _) if v.value() >= root.buffer_views.len() => {
                return Err(format!(
                    "image {i}: bufferView {} does not exist",
                    v.value()
                ));
            }
            (Some(_), _) if image.mime_type.is_none() => {
                return Err(format!("image {i}: a bufferView image needs a mimeType"));
            }
            (None, None) => return Err(format!("image {i}: neither uri nor bufferView")),
            _ => {}
        }
    }
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            for (semantic, accessor) in &prim.attributes {
                if accessor.value() >= root.accessors.len() {
                    let semantic = serde_json::to_string(semantic).unwrap_or_default();
                    return Err(format!(
                        "mesh {m} primitive {p}: attribute {} names accessor {}, but \
                         the file has {} accessors",
                        semantic.trim_matches('"'),
                        accessor.value(),
                        root.accessors.len()
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The glTF's buffers, read safely: an external URI must name a regular file (never a FIFO,
/// which would block, or a device such as `/dev/zero`, which never ends) inside the asset's
/// folder — no absolute paths, no `..` or symlink leading out — unless `allow_external` (as
/// glTF viewers do), and at most `byteLength` bytes of it are read. Data URIs and the GLB
/// chunk go through the gltf crate.
fn read_buffers(
    doc: &gltf::Document,
    base: &Path,
    mut blob: Option<Vec<u8>>,
    allow_external: bool,
) -> Result<Vec<gltf::buffer::Data>, LoadErrorKind> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        let length = buffer.length();
        let index = buffer.index();
        let external = match buffer.source() {
            gltf::buffer::Source::Uri(uri) if !uri.starts_with("data:") => Some(uri.to_string()),
            _ => None,
        };
        let data = match (buffer.source(), &external) {
            (_, Some(uri)) => {
                let in_buffer = |source| LoadErrorKind::Buffer {
                    index,
                    uri: uri.clone(),
                    source,
                };
                let path = external_file(base, uri, allow_external).map_err(in_buffer)?;
                let mut bytes = read_at_most(&path, length).map_err(in_buffer)?;
                bytes.resize(bytes.len().next_multiple_of(4), 0);
                gltf::buffer::Data(bytes)
            }
            (source, None) => {
                gltf::buffer::Data::from_source_and_blob(source, Some(base), &mut blob)
                    .map_err(|source| LoadErrorKind::EmbeddedBuffer { index, source })?
            }
        };
        if data.len() < length {
            return Err(LoadErrorKind::ShortBuffer {
                index,
                uri: external,
                len: data.len(),
                byte_length: length,
            });
        }
        out.push(data);
    }
    Ok(out)
}

/// The file an external glTF URI names, relative to the asset's folder `base`: `file:` URIs
/// and percent-escapes are understood; other schemes are refused; outside `base` only if
/// `allow_external`.
fn external_file(base: &Path, uri: &str, allow_external: bool) -> Result<PathBuf, BufferError> {
    let rest = if let Some(r) = uri.strip_prefix("file://").or(uri.strip_prefix("file:")) {
        r
    } else if uri.contains(':') && !Path::new(uri).is_absolute() {
        return Err(BufferError::Scheme);
    } else {
        uri
    };
    let decoded = percent_decode(rest).ok_or(BufferError::BadEscape)?;
    let path = base.join(&decoded);
    let meta = std::fs::metadata(&path).map_err(|source| BufferError::Read {
        file: path.clone(),
        source,
    })?;
    if !meta.is_file() {
        return Err(BufferError::NotRegularFile { file: path });
    }
    if !allow_external {
        let inside = match (std::fs::canonicalize(base), std::fs::canonicalize(&path)) {
            (Ok(b), Ok(p)) => p.starts_with(b),
            _ => false,
        };
        if !inside {
            return Err(BufferError::OutsideFolder {
                file: path,
                folder: base.to_path_buf(),
            });
        }
    }
    Ok(path)
}

/// Decodes `%XX` escapes (a glTF URI is a URI reference); `None` if an escape is malformed or
/// the result is not UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// Reads at most `limit` bytes of the file at `path`.
fn read_at_most(path: &Path, limit: usize) -> Result<Vec<u8>, BufferError> {
    use std::io::Read;
    let failed = |source| BufferError::Read {
        file: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(failed)?;
    let mut bytes = Vec::new();
    file.take(limit as u64)
        .read_to_end(&mut bytes)
        .map_err(failed)?;
    Ok(bytes)
}

fn load_inner(path: &Path, options: &LoadOptions) -> Result<Scene, LoadErrorKind> {
    let bytes = std::fs::read(path).map_err(LoadErrorKind::Read)?;
    let invalid = LoadErrorKind::NotGltf;
    let raw = gltf::Gltf::from_slice_without_validation(&bytes).map_err(invalid)?;
    precheck(raw.document.as_json())?;
    let mut root = raw.document.into_json();
    let unsupported: Vec<String> = root
        .extensions_required
        .iter()
        .filter(|e| !SUPPORTED_EXTENSIONS.contains(&e.as_str()))
        .cloned()
        .collect();
    if !unsupported.is_empty() {
        return Err(LoadErrorKind::UnsupportedExtensions(unsupported));
    }
    let ignored: Vec<String> = root
        .extensions_used
        .iter()
        .filter(|e| !SUPPORTED_EXTENSIONS.contains(&e.as_str()))
        .cloned()
        .collect();
    // Every required extension is one lodestar implements (checked above), but the gltf
    // crate's validation refuses those it does not parse itself (KHR_mesh_quantization,
    // KHR_texture_transform, …), so it is not shown them.
    root.extensions_required.clear();
    let gltf = gltf::Gltf {
        document: gltf::Document::from_json(root).map_err(invalid)?,
        blob: raw.blob,
    };
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = read_buffers(
        &gltf.document,
        base,
        gltf.blob.clone(),
        options.allow_external_paths,
    )?;
    let doc = &gltf.document;
    let mut report = LoadReport::default();
    if !ignored.is_empty() {
        report.warnings.push(format!(
            "the file uses extensions lodestar ignores: {} (the image may differ from what \
             they describe)",
            ignored.join(", ")
        ));
    }

    // Materials first; textures are decoded lazily, once per (image, colour space).
    let mut textures: Vec<Texture> = Vec::new();
    let mut texture_cache: HashMap<(usize, bool), u32> = HashMap::new();
    let mut materials = Vec::new();
    for m in doc.materials() {
        let mat = load_material(
            &m,
            base,
            &buffers,
            &mut textures,
            &mut texture_cache,
            &mut report,
        )?;
        materials.push(mat);
    }
    let default_material = materials.len() as u32;
    materials.push(Material::default());

    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    let mut mesh = Mesh::default();
    let mut cameras = Vec::new();
    let mut punctual_lights = Vec::new();
    // Pass 1: world transforms, composed in f64.
    let mut nodes: Vec<(gltf::Node, DMat4)> = Vec::new();
    if let Some(scene) = scene {
        let mut stack: Vec<(gltf::Node, DMat4, usize)> =
            scene.nodes().map(|n| (n, DMat4::IDENTITY, 0)).collect();
        while let Some((node, parent, depth)) = stack.pop() {
            if depth > 256 {
                return Err("the node hierarchy is deeper than 256 levels (a cycle?)".into());
            }
            let local = Mat4::from_cols_array_2d(&node.transform().matrix()).as_dmat4();
            let world = parent * local;
            if !world.is_finite() {
                return Err(format!(
                    "node {} has a non-finite transform",
                    describe(node.index(), node.name())
                )
                .into());
            }
            for child in node.children() {
                stack.push((child, world, depth + 1));
            }
            nodes.push((node, world));
        }
    }
    // Scene space is world space shifted so the geometry sits around the origin, where f32
    // has the most precision: a scene modelled 10⁵ units from the origin renders like the same
    // scene at the origin. The shift is the centre of the meshes' bounds (from the POSITION
    // accessors' required min/max), computed in f64.
    let mut lo = DVec3::splat(f64::INFINITY);
    let mut hi = DVec3::splat(f64::NEG_INFINITY);
    for (node, world) in &nodes {
        if let Some(m) = node.mesh() {
            for p in m.primitives() {
                let bb = p.bounding_box();
                let (bmin, bmax) = (Vec3::from(bb.min).as_dvec3(), Vec3::from(bb.max).as_dvec3());
                for i in 0..8 {
                    let c = DVec3::new(
                        if i & 1 == 0 { bmin.x } else { bmax.x },
                        if i & 2 == 0 { bmin.y } else { bmax.y },
                        if i & 4 == 0 { bmin.z } else { bmax.z },
                    );
                    let w = world.transform_point3(c);
                    if w.is_finite() {
                        lo = lo.min(w);
                        hi = hi.max(w);
                    }
                }
            }
        }
    }
    let shift = if lo.x <= hi.x {
        0.5 * (lo + hi)
    } else {
        DVec3::ZERO
    };
    let unshift = DMat4::from_translation(-shift);
    // Pass 2: everything in scene space.
    let mut vertex_cache = VertexCache::new();
    for (node, world) in &nodes {
        let world = (unshift * *world).as_mat4();
        if let Some(m) = node.mesh() {
            for p in m.primitives() {
                load_primitive(
                    &p,
                    &m,
                    world,
                    &buffers,
                    &materials,
                    default_material,
                    &mut mesh,
                    &mut vertex_cache,
                    &mut report,
                )?;
            }
        }
        if let Some(c) = node.camera() {
            let name = c
                .name()
                .map(str::to_string)
                .unwrap_or_else(|| format!("camera{}", c.index()));
            match c.projection() {
                gltf::camera::Projection::Perspective(p) => {
                    let yfov = p.yfov();
                    if !(yfov > 0.0 && yfov < std::f32::consts::PI) {
                        return Err(format!(
                            "camera '{name}' has yfov {yfov}: expected radians in (0, π)"
                        )
                        .into());
                    }
                    cameras.push(Camera::from_transform(name, world, yfov));
                }
                gltf::camera::Projection::Orthographic(o) => {
                    let mag = Vec2::new(o.xmag(), o.ymag());
                    // The spec forbids zero; a negative magnification would mirror the image.
                    if !(mag.is_finite() && mag.min_element() > 0.0) {
                        return Err(format!(
                            "camera '{name}' has xmag {} and ymag {}: expected positive \
                             half-width and half-height of the view",
                            mag.x, mag.y
                        )
                        .into());
                    }
                    cameras.push(Camera::from_transform(name, world, 0.0).with_orthographic(mag));
                }
            }
        }
        if let Some(l) = node.light() {
            punctual_lights.push(load_light(&l, world, options)?);
        }
    }
    if mesh.triangles.is_empty() && punctual_lights.is_empty() {
        report.warnings.push("the scene has no triangles".into());
    }
    Ok(Scene {
        mesh,
        materials,
        textures,
        cameras,
        punctual_lights,
        environment: None,
        world_offset: shift.as_vec3(),
        report,
    })
}

fn describe(index: usize, name: Option<&str>) -> String {
    match name {
        Some(n) => format!("{index} ('{n}')"),
        None => index.to_string(),
    }
}

fn load_light(
    l: &gltf::khr_lights_punctual::Light,
    world: Mat4,
    options: &LoadOptions,
) -> Result<PunctualLight, String> {
    let colour = Vec3::from(l.color());
    let intensity = l.intensity();
    if !colour.is_finite()
        || !intensity.is_finite()
        || intensity < 0.0
        || colour.min_element() < 0.0
    {
        return Err(format!(
            "light {} has an invalid colour or intensity",
            describe(l.index(), l.name())
        ));
    }
    let radiometric = colour * intensity / options.lumens_per_watt;
    let position = world.w_axis.truncate();
    let direction = (-world.z_axis.truncate()).normalize_or(Vec3::NEG_Z);
    Ok(match l.kind() {
        gltf::khr_lights_punctual::Kind::Point => PunctualLight::Point {
            position,
            intensity: radiometric,
        },
        gltf::khr_lights_punctual::Kind::Directional => PunctualLight::Directional {
            direction,
            irradiance: radiometric,
        },
        gltf::khr_lights_punctual::Kind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => {
            let outer = outer_cone_angle.clamp(1e-4, std::f32::consts::FRAC_PI_2);
            let inner = inner_cone_angle.clamp(0.0, outer);
            PunctualLight::Spot {
                position,
                direction,
                intensity: radiometric,
                cos_inner: inner.cos(),
                cos_outer: outer.cos(),
            }
        }
    })
}

fn wrap_mode(m: gltf::texture::WrappingMode) -> Wrap {
    match m {
        gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
        gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
        gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
    }
}

/// The coordinates a texture reference reads: its `texCoord` and its `KHR_texture_transform`
/// (whose own `texCoord`, when present, overrides the reference's).
fn uv_map(
    tex_coord: u32,
    transform: Option<&serde_json::Value>,
    what: &str,
    material: &str,
    report: &mut LoadReport,
) -> Result<UvMap, String> {
    let field = |f: &str| format!("material {material}: {what}: KHR_texture_transform.{f}");
    let mut set = tex_coord;
    let (mut offset, mut rotation, mut scale) = (Vec2::ZERO, 0.0f32, Vec2::ONE);
    if let Some(t) = transform {
        let object = t.as_object().ok_or_else(|| {
            format!("material {material}: {what}: KHR_texture_transform is not an object")
        })?;
        let pair = |key: &str, default: Vec2| -> Result<Vec2, String> {
            match object.get(key) {
                None => Ok(default),
                Some(v) => {
                    let a = v.as_array().filter(|a| a.len() == 2);
                    let xy: Option<Vec<f32>> = a.map(|a| {
                        a.iter()
                            .filter_map(|x| x.as_f64())
                            .map(|x| x as f32)
                            .collect()
                    });
                    match xy {
                        Some(xy) if xy.len() == 2 && xy.iter().all(|x| x.is_finite()) => {
                            Ok(Vec2::new(xy[0], xy[1]))
                        }
                        _ => Err(format!(
                            "{}: expected two finite numbers, found {v}",
                            field(key)
                        )),
                    }
                }
            }
        };
        offset = pair("offset", Vec2::ZERO)?;
        scale = pair("scale", Vec2::ONE)?;
        if let Some(v) = object.get("rotation") {
            rotation = v
                .as_f64()
                .map(|r| r as f32)
                .filter(|r| r.is_finite())
                .ok_or_else(|| {
                    format!(
                        "{}: expected a finite number of radians, found {v}",
                        field("rotation")
                    )
                })?;
        }
        if let Some(v) = object.get("texCoord") {
            set = v
                .as_u64()
                .and_then(|s| u32::try_from(s).ok())
                .ok_or_else(|| {
                    format!(
                        "{}: expected a non-negative integer, found {v}",
                        field("texCoord")
                    )
                })?;
        }
    }
    if set > 1 {
        report.warnings.push(format!(
            "material {material}: {what} uses TEXCOORD_{set}; lodestar reads TEXCOORD_0 and \
             TEXCOORD_1 only, and uses TEXCOORD_0"
        ));
        set = 0;
    }
    Ok(UvMap::new(set as u8, offset, rotation, scale))
}

#[allow(clippy::too_many_arguments)]
fn load_texture(
    info_texture: gltf::texture::Texture,
    tex_coord: u32,
    transform: Option<&serde_json::Value>,
    srgb: bool,
    what: &str,
    material: &str,
    base: &Path,
    buffers: &[gltf::buffer::Data],
    textures: &mut Vec<Texture>,
    cache: &mut HashMap<(usize, bool), u32>,
    report: &mut LoadReport,
) -> Result<TextureRef, String> {
    let uv = uv_map(tex_coord, transform, what, material, report)?;
    let image = info_texture.source();
    let key = (info_texture.index(), srgb);
    if let Some(&index) = cache.get(&key) {
        return Ok(TextureRef { index, uv });
    }
    let label = match image.source() {
        gltf::image::Source::Uri { uri, .. } if !uri.starts_with("data:") => {
            format!("image {} ('{uri}')", image.index())
        }
        _ => format!("image {}", describe(image.index(), image.name())),
    };
    if let gltf::image::Source::View { view, .. } = image.source() {
        let len = buffers
            .get(view.buffer().index())
            .map(|b| b.0.len())
            .unwrap_or(0);
        if view.offset() + view.length() > len {
            return Err(format!(
                "{label} of material {material}: its buffer view runs past the end of the buffer"
            ));
        }
    }
    // An image file must be a regular file: a FIFO would block the loader forever and a
    // device such as /dev/zero never end (buffers also get the folder rule, see read_buffers).
    if let gltf::image::Source::Uri { uri, .. } = image.source()
        && !uri.starts_with("data:")
    {
        external_file(base, uri, true)
            .map_err(|e| format!("{label} ({what} of material {material}): {e}"))?;
    }
    // Read the header before decoding: a huge image would otherwise be decoded (and expanded
    // to linear RGBA floats, 16 bytes a texel) before any check could refuse it.
    if let Some((w, h)) = encoded_dimensions(&image, base, buffers)
        && w as u64 * h as u64 > MAX_TEXELS
    {
        return Err(format!(
            "{label} ({what} of material {material}) is {w}×{h}: more than the {MAX_TEXELS} \
             texels lodestar decodes (16 bytes each as linear RGBA floats); downscale it"
        ));
    }
    let data = gltf::image::Data::from_source(image.source(), Some(base), buffers)
        .map_err(|e| format!("cannot load {label} ({what} of material {material}): {e}"))?;
    let (w, h) = (data.width, data.height);
    if w == 0 || h == 0 {
        return Err(format!(
            "{label} ({what} of material {material}) is empty ({w}×{h})"
        ));
    }
    let texels = decode_texels(&data, srgb)
        .ok_or_else(|| format!("{label}: unsupported pixel format {:?}", data.format))?;
    // 8- and 16-bit images cannot hold them, but float data can: such texels are set to 0
    // (by `Texture::new`), with a warning naming the image.
    let bad = texels
        .iter()
        .filter(|t| !t.is_finite() || t.truncate().min_element() < 0.0)
        .count();
    if bad > 0 {
        report.warnings.push(format!(
            "{label} ({what} of material {material}): {bad} texels were NaN, infinite or \
             negative and are set to 0"
        ));
    }
    let sampler = info_texture.sampler();
    let tex = Texture::new(
        label,
        w,
        h,
        texels,
        wrap_mode(sampler.wrap_s()),
        wrap_mode(sampler.wrap_t()),
    );
    textures.push(tex);
    let index = (textures.len() - 1) as u32;
    cache.insert(key, index);
    Ok(TextureRef { index, uv })
}

/// Largest texture lodestar decodes: 2²⁷ texels (2 GiB as linear RGBA floats), e.g. 11585².
pub const MAX_TEXELS: u64 = 1 << 27;

/// The width and height an image's encoded header declares, when its bytes are at hand (an
/// external file or a buffer view; `None` for data URIs or unreadable files, which the decoder
/// then reports).
fn encoded_dimensions(
    image: &gltf::Image,
    base: &Path,
    buffers: &[gltf::buffer::Data],
) -> Option<(u32, u32)> {
    match image.source() {
        // Only the header is read (the decoder reads the whole file later, once).
        gltf::image::Source::Uri { uri, .. } if !uri.starts_with("data:") => {
            header_dimensions(image::ImageReader::open(base.join(uri)).ok()?)
        }
        gltf::image::Source::View { view, .. } => {
            let b = buffers.get(view.buffer().index())?;
            let bytes = b.0.get(view.offset()..view.offset() + view.length())?;
            header_dimensions(image::ImageReader::new(std::io::Cursor::new(bytes)))
        }
        _ => None,
    }
}

fn header_dimensions<R: std::io::BufRead + std::io::Seek>(
    reader: image::ImageReader<R>,
) -> Option<(u32, u32)> {
    reader.with_guessed_format().ok()?.into_dimensions().ok()
}

/// Converts decoded pixels to linear RGBA floats; 8- and 16-bit colour data is sRGB-decoded
/// when `srgb`, float data is taken as linear.
fn decode_texels(data: &gltf::image::Data, srgb: bool) -> Option<Vec<Vec4>> {
    use gltf::image::Format as F;
    let px = &data.pixels;
    let n = (data.width as usize) * (data.height as usize);
    let conv = |v: f32| if srgb { srgb_to_linear(v) } else { v };
    let u16_at = |i: usize| u16::from_ne_bytes([px[2 * i], px[2 * i + 1]]) as f32 / 65535.0;
    let f32_at =
        |i: usize| f32::from_ne_bytes([px[4 * i], px[4 * i + 1], px[4 * i + 2], px[4 * i + 3]]);
    let (channels, kind) = match data.format {
        F::R8 => (1, 0),
        F::R8G8 => (2, 0),
        F::R8G8B8 => (3, 0),
        F::R8G8B8A8 => (4, 0),
        F::R16 => (1, 1),
        F::R16G16 => (2, 1),
        F::R16G16B16 => (3, 1),
        F::R16G16B16A16 => (4, 1),
        F::R32G32B32FLOAT => (3, 2),
        F::R32G32B32A32FLOAT => (4, 2),
    };
    let bytes_per = [1usize, 2, 4][kind];
    if px.len() < n * channels * bytes_per {
        return None;
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let mut c = [0.0f32, 0.0, 0.0, 1.0];
        for (k, slot) in c.iter_mut().enumerate().take(channels) {
            let idx = i * channels + k;
            *slot = match kind {
                0 => px[idx] as f32 / 255.0,
                1 => u16_at(idx),
                _ => f32_at(idx),
            };
        }
        if channels == 1 {
            c[1] = c[0];
            c[2] = c[0];
        }
        if channels == 2 {
            // Luminance + alpha.
            c[3] = c[1];
            c[1] = c[0];
            c[2] = c[0];
        }
        if kind < 2 {
            for v in c.iter_mut().take(3) {
                *v = conv(*v);
            }
        }
        out.push(Vec4::from(c));
    }
    Some(out)
}

fn load_material(
    m: &gltf::Material,
    base: &Path,
    buffers: &[gltf::buffer::Data],
    textures: &mut Vec<Texture>,
    cache: &mut HashMap<(usize, bool), u32>,
    report: &mut LoadReport,
) -> Result<Material, String> {
    let index = m.index().unwrap_or(0);
    let label = describe(index, m.name());
    let name = m
        .name()
        .map(str::to_string)
        .unwrap_or_else(|| format!("material{index}"));
    let pbr = m.pbr_metallic_roughness();
    let mut mat = Material {
        name,
        ..Material::default()
    };
    mat.base_color = Vec4::from(pbr.base_color_factor());
    mat.metallic = pbr.metallic_factor();
    mat.roughness = pbr.roughness_factor();
    let strength = m.emissive_strength().unwrap_or(1.0);
    mat.emissive = Vec3::from(m.emissive_factor()) * strength;
    mat.double_sided = m.double_sided();
    if let Some(t) = pbr.base_color_texture() {
        mat.base_color_texture = Some(load_texture(
            t.texture(),
            t.tex_coord(),
            t.extension_value(TEXTURE_TRANSFORM),
            true,
            "base colour",
            &label,
            base,
            buffers,
            textures,
            cache,
            report,
        )?);
    }
    if let Some(t) = pbr.metallic_roughness_texture() {
        mat.metallic_roughness_texture = Some(load_texture(
            t.texture(),
            t.tex_coord(),
            t.extension_value(TEXTURE_TRANSFORM),
            false,
            "metallic-roughness",
            &label,
            base,
            buffers,
            textures,
            cache,
            report,
        )?);
    }
    if let Some(t) = m.normal_texture() {
        mat.normal_texture = Some(load_texture(
            t.texture(),
            t.tex_coord(),
            t.extension_value(TEXTURE_TRANSFORM),
            false,
            "normal map",
            &label,
            base,
            buffers,
            textures,
            cache,
            report,
        )?);
        mat.normal_scale = t.scale();
    }
    if let Some(t) = m.emissive_texture() {
        mat.emissive_texture = Some(load_texture(
            t.texture(),
            t.tex_coord(),
            t.extension_value(TEXTURE_TRANSFORM),
            true,
            "emission",
            &label,
            base,
            buffers,
            textures,
            cache,
            report,
        )?);
    }
    if let Some(s) = m.specular() {
        mat.specular_factor = s.specular_factor();
        mat.specular_color = Vec3::from(s.specular_color_factor());
        if s.specular_texture().is_some() || s.specular_color_texture().is_some() {
            report.warnings.push(format!(
                "material {label}: specular textures are ignored (factors used)"
            ));
        }
    }
    if let Some(t) = m.transmission() {
        mat.transmission = t.transmission_factor();
        if let Some(t) = t.transmission_texture() {
            mat.transmission_texture = Some(load_texture(
                t.texture(),
                t.tex_coord(),
                t.extension_value(TEXTURE_TRANSFORM),
                false,
                "transmission",
                &label,
                base,
                buffers,
                textures,
                cache,
                report,
            )?);
        }
    }
    if let Some(ior) = m.ior() {
        mat.ior = ior;
    }
    if let Some(v) = m.volume() {
        let (thickness, distance) = (v.thickness_factor(), v.attenuation_distance());
        let colour = Vec3::from(v.attenuation_color());
        if !(thickness.is_finite() && thickness >= 0.0) {
            return Err(format!(
                "material {label}: KHR_materials_volume.thicknessFactor is {thickness}; \
                 expected a finite number ≥ 0"
            ));
        }
        if !(distance > 0.0) {
            return Err(format!(
                "material {label}: KHR_materials_volume.attenuationDistance is {distance}; \
                 expected a positive distance (omit it for no attenuation)"
            ));
        }
        if !(colour.is_finite() && colour.min_element() >= 0.0 && colour.max_element() <= 1.0) {
            return Err(format!(
                "material {label}: KHR_materials_volume.attenuationColor is {colour}; expected \
                 three numbers in [0, 1]"
            ));
        }
        if v.thickness_texture().is_some() {
            report.warnings.push(format!(
                "material {label}: the thickness texture is ignored (it only matters to \
                 rasterisers; a path tracer measures the distance inside)"
            ));
        }
        // Thickness 0 is the extension's way of saying thin-walled.
        if thickness > 0.0 {
            mat.volume = Some(super::material::Volume::new(thickness, colour, distance));
        }
    }
    mat.alpha_mode = match m.alpha_mode() {
        gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
        gltf::material::AlphaMode::Mask => AlphaMode::Mask(m.alpha_cutoff().unwrap_or(0.5)),
        gltf::material::AlphaMode::Blend => AlphaMode::Blend,
    };
    let checks = [
        (
            "baseColorFactor",
            mat.base_color.is_finite() && mat.base_color.min_element() >= 0.0,
        ),
        (
            "metallicFactor",
            mat.metallic.is_finite() && mat.metallic >= 0.0,
        ),
        (
            "roughnessFactor",
            mat.roughness.is_finite() && mat.roughness >= 0.0,
        ),
        (
            "emissiveFactor × emissiveStrength",
            mat.emissive.is_finite() && mat.emissive.min_element() >= 0.0,
        ),
        (
            "specularFactor",
            mat.specular_factor.is_finite() && mat.specular_factor >= 0.0,
        ),
        (
            "transmissionFactor",
            mat.transmission.is_finite() && mat.transmission >= 0.0,
        ),
        (
            "ior",
            mat.ior.is_finite() && (mat.ior >= 1.0 || mat.ior == 0.0),
        ),
    ];
    for (field, ok) in checks {
        if !ok {
            return Err(format!(
                "material {label}: invalid {field} (expected a finite number ≥ 0)"
            ));
        }
    }
    // Beyond this a light's power (radiance × area × π) leaves the f32 range and the light
    // would silently vanish from light selection.
    if mat.emissive.max_element() > MAX_EMISSION {
        return Err(format!(
            "material {label}: emissiveFactor × emissiveStrength {:e} is above {MAX_EMISSION:e} (radiance that large overflows the light's power)",
            mat.emissive.max_element()
        ));
    }
    for (field, v) in [
        ("metallicFactor", mat.metallic),
        ("roughnessFactor", mat.roughness),
        ("transmissionFactor", mat.transmission),
    ] {
        if v > 1.0 {
            report.warnings.push(format!(
                "material {label}: {field} {v} is above 1; clamped to 1"
            ));
        }
    }
    // KHR_materials_ior: ior 0 means an infinitely dense medium; treat as a very high IOR.
    if mat.ior == 0.0 {
        mat.ior = 1e4;
    }
    mat.metallic = mat.metallic.clamp(0.0, 1.0);
    mat.roughness = mat.roughness.clamp(0.0, 1.0);
    mat.transmission = mat.transmission.clamp(0.0, 1.0);
    Ok(mat)
}

/// Checks that an accessor's elements lie inside its buffer view (the reader would otherwise
/// just return nothing, reported as a missing attribute).
fn accessor_fits(a: &gltf::Accessor) -> Result<(), String> {
    let Some(view) = a.view() else {
        return Ok(()); // sparse-only or zero-filled: nothing to read past
    };
    let size = a.size();
    let stride = view.stride().unwrap_or(size).max(size);
    let needed = (a.count() as u128)
        .checked_sub(1)
        .map_or(0, |c| c * stride as u128 + size as u128)
        + a.offset() as u128;
    if needed > view.length() as u128 {
        return Err(format!(
            "accessor {} has count {} ({} bytes each, offset {}), which needs {needed} bytes, but its buffer view {} holds {}",
            a.index(),
            a.count(),
            stride,
            a.offset(),
            view.index(),
            view.length()
        ));
    }
    Ok(())
}

/// The accessors a primitive's vertices come from (POSITION, NORMAL, TEXCOORD_0, and
/// TEXCOORD_1 and TANGENT where its material uses them) and the bits of its world transform.
type VertexKey = (
    usize,
    Option<usize>,
    Option<usize>,
    Option<usize>,
    Option<usize>,
    [u32; 16],
);

/// Vertices already in the mesh: (first vertex, count, attribute flags). Primitives that share
/// their accessors under the same transform (one big vertex buffer indexed by many
/// primitives, as exporters often write it) share the vertices instead of copying them each.
type VertexCache = HashMap<VertexKey, (u32, usize, u32)>;

#[allow(clippy::too_many_arguments)]
fn load_primitive(
    p: &gltf::Primitive,
    m: &gltf::Mesh,
    world: Mat4,
    buffers: &[gltf::buffer::Data],
    materials: &[Material],
    default_material: u32,
    mesh: &mut Mesh,
    vertex_cache: &mut VertexCache,
    report: &mut LoadReport,
) -> Result<(), String> {
    let label = format!(
        "mesh {} primitive {}",
        describe(m.index(), m.name()),
        p.index()
    );
    use gltf::mesh::Mode;
    if !matches!(
        p.mode(),
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        report.skipped_primitives += 1;
        report.warnings.push(format!(
            "{label}: mode {:?} draws points or lines, not triangles; skipped",
            p.mode()
        ));
        return Ok(());
    }
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| d.0.as_slice());
    let reader = p.reader(get);
    let material = match p.material().index() {
        Some(i) if i < materials.len() => i as u32,
        Some(i) => return Err(format!("{label}: material {i} does not exist")),
        None => default_material,
    };
    let mat = &materials[material as usize];

    // Transform into world space. Normals by the inverse transpose; a mirroring transform
    // flips the winding, which is undone so front faces stay front faces.
    let m3 = Mat3::from_mat4(world);
    let normal_matrix = m3.inverse().transpose();
    let mirrored = m3.determinant() < 0.0;
    let uses_tangents = mat.normal_texture.is_some();
    let uses_uv1 = mat.uses_second_uv_set();
    let key: VertexKey = (
        p.get(&gltf::Semantic::Positions)
            .ok_or_else(|| format!("{label}: no POSITION attribute"))?
            .index(),
        p.get(&gltf::Semantic::Normals).map(|a| a.index()),
        p.get(&gltf::Semantic::TexCoords(0)).map(|a| a.index()),
        p.get(&gltf::Semantic::TexCoords(1))
            .filter(|_| uses_uv1)
            .map(|a| a.index()),
        p.get(&gltf::Semantic::Tangents)
            .filter(|_| uses_tangents)
            .map(|a| a.index()),
        world.to_cols_array().map(f32::to_bits),
    );
    for (semantic, accessor) in p.attributes() {
        accessor_fits(&accessor).map_err(|e| format!("{label}: attribute {semantic:?}: {e}"))?;
    }
    if let Some(accessor) = p.indices() {
        accessor_fits(&accessor).map_err(|e| format!("{label}: indices: {e}"))?;
    }
    let (base, n, mut tri_flags) = match vertex_cache.get(&key) {
        Some(&cached) => cached,
        None => {
            let attribute = |semantic: gltf::Semantic| p.get(&semantic);
            let positions: Vec<Vec3> = read_vectors::<3>(
                attribute(gltf::Semantic::Positions),
                &get,
                "POSITION",
                &label,
            )?
            .ok_or_else(|| format!("{label}: no POSITION attribute"))?
            .into_iter()
            .map(Vec3::from)
            .collect();
            if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
                return Err(format!(
                    "{label}: POSITION accessor has a non-finite value at vertex {i}"
                ));
            }
            let n = positions.len();
            let normals: Option<Vec<Vec3>> =
                read_vectors::<3>(attribute(gltf::Semantic::Normals), &get, "NORMAL", &label)?
                    .map(|v| v.into_iter().map(Vec3::from).collect());
            let uvs: Option<Vec<Vec2>> = read_vectors::<2>(
                attribute(gltf::Semantic::TexCoords(0)),
                &get,
                "TEXCOORD_0",
                &label,
            )?
            .map(|v| v.into_iter().map(Vec2::from).collect());
            let uvs1: Option<Vec<Vec2>> = read_vectors::<2>(
                attribute(gltf::Semantic::TexCoords(1)).filter(|_| uses_uv1),
                &get,
                "TEXCOORD_1",
                &label,
            )?
            .map(|v| v.into_iter().map(Vec2::from).collect());
            let tangents: Option<Vec<Vec4>> =
                read_vectors::<4>(attribute(gltf::Semantic::Tangents), &get, "TANGENT", &label)?
                    .map(|v| v.into_iter().map(Vec4::from).collect());
            for (what, len) in [
                ("NORMAL", normals.as_ref().map(Vec::len)),
                ("TEXCOORD_0", uvs.as_ref().map(Vec::len)),
                ("TEXCOORD_1", uvs1.as_ref().map(Vec::len)),
                ("TANGENT", tangents.as_ref().map(Vec::len)),
            ] {
                if let Some(l) = len
                    && l != n
                {
                    return Err(format!(
                        "{label}: {what} has {l} elements but POSITION has {n}"
                    ));
                }
            }
            // Non-finite attributes other than POSITION are sanitised (a zero normal or
            // tangent falls back to the geometric normal / the UV frame, a bad UV becomes 0),
            // with a warning.
            let bad = |n: Option<usize>| n.unwrap_or(0);
            let non_finite = [
                (
                    "NORMAL",
                    bad(normals
                        .as_ref()
                        .map(|v| v.iter().filter(|x| !x.is_finite()).count())),
                ),
                (
                    "TEXCOORD_0",
                    bad(uvs
                        .as_ref()
                        .map(|v| v.iter().filter(|x| !x.is_finite()).count())),
                ),
                (
                    "TEXCOORD_1",
                    bad(uvs1
                        .as_ref()
                        .map(|v| v.iter().filter(|x| !x.is_finite()).count())),
                ),
                (
                    "TANGENT",
                    bad(tangents
                        .as_ref()
                        .map(|v| v.iter().filter(|x| !x.is_finite()).count())),
                ),
            ];
            for (attribute, count) in non_finite {
                if count > 0 {
                    report.warnings.push(format!(
                        "{label}: {count} {attribute} values are NaN or infinite and are replaced"
                    ));
                }
            }
            let base = mesh.positions.len() as u32;
            let mut tri_flags = 0u32;
            mesh.positions
                .extend(positions.iter().map(|&p| world.transform_point3(p)));
            match &normals {
                Some(ns) => {
                    tri_flags |= flags::NORMALS;
                    mesh.normals.extend(ns.iter().map(|&nn| {
                        let w = normal_matrix * nn;
                        if w.is_finite() {
                            w.normalize_or_zero()
                        } else {
                            Vec3::ZERO
                        }
                    }));
                }
                None => mesh.normals.extend(std::iter::repeat_n(Vec3::ZERO, n)),
            }
            match &uvs {
                Some(uv) => {
                    tri_flags |= flags::UVS;
                    mesh.uvs.extend(
                        uv.iter()
                            .map(|&u| if u.is_finite() { u } else { Vec2::ZERO }),
                    );
                }
                None => mesh.uvs.extend(std::iter::repeat_n(Vec2::ZERO, n)),
            }
            // TEXCOORD_1 is stored only once some primitive needs it.
            if let Some(uv) = &uvs1 {
                tri_flags |= flags::UVS1;
                mesh.uvs1.resize(base as usize, Vec2::ZERO);
                mesh.uvs1.extend(
                    uv.iter()
                        .map(|&u| if u.is_finite() { u } else { Vec2::ZERO }),
                );
            } else if !mesh.uvs1.is_empty() {
                mesh.uvs1.extend(std::iter::repeat_n(Vec2::ZERO, n));
            }
            match &tangents {
                Some(ts) if mat.normal_texture.is_some() => {
                    tri_flags |= flags::TANGENTS;
                    let sign = if mirrored { -1.0 } else { 1.0 };
                    mesh.tangents.extend(ts.iter().map(|t| {
                        let xyz = m3 * t.truncate();
                        if xyz.is_finite() {
                            xyz.normalize_or_zero().extend(t.w.signum() * sign)
                        } else {
                            Vec4::ZERO
                        }
                    }));
                }
                _ => mesh.tangents.extend(std::iter::repeat_n(Vec4::ZERO, n)),
            }
            vertex_cache.insert(key, (base, n, tri_flags));
            (base, n, tri_flags)
        }
    };
    if let Some(nt) = mat.normal_texture
        && [key.2, key.3][nt.uv.set as usize].is_none()
    {
        report.warnings.push(format!(
            "{label}: a normal map without TEXCOORD_{} is ignored",
            nt.uv.set
        ));
    }
    let indices: Vec<u32> = match reader.read_indices() {
        Some(r) => r.into_u32().collect(),
        None => (0..n as u32).collect(),
    };
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= n) {
        return Err(format!(
            "{label}: index {bad} is out of range for {n} vertices"
        ));
    }
    let (triangles, leftover) = triangulate(p.mode(), &indices);
    if leftover {
        report.warnings.push(format!(
            "{label}: {} indices do not make whole triangles in mode {:?}; the remainder is \
             ignored",
            indices.len(),
            p.mode()
        ));
    }
    if mat.alpha_mode != AlphaMode::Opaque
        && (mat.base_color_texture.is_some() || mat.base_color.w < 1.0)
    {
        tri_flags |= flags::MASKED;
    }
    for t in triangles {
        let mut v = t.map(|i| i + base);
        if mirrored {
            v.swap(1, 2);
        }
        let a = mesh.positions[v[0] as usize];
        let b = mesh.positions[v[1] as usize];
        let c = mesh.positions[v[2] as usize];
        let cross = (b - a).cross(c - a);
        if !(cross.length_squared() > 0.0) || !cross.is_finite() {
            report.degenerate_triangles += 1;
            continue;
        }
        mesh.triangles.push(Triangle {
            v,
            material,
            flags: tri_flags,
        });
    }
    Ok(())
}

/// The triangles a primitive's index list draws in `mode` (glTF 2.0 §3.7.2.1): lists by
/// threes; strips as (i, i+1, i+2) for even i and (i, i+2, i+1) for odd i, so every triangle
/// keeps the first one's winding; fans as (i+1, i+2, 0). The flag says indices were left over.
fn triangulate(mode: gltf::mesh::Mode, indices: &[u32]) -> (Vec<[u32; 3]>, bool) {
    use gltf::mesh::Mode;
    let n = indices.len();
    match mode {
        Mode::TriangleStrip => (
            (0..n.saturating_sub(2))
                .map(|i| {
                    if i % 2 == 0 {
                        [indices[i], indices[i + 1], indices[i + 2]]
                    } else {
                        [indices[i], indices[i + 2], indices[i + 1]]
                    }
                })
                .collect(),
            n > 0 && n < 3,
        ),
        Mode::TriangleFan => (
            (0..n.saturating_sub(2))
                .map(|i| [indices[i + 1], indices[i + 2], indices[0]])
                .collect(),
            n > 0 && n < 3,
        ),
        _ => (
            indices
                .chunks_exact(3)
                .map(|t| [t[0], t[1], t[2]])
                .collect(),
            !n.is_multiple_of(3),
        ),
    }
}

/// Reads a vertex attribute of `N` components as floats: 32-bit floats as they are, and the
/// integer types `KHR_mesh_quantization` allows (8- and 16-bit, signed or not), normalised to
/// [0, 1] or [−1, 1] when the accessor says `normalized` (signed values by max(c / (2ᵇ⁻¹ − 1),
/// −1), as the spec's decoding reads) and taken as integers otherwise (a node transform then
/// dequantises them). `None` when the primitive lacks the attribute.
fn read_vectors<'a, const N: usize>(
    accessor: Option<gltf::Accessor<'a>>,
    get: &(impl Fn(gltf::Buffer<'a>) -> Option<&'a [u8]> + Clone),
    what: &str,
    label: &str,
) -> Result<Option<Vec<[f32; N]>>, String>
where
    [f32; N]: gltf::accessor::Item,
    [i8; N]: gltf::accessor::Item,
    [u8; N]: gltf::accessor::Item,
    [i16; N]: gltf::accessor::Item,
    [u16; N]: gltf::accessor::Item,
{
    use gltf::accessor::{DataType, Dimensions, Iter};
    let Some(a) = accessor else {
        return Ok(None);
    };
    let expected = match N {
        2 => Dimensions::Vec2,
        3 => Dimensions::Vec3,
        _ => Dimensions::Vec4,
    };
    if a.dimensions() != expected {
        return Err(format!(
            "{label}: {what} accessor {} is {:?}; expected {expected:?}",
            a.index(),
            a.dimensions()
        ));
    }
    let normalized = a.normalized();
    let out_of_range = || {
        format!(
            "{label}: {what} accessor {} reads past the end of its buffer",
            a.index()
        )
    };
    fn convert<T: Copy, const N: usize>(
        items: impl Iterator<Item = [T; N]>,
        f: impl Fn(T) -> f32,
    ) -> Vec<[f32; N]> {
        items.map(|v| v.map(&f)).collect()
    }
    let scale = |max: f32, signed: bool| {
        move |c: f32| {
            if !normalized {
                c
            } else if signed {
                (c / max).max(-1.0)
            } else {
                c / max
            }
        }
    };
    // One integer type of KHR_mesh_quantization: read, then normalised by `max` if the
    // accessor says so (signed values clamp at −1, as the glTF spec's decoding rule reads).
    macro_rules! quantized {
        ($t:ty, $max:expr, $signed:expr) => {{
            let f = scale($max, $signed);
            convert(
                Iter::<[$t; N]>::new(a.clone(), get.clone()).ok_or_else(out_of_range)?,
                |c| f(c as f32),
            )
        }};
    }
    let values = match a.data_type() {
        DataType::F32 => Iter::<[f32; N]>::new(a.clone(), get.clone())
            .ok_or_else(out_of_range)?
            .collect(),
        DataType::I8 => quantized!(i8, 127.0, true),
        DataType::U8 => quantized!(u8, 255.0, false),
        DataType::I16 => quantized!(i16, 32767.0, true),
        DataType::U16 => quantized!(u16, 65535.0, false),
        DataType::U32 => {
            return Err(format!(
                "{label}: {what} accessor {} has 32-bit unsigned integers; vertex attributes \
                 may be floats or (KHR_mesh_quantization) 8- or 16-bit integers",
                a.index()
            ));
        }
    };
    Ok(Some(values))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-triangle glTF whose buffer is the external file `uri`, `byte_length` long.
    fn external_buffer_gltf(uri: &str, byte_length: usize) -> String {
        format!(
            r#"{{"asset": {{"version": "2.0"}},
  "scenes": [{{"nodes": [0]}}], "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}],
  "buffers": [{{"byteLength": {byte_length}, "uri": "{uri}"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": 36}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}}]}}"#
        )
    }

    /// Faults of the file itself and of its external buffers come back as their own variants,
    /// carrying the glTF's path, the buffer's index and URI and the file it resolved to; the
    /// text is the one-line message users see.
    #[test]
    fn load_errors_are_typed_and_name_the_files() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("scene");
        std::fs::create_dir(&dir).unwrap();
        let scene = dir.join("s.gltf");

        // A buffer file that is not there.
        std::fs::write(&scene, external_buffer_gltf("gone.bin", 36)).unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert_eq!(e.path, scene);
        match &e.kind {
            LoadErrorKind::Buffer {
                index: 0,
                uri,
                source: BufferError::Read { file, source },
            } => {
                assert_eq!(uri, "gone.bin");
                assert_eq!(file, &dir.join("gone.bin"));
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("a missing buffer file gave {other:?}"),
        }
        let text = e.to_string();
        assert!(
            text.starts_with(&format!(
                "{}: buffer 0 ('gone.bin'): cannot read ",
                scene.display()
            )) && text.contains("gone.bin"),
            "{text}"
        );

        // A buffer file shorter than its byteLength.
        std::fs::write(dir.join("short.bin"), [0u8; 12]).unwrap();
        std::fs::write(&scene, external_buffer_gltf("short.bin", 36)).unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert!(
            matches!(&e.kind, LoadErrorKind::ShortBuffer { index: 0, uri: Some(u), len: 12, byte_length: 36 } if u == "short.bin"),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .ends_with("buffer 0 ('short.bin'): holds 12 bytes but its byteLength is 36"),
            "{e}"
        );

        // A buffer outside the glTF's folder, and a URI scheme that is not a file.
        std::fs::write(&scene, external_buffer_gltf("../outside.bin", 36)).unwrap();
        std::fs::write(root.path().join("outside.bin"), [0u8; 36]).unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert!(
            matches!(&e.kind, LoadErrorKind::Buffer { source: BufferError::OutsideFolder { folder, .. }, .. } if *folder == dir),
            "{e:?}"
        );
        let allowed = LoadOptions {
            allow_external_paths: true,
            ..LoadOptions::default()
        };
        assert!(load(&scene, &allowed).is_ok());
        std::fs::write(
            &scene,
            external_buffer_gltf("https://example.com/a.bin", 36),
        )
        .unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert!(
            matches!(
                &e.kind,
                LoadErrorKind::Buffer {
                    source: BufferError::Scheme,
                    ..
                }
            ),
            "{e:?}"
        );

        // The glTF itself missing, not JSON, or requiring an unknown extension.
        let e = load(&dir.join("none.gltf"), &LoadOptions::default()).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::Read(_)), "{e:?}");
        std::fs::write(&scene, "{ not json").unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert!(matches!(e.kind, LoadErrorKind::NotGltf(_)), "{e:?}");
        assert!(e.to_string().contains("not a valid glTF 2.0 file"), "{e}");
        std::fs::write(
            &scene,
            r#"{"asset": {"version": "2.0"}, "extensionsUsed": ["EXT_magic"], "extensionsRequired": ["EXT_magic"]}"#,
        )
        .unwrap();
        let e = load(&scene, &LoadOptions::default()).unwrap_err();
        assert!(
            matches!(&e.kind, LoadErrorKind::UnsupportedExtensions(x) if x == &["EXT_magic".to_string()]),
            "{e:?}"
        );
    }

    /// Four quads' worth of vertices in one POSITION accessor, indexed by four primitives (as
    /// exporters write one buffer per mesh), under two nodes with different transforms.
    #[test]
    fn primitives_that_share_an_accessor_share_its_vertices() {
        let dir = tempfile::tempdir().unwrap();
        let mut bin = Vec::new();
        for q in 0..4 {
            for (x, y) in [(0.0f32, 0.0f32), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
                for f in [x + 2.0 * q as f32, y, 0.0] {
                    bin.extend(f.to_le_bytes());
                }
            }
        }
        let positions_len = bin.len();
        for q in 0..4u16 {
            for i in [0u16, 1, 2, 0, 2, 3] {
                bin.extend((4 * q + i).to_le_bytes());
            }
        }
        std::fs::write(dir.path().join("quads.bin"), &bin).unwrap();
        let primitives: Vec<String> = (0..4)
            .map(|q| {
                format!(
                    r#"{{"attributes": {{"POSITION": 0}}, "indices": {}}}"#,
                    q + 1
                )
            })
            .collect();
        let index_accessors: Vec<String> = (0..4)
            .map(|q| {
                format!(
                    r#"{{"bufferView": 1, "byteOffset": {}, "componentType": 5123, "count": 6, "type": "SCALAR"}}"#,
                    12 * q
                )
            })
            .collect();
        let text = format!(
            r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0, 1]}}],
  "nodes": [{{"mesh": 0}}, {{"mesh": 0, "translation": [0, 0, 5]}}],
  "meshes": [{{"primitives": [{}]}}],
  "buffers": [{{"byteLength": {}, "uri": "quads.bin"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": {positions_len}}},
                  {{"buffer": 0, "byteOffset": {positions_len}, "byteLength": 48}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 16, "type": "VEC3",
                  "min": [0, 0, 0], "max": [7, 1, 0]}}, {}]}}"#,
            primitives.join(", "),
            bin.len(),
            index_accessors.join(", ")
        );
        let path = dir.path().join("quads.gltf");
        std::fs::write(&path, text).unwrap();
        let scene = load(&path, &LoadOptions::default()).unwrap();
        // 16 vertices per node, not 16 per primitive; every triangle kept.
        assert_eq!(scene.mesh.positions.len(), 32);
        assert_eq!(scene.mesh.triangles.len(), 16);
        // Each node's triangles index its own copy, each primitive its own quad.
        let first_copy = |t: &Triangle| t.v.iter().all(|&i| i < 16);
        assert_eq!(
            scene
                .mesh
                .triangles
                .iter()
                .filter(|t| first_copy(t))
                .count(),
            8
        );
        let mut quads: Vec<u32> = scene.mesh.triangles.iter().map(|t| t.v[0] / 4).collect();
        quads.dedup();
        assert_eq!(quads, (0..8).collect::<Vec<u32>>());
    }
}
