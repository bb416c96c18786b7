"""Where each collected frame came from: worker id and policy version (docs/scaling.md).

With remote collectors (Ray actors, torch.distributed ranks) the workers act with a *copy* of
the policy that is refreshed through TorchRL's weight-sync schemes, so a batch may have been
collected with weights older than the learner's. To make that visible:

* :class:`PolicyVersionTag` is the last module of the collection policy. Its buffer
  ``policy_version`` is part of the policy's weights, so it travels to the workers with every
  weight update, and the module stamps it on every frame as ``("collector", "policy_version")``.
  The frame therefore names the exact weights it was acted with.
* the learner side adds ``("collector", "worker_id")`` (which worker sent the frames) and
  ``("collector", "staleness")`` = learner version - policy version when the batch is consumed.
* :func:`collection_metrics` turns those into the ``collector/*`` scalars in tensorboard.

The version counts learner updates (one per consumed batch: paper III-B's A2C/A3C loop); a
resumed run continues from the number of iterations already done.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

POLICY_VERSION = ("collector", "policy_version")
WORKER_ID = ("collector", "worker_id")
STALENESS = ("collector", "staleness")


class PolicyVersionTag(TensorDictModuleBase):
    """Writes its ``policy_version`` buffer onto every frame the policy acts on."""

    in_keys: list = []
    out_keys = [POLICY_VERSION]

    def __init__(self, version: int = 0) -> None:
        super().__init__()
        self.register_buffer("policy_version", torch.tensor(int(version), dtype=torch.int64))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(POLICY_VERSION, self.policy_version.expand(tensordict.batch_size).clone())
        return tensordict

    @property
    def version(self) -> int:
        return int(self.policy_version)

    def bump(self) -> int:
        """One more learner update is in the weights (in place: the buffer is part of them)."""
        self.policy_version.add_(1)
        return self.version


def stamp_batch(batch: TensorDictBase, worker_ids: torch.Tensor, learner_version: int) -> None:
    """Add ``worker_id`` (broadcast over the batch's trailing dims) and ``staleness``."""
    ids = worker_ids.reshape(worker_ids.shape + (1,) * (batch.ndim - worker_ids.ndim))
    batch.set(WORKER_ID, ids.expand(batch.batch_size).to(torch.int64).clone())
    if POLICY_VERSION in batch.keys(include_nested=True):
        batch.set(STALENESS, learner_version - batch.get(POLICY_VERSION))


def collection_metrics(batch: TensorDictBase) -> dict[str, float]:
    """``collector/staleness_{mean,max}`` (learner updates behind) and the frames each worker
    contributed; empty for batches that carry no provenance (local collectors)."""
    keys = batch.keys(include_nested=True)
    out: dict[str, float] = {}
    if STALENESS in keys:
        stale = batch.get(STALENESS).to(torch.float64)
        out["collector/staleness_mean"] = float(stale.mean())
        out["collector/staleness_max"] = float(stale.max())
    if WORKER_ID in keys:
        ids, counts = torch.unique(batch.get(WORKER_ID), return_counts=True)
        for worker, count in zip(ids.tolist(), counts.tolist(), strict=True):
            out[f"collector/frames_worker_{worker}"] = float(count)
    return out
