# TorchRL DistributedCollector over torch.distributed (docs/scaling.md): workers are local
# processes (dist_launcher=local, gloo on 127.0.0.1) or SLURM jobs (dist_launcher=submitit).
kind: distributed
mode: sync
num_workers: 2
envs_per_worker: 8
steps_per_batch: 32
timeout_s: 60.0
reset_each_batch: false
dist_launcher: local
dist_backend: gloo
dist_port: 0
slurm_partition: ""
slurm_timeout_min: 60
slurm_cpus_per_task: 4
slurm_gpus_per_node: 0
