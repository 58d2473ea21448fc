#!/usr/bin/env bash
# Renders a prepared asset (prepare_asset.py) with lodestar and Cycles, two seeds each, under a
# white world (radiance 1), and compares them per luminance band (compare_bands.py).
# usage: asset_bands.sh SCENE.glb SPP RES [extra lodestar args...]
# CYCLES_DIST=GGX renders Cycles with single-scattering GGX (cycles_render.py).
# Needs LODESTAR (path of the binary; default: lodestar on PATH) and bpy (pip install bpy).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
scene="$1"; spp="$2"; res="$3"; shift 3
lode="${LODESTAR:-lodestar}"
base="${scene%.glb}"
for s in 1 2; do
  # max_depth 17 = 16 bounces, Cycles' max_bounces in cycles_render.py.
  nice -n 19 "$lode" render "$scene" --spp "$spp" --width "$res" --height "$res" --seed "$s" \
    --set 'environment.color=[1,1,1]' --set integrator.max_depth=17 "$@" \
    --out "${base}_lode_$s.exr" -q >/dev/null
  nice -n 19 python3 "$here/cycles_render.py" "$scene" "$(realpath -m "${base}_cycles_$s.exr")" \
    "$spp" "$s" 1 "$res" ${CYCLES_DIST:-} >"${base}_cycles_$s.log" 2>&1
done
python3 "$here/compare_bands.py" "${base}_lode_1.exr" "${base}_cycles_1.exr" \
  "${base}_lode_2.exr" "${base}_cycles_2.exr" "${base}_png"
