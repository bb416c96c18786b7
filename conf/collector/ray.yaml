# TorchRL RayCollector: each worker is a Ray actor with one batched env (docs/scaling.md).
# ray_address null starts a private local Ray (node 127.0.0.1, dashboard off); "auto" or
# "HOST:PORT" joins a running cluster.
kind: ray
mode: sync
num_workers: 2
envs_per_worker: 8
steps_per_batch: 32
timeout_s: 60.0
reset_each_batch: false
ray_address: null
ray_dashboard: false
worker_num_cpus: 1.0
worker_num_gpus: 0.0
worker_memory_gb: 1.0
