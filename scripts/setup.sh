#!/usr/bin/env bash
# `make setup`: install whatever is missing on this machine, and nothing that is already there.
#   1. Debian's libusb-1.0-0 (open3d needs it to import)
#   2. the venv .venv with the pinned Python dependencies (requirements.in, pinned by
#      requirements.lock)
#   3. nbv_interfaces built with CMake and installed into the venv
#   4. the root package installed (editable) into the venv
# Each step keeps a stamp holding a hash of its inputs, so a second run does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=$ROOT/.venv
PY=${PYTHON:-python3}
say() { printf '[setup] %s\n' "$*"; }
hash_of() { cat "$@" | sha256sum | cut -c1-16; }
stamp_ok() { [ -f "$VENV/.stamp-$1" ] && [ "$(cat "$VENV/.stamp-$1")" = "$2" ]; }
stamp() { echo "$2" > "$VENV/.stamp-$1"; }

# 1. Debian packages
if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then
    say 'installing libusb-1.0-0 (needed by open3d)'
    SUDO=''; [ "$(id -u)" = 0 ] || SUDO='sudo'
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
for tool in cmake make g++; do
    command -v "$tool" >/dev/null || { echo "[setup] $tool is required (apt-get install cmake build-essential)"; exit 1; }
done

# 2. venv and pinned dependencies
if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV with $($PY --version)"
    "$PY" -m venv "$VENV"
fi
h=$(hash_of requirements.in requirements.lock)
if ! stamp_ok requirements "$h"; then
    say 'installing pinned dependencies (requirements.in constrained by requirements.lock)'
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check \
        -r requirements.in -c requirements.lock
    stamp requirements "$h"
fi

# 3. nbv_interfaces (rosidl) into the venv, which is its install prefix
h=$(hash_of nbv_interfaces/CMakeLists.txt nbv_interfaces/package.xml nbv_interfaces/msg/* \
    nbv_interfaces/srv/* nbv_interfaces/action/* requirements.lock)
if ! stamp_ok interfaces "$h" || [ ! -d "$VENV/lib/python3.11/site-packages/nbv_interfaces" ]; then
    say 'building nbv_interfaces'
    rm -rf build/nbv_interfaces
    mkdir -p build/nbv_interfaces
    (
        cd build/nbv_interfaces
        export VIRTUAL_ENV=$VENV PATH=$VENV/bin:$PATH
        cmake "$ROOT/nbv_interfaces" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
            -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF >cmake.log 2>&1 \
            || { tail -30 cmake.log; exit 1; }
        make -j"$(nproc)" >make.log 2>&1 || { tail -30 make.log; exit 1; }
        make install >install.log 2>&1 || { tail -30 install.log; exit 1; }
    )
    stamp interfaces "$h"
fi

# 4. the root package, editable, so the console scripts run this checkout
h=$(hash_of setup.py setup.cfg package.xml)
if ! stamp_ok package "$h" || [ ! -x "$VENV/bin/nbv" ]; then
    say 'installing the nbv_cell package (editable)'
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps \
        --no-build-isolation --use-pep517 -e .
    stamp package "$h"
fi
say 'ready'
