#!/usr/bin/env bash
# Idempotent bootstrap of the cmlf workspace on a fresh machine (docs/ros2-without-apt.md).
#   1. .venv with Python 3.11
#   2. every dependency pinned in requirements.txt (skipped when the file is unchanged)
#   3. the two build fix-ups of ENVIRONMENT.md (rewrite the wheels' build-container paths)
#   4. a `ros2` command (tools/ros2_shim.py) on the venv's PATH when no real ros2cli exists
#   5. colcon build of src/ honouring colcon.meta (skipped when src/ is unchanged)
# Every step records a stamp under .venv/.cmlf/, so a re-run with nothing changed is quick.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
STAMPS="$VENV/.cmlf"
PY="${CMLF_PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3

log() { printf '[bootstrap] %s\n' "$*"; }

if [ ! -x "$VENV/bin/python" ]; then
  ver=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
  if [ "$ver" != "3.11" ]; then
    echo "[bootstrap] error: ROS 2 Jazzy wheels need CPython 3.11, found $PY = $ver" >&2
    exit 1
  fi
  log "creating $VENV"
  "$PY" -m venv "$VENV"
fi
mkdir -p "$STAMPS" log

req_hash=$(sha256sum requirements.txt | cut -d' ' -f1)
if [ "$(cat "$STAMPS/requirements" 2>/dev/null)" != "$req_hash" ]; then
  log "installing requirements.txt (first run takes a few minutes)"
  "$VENV/bin/python" -m pip install --disable-pip-version-check -q -r requirements.txt
  echo "$req_hash" > "$STAMPS/requirements"
  rm -f "$STAMPS/fixups"
fi

if [ ! -f "$STAMPS/fixups" ]; then
  log "applying the CMake path fix-ups"
  "$VENV/bin/python" "$ROOT/tools/cmake_fixups.py" "$VENV"
  touch "$STAMPS/fixups"
fi

# A real ros2cli (apt install) wins; otherwise the shim, which says so in --help.
if [ ! -e "$VENV/bin/ros2" ] || grep -q cmlf-ros2-shim "$VENV/bin/ros2" 2>/dev/null; then
  if ! command -v ros2 >/dev/null 2>&1 || [ "$(command -v ros2)" = "$VENV/bin/ros2" ]; then
    cat > "$VENV/bin/ros2" <<SH
#!/usr/bin/env bash
# cmlf-ros2-shim: minimal 'ros2 run' / 'ros2 pkg executables' (no ros2cli on this machine)
exec "$VENV/bin/python" "$ROOT/tools/ros2_shim.py" "\$@"
SH
    chmod +x "$VENV/bin/ros2"
  fi
fi

# models/ is installed into share/cmlf_ros/models, so it is part of the build input
src_hash=$( (cat colcon.meta; find src models -type f -not -name '*.pyc' -not -path '*/__pycache__/*' -print0 2>/dev/null \
  | sort -z | xargs -0 sha256sum) | sha256sum | cut -d' ' -f1)
if [ "$(cat "$STAMPS/build" 2>/dev/null)" != "$src_hash" ] || [ ! -f install/setup.bash ]; then
  log "colcon build"
  (
    # colcon's own setup scripts reference unset variables
    set +u
    export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
    export PATH="$VENV/bin:$PATH"
    "$VENV/bin/colcon" --log-base log build --metas colcon.meta \
      --event-handlers console_cohesion- status- summary+ \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF > log/colcon-last.txt 2>&1 \
      || { cat log/colcon-last.txt >&2; exit 1; }
  )
  echo "$src_hash" > "$STAMPS/build"
fi
log "ready (source tools/env.sh to use the workspace)"
