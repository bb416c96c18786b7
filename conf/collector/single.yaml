# One in-process Collector: debugging, profiling and bit-exact resume.
kind: single
num_workers: 1
envs_per_worker: 16
steps_per_batch: 32
timeout_s: 60.0
reset_each_batch: false
