"""Prepares a real-world .glb (e.g. Khronos' DamagedHelmet) for the lodestar-vs-Cycles comparison
of textured PBR assets (README, "Against Blender Cycles"): adds a perspective camera framing the
asset from +Z and, for bisecting a difference, replaces chosen texture slots by constants.
The binary chunk is kept as it is; only the JSON chunk is rewritten.

usage: python3 prepare_asset.py IN.glb OUT.glb [ABLATION ...]
  ablations: no_base    base colour texture -> its factor times GREY (linear 0.18)
             no_mr      metallic-roughness texture -> factors METALLIC / ROUGHNESS below
             no_normal  normal map removed
             no_emit    emission removed (factor 0, texture removed)
             no_occl    occlusion texture removed (neither renderer should care)
             emit=SLOT  an unlit material showing one texture: black, non-reflecting, with the
                        texture of SLOT (base, mr, normal, emissive) as its emission (sRGB
                        decoded, as emissive textures are), to compare texture lookups alone
                        (render with a black world)
             flat       NORMAL attributes removed (flat shading: shading = geometric normal)
             metal=X rough=Y grey=Z   constants for the replacements
             mfac=X     metallicFactor X, the texture kept (mfac=0: every texel dielectric)
             cam=x,y,z  camera position (looks at the origin; default 0,0,3)
             yfov=R     vertical field of view in radians (default 0.75)
"""
import json, struct, sys, math

src, dst, args = sys.argv[1], sys.argv[2], sys.argv[3:]
opts = dict(a.split("=", 1) for a in args if "=" in a)
flags = {a for a in args if "=" not in a}
data = open(src, "rb").read()
magic, version, _ = struct.unpack("<4sII", data[:12])
assert magic == b"glTF" and version == 2, "not a glTF 2.0 binary"
jlen, jtype = struct.unpack("<II", data[12:20])
doc = json.loads(data[20:20 + jlen])
rest = data[20 + jlen:]  # the BIN chunk, untouched

mat_list = doc.get("materials", [])
grey = float(opts.get("grey", 0.18))
for m in mat_list:
    pbr = m.setdefault("pbrMetallicRoughness", {})
    if "no_base" in flags:
        pbr.pop("baseColorTexture", None)
        f = pbr.get("baseColorFactor", [1, 1, 1, 1])
        pbr["baseColorFactor"] = [f[0] * grey, f[1] * grey, f[2] * grey, f[3]]
    if "no_mr" in flags:
        pbr.pop("metallicRoughnessTexture", None)
        pbr["metallicFactor"] = float(opts.get("metal", 0.5))
        pbr["roughnessFactor"] = float(opts.get("rough", 0.5))
    if "mfac" in opts:
        pbr["metallicFactor"] = float(opts["mfac"])
    if "no_normal" in flags:
        m.pop("normalTexture", None)
    if "no_emit" in flags:
        m.pop("emissiveTexture", None)
        m["emissiveFactor"] = [0, 0, 0]
    if "no_occl" in flags:
        m.pop("occlusionTexture", None)

if "emit" in opts:
    slot = opts["emit"]
    for m in mat_list:
        pbr = m["pbrMetallicRoughness"]
        src_tex = {"base": pbr.get("baseColorTexture"), "mr": pbr.get("metallicRoughnessTexture"),
                   "normal": m.get("normalTexture"), "emissive": m.get("emissiveTexture")}[slot]
        for k in ("normalTexture", "occlusionTexture"):
            m.pop(k, None)
        m["pbrMetallicRoughness"] = {"baseColorFactor": [0, 0, 0, 1], "metallicFactor": 0.0,
                                     "roughnessFactor": 1.0}
        m["emissiveFactor"] = [1, 1, 1]
        m["emissiveTexture"] = {"index": src_tex["index"], "texCoord": src_tex.get("texCoord", 0)}
        m.setdefault("extensions", {})["KHR_materials_specular"] = {"specularFactor": 0.0}
        doc.setdefault("extensionsUsed", []).append("KHR_materials_specular")

if "flat" in flags:
    for mesh in doc.get("meshes", []):
        for p in mesh["primitives"]:
            p["attributes"].pop("NORMAL", None)
            p["attributes"].pop("TANGENT", None)

cam = [float(c) for c in opts.get("cam", "0,0,3").split(",")]
yfov = float(opts.get("yfov", 0.75))
# Rotation taking the camera's -Z to the direction towards the origin (up stays +Y).
fwd = [-c for c in cam]
n = math.sqrt(sum(c * c for c in fwd))
fwd = [c / n for c in fwd]
yaw = math.atan2(-fwd[0], -fwd[2])
pitch = math.asin(max(-1.0, min(1.0, fwd[1])))
cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
rot = [cy * sp, sy * cp, -sy * sp, cy * cp]  # q_yaw(Y) * q_pitch(X)
doc.setdefault("cameras", []).append(
    {"type": "perspective", "perspective": {"yfov": yfov, "znear": 0.01, "aspectRatio": 1.0}})
doc["nodes"].append({"name": "comparison camera", "camera": len(doc["cameras"]) - 1,
                     "translation": cam, "rotation": rot})
scene = doc["scenes"][doc.get("scene", 0)]
scene["nodes"].append(len(doc["nodes"]) - 1)

js = json.dumps(doc).encode()
js += b" " * ((4 - len(js) % 4) % 4)
out = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js) + len(rest))
out += struct.pack("<II", len(js), 0x4E4F534A) + js + rest
open(dst, "wb").write(out)
print("wrote", dst, "ablations:", sorted(flags) or "none", "camera", cam, "yfov", yfov)
