#!/usr/bin/env bash
# The nuScenes devkit's own environment, .venv-nuscenes: nuscenes-devkit 1.2.0 pins numpy<2, which
# priorlens's environment (rerun-sdk) cannot have, so priorlens never imports it. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-nuscenes
PY=$(command -v python3.11 || command -v python3)
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c "import nuscenes" 2>/dev/null; then
    "$VENV/bin/pip" install -q nuscenes-devkit==1.2.0
fi
