#!/usr/bin/env bash
# Synthetic scan → TSDF fusion → repair (watertight genus 0, remeshed) → deformation graph → check.
#
# usage: tools/build_template.sh [DOLL] [OUT] [FRAMES]
#   DOLL    doll kind (default tiger)        OUT  output folder (default build_template_out)
#   FRAMES  scan frames (default 32)
# Set ESTIMATE_POSES=1 to ignore the scan's true poses and estimate them (RGB-D odometry + ICP).
# Environment (sizes): SIZE_PX ("320 240": scan image width and height), VOXEL_M (0.003: TSDF voxel),
#   VERTICES (9000: template vertices), GRAPH_NODES (600: deformation-graph nodes).
# Writes OUT/scan/, OUT/fused.ply (+ fused.json), OUT/template/{template.ply,template.json,graph.npz}.
set -euo pipefail
DOLL="${1:-tiger}"
OUT="${2:-build_template_out}"
FRAMES="${3:-32}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HMDO="${HMDO:-$HERE/.venv/bin/hmdo}"
command -v "$HMDO" >/dev/null 2>&1 || HMDO=hmdo
mkdir -p "$OUT"
read -r -a SIZE <<< "${SIZE_PX:-320 240}"
POSES=()
if [[ "${ESTIMATE_POSES:-0}" == "1" ]]; then POSES=(--estimate-poses); fi

"$HMDO" synth scan --doll "$DOLL" --out "$OUT/scan" --n-frames "$FRAMES" --size-px "${SIZE[@]}"
"$HMDO" template fuse "$OUT/scan" --out "$OUT/fused.ply" --voxel-m "${VOXEL_M:-0.003}" "${POSES[@]}"
"$HMDO" template repair "$OUT/fused.ply" --out "$OUT/template" --vertices "${VERTICES:-9000}" --graph-nodes 0
"$HMDO" template graph "$OUT/template" --graph-nodes "${GRAPH_NODES:-600}"
"$HMDO" template check "$OUT/template" > "$OUT/template/check.json"
echo "template: $OUT/template (check: $OUT/template/check.json)"
