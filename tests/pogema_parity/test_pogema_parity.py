"""cramp's priority and soft rules agree with POGEMA 1.4 step for step (on_target='nothing').

Slow: creates the throw-away POGEMA venv on first use (``make_venv.sh``), then replays 150 random
cases of 30 joint steps per collision system there. Skipped when the venv cannot be created.
"""

from __future__ import annotations

import pytest

from .parity import SYSTEMS, ensure_pogema_venv, run_parity


@pytest.fixture(scope="module")
def pogema_python():
    python, why = ensure_pogema_venv()
    if python is None:
        pytest.skip(f"POGEMA 1.4.0 venv unavailable, parity not checked: {why}")
    return python


@pytest.mark.slow
def test_rules_match_pogema_step_for_step(pogema_python):
    report = run_parity(pogema_python, num_cases=150, steps=30, seed=2024)
    for system in SYSTEMS:
        assert report.joint_steps[system] == 150 * 30
    assert not any(report.mismatches.values()), (
        report.summary() + "\n" + "\n".join(report.first_mismatches)
    )
