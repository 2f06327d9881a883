#!/usr/bin/env bash
# Make sure SAPIEN finds a Vulkan device; install Mesa's lavapipe from bookworm-backports if not.
# Usage: scripts/setup_vulkan.sh PYTHON
set -u
PY="${1:-python3}"

probe() {
  "$PY" - <<'PYEOF' >/dev/null 2>&1
import sapien
sapien.render.RenderSystem()
PYEOF
}

if probe; then
  echo "[setup] SAPIEN found a Vulkan rendering device."
  exit 0
fi

echo "[setup] SAPIEN found no Vulkan device; installing mesa-vulkan-drivers (>= 23) from bookworm-backports."
advice() {
  cat >&2 <<'MSG'
[setup] Could not install a Vulkan driver automatically.
        SAPIEN needs a Vulkan device. On Debian 12 without a GPU, install Mesa >= 23 (lavapipe):
          1. add the 'bookworm-backports' suite to your apt sources (same URIs as 'bookworm'),
          2. sudo apt-get update && sudo apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1
        Then rerun 'make setup'.
MSG
}

if [ "$(id -u)" != "0" ] || ! command -v apt-get >/dev/null 2>&1; then
  advice; exit 1
fi

SRC=/etc/apt/sources.list.d/debian.sources
BP=/etc/apt/sources.list.d/bookworm-backports.sources
if [ ! -f "$BP" ]; then
  if [ ! -f "$SRC" ]; then advice; exit 1; fi
  # Reuse the URIs of the entry that carries the 'bookworm' suite; never hard-code a mirror.
  uris=$(awk '/^URIs:/{u=$2} /^Suites:/ && / bookworm( |$)/{print u; exit}' "$SRC")
  key=$(awk '/^Signed-By:/{print $2; exit}' "$SRC")
  if [ -z "$uris" ]; then advice; exit 1; fi
  printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
    "$uris" "${key:-/usr/share/keyrings/debian-archive-keyring.gpg}" > "$BP"
fi
export DEBIAN_FRONTEND=noninteractive
if ! apt-get update -qq >/dev/null || \
   ! apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null; then
  advice; exit 1
fi
if probe; then
  echo "[setup] SAPIEN now renders with Mesa lavapipe."
else
  advice; exit 1
fi
