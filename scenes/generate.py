#!/usr/bin/env python3
"""Generate lodestar's bundled demo scenes.

Usage:  python3 scenes/generate.py        (from anywhere; output goes next to this file)

Only the Python 3.11 standard library is used (json, struct, zlib, base64, math).
The output is deterministic: running the script twice produces byte-identical files
(no timestamps, no randomness, fixed dict order, fixed zlib level).

Scenes written (each NAME gets NAME.gltf + NAME.toml, plus the extra files noted):

  cornell    copied verbatim from ../shared/scenes/cornell/cornell.gltf (README default)
  materials  metals / plastic / smooth + rough glass under a one-sided area light
  envmap     lit only by a procedural equirectangular HDR sky (sky.exr)
  textured   colour, normal, metallic-roughness and alpha-MASK textures; external
             textured.bin + textured_*.png, and the same scene as a binary textured.glb
  punctual   KHR_lights_punctual point + spot + directional lights only

Renderer conventions followed (see the lodestar README):
  * Lambertian surface  = metallicFactor 0, roughnessFactor 1, KHR_materials_specular
    specularFactor 0.  Everything else is glTF metallic-roughness (F0 = 0.04 dielectric).
  * Emission = emissiveFactor * KHR_materials_emissive_strength, in radiance units
    (W/sr/m^2).  emissiveFactor is kept in [0,1] (max component 1) and the magnitude
    goes into emissiveStrength.  Lights are doubleSided:false, i.e. they emit only from
    the front face (the side the CCW winding normal points to).
  * Glass = KHR_materials_transmission (transmissionFactor 1) + KHR_materials_ior.
  * Punctual light intensities are photometric (cd, lux) and the renderer converts
    with  W = lm / 683,  so every intensity below is written as 683 * (radiometric value).
  * Y up, right-handed, cameras and spot/directional lights look down local -Z.
  * All non-emissive materials are doubleSided:true (like the shared Cornell box), so
    back faces are never culled (needed for the insides of glass spheres, the leaf quad).
  * extensionsUsed is derived automatically from the document; extensionsRequired is
    never written.

Every generated glTF/GLB is re-read and checked by validate_gltf() below (buffer
lengths, 4-byte aligned bufferViews, accessor bounds/alignment, POSITION min/max equal
to the stored float32 data, indices in range, unit normals, CCW winding agreeing with the
normals, texture/material/node references, camera present, extensions declared), the
PNGs and the EXR are re-parsed, and the camera framing of each scene is checked.
"""

import base64
import json
import math
import struct
import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE

# glTF enums
FLOAT, U16, U32 = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
REPEAT, CLAMP = 10497, 33071
LINEAR, LINEAR_MIPMAP_LINEAR = 9729, 9987

WATTS_PER_LUMEN = 1.0 / 683.0  # renderer's photometric -> radiometric conversion


# ----------------------------------------------------------------------------
# small vector / quaternion helpers
# ----------------------------------------------------------------------------

def add(a, b): return tuple(x + y for x, y in zip(a, b))
def sub(a, b): return tuple(x - y for x, y in zip(a, b))
def mul(a, s): return tuple(x * s for x in a)
def dot(a, b): return sum(x * y for x, y in zip(a, b))
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
def length(a): return math.sqrt(dot(a, a))
def normalize(a):
    n = length(a)
    return tuple(x / n for x in a)


def quat_axis_angle(axis, angle):
    """Quaternion [x, y, z, w] rotating by `angle` radians about `axis`."""
    ax = normalize(axis)
    s = math.sin(angle / 2)
    return (ax[0] * s, ax[1] * s, ax[2] * s, math.cos(angle / 2))


