"""The shipped CRAMP policy: this name is an alias of :mod:`cramp.policy.pretrained`.

Both names are the same module object, so ``cramp.pretrained.DEFAULT_POLICY`` and
``cramp.policy.pretrained.DEFAULT_POLICY`` are one attribute (pointing it elsewhere, as tests
and users do, changes what ``planner="policy"`` runs without a checkpoint).
"""

import sys

from cramp.policy import pretrained as _pretrained

sys.modules[__name__] = _pretrained
