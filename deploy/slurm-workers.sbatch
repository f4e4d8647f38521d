#!/usr/bin/env bash
# One ata worker per allocated node (or per GPU with --gpus-per-node), for
# a coordinator running elsewhere (`ata run ... --zenoh-config deploy/secure/coordinator.json5 --listen tls/0.0.0.0:7447`, or `--listen tcp/0.0.0.0:7447 --insecure` on a trusted network):
#   sbatch --nodes=8 deploy/slurm-workers.sbatch tcp/COORDINATOR_HOST:7447 [EXTRA_WORKER_ARGS...]
# Run from a checkout on a shared filesystem. The worker binary is
# $ATA_WORKER (sbatch passes the environment on), by default
# target/release/ata-worker; scripts/env.sh builds into ~/.cache/ata/target,
# so: export ATA_WORKER=~/.cache/ata/target/release/ata-worker.
# Logs: slurm-JOBID.out and logs/JOBID/NODE-TASK.log. The job ends when
# every worker has exited, which they do when the run is done.
# Stopping: `scancel --signal=TERM JOBID` drains (running jobs finish and
# are delivered, no new ones are taken); a plain `scancel` or the time
# limit hands running jobs back at once (the workers get SIGTERM twice) and
# the coordinator re-queues them. --signal below warns the workers 10
# minutes before the time limit: keep the allocation longer than that.
# On a GPU partition, one wgpu worker per GPU: --gpus-per-node=G
# --ntasks-per-node=G (--cpus-per-task shared out accordingly); task N of a
# node opens the node's N-th discrete GPU (`--device N`: Vulkan does not
# read CUDA_VISIBLE_DEVICES).
#SBATCH --job-name=ata-workers
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=16
#SBATCH --time=24:00:00
#SBATCH --signal=TERM@600
set -euo pipefail
endpoint="${1:?usage: sbatch deploy/slurm-workers.sbatch ENDPOINT [ARGS...]}"
shift
mkdir -p "logs/$SLURM_JOB_ID"
backend=cpu
[ -n "${SLURM_GPUS_ON_NODE:-}" ] && backend=wgpu
srun --kill-on-bad-exit=0 bash -c '
  id="$(hostname -s)-$SLURM_PROCID"
  gpu=(); [ "$1" = wgpu ] && gpu=(--device "$SLURM_LOCALID")
  exec "${ATA_WORKER:-target/release/ata-worker}" --threads "$SLURM_CPUS_PER_TASK" "${gpu[@]}" \
    --connect "$0" --id "$id" --backend "$1" --cache "${TMPDIR:-/tmp}/ata-cache-$id" "${@:2}" \
    > "logs/$SLURM_JOB_ID/$id.log" 2>&1
' "$endpoint" "$backend" "$@"
