#!/usr/bin/env bash
# Start (or reuse) the Ray cluster of launch/ray/cluster.yaml and run the learner on its head
# node, collecting on all nodes: `launch/ray/submit.sh [train overrides...]`, e.g.
#   launch/ray/submit.sh collector.num_workers=16 collector.envs_per_worker=16 env=paper
# The learner is started over SSH (`ray exec`) in a tmux session, not through Ray's job API,
# which stays off. Stop it with `ray exec launch/ray/cluster.yaml 'tmux send-keys C-c'` (SIGINT:
# final checkpoint, exit 0); `ray down launch/ray/cluster.yaml` releases the nodes.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cluster="${CRAMP_RAY_CLUSTER:-$here/cluster.yaml}"
run_dir="${CRAMP_RUN_DIR:-runs/ray-$(date +%Y%m%d-%H%M%S)}"
ray up --yes "$cluster"
quoted="$(printf ' %q' "$@")"
ray exec --tmux "$cluster" \
  "cd ~/cramp && .venv/bin/python -m cramp.train collector=ray collector.ray_address=auto \
   hydra.run.dir=$run_dir$quoted"
echo "learner started on the head node; run directory ~/cramp/$run_dir"
echo "follow it with: ray attach $cluster --tmux"
