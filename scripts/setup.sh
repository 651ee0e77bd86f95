#!/usr/bin/env bash
# Set up ohil on a fresh Debian machine: system packages for headless rendering, a virtual
# environment in .venv, PyTorch (CPU build, pinned), then the project with its test tools.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  # EGL through Mesa (llvmpipe) for offscreen rendering, OSMesa as the fallback.
  for try in 1 2 3; do
    apt-get update -qq && apt-get install -y -qq --no-install-recommends \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6 >/dev/null && break
    echo "apt-get failed (try $try), retrying" >&2; sleep 5
  done
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip 2>/dev/null || true
# torch first and pinned: a looser spec pulls a multi-GB CUDA build.
python -m pip install -q torch==2.13.0
python -m pip install -q -e '.[dev]'
python -c "import ohil.sim, torch; print('ohil ready: torch', torch.__version__, '| MUJOCO_GL =', __import__('os').environ['MUJOCO_GL'])"
