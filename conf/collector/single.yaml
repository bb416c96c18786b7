# One in-process Collector: debugging, profiling and bit-exact resume.
kind: single                  # sync | async | single | ray | distributed (schema: cramp.training.config.CollectorConfig)
num_workers: 1                # worker processes (int >= 1; single: ignored, one in-process)
envs_per_worker: 16           # envs (int >= 1) batched in each worker
steps_per_batch: 32           # steps (int >= 1) per env per batch (paper T = 256)
timeout_s: 60.0               # seconds a silent worker may take before the run ends with an error
reset_each_batch: false       # switch: every batch starts fresh episodes (bit-exact resume with single)
