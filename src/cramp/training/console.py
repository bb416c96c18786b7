"""What a training run shows a person: progress bars on stderr, headline lines through
``logging``.

Every phase of a run (demonstration generation per component, behaviour cloning, DAgger
rounds, RL iterations) gets a :class:`PhaseBar`: a tqdm bar on stderr with the phase's
headline numbers, shown only when stderr is a terminal. The headline lines themselves (one per
demonstration component, one per cloning pass and per DAgger round, one per
``logger.console_every`` RL iterations) are ``logging`` records at INFO from the ``cramp``
loggers, so a run under ``nohup`` or with its output piped gets the same bounded, readable
log that a terminal shows above the bars, and ``<run dir>/train.log`` gets them too.

Silencing it (docs/training.md, "Console"):

- ``logger.console_every=0``: no bars and no headline lines (one-off library messages such as
  ``resumed from ...`` and warnings still appear);
- ``CRAMP_QUIET=1`` in the environment: no bars, no headline lines and, through
  :func:`setup_logging` (what ``python -m cramp.train`` calls), the ``cramp`` loggers at
  WARNING, so only warnings and errors reach the console.

Library code never prints: it logs to ``logging.getLogger(__name__)`` and draws bars through a
:class:`Console`; only entry points print.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from typing import Any, TextIO

from tqdm import tqdm

QUIET_ENV = "CRAMP_QUIET"
"""Environment variable: set to ``1`` (or ``true``/``yes``) for a run that shows only
warnings and errors."""

_HANDLER_MARK = "_cramp_console"


def quiet_requested(environ: Mapping[str, str] | None = None) -> bool:
    """True when ``CRAMP_QUIET`` asks for a quiet run (anything but empty, ``0``, ``false``,
    ``no`` or ``off``)."""
    value = (os.environ if environ is None else environ).get(QUIET_ENV, "")
    return value.strip().lower() not in ("", "0", "false", "no", "off")


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is an interactive terminal (a closed or odd stream is not)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False


def _number(value: Any, spec: str) -> str:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return str(value)
    if number != number:  # NaN
        return "-"
    return format(number, spec)


class PhaseBar:
    """A tqdm bar for one phase, or nothing at all when disabled (then every method is a
    no-op, so callers never test for it). A context manager; closing leaves the bar's last
    state on screen."""

    def __init__(self, desc: str, total: float | None = None, unit: str = "it",
                 enabled: bool = True, stream: TextIO | None = None, initial: float = 0,
                 bar_format: str | None = None) -> None:
        self._bar = None
        if enabled:
            self._bar = tqdm(total=total, desc=desc, unit=unit, initial=initial,
                             file=stream if stream is not None else sys.stderr,
                             dynamic_ncols=True, leave=True, smoothing=0.1,
                             bar_format=bar_format)

    @property
    def enabled(self) -> bool:
        return self._bar is not None

    def advance(self, n: float = 1, **numbers: Any) -> None:
        """``n`` more units done; ``numbers`` (when given) replace the bar's headline numbers."""
        if self._bar is None:
            return
        if numbers:
            self.show(refresh=False, **numbers)
        self._bar.update(n)

    def reach(self, value: float, **numbers: Any) -> None:
        """Set the position to ``value`` (clipped to the total), e.g. seconds of a budget."""
        if self._bar is None:
            return
        total = self._bar.total
        if total is not None:
            value = min(value, total)
        if numbers:
            self.show(refresh=False, **numbers)
        self._bar.update(value - self._bar.n)

    def describe(self, desc: str) -> None:
        if self._bar is not None:
            self._bar.set_description_str(desc, refresh=False)

    def show(self, refresh: bool = True, **numbers: Any) -> None:
        """The headline numbers beside the bar: floats with 3 significant digits, NaN as
        ``-``, other values as they are."""
        if self._bar is None:
            return
        parts = []
        for key, value in numbers.items():
            if isinstance(value, float):
                value = _number(value, ".3g")
            parts.append(f"{key} {value}")
        self._bar.set_postfix_str(", ".join(parts), refresh=refresh)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> PhaseBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Console:
    """A run's console policy: ``every`` (``logger.console_every``; 0 = no progress output),
    ``quiet`` (default: :func:`quiet_requested`) and the bars' ``stream`` (stderr).

    ``progress``: headline lines are logged; ``bars``: progress and the stream is a terminal.
    """

    def __init__(self, every: int = 1, quiet: bool | None = None,
                 stream: TextIO | None = None) -> None:
        self.every = int(every)
        self.quiet = quiet_requested() if quiet is None else bool(quiet)
        self.stream = stream if stream is not None else sys.stderr

    @property
    def progress(self) -> bool:
        return self.every > 0 and not self.quiet

    @property
    def bars(self) -> bool:
        return self.progress and is_terminal(self.stream)

    def bar(self, desc: str, total: float | None = None, unit: str = "it",
            initial: float = 0, bar_format: str | None = None) -> PhaseBar:
        """A :class:`PhaseBar` for one phase (disabled unless :attr:`bars`)."""
        return PhaseBar(desc, total, unit, enabled=self.bars, stream=self.stream,
                        initial=initial, bar_format=bar_format)

    def due(self, iteration: int) -> bool:
        """Whether RL iteration ``iteration`` gets a headline line (every ``every``-th)."""
        return self.progress and iteration % self.every == 0

    def headline(self, logger: logging.Logger, message: str, *args: Any) -> bool:
        """Log one headline line at INFO (``message % args``) unless progress output is off;
        returns whether it was logged."""
        if not self.progress:
            return False
        logger.info(message, *args)
        return True

    def iteration_line(self, logger: logging.Logger, iteration: int, message: str,
                       *args: Any) -> bool:
        """:meth:`headline` for RL iteration ``iteration``, only every ``every`` iterations
        (the rate bound of a piped log: one line per ``logger.console_every`` iterations)."""
        if not self.due(iteration):
            return False
        return self.headline(logger, message, *args)