def quat_mul(a, b):
    """Hamilton product a*b (apply b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_rotate(q, v):
    """Rotate vector v by unit quaternion q."""
    x, y, z, w = q
    u = (x, y, z)
    t = mul(cross(u, v), 2.0)
    return add(add(v, mul(t, w)), cross(u, t))


def quat_from_matrix(cx, cy, cz):
    """Unit quaternion of the rotation matrix whose columns are cx, cy, cz."""
    m00, m10, m20 = cx
    m01, m11, m21 = cy
    m02, m12, m22 = cz
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    if q[3] < 0:  # canonical sign
        q = tuple(-c for c in q)
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def look_at(eye, target, up=(0.0, 1.0, 0.0)):
    """Rotation quaternion for a node at `eye` whose local -Z points at `target`
    (glTF cameras and spot/directional lights look down -Z, local +Y is 'up')."""
    f = normalize(sub(target, eye))      # forward = -Z
    z = mul(f, -1.0)
    if abs(dot(normalize(up), f)) > 0.999:  # looking straight up/down: pick another up
        up = (0.0, 0.0, -1.0)
    x = normalize(cross(up, z))
    y = cross(z, x)
    return quat_from_matrix(x, y, z)


def rnd(v, nd=7):
    """Round floats (or lists of floats) for tidy JSON."""
    if isinstance(v, (list, tuple)):
        return [rnd(c, nd) for c in v]
    r = round(float(v), nd)
    return 0.0 if r == 0 else r


def f32(x):
    return struct.unpack('<f', struct.pack('<f', x))[0]


def short_f32(x):
    """Shortest decimal that parses back to the same float32 (for accessor min/max)."""
    v = f32(x)
    if v == 0:
        return 0.0
    for p in range(1, 10):
        s = float('%.*g' % (p, v))
        if f32(s) == v:
            return s
    return v


def smoothstep(e0, e1, x):
    t = min(1.0, max(0.0, (x - e0) / (e1 - e0)))
    return t * t * (3 - 2 * t)


def lerp(a, b, t):
    return tuple(x + (y - x) * t for x, y in zip(a, b))


def hash01(*ints):
    """Deterministic integer hash -> [0,1)."""
    h = 2166136261
    for i in ints:
        h = ((h ^ (i & 0xffffffff)) * 16777619) & 0xffffffff
        h ^= h >> 13
        h = (h * 0x5bd1e995) & 0xffffffff
        h ^= h >> 15
    return h / 4294967296.0


# ----------------------------------------------------------------------------
# meshes: dict(pos=[(x,y,z)], nrm=[(x,y,z)], uv=[(u,v)] or None, idx=[int])
# ----------------------------------------------------------------------------

def quad(center, u, v, uv_scale=(1.0, 1.0)):
    """Rectangle center +- u +- v.  The normal is normalize(u x v) and the two
    triangles are CCW seen from that side.  Texture: u axis -> +U, v axis -> up
    in the image (glTF UV origin is the top-left corner)."""
    n = normalize(cross(u, v))
    p = [sub(sub(center, u), v), sub(add(center, u), v),
         add(add(center, u), v), add(sub(center, u), v)]
    su, sv = uv_scale
    uv = [(0.0, sv), (su, sv), (su, 0.0), (0.0, 0.0)]
    return dict(pos=p, nrm=[n] * 4, uv=uv, idx=[0, 1, 2, 0, 2, 3])


def merge(*meshes):
    out = dict(pos=[], nrm=[], uv=[], idx=[])
    for m in meshes:
        base = len(out['pos'])
        out['pos'] += m['pos']
        out['nrm'] += m['nrm']
        out['uv'] += m['uv']
        out['idx'] += [base + i for i in m['idx']]
    return out


def box(size=(1.0, 1.0, 1.0)):
    """Axis-aligned box centred at the origin, 24 vertices with flat normals."""
    hx, hy, hz = (s / 2 for s in size)
    X, Y, Z = (hx, 0, 0), (0, hy, 0), (0, 0, hz)
    neg = lambda a: mul(a, -1.0)
    faces = [
        quad(Z, X, Y),            # +Z
        quad(neg(Z), neg(X), Y),  # -Z
        quad(X, neg(Z), Y),       # +X
        quad(neg(X), Z, Y),       # -X
        quad(Y, X, neg(Z)),       # +Y
        quad(neg(Y), X, Z),       # -Y
    ]
    return merge(*faces)


def uv_sphere(radius=1.0, segments=32, rings=16):
    """UV sphere with analytic smooth normals.  Vertex (i, j): theta = pi*i/rings
    from +Y, phi = 2*pi*j/segments from +Z towards +X; UV = (j/segments, i/rings).
    The seam column is duplicated; pole caps use one triangle per segment."""
    pos, nrm, uv, idx = [], [], [], []
    for i in range(rings + 1):
        th = math.pi * i / rings
        for j in range(segments + 1):
            ph = 2 * math.pi * j / segments
            d = (math.sin(th) * math.sin(ph), math.cos(th), math.sin(th) * math.cos(ph))
            if i == 0 or i == rings:
                d = (0.0, math.cos(th), 0.0)
            pos.append(mul(d, radius))
            nrm.append(d)
            uv.append((j / segments, i / rings))
    row = segments + 1
    for i in range(rings):
        for j in range(segments):
            a, b = i * row + j, i * row + j + 1
            c, d = (i + 1) * row + j, (i + 1) * row + j + 1
            if i != rings - 1:
                idx += [a, c, d]
            if i != 0:
                idx += [a, d, b]
    return dict(pos=pos, nrm=nrm, uv=uv, idx=idx)


def torus(major=0.45, minor=0.15, nu=48, nv=24):
    """Torus around the +Y axis (ring in the XZ plane), analytic normals."""
    pos, nrm, uv, idx = [], [], [], []
    for i in range(nu + 1):
        ph = 2 * math.pi * i / nu
        for j in range(nv + 1):
            ps = 2 * math.pi * j / nv
            n = (math.cos(ps) * math.cos(ph), math.sin(ps), math.cos(ps) * math.sin(ph))
            r = major + minor * math.cos(ps)
            pos.append((r * math.cos(ph), minor * math.sin(ps), r * math.sin(ph)))
            nrm.append(n)
            uv.append((i / nu, j / nv))
    row = nv + 1
    for i in range(nu):
        for j in range(nv):
            a, b = i * row + j, i * row + j + 1
            c, d = (i + 1) * row + j, (i + 1) * row + j + 1
            idx += [a, b, d, a, d, c]
    return dict(pos=pos, nrm=nrm, uv=uv, idx=idx)


def disc(radius, segments=64, y=0.0):
    """Horizontal disc facing +Y (centre vertex + ring)."""
    pos, nrm, uv, idx = [(0.0, y, 0.0)], [(0.0, 1.0, 0.0)], [(0.5, 0.5)], []
    for k in range(segments):
        a = 2 * math.pi * k / segments
        pos.append((radius * math.cos(a), y, radius * math.sin(a)))
        nrm.append((0.0, 1.0, 0.0))
        uv.append((0.5 + 0.5 * math.cos(a), 0.5 + 0.5 * math.sin(a)))
    for k in range(segments):
        idx += [0, 1 + (k + 1) % segments, 1 + k]
    return dict(pos=pos, nrm=nrm, uv=uv, idx=idx)


def studio_sweep(half_width=6.0, z_front=4.5, z_bend=-2.0, bend_radius=1.2,
                 height=5.0, arc_segments=16):
    """'Cyclorama' backdrop: floor (y=0) from z_front back to z_bend, a quarter
    cylinder bend of radius bend_radius, then a vertical back wall up to `height`.
    Smooth normals along the bend (+Y on the floor, +Z on the wall)."""
    prof = [((0.0, z_front), (1.0, 0.0))]  # ((y, z), (ny, nz))
    cy, cz = bend_radius, z_bend
    for k in range(arc_segments + 1):
        a = 0.5 * math.pi * k / arc_segments
        prof.append(((cy - bend_radius * math.cos(a), cz - bend_radius * math.sin(a)),
                     (math.cos(a), math.sin(a))))
    prof.append(((height, z_bend - bend_radius), (0.0, 1.0)))
    pos, nrm, uv, idx = [], [], [], []
    for k, ((y, z), (ny, nz)) in enumerate(prof):
        for x in (-half_width, half_width):
            pos.append((x, y, z))
            nrm.append((0.0, ny, nz))
            uv.append((0.5 + x / (2 * half_width), 1.0 - k / (len(prof) - 1)))
    for k in range(len(prof) - 1):
        a0, a1, b0, b1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
        idx += [a0, a1, b1, a0, b1, b0]
    return dict(pos=pos, nrm=nrm, uv=uv, idx=idx)


# ----------------------------------------------------------------------------
# materials
# ----------------------------------------------------------------------------

def lambert(name, color):
    return {"name": name, "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": rnd(list(color) + [1.0]),
                                     "metallicFactor": 0.0, "roughnessFactor": 1.0},
            "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}}


def pbr(name, color, metallic, roughness):
    """Standard metallic-roughness (diffuse + GGX, default specular F0 0.04)."""
    return {"name": name, "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": rnd(list(color) + [1.0]),
                                     "metallicFactor": float(metallic),
                                     "roughnessFactor": float(roughness)}}


def glass(name, roughness, ior=1.5):
    m = pbr(name, (1.0, 1.0, 1.0), 0.0, roughness)
    m["extensions"] = {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                       "KHR_materials_ior": {"ior": ior}}
    return m


def emitter(name, radiance):
    """One-sided (front face only) emitter of the given RGB radiance (W/sr/m^2);
    black Lambertian otherwise."""
    s = max(radiance)
    m = lambert(name, (0.0, 0.0, 0.0))
    m["doubleSided"] = False
    m["emissiveFactor"] = rnd([c / s for c in radiance])
    m["extensions"]["KHR_materials_emissive_strength"] = {"emissiveStrength": rnd(s, 4)}
    return m


# ----------------------------------------------------------------------------
# glTF document builder
# ----------------------------------------------------------------------------

class Gltf:
    """Accumulates one binary buffer and a glTF JSON document.

    mode: 'datauri'  -> buffer embedded as base64 data URI
          'external' -> buffer written to `bin_name` next to the .gltf, images as files
          'glb'      -> binary glTF, images embedded as bufferViews
    """

    def __init__(self, mode='datauri', bin_name=None, index_type=U32):
        self.mode, self.bin_name, self.index_type = mode, bin_name, index_type
        self.bin = bytearray()
        self.files = {}  # extra files to write (name -> bytes), external mode
        self.d = {"asset": {"version": "2.0", "generator": "lodestar scenes/generate.py"},
                  "scene": 0, "scenes": [{"nodes": []}], "nodes": [], "cameras": [],
                  "meshes": [], "materials": [], "textures": [], "images": [],
                  "samplers": [], "accessors": [], "bufferViews": [], "buffers": []}
        self.lights = []
        self.geo_cache = {}

    def _push(self, key, obj):
        self.d[key].append(obj)
        return len(self.d[key]) - 1

    def view(self, data, target=None):
        while len(self.bin) % 4:
            self.bin.append(0)
        bv = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        self.bin += data
        return self._push("bufferViews", bv)

    def accessor(self, rows, ctype, atype, target, minmax=False):
        flat = [c for r in rows for c in (r if isinstance(r, tuple) else (r,))]
        fmt = {FLOAT: 'f', U16: 'H', U32: 'I'}[ctype]
        data = struct.pack('<%d%s' % (len(flat), fmt), *flat)
        acc = {"bufferView": self.view(data, target), "componentType": ctype,
               "count": len(rows), "type": atype}
        if minmax:
            n = len(rows[0])
            acc["min"] = [short_f32(min(f32(r[k]) for r in rows)) for k in range(n)]
            acc["max"] = [short_f32(max(f32(r[k]) for r in rows)) for k in range(n)]
        return self._push("accessors", acc)

    def geometry(self, key, mesh, uv=False):
        """Accessors for a mesh (cached under `key` so meshes can share them)."""
        if key in self.geo_cache:
            return self.geo_cache[key]
        attrs = {"POSITION": self.accessor(mesh['pos'], FLOAT, "VEC3", ARRAY_BUFFER, True),
                 "NORMAL": self.accessor(mesh['nrm'], FLOAT, "VEC3", ARRAY_BUFFER)}
        if uv:
            attrs["TEXCOORD_0"] = self.accessor(mesh['uv'], FLOAT, "VEC2", ARRAY_BUFFER)
        it = self.index_type if len(mesh['pos']) <= 65535 else U32
        ind = self.accessor(mesh['idx'], it, "SCALAR", ELEMENT_ARRAY_BUFFER)
        self.geo_cache[key] = (attrs, ind)
        return attrs, ind

    def material(self, m):
        return self._push("materials", m)

    def mesh(self, name, prims):
        """prims: list of ((attrs, indices), material_index)."""
        return self._push("meshes", {"name": name, "primitives": [
            {"attributes": dict(g[0]), "indices": g[1], "material": mat, "mode": 4}
            for g, mat in prims]})

    def node(self, name, mesh=None, camera=None, light=None, translation=None,
             rotation=None, scale=None, root=True):
        n = {"name": name}
        if mesh is not None:
            n["mesh"] = mesh
        if camera is not None:
            n["camera"] = camera
        if light is not None:
            n["extensions"] = {"KHR_lights_punctual": {"light": light}}
        if translation is not None:
            n["translation"] = rnd(translation)
        if rotation is not None:
            n["rotation"] = rnd(rotation, 9)
        if scale is not None:
            n["scale"] = rnd(scale)
        i = self._push("nodes", n)
        if root:
            self.d["scenes"][0]["nodes"].append(i)
        return i

    def camera(self, name, eye, target, yfov, aspect):
        c = self._push("cameras", {"name": name, "type": "perspective", "perspective": {
            "yfov": rnd(yfov), "aspectRatio": rnd(aspect), "znear": 0.01}})
        return self.node(name, camera=c, translation=eye, rotation=look_at(eye, target))

    def light(self, node_name, light, translation=None, rotation=None):
        self.lights.append(light)
        return self.node(node_name, light=len(self.lights) - 1,
                         translation=translation, rotation=rotation)

    def sampler(self, wrap):
        return self._push("samplers", {"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR,
                                       "wrapS": wrap, "wrapT": wrap})

    def image(self, name, png):
        if self.mode == 'glb':
            return self._push("images", {"name": name, "bufferView": self.view(png),
                                         "mimeType": "image/png"})
        self.files[name] = png
        return self._push("images", {"name": name, "uri": name})

    def texture(self, image, sampler):
        return self._push("textures", {"source": image, "sampler": sampler})

    def finish(self):
        """Return (json_dict, bin_bytes)."""
        while len(self.bin) % 4:
            self.bin.append(0)
        buf = {"byteLength": len(self.bin)}
        if self.mode == 'datauri':
            buf["uri"] = "data:application/octet-stream;base64," + \
                base64.b64encode(bytes(self.bin)).decode('ascii')
        elif self.mode == 'external':
            buf["uri"] = self.bin_name
            self.files[self.bin_name] = bytes(self.bin)
        self.d["buffers"] = [buf]
        if self.lights:
            self.d["extensions"] = {"KHR_lights_punctual": {"lights": self.lights}}
        exts = sorted(collect_extensions(self.d))
        order = ["asset", "extensionsUsed", "scene", "scenes", "nodes", "cameras", "meshes",
                 "materials", "textures", "images", "samplers", "accessors", "bufferViews",
                 "buffers", "extensions"]
        src = dict(self.d, extensionsUsed=exts)
        out = {k: src[k] for k in order if k in src and src[k] != []}
        return out, bytes(self.bin)


def collect_extensions(obj, acc=None):
    acc = set() if acc is None else acc
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "extensions" and isinstance(v, dict):
                acc.update(v.keys())
            collect_extensions(v, acc)
    elif isinstance(obj, list):
        for v in obj:
            collect_extensions(v, acc)
    return acc


def dump_json(doc):
    return (json.dumps(doc, indent=1, ensure_ascii=True) + "\n").encode('utf-8')


def glb_bytes(doc, binary):
    js = json.dumps(doc, separators=(',', ':')).encode('utf-8')
    js += b' ' * (-len(js) % 4)
    binary = binary + b'\0' * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack('<4sII', b'glTF', 2, total)
            + struct.pack('<II', len(js), 0x4E4F534A) + js
            + struct.pack('<II', len(binary), 0x004E4942) + binary)


def write(name, data):
    (OUT / name).write_bytes(data)
    WRITTEN.append(name)


WRITTEN = []


def write_gltf(name, g):
    doc, binary = g.finish()
    if g.mode == 'glb':
        write(name, glb_bytes(doc, binary))
    else:
        write(name, dump_json(doc))
        for fname, data in sorted(g.files.items()):
            write(fname, data)


def write_toml(name, comment, gltf_file, width, height, spp, environment=None):
    lines = ["# " + comment, "", "[scene]", 'file = "%s"' % gltf_file, "",
             "[render]", "width = %d" % width, "height = %d" % height, "spp = %d" % spp, ""]
    if environment:
        lines.append("[environment]")
        for k, v in environment.items():
            if isinstance(v, str):
                lines.append('%s = "%s"' % (k, v))
            elif isinstance(v, (list, tuple)):
                lines.append('%s = [%s]' % (k, ", ".join(repr(float(c)) for c in v)))
            else:
                lines.append('%s = %r' % (k, float(v)))
        lines.append("")
    lines += ["[output]", 'file = "%s.exr"' % name]
    write(name + ".toml", ("\n".join(lines) + "\n").encode('utf-8'))


# ----------------------------------------------------------------------------
# PNG encoder (8-bit RGB / RGBA, adaptive scanline filters, zlib level 9)
# ----------------------------------------------------------------------------

def _png_chunk(kind, data):
    return (struct.pack('>I', len(data)) + kind + data
            + struct.pack('>I', zlib.crc32(kind + data) & 0xffffffff))


def png_encode(width, height, channels, pixels):
    """pixels: bytes/bytearray of height*width*channels samples, top row first."""
    assert channels in (3, 4) and len(pixels) == width * height * channels
    stride = width * channels
    raw = bytearray()
    prev = bytes(stride)
    for y in range(height):
        cur = pixels[y * stride:(y + 1) * stride]
        best = None
        for ftype in range(5):
            out = bytearray(stride)
            for i in range(stride):
                a = cur[i - channels] if i >= channels else 0
                b = prev[i]
                c = prev[i - channels] if i >= channels else 0
                if ftype == 0:
                    pred = 0
                elif ftype == 1:
                    pred = a
                elif ftype == 2:
                    pred = b
                elif ftype == 3:
                    pred = (a + b) >> 1
                else:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                out[i] = (cur[i] - pred) & 0xff
            cost = sum(v if v < 128 else 256 - v for v in out)
            if best is None or cost < best[0]:
                best = (cost, ftype, out)
        raw.append(best[1])
        raw += best[2]
        prev = cur
    ihdr = struct.pack('>IIBBBBB', width, height, 8, 2 if channels == 3 else 6, 0, 0, 0)
    return (b'\x89PNG\r\n\x1a\n' + _png_chunk(b'IHDR', ihdr)
            + _png_chunk(b'IDAT', zlib.compress(bytes(raw), 9)) + _png_chunk(b'IEND', b''))


def check_png(data):
    """Parse a PNG: signature, chunk CRCs, IHDR, IDAT size and filter bytes."""
    assert data[:8] == b'\x89PNG\r\n\x1a\n', "bad PNG signature"
    pos, idat, ihdr = 8, b'', None
    while pos < len(data):
        n, = struct.unpack('>I', data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        crc, = struct.unpack('>I', data[pos + 8 + n:pos + 12 + n])
        assert crc == zlib.crc32(kind + body) & 0xffffffff, "bad PNG CRC"
        if kind == b'IHDR':
            ihdr = struct.unpack('>IIBBBBB', body)
        elif kind == b'IDAT':
            idat += body
        pos += 12 + n
        if kind == b'IEND':
            break
    w, h, depth, ctype = ihdr[:4]
    ch = {2: 3, 6: 4}[ctype]
    raw = zlib.decompress(idat)
    assert depth == 8 and len(raw) == h * (1 + w * ch), "bad PNG data size"
    assert all(raw[y * (1 + w * ch)] <= 4 for y in range(h)), "bad PNG filter"
    return w, h, ch


# ----------------------------------------------------------------------------
# OpenEXR writer: single-part scanline, NO_COMPRESSION, FLOAT B,G,R
# ----------------------------------------------------------------------------

def _exr_attr(name, kind, value):
    return name.encode() + b'\0' + kind.encode() + b'\0' + struct.pack('<i', len(value)) + value


def exr_encode(width, height, rgb_rows):
    """rgb_rows[y][x] = (r, g, b) linear floats, row 0 = top of the image.

    Layout: magic 20000630 (0x762f3101) | version 2, flags 0 | header attributes
    (alphabetical) terminated by a 0 byte | line offset table (height x u64, absolute
    file offsets) | one block per scanline: i32 y, i32 byte count (= width*3*4), then
    the B row, the G row, the R row (channels are stored in the alphabetical order
    they are listed in the 'channels' attribute), all little-endian float32.
    """
    chl = b''
    for c in "BGR":
        chl += c.encode() + b'\0' + struct.pack('<iB3xii', 2, 0, 1, 1)  # FLOAT, pLinear 0
    chl += b'\0'
    box = struct.pack('<iiii', 0, 0, width - 1, height - 1)
    header = (struct.pack('<Ii', 20000630, 2)
              + _exr_attr("channels", "chlist", chl)
              + _exr_attr("compression", "compression", b'\0')
              + _exr_attr("dataWindow", "box2i", box)
              + _exr_attr("displayWindow", "box2i", box)
              + _exr_attr("lineOrder", "lineOrder", b'\0')
              + _exr_attr("pixelAspectRatio", "float", struct.pack('<f', 1.0))
              + _exr_attr("screenWindowCenter", "v2f", struct.pack('<ff', 0.0, 0.0))
              + _exr_attr("screenWindowWidth", "float", struct.pack('<f', 1.0))
              + b'\0')
    block_size = 8 + width * 3 * 4
    first = len(header) + 8 * height
    offsets = b''.join(struct.pack('<Q', first + y * block_size) for y in range(height))
    blocks = bytearray()
    for y, row in enumerate(rgb_rows):
        blocks += struct.pack('<ii', y, width * 3 * 4)
        for ci in (2, 1, 0):  # B, G, R
            blocks += struct.pack('<%df' % width, *(px[ci] for px in row))
    return header + offsets + bytes(blocks)


def check_exr(data):
    """Re-parse an EXR written by exr_encode and return (w, h, rows[y][x] = (r,g,b))."""
    magic, ver = struct.unpack('<Ii', data[:8])
    assert magic == 20000630 and ver == 2, "bad EXR magic/version"
    pos, attrs = 8, {}
    while data[pos] != 0:
        e = data.index(b'\0', pos)
        name = data[pos:e].decode()
        e2 = data.index(b'\0', e + 1)
        kind = data[e + 1:e2].decode()
        n, = struct.unpack('<i', data[e2 + 1:e2 + 5])
        attrs[name] = (kind, data[e2 + 5:e2 + 5 + n])
        pos = e2 + 5 + n
    pos += 1
    need = ["channels", "compression", "dataWindow", "displayWindow", "lineOrder",
            "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth"]
    assert sorted(attrs) == need, attrs.keys()
    assert attrs["compression"][1] == b'\0'
    x0, y0, x1, y1 = struct.unpack('<iiii', attrs["dataWindow"][1])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    chl, names, p = attrs["channels"][1], [], 0
    while chl[p] != 0:
        e = chl.index(b'\0', p)
        names.append(chl[p:e].decode())
        ptype, = struct.unpack('<i', chl[e + 1:e + 5])
        assert ptype == 2
        p = e + 17
    assert names == ["B", "G", "R"]
    offs = struct.unpack('<%dQ' % h, data[pos:pos + 8 * h])
    rows = []
    for y in range(h):
        yy, n = struct.unpack('<ii', data[offs[y]:offs[y] + 8])
        assert yy == y and n == w * 12
        vals = struct.unpack('<%df' % (3 * w), data[offs[y] + 8:offs[y] + 8 + n])
        b, g, r = vals[:w], vals[w:2 * w], vals[2 * w:]
        rows.append(list(zip(r, g, b)))
    assert offs[-1] + 8 + w * 12 == len(data)
    return w, h, rows


# ----------------------------------------------------------------------------
# glTF validator (a small subset of the Khronos validator's checks)
# ----------------------------------------------------------------------------

COMP = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
FMT = {5120: 'b', 5121: 'B', 5122: 'h', 5123: 'H', 5125: 'I', 5126: 'f'}
KNOWN_EXT = {"KHR_materials_emissive_strength", "KHR_materials_specular",
             "KHR_materials_transmission", "KHR_materials_ior", "KHR_lights_punctual"}


def load_gltf(path):
    data = path.read_bytes()
    glb_bin = None
    if data[:4] == b'glTF':
        magic, ver, total = struct.unpack('<4sII', data[:12])
        assert ver == 2 and total == len(data), "bad GLB header"
        n, kind = struct.unpack('<II', data[12:20])
        assert kind == 0x4E4F534A and n % 4 == 0
        doc = json.loads(data[20:20 + n])
        p = 20 + n
        if p < len(data):
            n2, kind2 = struct.unpack('<II', data[p:p + 8])
            assert kind2 == 0x004E4942 and n2 % 4 == 0 and p + 8 + n2 == len(data)
            glb_bin = data[p + 8:p + 8 + n2]
    else:
        doc = json.loads(data)
    buffers = []
    for i, b in enumerate(doc["buffers"]):
        uri = b.get("uri")
        if uri is None:
            assert i == 0 and glb_bin is not None, "buffer without uri outside GLB"
            assert b["byteLength"] <= len(glb_bin) <= b["byteLength"] + 3, "GLB BIN length"
            buffers.append(glb_bin[:b["byteLength"]])
            continue
        if uri.startswith("data:"):
            raw = base64.b64decode(uri.split(",", 1)[1])
        else:
            raw = (path.parent / uri).read_bytes()
        assert len(raw) == b["byteLength"], "buffer %d byteLength %d != %d" % (
            i, b["byteLength"], len(raw))
        buffers.append(raw)
    return doc, buffers


def read_accessor(doc, buffers, ai):
    acc = doc["accessors"][ai]
    bv = doc["bufferViews"][acc["bufferView"]]
    csize, nc = COMP[acc["componentType"]], NCOMP[acc["type"]]
    esize = csize * nc
    stride = bv.get("byteStride", esize)
    off = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
    assert off % csize == 0, "accessor %d misaligned" % ai
    assert acc.get("byteOffset", 0) + stride * (acc["count"] - 1) + esize <= bv["byteLength"], \
        "accessor %d overruns its bufferView" % ai
    buf = buffers[bv["buffer"]]
    out = []
    for k in range(acc["count"]):
        v = struct.unpack_from('<%d%s' % (nc, FMT[acc["componentType"]]), buf, off + k * stride)
        out.append(v if nc > 1 else v[0])
    return out


def validate_gltf(path):
    doc, buffers = load_gltf(path)
    err = []

    def need(cond, msg):
        if not cond:
            err.append(msg)

    need(doc["asset"]["version"] == "2.0", "asset.version")
    need("extensionsRequired" not in doc, "extensionsRequired present")
    used = collect_extensions(doc)
    need(set(doc.get("extensionsUsed", [])) == used,
         "extensionsUsed %s != used %s" % (doc.get("extensionsUsed"), sorted(used)))
    need(used <= KNOWN_EXT, "unknown extension %s" % (used - KNOWN_EXT))
    for k, v in doc.items():
        need(not (isinstance(v, list) and len(v) == 0), "empty array %s" % k)
    for i, bv in enumerate(doc["bufferViews"]):
        need(bv.get("byteOffset", 0) % 4 == 0, "bufferView %d byteOffset not 4-aligned" % i)
        need(bv.get("byteOffset", 0) + bv["byteLength"] <= len(buffers[bv["buffer"]]),
             "bufferView %d out of buffer" % i)
    for i, acc in enumerate(doc["accessors"]):
        need(acc["componentType"] in COMP and acc["type"] in NCOMP, "accessor %d type" % i)
    for mi, mesh in enumerate(doc["meshes"]):
        for pi, prim in enumerate(mesh["primitives"]):
            tag = "mesh %d prim %d" % (mi, pi)
            at = prim["attributes"]
            need(prim.get("mode", 4) == 4, tag + " mode")
            need("TANGENT" not in at, tag + " has TANGENT (renderer must generate them)")
            pacc = doc["accessors"][at["POSITION"]]
            pos = read_accessor(doc, buffers, at["POSITION"])
            need("min" in pacc and "max" in pacc, tag + " POSITION min/max missing")
            if "min" in pacc:
                for k in range(3):
                    need(f32(pacc["min"][k]) == min(p[k] for p in pos), tag + " min")
                    need(f32(pacc["max"][k]) == max(p[k] for p in pos), tag + " max")
            nv = len(pos)
            for name, ai in at.items():
                a = doc["accessors"][ai]
                need(a["count"] == nv, tag + " %s count" % name)
                need(a["componentType"] == FLOAT, tag + " %s not float" % name)
                need(doc["bufferViews"][a["bufferView"]].get("target") == ARRAY_BUFFER,
                     tag + " %s target" % name)
            need(at.get("TEXCOORD_0") is None or
                 doc["accessors"][at["TEXCOORD_0"]]["type"] == "VEC2", tag + " uv type")
            nrm = read_accessor(doc, buffers, at["NORMAL"]) if "NORMAL" in at else None
            if nrm:
                need(all(abs(length(n) - 1) < 1e-5 for n in nrm), tag + " normals not unit")
            iacc = doc["accessors"][prim["indices"]]
            need(iacc["componentType"] in (U16, U32), tag + " index type")
            need(iacc["type"] == "SCALAR" and iacc["count"] % 3 == 0, tag + " index count")
            need(doc["bufferViews"][iacc["bufferView"]].get("target") == ELEMENT_ARRAY_BUFFER,
                 tag + " index target")
            idx = read_accessor(doc, buffers, prim["indices"])
            need(all(0 <= i < nv for i in idx), tag + " index out of range")
            need(0 <= prim.get("material", 0) < len(doc["materials"]), tag + " material")
            if nrm:
                bad = 0
                for t in range(0, len(idx), 3):
                    a, b, c = (pos[i] for i in idx[t:t + 3])
                    fn = cross(sub(b, a), sub(c, a))
                    avg = add(add(nrm[idx[t]], nrm[idx[t + 1]]), nrm[idx[t + 2]])
                    if length(fn) == 0 or dot(fn, avg) <= 0:
                        bad += 1
                need(bad == 0, tag + " %d triangles degenerate or not CCW w.r.t. normals" % bad)
    ntex = len(doc.get("textures", []))
    for i, m in enumerate(doc["materials"]):
        pbrm = m.get("pbrMetallicRoughness", {})
        for t in (pbrm.get("baseColorTexture"), pbrm.get("metallicRoughnessTexture"),
                  m.get("normalTexture"), m.get("emissiveTexture")):
            need(t is None or 0 <= t["index"] < ntex, "material %d texture index" % i)
        need(all(0 <= c <= 1 for c in m.get("emissiveFactor", [0])), "emissiveFactor range")
        need(m.get("alphaMode", "OPAQUE") in ("OPAQUE", "MASK", "BLEND"), "alphaMode")
    for i, t in enumerate(doc.get("textures", [])):
        need(0 <= t["source"] < len(doc["images"]), "texture %d source" % i)
        need(0 <= t.get("sampler", 0) < len(doc.get("samplers", [{}])), "texture %d sampler" % i)
    for i, im in enumerate(doc.get("images", [])):
        if "uri" in im:
            data = (path.parent / im["uri"]).read_bytes()
        else:
            need(im.get("mimeType") == "image/png", "image %d mimeType" % i)
            bv = doc["bufferViews"][im["bufferView"]]
            need("target" not in bv, "image bufferView has target")
            o = bv.get("byteOffset", 0)
            data = buffers[bv["buffer"]][o:o + bv["byteLength"]]
        w, h, _ = check_png(data)
        need(w <= 256 and h <= 256, "image %d too large" % i)
    lights = doc.get("extensions", {}).get("KHR_lights_punctual", {}).get("lights", [])
    for i, l in enumerate(lights):
        need(l["type"] in ("point", "spot", "directional"), "light %d type" % i)
        if l["type"] == "spot":
            s = l["spot"]
            need(0 <= s["innerConeAngle"] < s["outerConeAngle"] <= math.pi / 2, "spot cone")
    ncam = 0
    for i, n in enumerate(doc["nodes"]):
        need(n.get("mesh", 0) < len(doc["meshes"]), "node %d mesh" % i)
        if "camera" in n:
            ncam += 1
            c = doc["cameras"][n["camera"]]
            need(c["type"] == "perspective" and c["perspective"]["yfov"] > 0 and
                 c["perspective"]["znear"] > 0, "camera %d" % n["camera"])
        if "rotation" in n:
            need(abs(length(n["rotation"]) - 1) < 1e-6, "node %d rotation not unit" % i)
        li = n.get("extensions", {}).get("KHR_lights_punctual", {}).get("light")
        need(li is None or 0 <= li < len(lights), "node %d light" % i)
    need(ncam >= 1, "no camera node")
    need(all(0 <= i < len(doc["nodes"]) for i in doc["scenes"][doc.get("scene", 0)]["nodes"]),
         "scene node index")
    if err:
        raise SystemExit("validation failed for %s:\n  %s" % (path.name, "\n  ".join(err)))
    return doc


def check_framing(doc, points):
    """Assert that world-space `points` project inside the first camera's image."""
    node = next(n for n in doc["nodes"] if "camera" in n)
    cam = doc["cameras"][node["camera"]]["perspective"]
    q, t = node["rotation"], node["translation"]
    qi = (-q[0], -q[1], -q[2], q[3])
    ty = math.tan(cam["yfov"] / 2)
    tx = ty * cam["aspectRatio"]
    for p in points:
        c = quat_rotate(qi, sub(p, t))
        assert c[2] < 0, "point %s behind the camera" % (p,)
        x, y = c[0] / -c[2] / tx, c[1] / -c[2] / ty
        assert abs(x) < 0.98 and abs(y) < 0.98, "point %s outside the frame (%.2f, %.2f)" % (
            p, x, y)


