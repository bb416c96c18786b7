#!/bin/bash
# Submit a Hydra sweep to SLURM through hydra-submitit-launcher: one array task per point.
# Run it on a login node: it submits the jobs and waits for them, then writes the sweep report.
#
#   launch/slurm/sweep.sh multirun/zeta 'env.reward.zeta_base=0.5,0.7,1.0' 'curriculum=boosted,fixed'
#   CRAMP_LAUNCHER=slurm launch/slurm/sweep.sh multirun/quick experiment=smoke seed=0,1
#
# CRAMP_LAUNCHER: slurm_preemptible (default: requeue at the time limit and on preemption,
# resume from the checkpoint) or slurm (no requeue). Extra hydra.launcher.* overrides (partition,
# account, cpus_per_task, gpus_per_node, timeout_min, setup) go in the arguments like any other.
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 SWEEP_DIR [hydra overrides...]" >&2
    exit 2
fi
sweep_dir=$1
shift
python=${CRAMP_PYTHON:-python}
launcher=${CRAMP_LAUNCHER:-slurm_preemptible}

"$python" -m cramp.train -m "hydra/launcher=$launcher" "hydra.sweep.dir=$sweep_dir" "$@"
"$python" -m cramp.sweep_report "$sweep_dir"
