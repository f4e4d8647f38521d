#!/usr/bin/env bash
# The same experiment file and seed run with an old and a new build, one
# after the other on this machine: both wall times, their ratio, and
# whether the two reports are the same bytes.
#
# Usage: bench/side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]
#   OLD_DIR, NEW_DIR: directories holding an `ata` and an `ata-worker`
#   (e.g. a `cargo build --release` of each revision, copied out of the
#   target directory). Options after the experiment go to both runs
#   (default: --local 2).
# Example:
#   git worktree add /tmp/old OLD_REV && (cd /tmp/old && cargo build --release)
#   mkdir -p /tmp/old-bin && cp "$CARGO_TARGET_DIR"/release/ata{,-worker} /tmp/old-bin/
#   ... the same for the new revision into /tmp/new-bin, then
#   bench/side_by_side.sh /tmp/old-bin /tmp/new-bin experiments/main.toml
set -euo pipefail
old=${1:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
new=${2:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
experiment=${3:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
shift 3
options=("$@")
[ ${#options[@]} -gt 0 ] || options=(--local 2)
for dir in "$old" "$new"; do
  for bin in ata ata-worker; do
    [ -x "$dir/$bin" ] || { echo "no executable $dir/$bin" >&2; exit 2; }
  done
done
out=$(mktemp -d "${TMPDIR:-/tmp}/side-by-side.XXXXXX")
echo "runs under $out"
declare -A wall
for side in old new; do
  dir=${!side}
  start=$(date +%s.%N)
  "$dir/ata" run "$experiment" "${options[@]}" --worker-bin "$dir/ata-worker" \
    --out "$out" --run-id "$side" > "$out/$side.stdout" 2> "$out/$side.stderr" \
    || { echo "the $side build's run failed: $out/$side.stderr" >&2; exit 1; }
  end=$(date +%s.%N)
  wall[$side]=$(awk "BEGIN { print $end - $start }")
  printf '%s: %.1f s (%s)\n' "$side" "${wall[$side]}" "$(grep -m1 'jobs done' "$out/$side.stdout")"
  grep -m1 'core utilisation' "$out/$side.stdout" || true
done
printf 'new/old wall time: %.3f\n' "$(awk "BEGIN { print ${wall[new]} / ${wall[old]} }")"
if cmp -s "$out/old/report/report.md" "$out/new/report/report.md"; then
  echo "reports: the same bytes"
else
  echo "reports: differ (diff $out/old/report/report.md $out/new/report/report.md)"
fi
