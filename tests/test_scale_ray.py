"""``collector=ray`` end to end through ``python -m cramp.train`` (issue 7, "Bars").

Each test starts a private local Ray instance (about 5-10 s on a 2-core box) in a subprocess,
watches every process it spawns, and checks that none is left once the run ends.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

psutil = pytest.importorskip("psutil")
pytest.importorskip("ray")

TRAIN = [sys.executable, "-m", "cramp.train", "experiment=smoke", "collector=ray",
         "collector.num_workers=2", "logger.console_every=0"]


def _env() -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)  # never join someone else's cluster from a test
    return env


def _dashboard_listening() -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", 8265)) == 0


class Watched:
    """A training subprocess plus every descendant PID seen while it ran."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen(args, env=_env(), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.seen: dict[int, str] = {}
        self.dashboard_seen = False

    def poll_children(self) -> list[psutil.Process]:
        try:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []
        for kid in kids:
            try:
                self.seen.setdefault(kid.pid, " ".join(kid.cmdline())[:120])
            except psutil.Error:
                pass
        return kids

    def wait(self, timeout: float, until=None) -> bool:
        """Poll until the process exits (or ``until()`` is true); False on time-out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll_children()
            self.dashboard_seen |= _dashboard_listening()
            if self.proc.poll() is not None or (until is not None and until()):
                return True
            time.sleep(0.2)
        return False

    def output(self) -> str:
        return self.proc.stdout.read() if self.proc.stdout else ""

    def survivors(self, grace: float = 10.0) -> list[str]:
        deadline = time.monotonic() + grace
        while True:
            alive = [f"{pid}: {cmd}" for pid, cmd in self.seen.items() if _alive(pid)]
            if not alive or time.monotonic() > deadline:
                return alive
            time.sleep(0.3)

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        for pid in self.seen:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_ray_collector_trains_and_leaves_nothing_behind(tmp_path: Path):
    run = Watched([*TRAIN, f"hydra.run.dir={tmp_path}"])
    try:
        finished = run.wait(timeout=150)
        out = run.output()
        assert finished, f"training did not finish in time:\n{out[-3000:]}"
        assert run.proc.returncode == 0, out[-3000:]
        assert (tmp_path / "checkpoints" / "latest.pt").exists()
        assert list((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))
        header = (tmp_path / "metrics.csv").read_text().splitlines()
        assert len(header) >= 3  # header + >= 2 iterations
        ray_procs = [c for c in run.seen.values() if "ray" in c or "gcs_server" in c]
        assert ray_procs, "no Ray process was ever seen: did collector=ray run?"
        assert not run.dashboard_seen, "the dashboard listened although ray_dashboard=false"
        assert run.survivors() == []
    finally:
        run.kill()


def _collector_actor(run: Watched) -> psutil.Process | None:
    for kid in run.poll_children():
        try:
            if kid.name().startswith("ray::Collector") or " ".join(kid.cmdline()).startswith(
                "ray::Collector"
            ):
                return kid
        except psutil.Error:
            continue
    return None


@pytest.mark.slow
def test_killed_ray_worker_ends_the_run_and_resume_continues(tmp_path: Path):
    ckpts = tmp_path / "checkpoints"
    run = Watched([*TRAIN, f"hydra.run.dir={tmp_path}", "total_frames=1000000"])
    try:
        assert run.wait(timeout=150, until=lambda: (ckpts / "latest.pt").exists())
        assert run.proc.poll() is None, run.output()[-3000:]
        actor = _collector_actor(run)
        assert actor is not None, run.seen
        before = sorted(p.name for p in ckpts.glob("ckpt-*.pt"))
        killed_at = time.monotonic()
        actor.kill()
        assert run.wait(timeout=30), "the run did not end after its worker was killed"
        elapsed = time.monotonic() - killed_at
        out = run.output()
        assert run.proc.returncode == 3, out[-3000:]
        assert "ray collector worker" in out
        assert elapsed < 20
        assert run.survivors() == []
        assert before[-1] in {p.name for p in ckpts.glob("ckpt-*.pt")}
    finally:
        run.kill()
    resumed = Watched([*TRAIN, f"hydra.run.dir={tmp_path}", "resume=true",
                       "total_frames=1000000", "max_minutes=0.05"])
    try:
        assert resumed.wait(timeout=150)
        out = resumed.output()
        assert resumed.proc.returncode == 0, out[-3000:]
        assert "resumed from" in out
        assert resumed.survivors() == []
    finally:
        resumed.kill()
