# SLURM jobs that survive time limits and preemption (docs/sweeps.md, "Resume on requeue"):
#   python -m cramp.train -m hydra/launcher=slurm_preemptible hydra.launcher.partition=preempt ...
# `signal_delay_s` seconds before the time limit, SLURM sends submitit's signal (USR2). The
# trainer finishes the iteration it is in, writes a checkpoint and hands the signal back to
# submitit, which requeues the job (at most `max_num_timeout` times). The requeued job runs the
# same overrides in the same run directory with resume=true, so it continues from that
# checkpoint. Preemption with SIGTERM (PreemptMode=REQUEUE) also ends in a checkpoint, and
# `--requeue` lets SLURM put the job back in the queue.
defaults:
  - slurm

timeout_min: 120
# Enough for one training iteration plus a checkpoint at paper scale (a few seconds to ~30 s
# on CPU); raise it with big models or slow file systems.
signal_delay_s: 180
max_num_timeout: 20
additional_parameters:
  open-mode: append
  requeue: true
