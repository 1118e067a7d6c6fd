#!/usr/bin/env bash
# Idempotent set-up: Debian packages, a .venv with the pinned CPU torch, and priorlens itself.
# Re-running it does nothing once everything is in place.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for pkg in chromium libusb-1.0-0 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "bootstrap: installing Debian packages: ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "bootstrap: missing Debian packages ${need_apt[*]} (run as root to install them)" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.priorlens-installed
want=$(cat pyproject.toml scripts/bootstrap.sh | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "bootstrap: installing Python packages into .venv"
  pip_install() {  # quiet, without the notes this machine's pip config prints about absent indexes
    .venv/bin/pip install -q "$@" 2>&1 | { grep -v "^WARNING: Location '.*' is ignored" || true; }
    return "${PIPESTATUS[0]}"
  }
  pip_install --upgrade pip
  # The pinned CPU build first: an unpinned torch would pull a multi-GB CUDA build.
  pip_install torch==2.13.0
  pip_install -e '.[dev]'
  echo "$want" > "$stamp"
fi
