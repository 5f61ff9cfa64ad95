#!/bin/bash
# khfarm generate as a Slurm job array: task i runs work-unit share i of the array's tasks
# (khfarm reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT). Each
# task writes its own part folder; a requeued task resumes it. Afterwards:
#   khfarm merge ds part-0 part-1 part-2
# tests/farm.rs runs the khfarm line below.
#SBATCH --job-name=khfarm-generate
#SBATCH --array=0-2
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --requeue
#SBATCH --output=khfarm-%A_%a.log
set -euo pipefail
JOB=${JOB:-jobs/partnet-mobility.toml}
PART=part-$SLURM_ARRAY_TASK_ID
RESUME=$([ -f "$PART/plan.json" ] && echo --resume || true)
khfarm generate --job "$JOB" --out "$PART" --threads "$SLURM_CPUS_PER_TASK" --cache "${TMPDIR:-/tmp}/urdf_cache-$SLURM_ARRAY_TASK_ID" $RESUME
