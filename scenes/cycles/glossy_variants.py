"""Copies of glossy_room.gltf with some glossy materials made Lambertian, to find which material
a lodestar-vs-Cycles difference comes from (scenes/README.md, "glossy_room against Cycles").
usage: python3 glossy_variants.py IN.gltf OUT_DIR
Writes OUT_DIR/glossy_room_{lambert,floor_only,plastic_only}.gltf:
  lambert       every material Lambertian (metallic 0, roughness 1, specularFactor 0), colours kept
  floor_only    only the bronze metal floor glossy
  plastic_only  only the glossy plastics (back wall, partition, box); the floor Lambertian"""
import json, os, sys, copy

src, out = sys.argv[1], sys.argv[2]
doc = json.load(open(src))
os.makedirs(out, exist_ok=True)
PLASTICS = {"backwall_glossy", "partition_glossy", "box_glossy"}


def lambert(m):
    pbr = m["pbrMetallicRoughness"]
    pbr["metallicFactor"] = 0.0
    pbr["roughnessFactor"] = 1.0
    m.setdefault("extensions", {})["KHR_materials_specular"] = {"specularFactor": 0.0}


for name, keep in [("lambert", set()), ("floor_only", {"floor_metal"}), ("plastic_only", PLASTICS)]:
    d = copy.deepcopy(doc)
    for m in d["materials"]:
        if m["name"] in PLASTICS | {"floor_metal"} and m["name"] not in keep:
            lambert(m)
    if "KHR_materials_specular" not in d.get("extensionsUsed", []):
        d.setdefault("extensionsUsed", []).append("KHR_materials_specular")
    path = os.path.join(out, "glossy_room_%s.gltf" % name)
    json.dump(d, open(path, "w"), indent=1)
    print("wrote", path, "glossy:", sorted(keep) or "none")
