#!/usr/bin/env bash
# The demo, as a chain of `hmdo` subcommands through explicit files (what `make demo` runs):
#   1. the paper's 10-camera rig        -> OUT/rig.json
#   2. a procedural zodiac doll          -> OUT/tiger.ply (watertight, genus 0)
#   3. a rendered synthetic session      -> OUT/session/ (images, plates, truth, timestamps)
#      with a contact sheet and a report -> OUT/session/contact_sheet.png, report.md
# Rerunning resumes: complete frames are kept.
set -euo pipefail
out=${1:-demo_out}
kind=${DEMO_KIND:-tiger}
frames=${DEMO_FRAMES:-5}
mkdir -p "$out"
hmdo synth rig --out "$out/rig.json"
[ -f "$out/$kind.ply" ] || hmdo synth doll --kind "$kind" --out "$out/$kind.ply"
hmdo synth render --rig "$out/rig.json" --doll "$out/$kind.ply" --frames "$frames" --out "$out/session"
echo
echo "demo done: look at $out/session/contact_sheet.png and read $out/session/report.md"
