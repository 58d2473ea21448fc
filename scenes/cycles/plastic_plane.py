"""A plane of glossy_room's back-wall plastic (base (0.35, 0.45, 0.7), roughness 0.3, F0 0.04)
under a uniform white world, seen from 1 m above with the camera pitched 60° down (yfov 0.9,
64²): each image row is one viewing angle, so the layered BSDF's albedo per viewing angle can be
compared between renderers (under uniform light it is E(μo) + ρ (1 − E(μo)) in both layering
models; what differs is E, i.e. the specular layer and its Fresnel term).
usage: python3 plastic_plane.py write OUT.gltf
       python3 plastic_plane.py compare LODESTAR.exr CYCLES.exr
Render: lodestar render OUT.gltf --spp 256 --width 64 --height 64 --seed 1
          --set 'environment.color=[1,1,1]' --set integrator.max_depth=18 --out L.exr
        python3 cycles_render.py OUT.gltf C.exr 256 1 1 64 GGX threshold=0"""
import json, struct, base64, math, sys

PITCH, YFOV = math.radians(60), 0.9
if sys.argv[1] == "write":
    pos = [-50, -50, 0, 50, -50, 0, 50, 50, 0, -50, 50, 0]
    b = struct.pack('<12f', *pos) + struct.pack('<12f', *([0, 0, 1] * 4)) + struct.pack('<6I', 0, 1, 2, 0, 2, 3)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
           "nodes": [{"mesh": 0}, {"camera": 0, "translation": [0, 0, 1],
                                   "rotation": [math.sin(PITCH / 2), 0, 0, math.cos(PITCH / 2)]}],
           "cameras": [{"type": "perspective", "perspective": {"yfov": YFOV, "znear": 0.01, "aspectRatio": 1.0}}],
           "buffers": [{"byteLength": len(b), "uri": "data:application/octet-stream;base64," + base64.b64encode(b).decode()}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 48},
                           {"buffer": 0, "byteOffset": 96, "byteLength": 24}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-50, -50, 0], "max": [50, 50, 0]},
                         {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
                         {"bufferView": 2, "componentType": 5125, "count": 6, "type": "SCALAR"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "material": 0}]}],
           "materials": [{"doubleSided": True, "pbrMetallicRoughness": {
               "baseColorFactor": [0.35, 0.45, 0.7, 1], "metallicFactor": 0.0, "roughnessFactor": 0.3}}]}
    json.dump(doc, open(sys.argv[2], "w"))
    print("wrote", sys.argv[2])
else:
    from compare_ref import load, lum
    L, C = lum(load(sys.argv[2])), lum(load(sys.argv[3]))
    h = L.shape[0]
    print("whole plane: ratio %.4f" % (L.mean() / C.mean()))
    for j in range(0, h, h // 8):
        y = 1 - 2 * (j + h / 16) / h
        ang = math.degrees(PITCH + math.atan(y * math.tan(YFOV / 2)))
        l, c = L[j:j + h // 8].mean(), C[j:j + h // 8].mean()
        print("rows %2d-%2d, view ~%4.1f deg from the normal: lodestar %.4f cycles %.4f ratio %.4f" % (j, j + h // 8, ang, l, c, l / c))
