#!/bin/bash
# A skein Monte Carlo sweep as a Slurm array job, then a merge that runs once every shard is done.
#
#   sbatch deploy/slurm/sweep.sbatch            # submits the array and, from inside it, the merge
#
# Each array task runs `skein sweep` without --shard: skein reads SLURM_ARRAY_TASK_ID,
# SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT and runs shard (ID − MIN) of COUNT, i.e. the runs
# i ≡ ID − MIN (mod COUNT), writing $OUT/shard-K-of-N/ (runs.csv, timing.csv, shard.json). All tasks
# share $OUT (e.g. on NFS): every shard writes its own folder, each file under a temporary name
# renamed into place, so tasks never clobber each other. The merge (afterok: only when every task
# succeeded) writes $OUT/{runs.csv,summary.json,timing.csv,*.svg}, byte for byte what one unsharded
# `skein sweep` writes. If a task failed, the merge is never started; rerun that task (sbatch
# --array=K …) and submit the merge by hand: `skein sweep-merge $OUT`, which names any shard still
# missing. The array must be contiguous (0-15, not 0-15:2).
#
#SBATCH --job-name=skein-sweep
#SBATCH --array=0-15
#SBATCH --cpus-per-task=4
#SBATCH --time=01:00:00
#SBATCH --output=skein-sweep-%A_%a.log

set -euo pipefail

SCENARIO=${SCENARIO:-paper}           # a file on the shared file system, or a built-in name
RUNS=${RUNS:-1000}
SEED=${SEED:-1}
OUT=${OUT:-$PWD/out/$SCENARIO-sweep}
SKEIN=${SKEIN:-skein}

# The first task submits the merge (once: not again when it is requeued), dependent on the whole
# array finishing without error.
if [ "${SLURM_ARRAY_TASK_ID}" = "${SLURM_ARRAY_TASK_MIN:-0}" ] && [ "${SLURM_RESTART_COUNT:-0}" = 0 ]; then
    sbatch --dependency=afterok:"${SLURM_ARRAY_JOB_ID}" --job-name=skein-sweep-merge \
        --cpus-per-task=1 --time=00:10:00 --output=skein-sweep-merge-%j.log \
        --wrap="$SKEIN sweep-merge '$OUT'"
fi

"$SKEIN" sweep "$SCENARIO" --runs "$RUNS" --seed "$SEED" \
    --vary 'safety.gamma=uniform(1,3)' \
    --jitter 0.1 \
    --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$OUT" --quiet
