#!/usr/bin/env bash
# The demo (what `make demo` runs): the whole workflow on the synthetic studio, one `hmdo` command per step —
# scan → template, board → calibrated rig (world from the ground board), emulated-trigger capture → session,
# reconstruct → evaluate → export. `hmdo demo --print` writes the exact chain of commands as a script.
#   usage: tools/demo.sh [OUT] [extra hmdo demo options, e.g. --doll rabbit --form poke]
# Rerunning resumes: complete steps and frames are kept.
set -euo pipefail
out=${1:-demo_out}
shift || true
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HMDO="${HMDO:-$HERE/.venv/bin/hmdo}"
command -v "$HMDO" >/dev/null 2>&1 || HMDO=hmdo
exec "$HMDO" demo --out "$out" "$@"
