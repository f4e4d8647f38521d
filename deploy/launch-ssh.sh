#!/usr/bin/env bash
# Starts ata workers on other hosts over ssh and collects their logs.
#   deploy/launch-ssh.sh HOSTS_FILE COORDINATOR_ENDPOINT [-- EXTRA_WORKER_ARGS...]
# HOSTS_FILE: one host per line (`#` comments allowed), optionally followed
# by how many workers to start there and their backend:
#   gpu-node-1 4 wgpu
#   cpu-node-7 2
# (wgpu workers open one GPU each: the N-th of them `--device N-1`, so give
# a GPU host as many as it has GPUs; build the worker with `--features
# wgpu`).
# Each worker runs `ata-worker --connect ENDPOINT --id HOST-N` from
# ATA_REMOTE_DIR (default: ~/ata, a checkout with the release binaries
# built, and deploy/certs copied there for the secure config) and writes
# its log to logs/HOST-N.log there; this script tails nothing and returns
# once every worker is started. `deploy/launch-ssh.sh HOSTS_FILE --collect
# DIR` copies every host's logs into DIR; `--stop` sends SIGTERM (workers
# finish their jobs, deliver them, and exit).
set -euo pipefail
hosts_file="${1:?usage: launch-ssh.sh HOSTS_FILE ENDPOINT|--collect DIR|--stop [-- ARGS...]}"
action="${2:?usage: launch-ssh.sh HOSTS_FILE ENDPOINT|--collect DIR|--stop [-- ARGS...]}"
shift 2
collect_dir=""
if [ "$action" = "--collect" ]; then
  collect_dir="${1:?--collect needs a directory}"
  shift
fi
[ "${1:-}" = "--" ] && shift
remote_dir="${ATA_REMOTE_DIR:-~/ata}"
bin="target/release/ata-worker"

grep -v '^\s*\(#\|$\)' "$hosts_file" | while read -r host count backend; do
  count="${count:-1}"
  backend="${backend:-cpu}"
  case "$action" in
    --stop)
      ssh -n "$host" "pkill -TERM -f '$bin --connect' || true"
      echo "$host: asked its workers to finish and exit"
      ;;
    --collect)
      mkdir -p "$collect_dir/$host"
      scp -q "$host:$remote_dir/logs/*.log" "$collect_dir/$host/" || echo "$host: no logs" >&2
      ;;
    *)
      for i in $(seq 1 "$count"); do
        id="$host-$i"
        gpu=""; [ "$backend" = wgpu ] && gpu="--device $((i - 1))"
        ssh -n "$host" "cd $remote_dir && mkdir -p logs && \
          nohup $bin $gpu --connect $action --id $id --backend $backend $* \
          > logs/$id.log 2>&1 < /dev/null &"
        echo "$host: started worker $id ($backend)"
      done
      ;;
  esac
done
