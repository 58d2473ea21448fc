"""Small glTF test scenes for the lodestar-vs-Cycles comparison of issue 16 (README, "Against
Blender Cycles"). usage: python3 make_scenes.py [OUT_DIR]

Then, per scene and seed s (world 1 for blend.gltf, 0 otherwise):
  lodestar render SCENE.gltf --spp 64 --width 64 --height 64 --seed s --out SCENE_lode_s.exr
      (blend: --set 'environment.color=[1,1,1]'; emissive_tex: --spp 16 --set integrator.max_depth=1)
  python cycles_render.py SCENE.gltf SCENE_cycles_s.exr 64 s WORLD 64   (bpy 5.0.1 from pip)
  python compare.py L1.exr L2.exr C1.exr C2.exr [halves|normalmap|columns]
"""
import json, struct, base64, math, os, zlib, sys
OUT = sys.argv[1] if len(sys.argv) > 1 else "."
os.makedirs(OUT, exist_ok=True)

def png_bytes(w, h, rows):  # rows: list of list of (r,g,b,a) 0..255
    raw = b''.join(b'\x00' + bytes([c for px in row for c in px]) for row in rows)
    def chunk(t, d):
        c = struct.pack('>I', len(d)) + t + d
        return c + struct.pack('>I', zlib.crc32(t + d) & 0xffffffff)
    return (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', w, h, 8, 6, 0, 0, 0))
            + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b''))

