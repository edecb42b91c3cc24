#!/usr/bin/env bash
# Set up everything aam-workbench needs on a fresh Debian/Ubuntu machine, idempotently:
#  - system packages for Qt (xcb), OpenGL (Mesa) and a virtual display (Xvfb) for headless tests;
#  - a virtual environment in .venv with the package (editable) and its test extras.
# Re-running is cheap: apt is skipped when the packages are present, pip when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES="xvfb xauth libxcb-icccm4 libxcb-keysyms1 libxcb-image0 libxcb-render-util0 libxcb-xkb1
 libxkbcommon-x11-0 libxcb-randr0 libxcb-shape0 libxcb-xinerama0 libxcb-cursor0 libegl1 libgl1 libglx-mesa0
 libgl1-mesa-dri libfontconfig1 libdbus-1-3"
missing=""
for p in $APT_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing system packages:$missing" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
  elif command -v sudo >/dev/null; then
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
  else
    echo "setup: please install these system packages:$missing" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.aam-workbench-installed
want=$(cat pyproject.toml | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[test]'
  echo "$want" > "$stamp"
fi

# Node.js and the Khronos glTF validator (npm "gltf-validator"): the glTF export tests run the real
# validator. Installed into .cache/node (gitignored); skipped when the pinned version is there.
GLTF_VALIDATOR_VERSION=2.0.0-dev.3.10
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing nodejs and npm" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
  elif command -v sudo >/dev/null; then
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
  else
    echo "setup: please install nodejs and npm (the glTF validator tests need them)" >&2
  fi
fi
if command -v npm >/dev/null; then
  pkg=.cache/node/node_modules/gltf-validator/package.json
  if [ ! -f "$pkg" ] || ! grep -q "\"version\": \"$GLTF_VALIDATOR_VERSION\"" "$pkg"; then
    mkdir -p .cache/node
    npm install --prefix .cache/node --no-audit --no-fund --loglevel=error --no-save \
      "gltf-validator@$GLTF_VALIDATOR_VERSION" >/dev/null
  fi
fi
