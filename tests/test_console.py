"""The console of a training run (cramp.training.console): bars only on a terminal, headline
lines through the ``cramp`` loggers at a bounded rate, quiet when asked, no ``print`` in the
training library."""

from __future__ import annotations

import ast
import io
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cramp.training import console as C

TRAINING = Path(C.__file__).resolve().parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
ENV.pop(C.QUIET_ENV, None)


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def cramp_logger():
    """The ``cramp`` logger restored after the test (setup_logging reconfigures it)."""
    log = logging.getLogger("cramp")
    saved = (list(log.handlers), log.level, log.propagate)
    yield log
    log.handlers[:] = saved[0]
    log.setLevel(saved[1])
    log.propagate = saved[2]


def test_quiet_is_read_from_the_environment():
    assert not C.quiet_requested({})
    for off in ("", "0", "false", "No", " off "):
        assert not C.quiet_requested({C.QUIET_ENV: off})
    for on in ("1", "true", "yes"):
        assert C.quiet_requested({C.QUIET_ENV: on})


def test_bars_are_drawn_only_on_a_terminal():
    piped = io.StringIO()
    console = C.Console(every=1, quiet=False, stream=piped)
    assert console.progress and not console.bars
    with console.bar("cloning", total=4, unit="update") as bar:
        assert not bar.enabled
        bar.advance(2, imitation=1.5, accuracy=0.25)
        bar.reach(4)
    assert piped.getvalue() == ""

    tty = Terminal()
    console = C.Console(every=1, quiet=False, stream=tty)
    assert console.bars
    with console.bar("cloning", total=4, unit="update") as bar:
        assert bar.enabled
        bar.advance(2, imitation=1.5, accuracy=float("nan"))
    drawn = tty.getvalue()
    assert "cloning" in drawn and "2/4" in drawn and "imitation 1.5" in drawn
    assert "accuracy -" in drawn  # NaN shows as "-"


def test_quiet_or_console_every_zero_turns_everything_off(caplog):
    log = logging.getLogger("cramp.test_console")
    for console in (C.Console(every=1, quiet=True, stream=Terminal()),
                    C.Console(every=0, quiet=False, stream=Terminal())):
        assert not console.progress and not console.bars
        assert not console.bar("RL", total=10).enabled
        with caplog.at_level(logging.INFO):
            assert not console.headline(log, "pretrain round %d", 1)
            assert not any(console.iteration_line(log, i, "it %d", i) for i in range(1, 5))
    assert not caplog.records
    assert console.stream.getvalue() == ""


def test_headline_lines_are_rate_limited_to_console_every(caplog):
    log = logging.getLogger("cramp.test_console")
    console = C.Console(every=3, quiet=False, stream=io.StringIO())
    with caplog.at_level(logging.INFO):
        logged = [i for i in range(1, 11) if console.iteration_line(log, i, "it %5d", i)]
        assert console.headline(log, "pretrain round %d", 1)
    assert logged == [3, 6, 9]
    assert [r.getMessage() for r in caplog.records] == [
        "it     3", "it     6", "it     9", "pretrain round 1"]
    assert all(r.levelno == logging.INFO for r in caplog.records)


def test_setup_logging_prints_plain_lines_and_quiet_keeps_warnings(cramp_logger, tmp_path):
    root = logging.getLogger()
    file_handler = logging.FileHandler(tmp_path / "train.log")
    root.addHandler(file_handler)
    try:
        out, err = io.StringIO(), io.StringIO()
        C.setup_logging(quiet=False, out=out, err=err)
        C.setup_logging(quiet=False, out=out, err=err)  # idempotent: one console handler
        consoles = [h for h in cramp_logger.handlers if isinstance(h, C.ConsoleHandler)]
        assert len(consoles) == 1 and file_handler in cramp_logger.handlers
        assert not cramp_logger.propagate
        child = logging.getLogger("cramp.training.pretrain")
        child.info("pretrain round %d: updates %d", 2, 7)
        child.warning("resume=true but no valid checkpoint; starting fresh")
        assert out.getvalue() == "pretrain round 2: updates 7\n"  # no prefix, no source line
        assert err.getvalue() == "resume=true but no valid checkpoint; starting fresh\n"
        file_handler.flush()
        assert "pretrain round 2: updates 7" in (tmp_path / "train.log").read_text()

        out, err = io.StringIO(), io.StringIO()
        C.setup_logging(quiet=True, out=out, err=err)
        child.info("pretrain round 3")
        child.warning("a warning")
        child.error("an error")
        assert out.getvalue() == ""
        assert err.getvalue() == "a warning\nan error\n"
    finally:
        root.removeHandler(file_handler)
        file_handler.close()


