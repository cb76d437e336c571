#!/usr/bin/env bash
# Calibrate the synthetic 10-camera rig from rendered ChArUco boards, as a chain of `hmdo` subcommands
# through explicit files, and check the result against the true rig:
#   1. the paper's rig                                  -> OUT/rig_true.json
#   2. a board moved through its volume, every camera   -> OUT/session/ (images, board.json, truth/)
#   3. detection + intrinsics + extrinsics + rig BA     -> OUT/calib/rig.json (+ report, coverage/, EasyMocap, COLMAP)
#   4. the check against new views and the true rig     -> OUT/check.json; exit 1 when out of tolerance
# Environment: FRAMES (100), SCALE (0.25), CAMERAS (10); tolerances through CHECK_ARGS.
set -euo pipefail
out=${1:-calibrate_rig_out}
frames=${FRAMES:-100}
scale=${SCALE:-0.25}
cameras=${CAMERAS:-10}
mkdir -p "$out"
hmdo synth rig --cameras "$cameras" --out "$out/rig_true.json"
hmdo synth board --rig "$out/rig_true.json" --frames "$frames" --scale "$scale" --out "$out/session"
hmdo calib charuco "$out/session" --board "$out/session/board.json" --out "$out/calib/rig.json" \
  --easymocap "$out/calib/easymocap" --colmap "$out/calib/colmap"
hmdo calib convert "$out/calib/easymocap" --to rig --out "$out/calib/rig_from_easymocap.json"
# shellcheck disable=SC2086
hmdo calib check "$out/calib/rig.json" "$out/session" --truth "$out/session/truth/rig.json" \
  --out "$out/check.json" ${CHECK_ARGS:-}
echo "calibrated rig: $out/calib/rig.json (report: $out/calib/rig_report.json, coverage: $out/calib/coverage/)"
