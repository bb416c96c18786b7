"""``python -m cramp.bench crowd``: the recomputed crowd reward R_n against the env's own."""

import numpy as np
import pytest

from cramp.bench.crowd import PAPER_CROWD, crowd_counts, main, measure
from cramp.instances import random_instance

ZETA_BASES = [-1.0, 0.0, 0.3, 0.5, 0.7, 1.0]
WINDOWS = [3, 5, 7]


@pytest.fixture(scope="module")
def tiny():
    return [random_instance(8, 0.1, 12, rng=np.random.default_rng(777_000 + k)) for k in range(2)]


@pytest.mark.parametrize("env_crowd", [PAPER_CROWD, (3, 0.3)])
def test_recomputed_crowd_term_equals_the_envs(tiny, env_crowd):
    # measure raises when its recomputation at the env's setting differs from the env's
    # reward_terms/crowd; the counts are compared here once more. The paper's setting hardly
    # ever fires on maps this small, so a setting that does fire is checked as well.
    result = measure(tiny, "random", 48, WINDOWS, ZETA_BASES, env_crowd=env_crowd)
    mine = crowd_counts(result.recording, [env_crowd[0]], [env_crowd[1]])[env_crowd]
    assert (mine.entering, mine.leaving) == (result.env_entering, result.env_leaving)
    assert (result.entering, result.leaving) == (result.env_entering, result.env_leaving)
    if env_crowd != PAPER_CROWD:
        assert result.env_entering + result.env_leaving > 0
    # R_n is not an input of the random policy: the paths, hence the sweep, are the same.
    other = measure(tiny, "random", 48, WINDOWS, ZETA_BASES)
    assert np.array_equal(other.recording.paths, result.recording.paths)
    assert other.counts.keys() == result.counts.keys()
    for key, counts in result.counts.items():
        assert (counts.entering, counts.leaving) == (other.counts[key].entering,
                                                     other.counts[key].leaving)


def test_lower_zeta_base_crowds_more_agent_steps_but_need_not_fire_more(tiny):
    result = measure(tiny, "random", 48, WINDOWS, ZETA_BASES)
    for window in WINDOWS:
        rows = [result.counts[(window, z)] for z in ZETA_BASES]
        crowded = [c.share(c.crowded) for c in rows]
        # Crowded (density >= zeta) can only grow as zeta_base falls.
        assert crowded == sorted(crowded, reverse=True)
        for c in rows:
            assert c.fires <= c.moves <= c.agent_steps
        # R_n fires on crossing zeta, not on being above it: with zeta below every possible
        # density (zeta_base -1) every window is crowded and R_n never fires.
        assert rows[0].crowded == rows[0].agent_steps and rows[0].fires == 0
    fires_03 = result.counts[(3, 0.3)].fires
    assert fires_03 > result.counts[(3, 1.0)].fires == 0
    assert fires_03 > result.counts[(3, -1.0)].fires


def test_command_prints_the_tables(capsys):
    assert main(["--agents", "8", "--densities", "0.1", "--steps", "16", "--episodes", "1",
                 "--zeta-base", "0.3", "0.7", "--windows", "3", "5"]) == 0
    out = capsys.readouterr().out
    assert "Check passed" in out
    assert "Window 3x3" in out and "Window 5x5" in out
    assert "| 8 | 0.1 |" in out