# ----------------------------------------------------------------------------
# scenes
# ----------------------------------------------------------------------------

YFOV = math.radians(40.0)
ASPECT = 4.0 / 3.0


def scene_cornell():
    """Verbatim copy of the shared Cornell box (the README default scene)."""
    candidates = [HERE.parent.parent / "shared/scenes/cornell/cornell.gltf",
                  Path("/work/shared/scenes/cornell/cornell.gltf")]
    src = next((p for p in candidates if p.is_file()), None)
    if src is not None:
        write("cornell.gltf", src.read_bytes())
    elif (OUT / "cornell.gltf").is_file():
        print("note: shared cornell.gltf not found, keeping the existing scenes/cornell.gltf")
    else:
        raise SystemExit("cornell.gltf source not found")
    write_toml("cornell", "Cornell box (open front, small one-sided ceiling light): the "
               "README default and reference scene.", "cornell.gltf", 256, 256, 64)
    validate_gltf(OUT / "cornell.gltf")


def scene_materials():
    """Row of five spheres (gold, copper, red plastic, smooth glass, rough glass) plus a
    mirror chrome ball behind them, on a Lambertian studio sweep, lit by one
    one-sided rectangular area light (and a dim constant environment in the TOML).

    Light: 2.4 m x 1.2 m quad at y = 3 facing down, radiance 10 * (1, 0.93, 0.82)
    W/sr/m^2 -> irradiance ~ L*A/d^2 ~ 3.2 W/m^2 on the floor below (floor radiance
    ~0.8 * 3.2 / pi ~ 0.8); emitted power ~ pi * L * A ~ 85 W."""
    g = Gltf('datauri', index_type=U32)
    m_floor = g.material(lambert("studio_white", (0.8, 0.8, 0.8)))
    m_light = g.material(emitter("area_light", (10.0, 9.3, 8.2)))
    spheres = [
        ("gold", pbr("gold", (1.0, 0.78, 0.34), 1.0, 0.05)),
        ("copper", pbr("rough_copper", (0.955, 0.638, 0.538), 1.0, 0.35)),
        ("plastic", pbr("red_plastic", (0.8, 0.05, 0.04), 0.0, 0.2)),
        ("glass", glass("smooth_glass", 0.0)),
        ("rough_glass", glass("rough_glass", 0.25)),
    ]
    sweep = g.geometry("sweep", studio_sweep())
    g.node("studio_sweep", mesh=g.mesh("studio_sweep", [(sweep, m_floor)]))
    light = g.geometry("light", quad((0.0, 3.0, 0.0), (1.2, 0.0, 0.0), (0.0, 0.0, 0.6)))
    g.node("area_light", mesh=g.mesh("area_light", [(light, m_light)]))
    sph = g.geometry("sphere", uv_sphere(1.0, 32, 16))
    r, spacing = 0.4, 1.1
    for k, (name, mat) in enumerate(spheres):
        x = (k - 2) * spacing
        g.node(name, mesh=g.mesh(name, [(sph, g.material(mat))]),
               translation=(x, r, 0.0), scale=(r, r, r))
    chrome = g.material(pbr("chrome_mirror", (0.95, 0.95, 0.95), 1.0, 0.0))
    g.node("chrome", mesh=g.mesh("chrome", [(sph, chrome)]),
           translation=(0.0, 0.6, -1.4), scale=(0.6, 0.6, 0.6))
    g.camera("camera", (0.0, 1.6, 5.8), (0.0, 0.5, -0.3), YFOV, ASPECT)
    write_gltf("materials.gltf", g)
    doc = validate_gltf(OUT / "materials.gltf")
    check_framing(doc, [((k - 2) * spacing + s * r, r, 0.0) for k in range(5) for s in (-1, 1)]
                  + [(0.0, 1.2, -1.4), (0.0, 0.0, 0.0)])
    write_toml("materials", "Material showcase: gold, rough copper, red plastic, smooth and "
               "rough glass spheres + a chrome mirror ball under one area light.",
               "materials.gltf", 400, 300, 64, {"color": [0.05, 0.05, 0.06]})


