#!/bin/bash
# One training run as a plain SLURM batch job (no Hydra launcher), requeued on preemption or
# at the time limit and resumed from its checkpoint (docs/sweeps.md, "Resume on requeue").
#
#   sbatch launch/slurm/train.sbatch runs/paper-boosted experiment=paper curriculum=boosted
#
# Argument 1 is the run directory (it must be the same on every requeue); the rest are Hydra
# overrides. SLURM sends SIGTERM 180 s before the time limit (--signal=B:TERM@180 reaches this
# script); the script passes it to the trainer, which writes a checkpoint at the end of the
# iteration it is in and exits 0. The script then requeues the job. The requeued job runs
# with resume=true in the same directory.
#SBATCH --job-name=cramp-train
#SBATCH --nodes=1
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=04:00:00
#SBATCH --signal=B:TERM@180
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: sbatch $0 RUN_DIR [hydra overrides...]" >&2
    exit 2
fi
run_dir=$1
shift
python=${CRAMP_PYTHON:-python}

# The trainer runs in the background so that this shell can take the signal, forward it and
# then requeue the job.
"$python" -m cramp.train "hydra.run.dir=$run_dir" resume=true "$@" &
trainer=$!
stopping=0
trap 'stopping=1; kill -TERM "$trainer" 2>/dev/null || true' TERM
status=0
wait "$trainer" || status=$?
if [[ $stopping -eq 1 ]]; then
    # The first wait returned when the trap ran; wait again for the checkpoint and exit.
    wait "$trainer" || status=$?
    if [[ $status -eq 0 && -n "${SLURM_JOB_ID:-}" ]]; then
        scontrol requeue "$SLURM_JOB_ID"
    fi
fi
exit "$status"
