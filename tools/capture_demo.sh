#!/usr/bin/env bash
# Capture demo, as a chain of `hmdo` subcommands through explicit files:
#   1. the paper's 10-camera rig                          -> OUT/rig.json
#   2. the trigger emulator on a pty (a separate process)  -> its port path in OUT/port.txt
#   3. a recording from 10 sim cameras fed by its pulses   -> OUT/session/ (frames, timestamps, manifest)
#   4. the audit of that session                           -> OUT/audit.json, exit 1 if out of tolerance
#   5. the same with --trigger emulate (in-process, cameras wired to the pulses) and a camera fault
set -euo pipefail
out=${1:-capture_demo_out}
frames=${DEMO_FRAMES:-20}
rate=${DEMO_RATE:-30}
rm -rf "$out/session" "$out/session_fault" "$out/port.txt"
mkdir -p "$out"
hmdo synth rig --out "$out/rig.json"

hmdo capture emulate-trigger --port-file "$out/port.txt" --duration-s 120 --serial DEMO0001 &
emu=$!
trap 'kill $emu 2>/dev/null || true' EXIT
for _ in $(seq 600); do [ -s "$out/port.txt" ] && break; kill -0 $emu 2>/dev/null || break; sleep 0.1; done
[ -s "$out/port.txt" ] || { echo "capture demo: the trigger emulator did not start (no $out/port.txt)" >&2; exit 1; }
port=$(cat "$out/port.txt")
echo "trigger emulator on $port"

hmdo capture record --rig "$out/rig.json" --trigger "$port" --cameras sim --n-frames "$frames" --rate-hz "$rate" \
  --out "$out/session"
audit_rc=0
# shellcheck disable=SC2086  # DEMO_AUDIT_ARGS: other tolerances, e.g. "--max-skew-ms 1"
hmdo capture audit "$out/session" --json "$out/audit.json" ${DEMO_AUDIT_ARGS:-} || audit_rc=$?
# The emulator is a Python timer: on a loaded machine its pulses run late, and its trigger log says when they
# really fired (the audit notes it; every camera still exposed on the one edge). A gap, a duplicate, a camera
# off its pulse or a stalled trigger fail the audit: exit 1.
[ "$audit_rc" -eq 0 ] || echo "audit exit $audit_rc: out of tolerance (see the problems above)"
kill $emu 2>/dev/null || true

echo
echo "fault injection: cam_04 stops after 5 frames (record exits 1, the audit shows the gap)"
hmdo capture record --rig "$out/rig.json" --trigger emulate --cameras sim --n-frames "$frames" --rate-hz "$rate" \
  --out "$out/session_fault" --stop-camera-after cam_04=5 || echo "record exit $? (expected 1)"
fault_rc=0
hmdo capture audit "$out/session_fault" || fault_rc=$?
echo "audit exit $fault_rc (expected 1)"
[ "$fault_rc" -eq 1 ] || { echo "capture demo: the fault was not caught by the audit" >&2; exit 1; }
echo
echo "capture demo done: $out/session (audited, exit $audit_rc), $out/session_fault (with its gap)"
exit "$audit_rc"
