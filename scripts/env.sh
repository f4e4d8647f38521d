# Sourced by the README commands: the shared environment of a build.
# - MuJoCo 3.17.0 fetched and verified (scripts/mujoco.sh);
# - LIBERO's task files, initial states and assets and robosuite's Panda,
#   pinned and verified (scripts/libero.sh, docs/libero.md);
# - a cargo target dir outside the clone, so fresh clones (CI) reuse builds.
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/ata/target}
"$root/scripts/mujoco.sh"
"$root/scripts/libero.sh"
