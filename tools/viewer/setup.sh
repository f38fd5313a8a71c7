#!/usr/bin/env bash
# Installs the viewer's JavaScript libraries (three.js, pinned by package-lock.json) into
# tools/viewer/node_modules.  Idempotent and quick: does nothing when node_modules matches the lock.
set -euo pipefail
cd "$(dirname "$0")"
stamp=node_modules/.tiltmap-lock.sha256
want=$(sha256sum package-lock.json | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] \
   && [ -f node_modules/three/build/three.module.js ] \
   && [ -f node_modules/three/examples/jsm/controls/OrbitControls.js ]; then
  exit 0
fi
command -v npm >/dev/null || { echo "tools/viewer/setup.sh: npm not found (apt-get install nodejs npm)" >&2; exit 1; }
npm ci --no-audit --no-fund --loglevel=error
echo "$want" > "$stamp"
