#!/usr/bin/env bash
# One-machine test of the torch.distributed path: the learner is rank 0, two worker ranks are
# local processes, gloo rendezvous on 127.0.0.1 at a free port. Extra arguments go to
# `python -m cramp.train`, e.g. `launch/distributed/local.sh experiment=smoke`.
set -euo pipefail
exec "${PYTHON:-python}" -m cramp.train collector=distributed collector.dist_launcher=local \
  collector.num_workers="${CRAMP_WORKERS:-2}" "$@"