# --- envmap -------------------------------------------------------------------

SKY_W, SKY_H = 256, 128
SUN_ELEV = math.radians(35.0)
SUN_AZIM = math.radians(-50.0)   # measured from +Z towards +X: sun behind-left of camera
SUN_RADIUS = math.radians(3.0)
SUN_RADIANCE = (2000.0, 1900.0, 1750.0)
SUN_DIR = (math.cos(SUN_ELEV) * math.sin(SUN_AZIM), math.sin(SUN_ELEV),
           math.cos(SUN_ELEV) * math.cos(SUN_AZIM))


def equirect_dir(u, v):
    """Inverse of u = 0.5 + atan2(d.x, -d.z)/(2 pi), v = acos(d.y)/pi."""
    phi = (u - 0.5) * 2 * math.pi
    th = v * math.pi
    return (math.sin(th) * math.sin(phi), math.cos(th), -math.sin(th) * math.cos(phi))


def sky_radiance(d):
    zenith, horizon = (0.10, 0.22, 0.60), (0.80, 0.88, 1.00)
    ground = (0.09, 0.08, 0.07)
    y = d[1]
    if y >= 0:
        c = lerp(zenith, horizon, (1.0 - y) ** 3)
        c = add(c, mul((0.35, 0.38, 0.40), math.exp(-y * 25.0)))  # bright horizon band
    else:
        c = lerp(add(horizon, (0.35, 0.38, 0.40)), ground, smoothstep(0.0, 0.06, -y))
    cg = max(0.0, dot(d, SUN_DIR))
    return add(c, mul((1.0, 0.8, 0.55), 0.6 * cg ** 48))  # warm glow around the sun


