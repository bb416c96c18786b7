"""The two error types of `cramp.instances`; both are ``ValueError`` subclasses."""

from __future__ import annotations

import os

__all__ = ["InstanceError", "MapFormatError"]


class InstanceError(ValueError):
    """An instance that is not a valid MAPF problem (the message names the agent and the cell).

    ``agent`` is the 0-based index of the offending agent where there is one, so readers of files
    can point at the line that defined it.
    """

    def __init__(self, message: str, agent: int | None = None) -> None:
        self.agent = agent
        super().__init__(message)


class MapFormatError(ValueError):
    """A malformed map, scenario or saved-environment file.

    ``path``, ``line`` and ``column`` (1-based; ``None`` where they do not apply, e.g. for a
    binary ``.npy`` file) say where the problem is; the message starts with ``path:line:column``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        message: str,
        line: int | None = None,
        column: int | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.line = line
        self.column = column
        self.reason = message
        where = self.path
        if line is not None:
            where += f":{line}"
            if column is not None:
                where += f":{column}"
        super().__init__(f"{where}: {message}")
