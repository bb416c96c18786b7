# TorchRL RayCollector: each worker is a Ray actor with one batched env (docs/scaling.md).
# ray_address null starts a private local Ray (node 127.0.0.1, dashboard off); "auto" or
# "HOST:PORT" joins a running cluster.
kind: ray                     # sync | async | single | ray | distributed (schema: cramp.training.config.CollectorConfig)
mode: sync                    # sync (one batch from every worker, A2C) | async (whichever worker is ready)
num_workers: 2                # worker processes (int >= 1; single: ignored, one in-process)
envs_per_worker: 8            # envs (int >= 1) batched in each worker
steps_per_batch: 32           # steps (int >= 1) per env per batch (paper T = 256)
timeout_s: 60.0               # seconds a silent worker may take before the run ends with an error
reset_each_batch: false       # switch: every batch starts fresh episodes (bit-exact resume with single)
ray_address: null             # null (private local Ray) | "auto" | "HOST:PORT" of a running cluster
ray_dashboard: false          # switch: start the Ray dashboard with a local Ray
worker_num_cpus: 1.0          # CPUs per worker: its torch threads (every kind; whole part) and the actor's CPU request
worker_num_gpus: 0.0          # GPUs reserved per Ray worker actor
worker_memory_gb: 1.0         # GiB of memory reserved per Ray worker actor