def make_sky():
    rows = []
    for j in range(SKY_H):
        row = []
        for i in range(SKY_W):
            d = equirect_dir((i + 0.5) / SKY_W, (j + 0.5) / SKY_H)
            if math.acos(max(-1.0, min(1.0, dot(d, SUN_DIR)))) < SUN_RADIUS + math.radians(4):
                # supersample the sun's edge (8x8) so the disc is anti-aliased and its
                # pixel-covered area matches the true disc
                acc = (0.0, 0.0, 0.0)
                for sj in range(8):
                    for si in range(8):
                        ds = equirect_dir((i + (si + 0.5) / 8) / SKY_W, (j + (sj + 0.5) / 8) / SKY_H)
                        inside = dot(ds, SUN_DIR) > math.cos(SUN_RADIUS)
                        acc = add(acc, SUN_RADIANCE if inside else sky_radiance(ds))
                row.append(tuple(f32(c / 64) for c in acc))
            else:
                row.append(tuple(f32(c) for c in sky_radiance(d)))
        rows.append(row)
    return rows


def sky_stats(rows):
    """Irradiance on an upward-facing surface from the map and from the sun alone."""
    e_all = e_sun = 0.0
    for j, row in enumerate(rows):
        th = (j + 0.5) / SKY_H * math.pi
        dom = (2 * math.pi / SKY_W) * (math.pi / SKY_H) * math.sin(th)
        for i, px in enumerate(row):
            d = equirect_dir((i + 0.5) / SKY_W, (j + 0.5) / SKY_H)
            lum = 0.2126 * px[0] + 0.7152 * px[1] + 0.0722 * px[2]
            w = lum * max(0.0, d[1]) * dom
            e_all += w
            if lum > 50:
                e_sun += w
    return e_all, e_sun


