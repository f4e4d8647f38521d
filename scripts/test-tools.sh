#!/usr/bin/env bash
# Tools the end-to-end tests use to check our files and numbers with other
# people's code: the `mcap`, `jsonschema` and `scipy` Python packages in
# .deps/venv (scipy checks the report's statistics), and
# Foxglove's official SceneUpdate and CompressedImage JSON schemas from npm's
# @foxglove/schemas; Mesa's EGL for rendering image observations and its
# software Vulkan driver for the wgpu backend's tests; openssl
# for the TLS test's certificates; qemu's user-mode emulator for the SIMD
# test; Slurm and munge for the single-node
# Slurm cluster the Slurm test starts (scripts/slurm-cluster.sh).
# Idempotent.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
venv="$deps/venv"
stamp="$venv/.ata-tools-v2"
if [ ! -f "$stamp" ]; then
  echo "setting up $venv (mcap, jsonschema, scipy)" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check mcap==1.6.0 jsonschema==4.26.0 scipy==1.16.3
  touch "$stamp"
fi
# Debian packages the tests need, installed with apt-get when missing.
apt_install() {
  if command -v apt-get >/dev/null; then
    echo "installing $* for the tests" >&2
    sudo_=""; [ "$(id -u)" = 0 ] || sudo_="sudo"
    $sudo_ apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq "$@" >/dev/null
  else
    echo "warning: $* missing and no apt-get: some tests will fail; install them" >&2
  fi
}
# Offscreen rendering of image observations needs an EGL driver: Mesa's
# software renderer where there is no GPU.
if ! ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
  apt_install libegl1 libegl-mesa0 libgl1-mesa-dri
fi
# The wgpu backend's tests run on a Vulkan driver: Mesa's software one
# (lavapipe) where there is no GPU, and the Vulkan loader.
if ! ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1 || ! ldconfig -p | grep -q 'libvulkan.so.1'; then
  apt_install mesa-vulkan-drivers libvulkan1
fi
# The Slurm test's cluster: slurmctld, slurmd and munged on this machine.
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  apt_install slurm-wlm munge
fi
# The HTML report's test renders it in headless Chromium.
if ! command -v chromium >/dev/null; then
  apt_install chromium
fi
# The PNG figures' test sets their labels in a system font.
if [ ! -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]; then
  apt_install fonts-dejavu-core
fi
# The SIMD test runs the worker under qemu's user-mode emulator as older
# CPUs (a Haswell: AVX2 with FMA; a Sandy Bridge: no FMA), to compare the
# bytes each instruction set gives.
if ! command -v qemu-x86_64 >/dev/null; then
  apt_install qemu-user
fi
# The mutual-TLS test makes its certificates with deploy/make-certs.sh.
if ! command -v openssl >/dev/null; then
  apt_install openssl
fi
schemas="$deps/foxglove-schemas"
if [ ! -f "$schemas/CompressedImage.json" ]; then
  echo "fetching @foxglove/schemas@2.1.0 (Foxglove's official JSON schemas)" >&2
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  (cd "$tmp" && npm pack --silent @foxglove/schemas@2.1.0 >/dev/null && tar xzf foxglove-schemas-2.1.0.tgz)
  mkdir -p "$schemas"
  node -e '
    const s = require(process.argv[1] + "/package/dist/jsonschema/index.js");
    for (const name of ["SceneUpdate", "CompressedImage"]) {
      require("fs").writeFileSync(process.argv[2] + "/" + name + ".json", JSON.stringify(s[name], null, 1));
    }
  ' "$tmp" "$schemas"
fi
