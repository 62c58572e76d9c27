#!/usr/bin/env bash
# Set up labkit on this machine: system libraries, .venv, the pinned stack, the package and a
# Jupyter kernel named "labkit" for papermill. Idempotent and quick when nothing changed.
# Called by `make reproduce` and `make test`; run it by hand with `bash scripts/setup.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
STAMP="$VENV/.labkit-setup"

# 1. System libraries the wheels need: Open3D (libusb-1.0, libgomp), VTK/pyvista off-screen
#    rendering through EGL (libEGL, libGL), OpenCV (libGL not needed for -headless).
need_pkgs=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib "libusb-1.0.so.0" || need_pkgs+=(libusb-1.0-0)
have_lib "libgomp.so.1"    || need_pkgs+=(libgomp1)
have_lib "libEGL.so.1"     || need_pkgs+=(libegl1)
have_lib "libGL.so.1"      || need_pkgs+=(libgl1)
have_lib "libEGL_mesa.so.0" || need_pkgs+=(libegl-mesa0)
if [ ${#need_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${need_pkgs[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
  else
    echo "setup: missing system libraries; install them with:" >&2
    echo "  sudo apt-get update && sudo apt-get install -y ${need_pkgs[*]}" >&2
    exit 1
  fi
fi

# 2. The virtual environment.
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -c 'import sys; assert sys.version_info >= (3, 11), "labkit needs Python >= 3.11"'
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
fi

# 3. The pinned stack and the package, when environment.txt or pyproject.toml changed.
if [ ! -f "$STAMP" ] || [ environment.txt -nt "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "setup: installing environment.txt and labkit into $VENV"
  "$VENV/bin/python" -m pip install -q -r environment.txt
  "$VENV/bin/python" -m pip install -q --no-deps -e .
  # 4. A Jupyter kernel for this environment (inside the venv, found by its jupyter/papermill).
  "$VENV/bin/python" -m ipykernel install --sys-prefix --name labkit \
      --display-name "Python (labkit)" >/dev/null
  touch "$STAMP"
fi
