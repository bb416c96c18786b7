"""Training pipeline: config, collectors, loop, checkpoints, logging (paper III-B, III-C).

Entry point: ``python -m cramp.train`` (:mod:`cramp.train`). Modules:
``config`` (typed Hydra schemas, :func:`~cramp.training.config.build_config`),
``checkpoint`` (atomic, verified, weights-only checkpoints), ``collectors`` (TorchRL
collectors, worker-fault errors), ``demonstrations`` (expert episodes), ``environment``
(the worker env factory), ``loop`` (:class:`~cramp.training.loop.Trainer`) and ``metrics``.
Running a trained policy (loading, episodes, ``planner="policy"``) is :mod:`cramp.policy`'s.
"""