def scene_envmap():
    """Environment-lit scene: grey ground disc, rough metal sphere, white Lambertian
    sphere and a blue glossy plastic torus, lit only by sky.exr.

    sky.exr: 256x128 equirect, blue gradient sky with a bright horizon band, dark ground
    hemisphere, sun disc of radius 3 deg at 35 deg elevation with radiance
    (2000, 1900, 1750).  Sun irradiance on the ground ~ 2000 * 0.0086 sr * sin 35 deg
    ~ 9.5 W/m^2, sky ~ 1.5 W/m^2 (printed when the script runs)."""
    rows = make_sky()
    write("sky.exr", exr_encode(SKY_W, SKY_H, rows))
    w, h, back = check_exr((OUT / "sky.exr").read_bytes())
    assert (w, h) == (SKY_W, SKY_H) and back == rows
    e_all, e_sun = sky_stats(rows)
    print("  sky.exr: irradiance on a horizontal surface %.2f W/m^2 (sun %.2f)" % (e_all, e_sun))

    g = Gltf('datauri', index_type=U32)
    m_ground = g.material(lambert("ground_grey", (0.5, 0.5, 0.5)))
    m_metal = g.material(pbr("rough_metal", (0.95, 0.93, 0.88), 1.0, 0.2))
    m_white = g.material(lambert("white_lambert", (0.8, 0.8, 0.8)))
    m_torus = g.material(pbr("blue_plastic", (0.05, 0.2, 0.75), 0.0, 0.15))
    ground = g.geometry("disc", disc(15.0, 96))
    g.node("ground", mesh=g.mesh("ground", [(ground, m_ground)]))
    sph = g.geometry("sphere", uv_sphere(1.0, 32, 16))
    g.node("metal_sphere", mesh=g.mesh("metal_sphere", [(sph, m_metal)]),
           translation=(-1.15, 0.5, 0.0), scale=(0.5, 0.5, 0.5))
    g.node("white_sphere", mesh=g.mesh("white_sphere", [(sph, m_white)]),
           translation=(0.0, 0.5, -0.7), scale=(0.5, 0.5, 0.5))
    tor = g.geometry("torus", torus(0.42, 0.15))
    # stand the torus up (ring axis +Y -> +Z) and turn it 35 degrees about +Y
    q = quat_mul(quat_axis_angle((0, 1, 0), math.radians(-35)),
                 quat_axis_angle((1, 0, 0), math.radians(90)))
    g.node("torus", mesh=g.mesh("torus", [(tor, m_torus)]),
           translation=(1.15, 0.57, 0.1), rotation=q)
    g.camera("camera", (0.0, 1.0, 4.6), (0.0, 0.5, 0.0), YFOV, ASPECT)
    write_gltf("envmap.gltf", g)
    doc = validate_gltf(OUT / "envmap.gltf")
    check_framing(doc, [(-1.65, 0.5, 0.0), (1.7, 1.0, 0.1), (0.0, 1.0, -0.7)])
    write_toml("envmap", "Image-based lighting: spheres and a torus under a procedural HDR "
               "sky with a small, very bright sun (sky.exr).", "envmap.gltf", 400, 300, 64,
               {"map": "sky.exr", "intensity": 1.0})