class ConsoleHandler(logging.Handler):
    """Plain ``%(message)s`` lines: below WARNING to ``out`` (stdout), WARNING and above to
    ``err`` (stderr), written through ``tqdm.write`` so a live bar is cleared and redrawn
    around them rather than torn."""

    def __init__(self, out: TextIO | None = None, err: TextIO | None = None,
                 level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self.out = out
        self.err = err
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = self.format(record)
            if record.levelno >= logging.WARNING:
                stream = self.err if self.err is not None else sys.stderr
            else:
                stream = self.out if self.out is not None else sys.stdout
            tqdm.write(text, file=stream)
            stream.flush()
        except Exception:  # noqa: BLE001 - logging must never raise into the run
            self.handleError(record)


def setup_logging(quiet: bool | None = None, out: TextIO | None = None,
                  err: TextIO | None = None) -> logging.Logger:
    """Configure the ``cramp`` logger for an entry point: one :class:`ConsoleHandler` (plain
    lines, no source lines, no prefix), level INFO, WARNING when ``quiet`` (default:
    :func:`quiet_requested`). It stops propagating to the root logger (whose console handler,
    Hydra's, would print every line a second time with its prefix) and takes over the root's
    file handlers instead, so Hydra's ``<run dir>/train.log`` still receives every record.
    Idempotent: a second call (a Hydra multirun's next job) replaces what the first installed.
    """
    quiet = quiet_requested() if quiet is None else bool(quiet)
    log = logging.getLogger("cramp")
    for handler in list(log.handlers):
        if getattr(handler, _HANDLER_MARK, False):
            log.removeHandler(handler)
    console = ConsoleHandler(out, err)
    setattr(console, _HANDLER_MARK, True)
    log.addHandler(console)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler) and handler not in log.handlers:
            # Shared with the root logger (Hydra closes it); marked so the next call drops it.
            setattr(handler, _HANDLER_MARK, True)
            log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False
    return log
