#!/usr/bin/env bash
# One-command set-up on a Debian bookworm machine (root, GPU optional). Idempotent: it skips what is
# already present, so running it again costs seconds.
#
#   1. System packages: Mesa's lavapipe Vulkan driver from bookworm-backports (SAPIEN/ManiSkill CPU
#      rendering needs Mesa >= 25 for VK_KHR_external_semaphore_fd; bookworm's 22.3 lacks it), the
#      Vulkan loader, and EGL + OSMesa for MuJoCo offscreen rendering. On a machine with an NVIDIA
#      Vulkan driver the lavapipe step is skipped and the GPU path is left alone.
#   2. .venv/ at the repository root with torch==2.13.0 (the local CPU wheel) and this project
#      installed editable with its extras (GEOALIGN_EXTRAS, default "all").
#   3. The official depth-anything-v2 code (no weights), the parity reference of the GEP tests.
#   4. An overlay with numpy 1.26.4 in .venv/overlays/numpy1 for ManiSkill's mplib motion planners,
#      which segfault under numpy 2 (used only in their own subprocess; see tasks/README.md).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PYTHON="${PYTHON:-python3}"
EXTRAS="${GEOALIGN_EXTRAS:-all}"
log() { echo "[setup] $*"; }

# ---------------------------------------------------------------- 1. system packages
nvidia_vulkan() {
    local f
    for f in /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json \
             /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; do
        [ -f "$f" ] && return 0
    done
    return 1
}
mesa_vulkan_ok() {
    local v
    v="$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)"
    [ -n "$v" ] && [ -f /usr/share/vulkan/icd.d/lvp_icd.json ] && dpkg --compare-versions "$v" ge 25
}
missing_pkgs() {
    local p
    for p in "$@"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || echo "$p"
    done
}

if command -v dpkg-query >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    base_missing="$(missing_pkgs libvulkan1 libegl1 libgl1 libosmesa6 libgl1-mesa-dri libglib2.0-0)"
    want_lavapipe=0
    if nvidia_vulkan; then
        log "NVIDIA Vulkan driver found: leaving the GPU render path alone"
    elif ! mesa_vulkan_ok; then
        want_lavapipe=1
    fi
    if [ -n "$base_missing" ] || [ "$want_lavapipe" = 1 ]; then
        if [ -n "$SUDO" ] && ! command -v sudo >/dev/null 2>&1; then
            log "ERROR: need root (or sudo) to install: $base_missing ${want_lavapipe:+mesa-vulkan-drivers (bookworm-backports)}"
            exit 1
        fi
        export DEBIAN_FRONTEND=noninteractive
        if [ "$want_lavapipe" = 1 ] && ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
            log "adding the bookworm-backports apt source"
            echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
        fi
        log "apt-get update"
        $SUDO apt-get update -qq
        if [ -n "$base_missing" ]; then
            log "installing: $base_missing"
            # shellcheck disable=SC2086
            $SUDO apt-get install -y -qq --no-install-recommends $base_missing >/dev/null
        fi
        if [ "$want_lavapipe" = 1 ]; then
            log "installing mesa-vulkan-drivers (lavapipe) from bookworm-backports"
            $SUDO apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null
        fi
    else
        log "system packages present"
    fi
else
    log "not a Debian system: install a Vulkan driver (lavapipe >= Mesa 25 or NVIDIA) and EGL/OSMesa yourself"
fi

# ---------------------------------------------------------------- 2. virtual environment
STAMP="$VENV/.geoalign-setup"
want_stamp="$(cat "$ROOT/pyproject.toml" "$ROOT/scripts/setup.sh" | sha256sum | cut -d' ' -f1) $EXTRAS"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want_stamp" ] && "$VENV/bin/python" -c "import geoalign_rl" 2>/dev/null; then
    log ".venv up to date"
else
    [ -x "$VENV/bin/python" ] || { log "creating $VENV"; "$PYTHON" -m venv "$VENV"; }
    PIP="$VENV/bin/python -m pip"
    $PIP install -q --upgrade "pip>=24" "setuptools>=68" wheel
    # torch first, from the local CPU wheel; the constraint keeps every later resolve on it.
    $PIP install -q "torch==2.13.0"
    CONSTRAINTS="$VENV/constraints.txt"
    echo "torch==2.13.0" > "$CONSTRAINTS"
    log "installing geoalign-rl[$EXTRAS] (editable)"
    $PIP install -q -c "$CONSTRAINTS" -e "$ROOT[$EXTRAS]"
    $PIP check || log "WARNING: pip check reports conflicts (see above)"
    echo "$want_stamp" > "$STAMP"
fi

# ---------------------------------------------------------------- 3. reference code for tests
# The official Depth Anything V2 code (code only, no weights) is the parity reference of the tests.
# It declares Python >= 3.12 and imports cv2/torchvision at import time, so it is installed without
# its dependencies and the tests stub those two modules (only its preprocessing uses them).
if ! "$VENV/bin/python" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('depth_anything_v2') is None)"; then
    log "installing the official depth-anything-v2 code (test reference)"
    WHEELS="$(mktemp -d)"
    "$VENV/bin/python" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 -d "$WHEELS" "depth-anything-v2==0.1.0"
    "$VENV/bin/python" -m pip install -q --no-deps --ignore-requires-python "$WHEELS"/depth_anything_v2-*.whl
    rm -rf "$WHEELS"
fi

# ---------------------------------------------------------------- 4. numpy 1.x overlay for mplib
OVERLAY="$VENV/overlays/numpy1"
if [ ! -f "$OVERLAY/numpy/__init__.py" ]; then
    log "installing the numpy 1.26.4 overlay for ManiSkill's motion planners"
    "$VENV/bin/python" -m pip install -q --target "$OVERLAY" --no-deps "numpy==1.26.4"
fi
log "done: activate with 'source .venv/bin/activate', then try 'geoalign doctor'"