def _prints_outside_entry_points(path: Path) -> list[int]:
    """Lines of ``print(...)`` calls in ``path``, except in the functions its
    ``if __name__ == "__main__":`` block calls (a ``python -m`` entry point may print)."""
    tree = ast.parse(path.read_text(), str(path))
    entry: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
            entry |= {n.func.id for n in ast.walk(node)
                      if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    allowed: set[int] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name in entry:
            allowed |= {id(n) for n in ast.walk(node)}
    return sorted(n.lineno for n in ast.walk(tree)
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"
            and id(n) not in allowed)


def test_the_training_library_never_prints():
    files = sorted(TRAINING.rglob("*.py"))
    assert TRAINING / "pretrain.py" in files and TRAINING / "loop.py" in files
    found = {str(p.relative_to(TRAINING)): lines for p in files
             if (lines := _prints_outside_entry_points(p))}
    assert found == {}, f"print() in cramp.training (use logging or the console): {found}"


def test_the_print_check_sees_library_prints(tmp_path):
    module = tmp_path / "module.py"
    module.write_text(
        "import sys\n\n"
        "def helper():\n    print('library')\n\n"
        "def main():\n    print('entry point')\n    return 0\n\n"
        "print('import time')\n\n"
        "if __name__ == '__main__':\n    sys.exit(main())\n"
    )
    assert _prints_outside_entry_points(module) == [4, 10]


def _smoke(tmp_path: Path, *extra: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cramp.train", "experiment=smoke", "total_frames=64",
         "logger.tensorboard=false", f"hydra.run.dir={tmp_path}", *extra],
        capture_output=True, text=True, timeout=300, env={**ENV, **env},
    )


def test_a_quiet_run_prints_nothing(tmp_path: Path) -> None:
    done = _smoke(tmp_path, **{C.QUIET_ENV: "1"})
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""
    assert (tmp_path / "checkpoints" / "latest.pt").exists()
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 4  # it did run every phase: header, cloning, DAgger round, 1 iteration


def test_phase_headlines_go_through_the_cramp_loggers(tmp_path, caplog, capsys, monkeypatch):
    """An in-process run: every phase's headline line is a ``cramp.*`` logging record (what a
    piped log and train.log show), and nothing is printed."""
    from hydra import compose, initialize_config_dir

    from cramp.config_tree import config_dir
    from cramp.training.config import build_config
    from cramp.training.loop import run_training

    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        raw = compose(config_name="config", overrides=[
            "experiment=smoke", "total_frames=128", "logger.tensorboard=false"])
    cfg = build_config(raw)
    monkeypatch.delenv(C.QUIET_ENV, raising=False)
    monkeypatch.setattr(logging.getLogger("cramp"), "propagate", True)
    with caplog.at_level(logging.INFO, logger="cramp"):
        assert run_training(cfg, tmp_path) == 0
    lines = [(r.name, r.getMessage()) for r in caplog.records if r.name.startswith("cramp")]
    names = {name for name, _ in lines}
    assert {"cramp.training.pretrain", "cramp.training.loop"} <= names
    text = "\n".join(message for _, message in lines)
    assert "pretrain: 8 demonstrations (generated: " in text  # generation, per component
    assert "expert failures 0 (by planner: lacam 8)" in text
    assert "pretrain cloning: updates 2 | imitation " in text  # behaviour cloning
    assert "pretrain round 1: updates " in text and "| labels lacam " in text  # DAgger
    assert "it     1 | frames        64 |" in text and "it     2 | frames       128 |" in text
    assert "stopping (total_frames); checkpoint " in text
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""  # the library printed nothing
