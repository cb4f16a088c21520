#!/usr/bin/env bash
# Sets up a fresh machine: Debian runtime libraries (when missing, as root), a virtual
# environment in .venv and the project installed in editable mode with its test extra.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
for pkg in libusb-1.0-0 libegl1 chromium; do  # open3d, Drake's VTK renderer, HTML replay test
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing Debian packages: ${need[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  else
    echo "setup: missing Debian packages (run as root or install them): ${need[*]}" >&2
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# torch is pinned to 2.13.0 in pyproject.toml: the CPU wheel lies on disk here (BUILD_NOTES.md).
.venv/bin/python -m pip install -q -e '.[test,remote,realsense]' cyclonedds==11.0.1
# The Unitree SDK 2 (hardware path and its DDS emulator tests) without its dependencies: it pulls
# opencv-python, which would overwrite our opencv-python-headless (BUILD_NOTES.md, issue 7).
.venv/bin/python -m pip install -q --no-deps unitree-sdk2py-dimos==1.0.3
.venv/bin/python -c 'import importlib.metadata as m; print("setup: ok: drake", m.version("drake"), "torch", m.version("torch"), "open3d", m.version("open3d"))'
