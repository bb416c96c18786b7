# TorchRL DistributedCollector over torch.distributed (docs/scaling.md): workers are local
# processes (dist_launcher=local, gloo on 127.0.0.1) or SLURM jobs (dist_launcher=submitit).
kind: distributed             # sync | async | single | ray | distributed (schema: cramp.training.config.CollectorConfig)
mode: sync                    # sync (one batch from every worker, A2C) | async (whichever worker is ready)
num_workers: 2                # worker processes (int >= 1; single: ignored, one in-process)
envs_per_worker: 8            # envs (int >= 1) batched in each worker
steps_per_batch: 32           # steps (int >= 1) per env per batch (paper T = 256)
timeout_s: 60.0               # seconds a silent worker may take before the run ends with an error
reset_each_batch: false       # switch: every batch starts fresh episodes (bit-exact resume with single)
dist_launcher: local          # local (processes, gloo on 127.0.0.1) | submitit (SLURM jobs)
dist_backend: gloo            # torch.distributed backend: gloo | nccl
dist_port: 0                  # TCP port of the rendezvous (0: a free one)
slurm_partition: ""           # SLURM partition of the worker jobs ("": the cluster default)
slurm_timeout_min: 60         # minutes: SLURM time limit of a worker job
slurm_cpus_per_task: 4        # CPUs per SLURM worker task
slurm_gpus_per_node: 0        # GPUs per SLURM worker node
