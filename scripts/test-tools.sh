#!/usr/bin/env bash
# Tools the end-to-end tests use to check our files with other people's
# readers: the `mcap` and `jsonschema` Python packages in .deps/venv, and
# Foxglove's official SceneUpdate JSON schema from npm's @foxglove/schemas.
# Idempotent.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
venv="$deps/venv"
stamp="$venv/.ata-tools-v1"
if [ ! -f "$stamp" ]; then
  echo "setting up $venv (mcap, jsonschema)" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check mcap==1.6.0 jsonschema==4.26.0
  touch "$stamp"
fi
schema="$deps/foxglove-schemas/SceneUpdate.json"
if [ ! -f "$schema" ]; then
  echo "fetching @foxglove/schemas@2.1.0 (Foxglove's official JSON schemas)" >&2
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  (cd "$tmp" && npm pack --silent @foxglove/schemas@2.1.0 >/dev/null && tar xzf foxglove-schemas-2.1.0.tgz)
  mkdir -p "$deps/foxglove-schemas"
  node -e '
    const s = require(process.argv[1] + "/package/dist/jsonschema/index.js");
    require("fs").writeFileSync(process.argv[2], JSON.stringify(s.SceneUpdate, null, 1));
  ' "$tmp" "$schema"
fi
