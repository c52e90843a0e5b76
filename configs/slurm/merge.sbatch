#!/bin/bash
# Merge the parts of a sharded granava hazard run into the maps (prob_*.tif, members.csv,
# ensemble.resolved.toml, PNG maps), bit-identical to an unsharded `granava hazard` run.
#
# Submitted by configs/slurm/submit.sh after the array (--dependency=afterok:ARRAY_JOB), or:
#   sbatch --dependency=afterok:ARRAY_JOB --output=OUT/slurm-merge-%j.out \
#          configs/slurm/merge.sbatch OUT N
# Runs  granava merge OUT/part-*-of-NNNN.gvpart --out OUT --quiet
#
# Arguments: OUT_DIR [N_SHARDS]. With N_SHARDS, every part 1..N must be there (the missing
# ones are listed, with the command that reruns them); without it, all OUT/part-*.gvpart.
#
# --- Edit for your cluster: partition, account, modules, GRANAVA (see hazard.sbatch) -------
#SBATCH --job-name=granava-merge
#SBATCH --cpus-per-task=2
#SBATCH --ntasks=1
#SBATCH --nodes=1
#SBATCH --time=00:30:00
#SBATCH --output=granava-merge-%j.out
##SBATCH --partition=YOUR_PARTITION
##SBATCH --account=YOUR_ACCOUNT
set -euo pipefail
shopt -s nullglob

OUT="${1:?usage: merge.sbatch OUT_DIR [N_SHARDS]}"
N="${2:-}"
GRANAVA="${GRANAVA:-granava}"
THREADS="${SLURM_CPUS_PER_TASK:-1}"

# module load ...   # <- your site's modules, if any

export RAYON_NUM_THREADS="$THREADS"

if [[ -n "$N" ]]; then
    NNNN="$(printf '%04d' "$N")"
    parts=("$OUT"/part-*-of-"$NNNN".gvpart)
    missing=()
    for ((k = 1; k <= N; k++)); do
        [[ -e "$OUT/part-$(printf '%04d' "$k")-of-$NNNN.gvpart" ]] || missing+=("$k")
    done
    if ((${#missing[@]})); then
        list="$(
            IFS=,
            echo "${missing[*]}"
        )"
        echo "merge: ${#missing[@]} of $N parts missing in $OUT: shards $list" >&2
        echo "rerun them:  SHARDS=$list configs/slurm/submit.sh ENSEMBLE.toml $OUT $N" >&2
        exit 1
    fi
else
    parts=("$OUT"/part-*.gvpart)
    if ((${#parts[@]} == 0)); then
        echo "merge: no part-*.gvpart files in $OUT" >&2
        exit 1
    fi
fi

echo "granava merge: ${#parts[@]} parts in $OUT, job ${SLURM_JOB_ID:-?} on $(hostname) at $(date -Is)"
"$GRANAVA" --threads "$THREADS" merge "${parts[@]}" --out "$OUT" --quiet
echo "merge done at $(date -Is): maps in $OUT"
