#!/usr/bin/env bash
# Calibrate the synthetic 10-camera rig from rendered ChArUco boards, as a chain of `hmdo` subcommands
# through explicit files, and check the result against the true rig:
#   1. the paper's rig                                  -> OUT/rig_true.json
#   2. a board shown to the cameras (each frame facing a random one, ±40°, above the table), rendered
#      into every camera at SCALE (0.5: 1024×768; ~10 min for 10 × 100 images on 2 idle cores)
#                                                       -> OUT/session/ (images, board.json, truth/)
#   3. detection + intrinsics + extrinsics + one global rig bundle adjustment in pycolmap
#                                                       -> OUT/calib/rig.json (+ report, coverage/, EasyMocap, COLMAP)
#   4. the check against new views and the true rig     -> OUT/check.json; exit 1 when out of tolerance
# Environment: FRAMES (100), SCALE (0.5), CAMERAS (10), WORKERS (2: board-rendering processes and detection
# threads), BA (pycolmap | scipy);
# tolerances through CHECK_ARGS.
set -euo pipefail
out=${1:-calibrate_rig_out}
frames=${FRAMES:-100}
scale=${SCALE:-0.5}
cameras=${CAMERAS:-10}
workers=${WORKERS:-2}
ba=${BA:-pycolmap}
mkdir -p "$out"
hmdo synth rig --cameras "$cameras" --out "$out/rig_true.json"
hmdo synth board --rig "$out/rig_true.json" --n-frames "$frames" --scale "$scale" --face-cameras --spread-m 0.3 \
  --max-tilt-deg 40 --workers "$workers" --out "$out/session"
hmdo calib charuco "$out/session" --board "$out/session/board.json" --out "$out/calib/rig.json" --ba "$ba" \
  --threads "$workers" --easymocap "$out/calib/easymocap" --colmap "$out/calib/colmap"
hmdo calib convert "$out/calib/easymocap" --to rig --out "$out/calib/rig_from_easymocap.json"
# shellcheck disable=SC2086
hmdo calib check "$out/calib/rig.json" "$out/session" --truth-rig "$out/session/truth/rig.json" \
  --out "$out/check.json" ${CHECK_ARGS:-}
echo "calibrated rig: $out/calib/rig.json (report: $out/calib/rig_report.json, coverage: $out/calib/coverage/)"
