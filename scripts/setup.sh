#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: venv, PyPI dependencies (ROS 2 Jazzy wheels), the interface
# package built with rosidl into the venv, and biped_planner itself. Needs Python 3.12 (or 3.11),
# cmake and a C/C++ compiler.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=${BIPED_VENV:-$ROOT/.venv}

find_python() {
  for p in "${PYTHON:-}" python3.12 /root/.pyenv/versions/3.12.1/bin/python python3.11 python3; do
    [ -n "$p" ] && command -v "$p" >/dev/null 2>&1 || continue
    if "$p" -c "import sys; sys.exit(0 if sys.version_info[:2] in ((3, 12), (3, 11)) else 1)" 2>/dev/null; then
      echo "$p"; return 0
    fi
  done
  echo "need Python 3.12 or 3.11 (ROS 2 Jazzy wheels)" >&2; return 1
}

stamp() { cat "$@" 2>/dev/null | sha256sum | cut -c1-16; }

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$(find_python)" -m venv "$VENV"
fi
PY=$VENV/bin/python
deps_stamp=$(stamp requirements.txt requirements-build.txt)
if [ "$(cat "$VENV/.deps_stamp" 2>/dev/null)" != "$deps_stamp" ]; then
  echo "[setup] installing Python dependencies"
  "$PY" -m pip install -q -r requirements.txt -r requirements-build.txt
  echo "$deps_stamp" > "$VENV/.deps_stamp"
fi

iface_stamp=$(stamp msg_config/CMakeLists.txt msg_config/package.xml msg_config/msg/*.msg msg_config/srv/*.srv \
  msg_config/action/*.action)
if [ "$(cat "$VENV/.iface_stamp" 2>/dev/null)" != "$iface_stamp" ] \
   || ! "$PY" -c 'import biped_planner_interfaces.action' 2>/dev/null; then
  echo "[setup] building biped_planner_interfaces (rosidl) into the venv"
  build=$ROOT/build/biped_planner_interfaces
  rm -rf "$build" && mkdir -p "$build"
  (cd "$build" \
    && CMAKE_PREFIX_PATH=$VENV AMENT_PREFIX_PATH=$VENV cmake "$ROOT/msg_config" \
         -DCMAKE_INSTALL_PREFIX="$VENV" -DCMAKE_PREFIX_PATH="$VENV" -DPython3_EXECUTABLE="$PY" \
         -DBIPED_FIX_WHEEL_INCLUDES=ON -DBUILD_TESTING=OFF > cmake.log 2>&1 \
    && make -j"$(nproc)" > make.log 2>&1 && make install > install.log 2>&1) \
    || { echo "[setup] interface build failed; logs in $build" >&2; tail -30 "$build"/*.log >&2; exit 1; }
  "$PY" -c 'import biped_planner_interfaces.srv, biped_planner_interfaces.action'
  echo "$iface_stamp" > "$VENV/.iface_stamp"
fi

pkg_stamp=$(stamp setup.py)
if [ "$(cat "$VENV/.pkg_stamp" 2>/dev/null)" != "$pkg_stamp" ] || [ ! -x "$VENV/bin/biped-planner" ]; then
  echo "[setup] installing biped_planner (editable)"
  "$PY" -m pip install -q --no-deps --no-build-isolation -e .
  echo "$pkg_stamp" > "$VENV/.pkg_stamp"
fi
