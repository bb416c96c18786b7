# A2C: TorchRL MultiSyncCollector, env batches in worker processes.
kind: sync
num_workers: 2
envs_per_worker: 8
steps_per_batch: 32
timeout_s: 60.0
reset_each_batch: false
