"""Where the Hydra config tree lives: ``cramp/conf`` in an installed wheel (pyproject's
force-include packages the repo's ``conf/`` there), else the repo's ``conf/`` (editable
installs). Entry points (`cramp.train`, `cramp.evaluate`) take their ``config_path`` from here.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def config_dir(*parts: str) -> str:
    """Absolute path of the config tree, or of a sub-folder of it (``config_dir("evaluate")``).

    Raises ``FileNotFoundError`` naming both places looked at when neither exists.
    """
    packaged = Path(str(resources.files("cramp"))) / "conf"
    repo = Path(__file__).resolve().parents[2] / "conf"
    for root in (packaged, repo):
        candidate = root.joinpath(*parts)
        if candidate.is_dir():
            return str(candidate)
    looked = " and ".join(str(root.joinpath(*parts)) for root in (packaged, repo))
    raise FileNotFoundError(f"cramp's config tree is missing: looked for {looked}")