class Doc:
    def __init__(self):
        self.bin = bytearray(); self.views = []; self.acc = []
    def view(self, data):
        while len(self.bin) % 4: self.bin.append(0)
        self.views.append({"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)})
        self.bin += data
        return len(self.views) - 1
    def floats(self, vals, n):
        v = self.view(struct.pack('<%df' % len(vals), *vals))
        chunks = [vals[i:i + n] for i in range(0, len(vals), n)]
        a = {"bufferView": v, "componentType": 5126, "count": len(chunks), "type": "VEC%d" % n}
        if n == 3:
            a["min"] = [min(c[k] for c in chunks) for k in range(3)]
            a["max"] = [max(c[k] for c in chunks) for k in range(3)]
        self.acc.append(a); return len(self.acc) - 1
    def indices(self, idx):
        v = self.view(struct.pack('<%dI' % len(idx), *idx))
        self.acc.append({"bufferView": v, "componentType": 5125, "count": len(idx), "type": "SCALAR"})
        return len(self.acc) - 1
    def quad(self, x0, x1, y0, y1, z, mat, uv=False, normal=True):
        pos = self.floats([x0, y0, z, x1, y0, z, x1, y1, z, x0, y1, z], 3)
        attrs = {"POSITION": pos}
        if normal: attrs["NORMAL"] = self.floats([0, 0, 1] * 4, 3)
        if uv: attrs["TEXCOORD_0"] = self.floats([0, 1, 1, 1, 1, 0, 0, 0], 2)
        return {"attributes": attrs, "indices": self.indices([0, 1, 2, 0, 2, 3]), "material": mat}
    def finish(self, doc, path):
        doc["asset"] = {"version": "2.0"}
        doc["buffers"] = [{"byteLength": len(self.bin),
            "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(self.bin)).decode()}]
        doc["bufferViews"] = self.views; doc["accessors"] = self.acc
        open(path, "w").write(json.dumps(doc, indent=1))

def emitter(e):
    return {"emissiveFactor": [e, e, e], "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 1]}}

cam = lambda z, yfov: ({"camera": 0, "translation": [0, 0, z]},
                       [{"type": "perspective", "perspective": {"yfov": yfov, "znear": 0.01, "aspectRatio": 1.0}}])

# A: thin transmissive sheet over an emissive backdrop (left 1, right 0.25).
d = Doc()
node, cams = cam(2.0, 0.5)
prims = [d.quad(-3, 3, -3, 3, 0.0, 0), d.quad(-6, 0, -6, 6, -1.0, 1), d.quad(0, 6, -6, 6, -1.0, 2)]
d.finish({"scene": 0, "scenes": [{"nodes": [0, 1]}], "nodes": [{"mesh": 0}, node], "cameras": cams,
    "extensionsUsed": ["KHR_materials_transmission", "KHR_materials_ior"],
    "meshes": [{"primitives": prims}],
    "materials": [{"doubleSided": True, "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1],
        "metallicFactor": 0.0, "roughnessFactor": 0.0},
        "extensions": {"KHR_materials_transmission": {"transmissionFactor": 1.0},
                       "KHR_materials_ior": {"ior": 1.5}}}, emitter(1.0), emitter(0.25)]},
    os.path.join(OUT, "sheet.gltf"))

# B: black BLEND quad, alpha 0.25, in a white world (the world is set by each renderer).
d = Doc()
node, cams = cam(2.0, 0.5)
d.finish({"scene": 0, "scenes": [{"nodes": [0, 1]}], "nodes": [{"mesh": 0}, node], "cameras": cams,
    "extensionsUsed": ["KHR_materials_specular"],
    "meshes": [{"primitives": [d.quad(-3, 3, -3, 3, 0.0, 0)]}],
    "materials": [{"alphaMode": "BLEND", "doubleSided": True,
        "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 0.25], "metallicFactor": 0.0},
        "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}}]},
    os.path.join(OUT, "blend.gltf"))

# C: a diffuse plane with a normal map of domes (normals tilted up to ~80 deg at the rims),
# lit by a directional light 40 deg off the normal, camera looking straight down.
N = 64
rows = []
for y in range(N):
    row = []
    for x in range(N):
        # 4x4 domes per tile
        cx = (x + 0.5) / N * 4 % 1 - 0.5; cy = (y + 0.5) / N * 4 % 1 - 0.5
        r = math.hypot(cx, cy) / 0.45
        if r < 1:
            s = min(r, 0.985)  # slope of a hemisphere: tilt angle asin(s)
            nz = math.sqrt(1 - s * s); nx = cx / (r * 0.45 + 1e-9) * s; ny = -cy / (r * 0.45 + 1e-9) * s
        else:
            nx, ny, nz = 0.0, 0.0, 1.0
        row.append(tuple(int(round((c * 0.5 + 0.5) * 255)) for c in (nx, ny, nz)) + (255,))
    rows.append(row)
open(os.path.join(OUT, "domes.png"), "wb").write(png_bytes(N, N, rows))
for name, spec in [("normalmap_diffuse", 0.0), ("normalmap_plastic", 1.0)]:
    d = Doc()
    node, cams = cam(3.0, 0.7)
    light_rot = [math.sin(math.radians(-20)), 0, 0, math.cos(math.radians(-20))]  # 40 deg about X
    d.finish({"scene": 0, "scenes": [{"nodes": [0, 1, 2]}],
        "nodes": [{"mesh": 0}, node, {"rotation": light_rot, "extensions": {"KHR_lights_punctual": {"light": 0}}}],
        "cameras": cams,
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_specular"],
        "extensions": {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": 683.0 * math.pi}]}},
        "meshes": [{"primitives": [d.quad(-1.5, 1.5, -1.5, 1.5, 0.0, 0, uv=True)]}],
        "images": [{"uri": "domes.png"}], "samplers": [{"magFilter": 9729, "minFilter": 9729}],
        "textures": [{"source": 0, "sampler": 0}],
        "materials": [{"normalTexture": {"index": 0},
            "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1], "metallicFactor": 0.0,
                                     "roughnessFactor": 0.5},
            "extensions": {"KHR_materials_specular": {"specularFactor": spec}}}]},
        os.path.join(OUT, "%s.gltf" % name))

# 4x1 texels: black, white, sRGB 128, sRGB 32; an emissive quad magnifying it.
open(os.path.join(OUT, "strip4.png"), "wb").write(png_bytes(4, 1, [[(0, 0, 0, 255), (255, 255, 255, 255), (128, 128, 128, 255), (32, 32, 32, 255)]]))
d = Doc()
node, cams = cam(2.2, 0.8)
d.finish({"scene": 0, "scenes": [{"nodes": [0, 1]}], "nodes": [{"mesh": 0}, node], "cameras": cams,
    "meshes": [{"primitives": [d.quad(-1, 1, -1, 1, 0.0, 0, uv=True)]}],
    "images": [{"uri": "strip4.png"}], "samplers": [{"magFilter": 9729, "minFilter": 9729, "wrapS": 33071, "wrapT": 33071}],
    "textures": [{"source": 0, "sampler": 0}],
    "materials": [{"emissiveFactor": [1, 1, 1], "emissiveTexture": {"index": 0},
                   "pbrMetallicRoughness": {"baseColorFactor": [0, 0, 0, 1]}}]}, os.path.join(OUT, "emissive_tex.gltf"))
