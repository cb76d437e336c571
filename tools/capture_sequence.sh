#!/usr/bin/env bash
# A capture session of a hand manipulating a plush doll, as a chain of `hmdo` subcommands through explicit files.
# The capture stand-in is the synthetic world's interaction sequence (`hmdo synth sequence`), not the emulated
# trigger + sim cameras of tools/capture_demo.sh: the sim cameras render a doll moving rigidly with no hand and
# write no ground truth, whereas `synth sequence` renders a hand deforming the doll with
# background plates, a simulated 2D keypoint detector (kp2d.json) and truth/ to evaluate against (the soft-body
# stand-in of hmdo_geom/synth/contact_truth.py, checked frame by frame: an invalid truth stops this script, exit 1).
# tools/capture_demo.sh shows the real capture path (trigger protocol, recorder, audit); `hmdo capture record
# --replay OUT/session` pushes these images through the trigger timing.
#   1. the paper's rig with CAMERAS cameras                -> OUT/rig.json (full resolution, 2048×1536)
#   2. the interaction sequence at SCALE                   -> OUT/session/ (cams/, background/, kp2d.json,
#                                                             manifest.json, timestamps.csv, truth/ incl. the
#                                                             true rig at image scale: truth/rig.json)
#   3. a template with the doll's true shape               -> OUT/template/ (template.ply, template.json, graph.npz)
#      (a stand-in for tools/build_template.sh, which builds one from a synthetic RGB-D scan; this one keeps the
#      truth's vertex order, so `hmdo evaluate` reports true per-vertex errors)
#
# usage: tools/capture_sequence.sh [OUT] [DOLL] [FORM] [FRAMES]
#   OUT     output folder (default capture_sequence_out)   DOLL  tiger, rabbit, … (default tiger)
#   FORM    poke | pinch | squeeze | rotate (default squeeze)   FRAMES  frames (default 12)
# Environment: SCALE (0.25: 512×384 images), CAMERAS (10), SEED (0), GRAPH_NODES (600), MATERIAL (plush | stiff).
# Next: tools/reconstruct_sequence.sh OUT/session OUT/session/truth/rig.json OUT/template OUT/seq
set -euo pipefail
OUT="${1:-capture_sequence_out}"
DOLL="${2:-tiger}"
FORM="${3:-squeeze}"
FRAMES="${4:-12}"
SCALE="${SCALE:-0.25}"
CAMERAS="${CAMERAS:-10}"
SEED="${SEED:-0}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HMDO="${HMDO:-$HERE/.venv/bin/hmdo}"
command -v "$HMDO" >/dev/null 2>&1 || HMDO=hmdo
mkdir -p "$OUT"

"$HMDO" synth rig --cameras "$CAMERAS" --seed "$SEED" --out "$OUT/rig.json"
"$HMDO" synth sequence --doll "$DOLL" --form "$FORM" --n-frames "$FRAMES" --rig "$OUT/rig.json" --scale "$SCALE" \
  --seed "$SEED" --material "${MATERIAL:-plush}" --out "$OUT/session"
"$HMDO" template repair "$OUT/session/truth/object.ply" --out "$OUT/template" --no-remesh \
  --graph-nodes "${GRAPH_NODES:-600}"
"$HMDO" template check "$OUT/template" > "$OUT/template/check.json"
echo "session: $OUT/session (rig at image scale: $OUT/session/truth/rig.json), template: $OUT/template"