# --- textured -----------------------------------------------------------------

TEX = 256
CELLS = 8            # 8x8 checker / tile grid per texture
CELL = TEX // CELLS  # 32 px


def to8(x):
    return max(0, min(255, int(round(x * 255.0))))


def tex_albedo():
    """sRGB checker of cream and terracotta tiles with darker grout and a little
    per-tile variation."""
    px = bytearray()
    for y in range(TEX):
        for x in range(TEX):
            cx, cy = x // CELL, y // CELL
            lx, ly = x % CELL + 0.5, y % CELL + 0.5
            edge = min(lx, CELL - lx, ly, CELL - ly)
            var = 0.9 + 0.2 * hash01(cx, cy)
            if (cx + cy) % 2 == 0:
                c = (222, 200, 150)   # cream (becomes gold-ish metal on the cube)
            else:
                c = (176, 82, 52)     # terracotta
            c = [v * var for v in c]
            if edge < 1.5:
                c = (70, 64, 58)      # grout
            px += bytes(max(0, min(255, int(round(v)))) for v in c)
    return png_encode(TEX, TEX, 3, px)


def tile_height(x, y):
    """Height field in pixel units (periodic over the texture): bevelled tiles with a
    round dome on every terracotta tile."""
    x, y = x % TEX, y % TEX
    cx, cy = int(x // CELL), int(y // CELL)
    lx, ly = x - cx * CELL, y - cy * CELL
    edge = min(lx, CELL - lx, ly, CELL - ly)
    h = 3.0 * smoothstep(1.0, 5.0, edge)
    if (cx + cy) % 2 == 1:
        r = math.hypot(lx - CELL / 2, ly - CELL / 2)
        R = 11.0
        if r < R:
            h += 6.0 * (0.5 + 0.5 * math.cos(math.pi * r / R))
    return h


def tex_normal():
    """Tangent-space normal map, glTF convention: +X = +U (right), +Y = up in the image
    (towards smaller rows, i.e. towards -V), stored as 0.5 + 0.5*n."""
    px = bytearray()
    for y in range(TEX):
        for x in range(TEX):
            xc, yc = x + 0.5, y + 0.5
            dhdx = (tile_height(xc + 1, yc) - tile_height(xc - 1, yc)) / 2
            dhdrow = (tile_height(xc, yc + 1) - tile_height(xc, yc - 1)) / 2
            n = normalize((-dhdx, dhdrow, 1.0))   # d/d(up) = -d/d(row)
            px += bytes(to8(0.5 + 0.5 * c) for c in n)
    return png_encode(TEX, TEX, 3, px)


def tex_mr():
    """metallicRoughness: G = roughness, B = metallic (R unused = 255).  Cream tiles are
    metal with roughness rising from 0.1 (left column) to 0.6 (right column),
    terracotta tiles are dielectric with roughness 0.85, grout is rough dielectric."""
    px = bytearray()
    for y in range(TEX):
        for x in range(TEX):
            cx, cy = x // CELL, y // CELL
            lx, ly = x % CELL + 0.5, y % CELL + 0.5
            edge = min(lx, CELL - lx, ly, CELL - ly)
            if edge < 1.5:
                rough, metal = 1.0, 0.0
            elif (cx + cy) % 2 == 0:
                rough, metal = 0.1 + 0.5 * cx / (CELLS - 1), 1.0
            else:
                rough, metal = 0.85, 0.0
            px += bytes((255, to8(rough), to8(metal)))
    return png_encode(TEX, TEX, 3, px)


def tex_mask():
    """RGBA leaf cut-out: a lens-shaped leaf with a stem, veins and three holes;
    alpha is an anti-aliased coverage (cut at 0.5 by alphaMode MASK)."""
    px = bytearray()
    d0, R = 0.675, 1.125            # lens = intersection of two circles: half-height 0.9
    holes = [(0.18, 0.35, 0.09), (-0.16, -0.05, 0.11), (0.12, -0.45, 0.07)]
    aa = 1.5 / TEX                  # ~0.75 px in [-1,1] units
    for y in range(TEX):
        for x in range(TEX):
            u = (x + 0.5) / TEX * 2 - 1
            v = 1 - (y + 0.5) / TEX * 2       # +v is up in the image
            # signed distance (positive inside), approximate for the lens
            sd = min(R - math.hypot(u - d0, v), R - math.hypot(u + d0, v))
            stem = min(0.025 - abs(u), 0.98 - abs(v + 0.5)) if v < -0.8 else -1.0
            sd = max(sd, stem)
            for hx, hy, hr in holes:
                sd = min(sd, math.hypot(u - hx, v - hy) - hr)
            a = smoothstep(-aa, aa, sd)
            # colour: green with a lighter midrib and side veins
            vein = max(0.0, 1 - abs(u) / 0.02)
            side = abs(((v - abs(u) * 0.9) * 5) % 1 - 0.5)
            side = max(0.0, 1 - side / 0.06) * (abs(u) < 0.5)
            g = 0.55 + 0.15 * v
            col = (0.18 + 0.3 * vein + 0.1 * side, g + 0.25 * vein + 0.1 * side,
                   0.10 + 0.1 * vein)
            px += bytes((to8(col[0]), to8(col[1]), to8(col[2]), to8(a)))
    return png_encode(TEX, TEX, 4, px)


def build_textured(g, images):
    """Floor with tiled UVs (REPEAT sampler), a cube and a sphere using colour + normal +
    metallicRoughness textures, and an alpha-MASK leaf quad.  NORMAL and TEXCOORD_0
    are provided, TANGENT is not (the renderer generates tangents).

    Light: 1.5 m x 1.5 m quad at y = 3.5 facing down, radiance 12 W/sr/m^2 (neutral)
    -> ~2.2 W/m^2 on the floor below, plus the constant environment
    (0.2, 0.2, 0.25) from the TOML (~0.6 W/m^2 on open floor)."""
    s_rep = g.sampler(REPEAT)
    s_clamp = g.sampler(CLAMP)
    im = {k: g.image(k, images[k]) for k in sorted(images)}
    t_alb = g.texture(im["textured_albedo.png"], s_rep)
    t_nrm = g.texture(im["textured_normal.png"], s_rep)
    t_mr = g.texture(im["textured_mr.png"], s_rep)
    t_mask = g.texture(im["textured_mask.png"], s_clamp)

    m_floor = g.material({"name": "floor_tiles", "doubleSided": True,
                          "pbrMetallicRoughness": {"baseColorTexture": {"index": t_alb},
                                                   "metallicFactor": 0.0,
                                                   "roughnessFactor": 0.7},
                          "normalTexture": {"index": t_nrm, "scale": 1.0}})
    m_cube = g.material({"name": "cube_tiles", "doubleSided": True,
                         "pbrMetallicRoughness": {"baseColorTexture": {"index": t_alb},
                                                  "metallicRoughnessTexture": {"index": t_mr},
                                                  "metallicFactor": 1.0,
                                                  "roughnessFactor": 1.0},
                         "normalTexture": {"index": t_nrm, "scale": 1.0}})
    m_sphere = g.material({"name": "sphere_bumpy", "doubleSided": True,
                           "pbrMetallicRoughness": {"baseColorFactor": [0.9, 0.6, 0.35, 1.0],
                                                    "metallicRoughnessTexture": {"index": t_mr},
                                                    "metallicFactor": 1.0,
                                                    "roughnessFactor": 1.0},
                           "normalTexture": {"index": t_nrm, "scale": 0.6}})
    m_leaf = g.material({"name": "leaf_mask", "doubleSided": True,
                         "alphaMode": "MASK", "alphaCutoff": 0.5,
                         "pbrMetallicRoughness": {"baseColorTexture": {"index": t_mask},
                                                  "metallicFactor": 0.0,
                                                  "roughnessFactor": 0.6}})
    m_light = g.material(emitter("area_light", (12.0, 12.0, 12.0)))

    # floor 10 m x 10 m, UVs 0..5 so one texture repeat covers 2 m (tiles 25 cm)
    floor = g.geometry("floor", quad((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (0.0, 0.0, -5.0),
                                     uv_scale=(5.0, 5.0)), uv=True)
    g.node("floor", mesh=g.mesh("floor", [(floor, m_floor)]))
    cube = g.geometry("cube", box((1.0, 1.0, 1.0)), uv=True)
    g.node("cube", mesh=g.mesh("cube", [(cube, m_cube)]), translation=(-1.3, 0.5, -0.2),
           rotation=quat_axis_angle((0, 1, 0), math.radians(30)))
    sph = g.geometry("sphere", uv_sphere(0.6, 32, 16), uv=True)
    g.node("sphere", mesh=g.mesh("sphere", [(sph, m_sphere)]), translation=(0.2, 0.6, -0.5))
    t = math.radians(-22.0)   # leaf quad normal (sin t, 0, cos t): turned towards the centre
    leaf = g.geometry("leaf", quad((0.0, 0.0, 0.0), (0.62 * math.cos(t), 0.0, -0.62 * math.sin(t)),
                                   (0.0, 0.62, 0.0)), uv=True)
    g.node("leaf", mesh=g.mesh("leaf", [(leaf, m_leaf)]), translation=(1.55, 0.66, 0.15))
    light = g.geometry("light", quad((0.0, 3.5, 0.3), (0.75, 0.0, 0.0), (0.0, 0.0, 0.75)))
    g.node("area_light", mesh=g.mesh("area_light", [(light, m_light)]))
    g.camera("camera", (0.2, 1.5, 4.4), (0.1, 0.5, -0.2), YFOV, ASPECT)


def scene_textured():
    images = {"textured_albedo.png": tex_albedo(), "textured_normal.png": tex_normal(),
              "textured_mr.png": tex_mr(), "textured_mask.png": tex_mask()}
    g = Gltf('external', bin_name="textured.bin", index_type=U16)
    build_textured(g, images)
    write_gltf("textured.gltf", g)
    doc = validate_gltf(OUT / "textured.gltf")
    check_framing(doc, [(-1.9, 1.0, -0.2), (-1.3, 0.0, 0.5), (0.2, 1.2, -0.5),
                        (1.55, 1.28, 0.15), (2.0, 0.05, 0.3)])
    g = Gltf('glb', index_type=U16)
    build_textured(g, images)
    write_gltf("textured.glb", g)
    validate_gltf(OUT / "textured.glb")
    write_toml("textured", "Textures: tiled colour/normal/metallic-roughness maps (tangents "
               "generated), an alpha-MASK leaf; same scene as textured.glb.",
               "textured.gltf", 400, 300, 64, {"color": [0.2, 0.2, 0.25]})


# --- punctual -----------------------------------------------------------------

def scene_punctual():
    """Two-walled room lit only by KHR_lights_punctual lights (no environment).

    Intensities are photometric = 683 * radiometric (renderer: W = lm / 683):
      point        warm (1, 0.78, 0.55), 683*15 = 10245 cd -> 15 W/sr; 2.3 m above the
                   floor -> ~2.8 W/m^2 directly below.
      spot         white, 683*40 = 27320 cd -> 40 W/sr, inner 0.3 / outer 0.5 rad, 3.5 m
                   from its floor target, 37 deg off vertical -> ~2.6 W/m^2 at the
                   centre of the pool (radius ~1.9 m at the outer cone).
      directional  cool (0.55, 0.65, 1.0), 683*0.6 = 409.8 lux -> 0.6 W/m^2 (weak fill),
                   travelling along normalize(-0.5, -0.8, -0.35)."""
    g = Gltf('datauri', index_type=U16)
    m_white = g.material(lambert("white_lambert", (0.75, 0.75, 0.75)))
    m_wall = g.material(lambert("wall_lambert", (0.7, 0.68, 0.62)))
    m_orange = g.material(lambert("orange_lambert", (0.8, 0.35, 0.08)))
    m_green = g.material(pbr("green_plastic", (0.1, 0.55, 0.2), 0.0, 0.25))
    m_metal = g.material(pbr("steel", (0.8, 0.8, 0.82), 1.0, 0.3))
    # room: floor x in [-3, 4], z in [-3, 5]; back wall z = -3; left wall x = -3; 3 m high
    floor = g.geometry("floor", quad((0.5, 0.0, 1.0), (3.5, 0.0, 0.0), (0.0, 0.0, -4.0)))
    back = g.geometry("back", quad((0.5, 1.5, -3.0), (3.5, 0.0, 0.0), (0.0, 1.5, 0.0)))
    left = g.geometry("left", quad((-3.0, 1.5, 1.0), (0.0, 0.0, -4.0), (0.0, 1.5, 0.0)))
    g.node("room", mesh=g.mesh("room", [(floor, m_white), (back, m_wall), (left, m_wall)]))
    sph = g.geometry("sphere", uv_sphere(1.0, 32, 16))
    g.node("white_sphere", mesh=g.mesh("white_sphere", [(sph, m_white)]),
           translation=(-0.9, 0.5, -0.7), scale=(0.5, 0.5, 0.5))
    g.node("green_sphere", mesh=g.mesh("green_sphere", [(sph, m_green)]),
           translation=(0.9, 0.4, 0.5), scale=(0.4, 0.4, 0.4))
    g.node("steel_sphere", mesh=g.mesh("steel_sphere", [(sph, m_metal)]),
           translation=(-1.7, 0.3, 0.8), scale=(0.3, 0.3, 0.3))
    cube = g.geometry("box", box((0.8, 0.8, 0.8)))
    g.node("box", mesh=g.mesh("box", [(cube, m_orange)]), translation=(0.6, 0.4, -1.5),
           rotation=quat_axis_angle((0, 1, 0), math.radians(25)))

    g.light("point_light", {"name": "warm_point", "type": "point",
                            "color": [1.0, 0.78, 0.55], "intensity": 683.0 * 15},
            translation=(1.2, 2.3, 0.2))
    spot_pos, spot_target = (-1.6, 2.8, 1.4), (-0.9, 0.0, -0.6)
    g.light("spot_light", {"name": "spot", "type": "spot", "color": [1.0, 1.0, 1.0],
                           "intensity": 683.0 * 40,
                           "spot": {"innerConeAngle": 0.3, "outerConeAngle": 0.5}},
            translation=spot_pos, rotation=look_at(spot_pos, spot_target))
    sun_dir = normalize((-0.5, -0.8, -0.35))  # direction the light travels (local -Z)
    g.light("directional_light", {"name": "cool_sun", "type": "directional",
                                  "color": [0.55, 0.65, 1.0], "intensity": rnd(683.0 * 0.6)},
            rotation=look_at((0.0, 0.0, 0.0), sun_dir))
    g.camera("camera", (2.6, 1.8, 4.3), (-0.4, 0.6, -0.8), YFOV, ASPECT)
    write_gltf("punctual.gltf", g)
    doc = validate_gltf(OUT / "punctual.gltf")
    check_framing(doc, [(-0.9, 1.0, -0.7), (-0.9, 0.0, -0.7), (0.9, 0.8, 0.5),
                        (0.6, 0.8, -1.5), (-1.7, 0.0, 0.8), (-3.0, 2.5, -3.0)])
    # sanity: spot and directional nodes really point where intended (-Z axis)
    for n in doc["nodes"]:
        if n["name"] == "spot_light":
            fwd = quat_rotate(n["rotation"], (0, 0, -1))
            assert dot(fwd, normalize(sub(spot_target, spot_pos))) > 0.99999
        if n["name"] == "directional_light":
            assert dot(quat_rotate(n["rotation"], (0, 0, -1)), sun_dir) > 0.99999
    write_toml("punctual", "Punctual lights only: warm point, white spot (cone 0.3/0.5 rad) "
               "and weak cool directional light in a two-walled room.",
               "punctual.gltf", 400, 300, 64)


def main():
    for name, fn in [("cornell", scene_cornell), ("materials", scene_materials),
                     ("envmap", scene_envmap), ("textured", scene_textured),
                     ("punctual", scene_punctual)]:
        print("scene %s" % name)
        fn()
    total = 0
    for name in WRITTEN:
        size = (OUT / name).stat().st_size
        total += size
        print("  %-22s %9d bytes" % (name, size))
    print("total %d bytes" % total)
    assert total < 3_000_000, "generated scenes too large"


if __name__ == "__main__":
    main()
