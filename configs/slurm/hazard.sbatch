#!/bin/bash
# One shard of a granava hazard ensemble per task of a SLURM job array.
#
# Submit it with configs/slurm/submit.sh (array, output files and the merge job done for you),
# or by hand:
#   sbatch --array=1-N --output=OUT/slurm-hazard-%A_%a.out \
#          configs/slurm/hazard.sbatch ENSEMBLE.toml OUT N
# Task K (SLURM_ARRAY_TASK_ID, 1-based) runs
#   granava hazard ENSEMBLE.toml --out OUT --shard K/N --quiet
# and writes OUT/part-KKKK-of-NNNN.gvpart; configs/slurm/merge.sbatch turns the parts into maps.
#
# Environment: GRANAVA (the binary, default `granava` on PATH); GRANAVA_MEMORY_MIB (the memory
# budget; by default 80 % of the job's --mem or --mem-per-cpu); HAZARD_ARGS, extra options
# for `granava hazard`, split on spaces (e.g. HAZARD_ARGS=--resume to carry on from the
# checkpoint a shard left when it hit its time limit).
#
# Arguments: ENSEMBLE.toml OUT_DIR [N_SHARDS]. Give N_SHARDS: without it the shard count is
# SLURM_ARRAY_TASK_COUNT, which is wrong when only some shards are rerun (--array=7 has a
# task count of 1).
#
# --- Edit for your cluster ----------------------------------------------------------------
# * Uncomment and fill in the partition and account (ask your admins / see `sinfo`).
# * --cpus-per-task: threads of one shard (granava --threads follows it).
# * --time: wall time of ONE shard (members / N of them), with a margin.
# * GRANAVA: path of the granava binary, on a file system the compute nodes see; default
#   `granava` on PATH. submit.sh passes it with --export=ALL,GRANAVA=...
# * Load the modules your build needs (usually none: granava is a static Rust binary
#   apart from libc) in the marked place below.
# * On x86-64 the default build is for x86-64-v3 (AVX2): on older compute nodes granava stops
#   with a message; build it for them with RUSTFLAGS="" cargo build --release (README).
# Paths in #SBATCH lines are not shell-expanded: submit.sh passes --output on the command
# line, which overrides the default here (a file in the directory you submitted from).
# ------------------------------------------------------------------------------------------
#SBATCH --job-name=granava-hazard
#SBATCH --cpus-per-task=8
#SBATCH --ntasks=1
#SBATCH --nodes=1
#SBATCH --time=02:00:00
#SBATCH --output=granava-hazard-%A_%a.out
##SBATCH --partition=YOUR_PARTITION
##SBATCH --account=YOUR_ACCOUNT
##SBATCH --mem-per-cpu=2G
set -euo pipefail

ENSEMBLE="${1:?usage: hazard.sbatch ENSEMBLE.toml OUT_DIR [N_SHARDS]}"
OUT="${2:?usage: hazard.sbatch ENSEMBLE.toml OUT_DIR [N_SHARDS]}"
K="${SLURM_ARRAY_TASK_ID:?not an array task: submit with sbatch --array=1-N}"
N="${3:-${SLURM_ARRAY_TASK_COUNT:?no N_SHARDS argument and no SLURM_ARRAY_TASK_COUNT}}"
GRANAVA="${GRANAVA:-granava}"
THREADS="${SLURM_CPUS_PER_TASK:-1}"
read -r -a extra <<<"${HAZARD_ARGS:-}"

# module load ...   # <- your site's modules, if any

# Without CPU binding (task/none) a process sees every core of the node: keep rayon to the
# cores this task was given.
export RAYON_NUM_THREADS="$THREADS"

# The job's memory (--mem: SLURM_MEM_PER_NODE; --mem-per-cpu: SLURM_MEM_PER_CPU, in MiB) as
# granava's budget, so that a grid too fine for the allocation is refused with an estimate
# instead of being OOM-killed without a word. 80 %, granava's own default share, leaves room
# for what its estimates do not count. A GRANAVA_MEMORY_MIB exported by the user wins.
if [[ -z "${GRANAVA_MEMORY_MIB:-}" ]]; then
    mem_mib=""
    if [[ "${SLURM_MEM_PER_NODE:-}" =~ ^[0-9]+$ ]]; then
        mem_mib="$SLURM_MEM_PER_NODE"
    elif [[ "${SLURM_MEM_PER_CPU:-}" =~ ^[0-9]+$ ]]; then
        mem_mib=$((SLURM_MEM_PER_CPU * THREADS))
    fi
    if [[ -n "$mem_mib" ]] && ((mem_mib > 0)); then
        export GRANAVA_MEMORY_MIB=$((mem_mib * 8 / 10))
    fi
fi

echo "granava hazard shard $K/$N: job ${SLURM_ARRAY_JOB_ID:-?}_$K on $(hostname) at $(date -Is)"
echo "  binary $GRANAVA, ensemble $ENSEMBLE, out $OUT, $THREADS threads"
echo "  memory budget: ${GRANAVA_MEMORY_MIB:+$GRANAVA_MEMORY_MIB MiB}${GRANAVA_MEMORY_MIB:-the default, 80 % of the cgroup or machine memory}"
"$GRANAVA" --threads "$THREADS" hazard "$ENSEMBLE" --out "$OUT" --shard "$K/$N" --quiet ${extra[@]+"${extra[@]}"}
echo "shard $K/$N done at $(date -Is)"
