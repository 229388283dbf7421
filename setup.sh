#!/usr/bin/env bash
# Set up atmos-warp from a fresh clone: system libraries for headless OpenGL, a virtual
# environment in .venv with the pinned Python packages (constraints.txt), the package itself
# (editable) and its test tools. Safe to run again; it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")"

PYTHON=${PYTHON:-}
if [ -z "$PYTHON" ]; then
  for candidate in python3.11 python3.12 python3; do
    if command -v "$candidate" >/dev/null 2>&1; then PYTHON=$candidate; break; fi
  done
fi
[ -n "$PYTHON" ] || { echo "setup.sh: no python3 found; install Python 3.11 (apt-get install python3)" >&2; exit 1; }

apt_install() {
  # Only as root with apt (Debian/Ubuntu); elsewhere say what is missing.
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >/dev/null
  else
    echo "setup.sh: please install these system packages: $*" >&2
  fi
}

# Headless OpenGL for the pyrender preview (EGL with Mesa's software rasterizer), Xvfb for the window.
missing=()
ldconfig -p | grep -q 'libEGL.so.1 ' || missing+=(libegl1)
ldconfig -p | grep -q 'libEGL_mesa.so.0 ' || missing+=(libegl-mesa0)
ldconfig -p | grep -q 'libGL.so.1 ' || missing+=(libgl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] || missing+=(libgl1-mesa-dri)
command -v Xvfb >/dev/null 2>&1 || missing+=(xvfb)
if ! "$PYTHON" -m venv --help >/dev/null 2>&1 || ! "$PYTHON" -c 'import ensurepip' >/dev/null 2>&1; then missing+=(python3-venv); fi
if [ ${#missing[@]} -gt 0 ]; then apt_install "${missing[@]}"; fi

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c constraints.txt -e ".[test]"
# Compile the Warp kernels into the kernel cache now ($WARP_CACHE_PATH, else Warp's default), so the
# first fit or render does not spend a minute compiling them.
.venv/bin/python -m app.compile_kernels
echo "setup.sh: ready (.venv/bin/atmos-warp, .venv/bin/python -m pytest)" >&2
