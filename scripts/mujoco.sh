#!/usr/bin/env bash
# Fetch MuJoCo 3.17.0 (the only version mujoco-rs 7.0.0 accepts) into
# .deps/mujoco-3.17.0, from the PyPI wheel, since Debian ships 2.2.2 and
# mujoco-rs cannot reach its own download server from a closed network.
# Idempotent: a verified copy is left as it is.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
dir="$root/.deps/mujoco-3.17.0"
lib="$dir/libmujoco.so.3.17.0"
# sha256 of libmujoco.so.3.17.0 inside mujoco-3.17.0-cp311-...-manylinux_2_28_x86_64.whl
want=23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad

verify() { [ -f "$lib" ] && [ "$(sha256sum "$lib" | cut -d' ' -f1)" = "$want" ]; }

if verify && [ -L "$dir/libmujoco.so" ]; then
  exit 0
fi

case "$(uname -sm)" in
  "Linux x86_64") ;;
  *) echo "scripts/mujoco.sh: only Linux x86_64 is automated; install MuJoCo 3.17.0 and set MUJOCO_DYNAMIC_LINK_DIR in .cargo/config.toml" >&2; exit 1 ;;
esac

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "fetching MuJoCo 3.17.0 from PyPI (about 26 MB) into $dir" >&2
# The wheel is pinned by platform and ABI so that every machine gets the same
# binary, whatever its own Python is.
python3 -m pip download --quiet --no-deps --only-binary=:all: \
  --platform manylinux_2_28_x86_64 --python-version 3.11 --implementation cp --abi cp311 \
  --dest "$tmp" mujoco==3.17.0
python3 - "$tmp" <<'PY'
import sys, zipfile, glob, os
tmp = sys.argv[1]
(wheel,) = glob.glob(os.path.join(tmp, "mujoco-3.17.0-*.whl"))
with zipfile.ZipFile(wheel) as z:
    with z.open("mujoco/libmujoco.so.3.17.0") as src, open(os.path.join(tmp, "libmujoco.so.3.17.0"), "wb") as dst:
        dst.write(src.read())
PY
got=$(sha256sum "$tmp/libmujoco.so.3.17.0" | cut -d' ' -f1)
if [ "$got" != "$want" ]; then
  echo "scripts/mujoco.sh: libmujoco.so.3.17.0 has sha256 $got, expected $want; refusing to use it" >&2
  exit 1
fi
mkdir -p "$dir"
mv "$tmp/libmujoco.so.3.17.0" "$lib"
ln -sfn libmujoco.so.3.17.0 "$dir/libmujoco.so"
echo "MuJoCo 3.17.0 ready in $dir" >&2
