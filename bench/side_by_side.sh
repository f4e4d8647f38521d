#!/usr/bin/env bash
# The same experiment file and seed run with an old and a new build, one
# after the other on this machine: the wall times, their ratio, and whether
# the reports are the same bytes.
#
# Usage: bench/side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]
#   OLD_DIR, NEW_DIR: directories holding an `ata` and an `ata-worker`
#   (e.g. a `cargo build --release` of each revision, copied out of the
#   target directory). Options after the experiment go to every run
#   (default: --local 2).
#   ORDER (environment): the sides in the order they run, default
#   "old new". A shared machine's speed drifts over half an hour (the same
#   build's main job took 692 s and 829 s an hour apart), so one pair can
#   be off by as much; "old new new old" cancels a drift linear in time,
#   and the ratio printed is of the sides' mean wall times.
# Example:
#   git worktree add /tmp/old OLD_REV && (cd /tmp/old && cargo build --release)
#   mkdir -p /tmp/old-bin && cp "$CARGO_TARGET_DIR"/release/ata{,-worker} /tmp/old-bin/
#   ... the same for the new revision into /tmp/new-bin, then
#   ORDER="old new new old" bench/side_by_side.sh /tmp/old-bin /tmp/new-bin experiments/quick.toml
set -euo pipefail
old=${1:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
new=${2:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
experiment=${3:?usage: side_by_side.sh OLD_DIR NEW_DIR EXPERIMENT [ata run options...]}
shift 3
options=("$@")
[ ${#options[@]} -gt 0 ] || options=(--local 2)
read -r -a order <<< "${ORDER:-old new}"
for side in "${order[@]}"; do
  case $side in
    old | new) ;;
    *) echo "ORDER: '$side' is neither old nor new" >&2; exit 2 ;;
  esac
done
for dir in "$old" "$new"; do
  for bin in ata ata-worker; do
    [ -x "$dir/$bin" ] || { echo "no executable $dir/$bin" >&2; exit 2; }
  done
done
out=$(mktemp -d "${TMPDIR:-/tmp}/side-by-side.XXXXXX")
echo "runs under $out"
declare -A total=([old]=0 [new]=0) runs=([old]=0 [new]=0) first=()
for side in "${order[@]}"; do
  dir=${!side}
  runs[$side]=$((runs[$side] + 1))
  id=$side-${runs[$side]}
  start=$(date +%s.%N)
  "$dir/ata" run "$experiment" "${options[@]}" --worker-bin "$dir/ata-worker" \
    --out "$out" --run-id "$id" > "$out/$id.stdout" 2> "$out/$id.stderr" \
    || { echo "run $id failed: $out/$id.stderr" >&2; exit 1; }
  end=$(date +%s.%N)
  wall=$(awk "BEGIN { print $end - $start }")
  total[$side]=$(awk "BEGIN { print ${total[$side]} + $wall }")
  printf '%s: %.1f s (%s)\n' "$id" "$wall" "$(grep -m1 'jobs done' "$out/$id.stdout")"
  grep -m1 'core utilisation' "$out/$id.stdout" || true
  # Every run of a side should give its first run's report.
  if [ -z "${first[$side]:-}" ]; then
    first[$side]=$id
  elif ! cmp -s "$out/${first[$side]}/report/report.md" "$out/$id/report/report.md"; then
    echo "$id's report differs from ${first[$side]}'s: not deterministic" >&2
  fi
done
if [ "${runs[old]}" -gt 0 ] && [ "${runs[new]}" -gt 0 ]; then
  printf 'new/old wall time: %.3f (%d old and %d new run(s))\n' \
    "$(awk "BEGIN { print (${total[new]} / ${runs[new]}) / (${total[old]} / ${runs[old]}) }")" \
    "${runs[old]}" "${runs[new]}"
  if cmp -s "$out/${first[old]}/report/report.md" "$out/${first[new]}/report/report.md"; then
    echo "reports: the same bytes"
  else
    echo "reports: differ (diff $out/${first[old]}/report/report.md $out/${first[new]}/report/report.md)"
  fi
fi
