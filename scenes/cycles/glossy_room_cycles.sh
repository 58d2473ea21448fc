#!/usr/bin/env bash
# glossy_room against Blender Cycles (scenes/README.md, "glossy_room against Cycles"): renders
# the scene with Cycles CPU (bpy 5.0.1: pip install bpy), two seeds, single-scatter GGX (the
# glTF BRDF) and Blender's default multiscatter GGX, one-sided emission (Cycles' mesh emission is
# two-sided whatever glTF's doubleSided says), 16 bounces of every kind (= lodestar max_depth 18,
# the reference's), light threshold 0; renders a second lodestar seed for the reference's noise
# floor; compares (compare_ref.py); and, to find which material a difference comes from,
# renders glossy_variants.py's copies (all Lambertian, only the floor glossy, only the plastics)
# with both renderers.
# usage: glossy_room_cycles.sh OUT_DIR [GGX_SPP [MULTI_SPP [LODE2_SPP [VARIANT_SPP]]]]
#   defaults 2048 1024 512 2048 (VARIANT_SPP for both renderers, one seed each); writes
#   OUT_DIR/glossy_room_cycles.exr, the mean of the two GGX seeds (as scenes/glossy_room_cycles.exr)
# Needs LODESTAR (path of the binary; default: lodestar on PATH). Run from anywhere.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
scenes="$(dirname "$here")"
out="$(realpath -m "$1")"; ggx="${2:-2048}"; multi="${3:-1024}"; l2="${4:-512}"; vspp="${5:-2048}"
lode="${LODESTAR:-lodestar}"
mkdir -p "$out"
cyc() {  # scene out spp seed [distribution]
  nice -n 19 python3 "$here/cycles_render.py" "$1" "$2" "$3" "$4" 0 128 "${5:--}" onesided=1 threshold=0 \
    >"${2%.exr}.log" 2>&1
  grep "render seconds" "${2%.exr}.log"
}
for s in 1 2; do
  cyc "$scenes/glossy_room.gltf" "$out/cycles_ggx_$s.exr" "$ggx" "$s" GGX
  cyc "$scenes/glossy_room.gltf" "$out/cycles_multi_$s.exr" "$multi" "$s"
done
nice -n 19 "$lode" render "$scenes/glossy_room.toml" --spp "$l2" --seed 2 --out "$out/lodestar_2.exr" -q
python3 "$here/average_exr.py" "$out/glossy_room_cycles.exr" "$out/cycles_ggx_1.exr" "$out/cycles_ggx_2.exr"
ref="$scenes/glossy_room_reference.exr"
echo "== against Cycles, single-scatter GGX"
python3 "$here/compare_ref.py" "$ref" 8192 "$out/lodestar_2.exr" "$l2" "$out/cycles_ggx_1.exr" "$out/cycles_ggx_2.exr"
echo "== against Cycles, multiscatter GGX (Blender's default)"
python3 "$here/compare_ref.py" "$ref" 8192 "$out/lodestar_2.exr" "$l2" "$out/cycles_multi_1.exr" "$out/cycles_multi_2.exr"
python3 "$here/glossy_variants.py" "$scenes/glossy_room.gltf" "$out"
for v in lambert floor_only plastic_only; do
  g="$out/glossy_room_$v.gltf"
  cyc "$g" "$out/${v}_cycles.exr" "$vspp" 1 GGX
  nice -n 19 "$lode" render "$g" --spp "$vspp" --width 128 --height 128 --seed 1 \
    --set integrator.max_depth=18 --out "$out/${v}_lodestar.exr" -q
  echo "== variant $v ($vspp spp, Cycles GGX, one seed each)"
  python3 "$here/compare_ref.py" "$out/${v}_lodestar.exr" "$out/${v}_cycles.exr"
done
