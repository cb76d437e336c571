#!/usr/bin/env bash
# Reconstruct a capture session, one `hmdo` stage at a time through explicit files (the explicit-files version
# of `hmdo reconstruct`, which runs the same stages with a checkpoint per frame and a quality report):
#   1. 2D hand keypoints per camera and frame             -> OUT/kp2d.json
#      (DETECTOR=simulated for synthetic sessions: the synthetic world's simulated detector, which projects
#      truth/ with noise and outliers; DETECTOR=mediapipe for real images; DETECTOR=file KEYPOINTS=kp2d.json
#      takes a keypoint file made elsewhere)
#   2. hand tracking (§4.1)                              -> OUT/hand/<frame>.ply, OUT/hand/track.json
#   3. object masks per camera and frame                  -> OUT/masks/<camera>/<frame>.png
#   4. object pose (§4.2), occluded by the tracked hands  -> OUT/poses.json, OUT/overlays/pose/, OUT/reports/
#   5. deformation (§4.3)                                 -> OUT/object/<frame>.ply, OUT/contact/<frame>.{npz,ply,png}
#   6. when SESSION has truth/: every accuracy metric      -> OUT/evaluation.json (and a table on stdout)
#   7. the dataset archive and a PLY per frame             -> OUT/archive.npz, OUT/export/<frame>.ply
#
# usage: tools/reconstruct_sequence.sh SESSION RIG TEMPLATE_DIR OUT
#   SESSION       capture session folder               RIG  rig.json at the images' scale
#   TEMPLATE_DIR  template folder (template.ply + graph.npz)   OUT  sequence folder to write
# Environment: DETECTOR (simulated if SESSION/truth exists, else mediapipe), KEYPOINTS (with DETECTOR=file),
#   SEGMENT (classical | net), POPULATION (500), GENERATIONS (20; ITERATIONS, the old name, still read),
#   TRACKING_POPULATION (250), DEFORM_ITERATIONS (4), FRAMES (all; e.g. 0:4).
set -euo pipefail
if [[ $# -ne 4 ]]; then
  sed -n '2,20p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
  exit 2
fi
SESSION="$1"
RIG="$2"
TEMPLATE="$3"
OUT="$4"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HMDO="${HMDO:-$HERE/.venv/bin/hmdo}"
command -v "$HMDO" >/dev/null 2>&1 || HMDO=hmdo
if [[ -d "$SESSION/truth" ]]; then DETECTOR="${DETECTOR:-simulated}"; else DETECTOR="${DETECTOR:-mediapipe}"; fi
FRAMES_ARG=()
if [[ -n "${FRAMES:-}" ]]; then FRAMES_ARG=(--frames "$FRAMES"); fi
mkdir -p "$OUT"

if [[ "$DETECTOR" == "file" ]]; then
  "$HMDO" hand detect "$SESSION" --backend file --source "${KEYPOINTS:?DETECTOR=file needs KEYPOINTS}" \
    --out "$OUT/kp2d.json"
else
  "$HMDO" hand detect "$SESSION" --backend "$DETECTOR" --out "$OUT/kp2d.json"
fi
"$HMDO" hand track "$SESSION" --rig "$RIG" --keypoints "$OUT/kp2d.json" --out "$OUT" "${FRAMES_ARG[@]}"
"$HMDO" object segment "$SESSION" --method "${SEGMENT:-classical}" --template "$TEMPLATE" \
  --out "$OUT/masks" "${FRAMES_ARG[@]}"
"$HMDO" object pose "$SESSION" --rig "$RIG" --template "$TEMPLATE" --masks "$OUT/masks" \
  --hands "$OUT" --out "$OUT" --population "${POPULATION:-500}" \
  --generations "${GENERATIONS:-${ITERATIONS:-20}}" --tracking-population "${TRACKING_POPULATION:-250}" "${FRAMES_ARG[@]}"
"$HMDO" object deform "$SESSION" --rig "$RIG" --template "$TEMPLATE" --poses "$OUT/poses.json" --hands "$OUT" \
  --masks "$OUT/masks" --deform-iterations "${DEFORM_ITERATIONS:-4}" --out "$OUT" "${FRAMES_ARG[@]}"
if [[ -d "$SESSION/truth" ]]; then
  "$HMDO" evaluate "$OUT" --truth "$SESSION" --json "$OUT/evaluation.json"
fi
"$HMDO" export "$OUT" --session "$SESSION" --template "$TEMPLATE" --archive "$OUT/archive.npz" --ply "$OUT/export"
echo "sequence: $OUT (archive: $OUT/archive.npz, per-frame PLY: $OUT/export/)"
