#!/usr/bin/env bash
# Submit a granava hazard ensemble to SLURM: a job array of N shards, then the merge job
# that runs only if every shard succeeded.
#
#   configs/slurm/submit.sh ENSEMBLE.toml OUT_DIR [N_SHARDS] [SBATCH_OPTION...]
#
#   ENSEMBLE.toml   the ensemble config (read by the jobs: keep it where they can see it)
#   OUT_DIR         created if missing; parts, maps and the jobs' output files go there:
#                     OUT_DIR/slurm-hazard-<array job>_<task>.out, OUT_DIR/slurm-merge-<job>.out
#   N_SHARDS        number of array tasks [8]
#   SBATCH_OPTION   extra options for both sbatch calls, e.g. --partition=short
#                   --account=abc123 --cpus-per-task=4 (they override the #SBATCH headers)
#
# Environment:
#   GRANAVA   the granava binary the jobs run [granava on the compute nodes' PATH]; passed to
#             the jobs with --export=ALL,GRANAVA=<absolute path>
#   SHARDS    rerun only these shards, e.g. SHARDS=7 or SHARDS=3,7-9 (an sbatch --array
#             list); the merge then uses these new parts and the ones already in OUT_DIR
#   HAZARD_ARGS extra options for `granava hazard` in every shard, e.g. --resume
#
# Prints the job ids on stdout, as shell assignments:
#   HAZARD_JOB_ID=1234
#   MERGE_JOB_ID=1235
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
usage() {
    sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//' >&2
    exit 2
}
(($# >= 2)) || usage
ensemble="$1"
out="$2"
shift 2
n=8
if (($#)) && [[ "$1" != -* ]]; then
    n="$1"
    shift
fi
[[ "$n" =~ ^[1-9][0-9]*$ ]] || { echo "submit.sh: N_SHARDS must be a positive integer, got '$n'" >&2; exit 2; }
((n <= 9999)) || { echo "submit.sh: at most 9999 shards (part files are numbered with 4 digits)" >&2; exit 2; }
command -v sbatch >/dev/null 2>&1 || { echo "submit.sh: sbatch not found: run this on a SLURM login node" >&2; exit 1; }
[[ -f "$ensemble" ]] || { echo "submit.sh: no ensemble config '$ensemble'" >&2; exit 1; }

ensemble="$(realpath "$ensemble")"
mkdir -p "$out" # before sbatch: SLURM cannot write --output into a missing directory
out="$(realpath "$out")"
for p in "$ensemble" "$out"; do
    # '%' would be taken for a filename pattern in --output
    [[ "$p" != *%* ]] || { echo "submit.sh: '%' in the path '$p' is not supported" >&2; exit 1; }
done

export_opt=(--export=ALL)
if [[ -n "${GRANAVA:-}" ]]; then
    if [[ "$GRANAVA" == */* ]]; then
        GRANAVA="$(realpath "$GRANAVA")"
        [[ -x "$GRANAVA" ]] || echo "submit.sh: warning: GRANAVA=$GRANAVA is not executable here" >&2
    fi
    # --export splits on commas
    [[ "$GRANAVA" != *,* ]] || { echo "submit.sh: ',' in GRANAVA=$GRANAVA is not supported" >&2; exit 1; }
    export_opt=(--export="ALL,GRANAVA=$GRANAVA")
elif ! command -v granava >/dev/null 2>&1; then
    echo "submit.sh: note: granava is not on PATH here; the jobs look for it on the compute" \
        "nodes' PATH (set GRANAVA=/path/to/granava to choose the binary)" >&2
fi

nnnn="$(printf '%04d' "$n")"
array="${SHARDS:-1-$n}"
# A full run: a stale part from an earlier run must not survive a failed shard, yet it must
# survive a submission that fails. So the old parts are moved aside (same file system: a
# rename) before sbatch, where the new shards cannot overwrite them, put back if either
# sbatch fails (the array already queued is cancelled then), and removed only once both
# jobs are submitted.
aside=""
stale=()
if [[ -z "${SHARDS:-}" ]]; then
    shopt -s nullglob
    stale=("$out"/part-*-of-"$nnnn".gvpart)
    shopt -u nullglob
    if ((${#stale[@]})); then
        aside="$(mktemp -d "$out/.submit-old-parts.XXXXXX")"
        mv -- "${stale[@]}" "$aside/"
    fi
fi
hazard_id=""
restore() { # on any failure before both jobs are queued
    local rc=$?
    if [[ -n "$hazard_id" ]] && command -v scancel >/dev/null 2>&1; then
        scancel "$hazard_id" >/dev/null 2>&1 ||
            echo "submit.sh: could not cancel the array job $hazard_id: cancel it with scancel $hazard_id" >&2
    fi
    if [[ -n "$aside" ]]; then
        # -n: a part a cancelled shard managed to write is newer than the old one; keep it.
        mv -n -- "$aside"/* "$out/" 2>/dev/null || true
        rmdir -- "$aside" 2>/dev/null ||
            echo "submit.sh: some earlier part files are left in $aside" >&2
        echo "submit.sh: nothing submitted; the ${#stale[@]} part files of the earlier run are kept in $out" >&2
    fi
    exit "$rc"
}
trap restore ERR INT TERM HUP

jobid() { # sbatch --parsable prints "id" or "id;cluster"
    local id="${1%%;*}"
    [[ "$id" =~ ^[0-9]+$ ]] || { echo "submit.sh: sbatch answered '$1'" >&2; return 1; }
    echo "$id"
}

out_h="$(sbatch --parsable "${export_opt[@]}" \
    --array="$array" \
    --output="$out/slurm-hazard-%A_%a.out" \
    "$@" \
    "$here/hazard.sbatch" "$ensemble" "$out" "$n")"
hazard_id="$(jobid "$out_h")"
echo "submit.sh: hazard array job $hazard_id (shards $array of $n)," \
    "output in $out/slurm-hazard-${hazard_id}_*.out" >&2

out_m="$(sbatch --parsable "${export_opt[@]}" \
    --dependency="afterok:$hazard_id" \
    --kill-on-invalid-dep=yes \
    --output="$out/slurm-merge-%j.out" \
    "$@" \
    "$here/merge.sbatch" "$out" "$n")"
merge_id="$(jobid "$out_m")"
echo "submit.sh: merge job $merge_id (after every shard of $hazard_id succeeded)," \
    "output in $out/slurm-merge-$merge_id.out; the maps appear in $out" >&2
trap - ERR INT TERM HUP
if [[ -n "$aside" ]]; then
    echo "submit.sh: removed ${#stale[@]} part files of an earlier run in $out" >&2
    rm -rf -- "$aside"
fi

echo "HAZARD_JOB_ID=$hazard_id"
echo "MERGE_JOB_ID=$merge_id"
