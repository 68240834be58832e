#!/usr/bin/env bash
# A coworker dataset sharded as a Slurm job array, the same contract as
# scale/ray_run.py: array task I runs
#     coworker run DATASET --shard I/K --out DIR
# (SLURM_ARRAY_TASK_ID = I, RAYON_NUM_THREADS = the task's CPUs), and a
# dependent job runs `coworker report DIR`, which merges the shards.
#
#   scale/slurm_array.sh submit DATASET DIR K [sbatch options...]
#       submits the array (sbatch --array=0-(K-1)) and the report job
#       (--dependency=afterany: the report runs even if a shard failed, and
#       then names the missing shard and the command that reruns it).
#   scale/slurm_array.sh task DATASET DIR K     (what each array task runs)
#   scale/slurm_array.sh report DIR             (what the report job runs)
#
# DATASET, DIR and the binary must be on a filesystem every node sees.
# COWORKER (default: target/release/coworker of this repository) names the
# binary; CPUS (default 1) the CPUs per task; RETRIES (default 2) how often
# a task reruns its shard after a failure (a rerun resumes: up-to-date
# stages are skipped). Exit code 3 of coworker (finished with warnings) is
# success to Slurm; the warnings are in the shard's log and the report.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
COWORKER="${COWORKER:-$here/../target/release/coworker}"
COWORKER="$(cd "$(dirname "$COWORKER")" && pwd)/$(basename "$COWORKER")"
CPUS="${CPUS:-1}"
RETRIES="${RETRIES:-2}"

usage() { sed -n '2,21p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit 2; }
abspath() { (cd "$(dirname "$1")" && echo "$(pwd)/$(basename "$1")"); }
check_k() {
  [[ "$1" =~ ^[0-9]+$ ]] && [ "$1" -ge 1 ] || { echo "K = '$1': a run has at least one shard" >&2; exit 2; }
}
ok_or_warn() { [ "$1" -eq 0 ] || [ "$1" -eq 3 ]; }

cmd="${1:-}"; shift || true
case "$cmd" in
  submit)
    [ $# -ge 3 ] || usage
    dataset="$(abspath "$1")"; out="$2"; k="$3"; shift 3
    check_k "$k"
    mkdir -p "$out"; out="$(abspath "$out")"; mkdir -p "$out/logs"
    jid=$(sbatch --parsable --array="0-$((k - 1))" --cpus-per-task="$CPUS" \
      --job-name=coworker-shards --output="$out/logs/slurm-%A_%a.out" "$@" \
      --export="ALL,COWORKER=$COWORKER,RETRIES=$RETRIES" \
      "$here/slurm_array.sh" task "$dataset" "$out" "$k")
    jid="${jid%%;*}"
    rid=$(sbatch --parsable --dependency="afterany:$jid" --job-name=coworker-report \
      --output="$out/logs/slurm-report-%j.out" "$@" --export="ALL,COWORKER=$COWORKER" \
      "$here/slurm_array.sh" report "$out")
    echo "submitted array job $jid ($k shards) and report job ${rid%%;*}"
    ;;
  task)
    [ $# -eq 3 ] || usage
    dataset="$1"; out="$2"; k="$3"
    check_k "$k"
    i="${SLURM_ARRAY_TASK_ID:?SLURM_ARRAY_TASK_ID is not set: run this through sbatch --array (scale/slurm_array.sh submit)}"
    export RAYON_NUM_THREADS="${SLURM_CPUS_PER_TASK:-$CPUS}"
    attempt=0
    while :; do
      rc=0
      "$COWORKER" run "$dataset" --shard "$i/$k" --out "$out" || rc=$?
      if ok_or_warn "$rc"; then exit 0; fi
      # 2: bad input (the shard index, the directory); a rerun cannot help.
      if [ "$rc" -eq 2 ] || [ "$attempt" -ge "$RETRIES" ]; then
        echo "shard $i/$k failed (exit $rc) after $attempt retries" >&2
        exit 1
      fi
      attempt=$((attempt + 1))
      # A short backoff: a lock held by a process that is just ending, a
      # filesystem that is catching up.
      echo "shard $i/$k exited $rc; retry $attempt of $RETRIES in $((attempt * 10)) s (resumes)" >&2
      sleep $((attempt * 10))
    done
    ;;
  report)
    [ $# -eq 1 ] || usage
    rc=0
    "$COWORKER" report "$1" || rc=$?
    ok_or_warn "$rc" || exit 1
    ;;
  *) usage ;;
esac
