"""Submit a ``collector=distributed`` training run to SLURM with submitit (docs/scaling.md).

The learner runs as one SLURM job (rank 0). From inside it, TorchRL's ``DistributedCollector``
submits one more SLURM job per collector worker (``collector.dist_launcher=submitit``), which
joins rank 0 over torch.distributed (gloo) on the cluster's private network::

    python launch/distributed/submit.py --partition cpu --workers 8 -- env=paper \
        collector.envs_per_worker=16 max_minutes=600

Everything after ``--`` goes to ``python -m cramp.train``. SLURM's SIGTERM before the time
limit makes the learner write a final checkpoint and exit 0; ``--requeue`` resubmits the run
with ``resume=true`` so it continues from ``<run dir>/checkpoints/latest.pt``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import submitit

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--partition", default="", help="SLURM partition for all jobs")
    parser.add_argument("--workers", type=int, default=4, help="collector worker jobs")
    parser.add_argument("--cpus", type=int, default=4, help="CPUs per job")
    parser.add_argument("--hours", type=float, default=4.0, help="time limit per job")
    parser.add_argument("--run-dir", default=None, help="run dir (default runs/dist-<time>)")
    parser.add_argument("--requeue", action="store_true", help="resume an existing run dir")
    parser.add_argument("--logs", default="slurm-logs", help="submitit log folder")
    args, overrides = parser.parse_known_args(argv)
    overrides = [o for o in overrides if o != "--"]
    run_dir = Path(args.run_dir or time.strftime("runs/dist-%Y%m%d-%H%M%S")).resolve()
    minutes = int(args.hours * 60)
    command = [
        sys.executable, "-m", "cramp.train", "collector=distributed",
        "collector.dist_launcher=submitit", f"collector.num_workers={args.workers}",
        f"collector.slurm_cpus_per_task={args.cpus}", f"collector.slurm_timeout_min={minutes}",
        f"collector.slurm_partition={args.partition}", f"hydra.run.dir={run_dir}",
        # Stop a few minutes before the limit so the final checkpoint is written in time.
        f"max_minutes={max(1, minutes - 5)}", *(["resume=true"] if args.requeue else []),
        *overrides,
    ]
    executor = submitit.AutoExecutor(folder=args.logs)
    params = {"timeout_min": minutes, "slurm_cpus_per_task": args.cpus, "name": "cramp-learner"}
    if args.partition:
        params["slurm_partition"] = args.partition
    executor.update_parameters(**params)
    job = executor.submit(submitit.helpers.CommandFunction(command))
    print(f"learner job {job.job_id}; run directory {run_dir}; logs in {args.logs}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
