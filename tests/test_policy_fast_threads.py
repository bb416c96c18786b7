"""Inference sets its torch thread count deliberately (`cramp.policy.threads`): one thread by
default, ``CRAMP_TORCH_THREADS`` or ``threads=`` to override, the caller's count restored, bad
values named before anything runs; the evaluation's worker processes start with the count."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

import cramp
from cramp.instances import random_instance
from cramp.policy import planner as policy_planner
from cramp.policy import solve_with_policy
from cramp.policy.threads import THREADS_ENV, inference_threads, torch_threads


@pytest.fixture()
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_default_env_and_argument(monkeypatch) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert inference_threads() == 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert inference_threads() == 3
    assert inference_threads(2) == 2  # the argument wins


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5"])
def test_bad_environment_values_are_named(monkeypatch, value) -> None:
    monkeypatch.setenv(THREADS_ENV, value)
    with pytest.raises(ValueError, match=THREADS_ENV):
        inference_threads()


@pytest.mark.parametrize("value", [0, True, 1.0, "1"])
def test_bad_arguments_are_named(value) -> None:
    with pytest.raises(ValueError, match="argument 'threads'"):
        inference_threads(value)


def test_the_context_sets_and_restores(two_threads, monkeypatch) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    with torch_threads() as count:
        assert count == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("restored on errors too")
    assert torch.get_num_threads() == 2


def test_solve_runs_the_episode_on_one_thread(two_threads, monkeypatch) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    seen = []
    run = policy_planner.run_episodes

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return run(*args, **kwargs)

    monkeypatch.setattr(policy_planner, "run_episodes", spy)
    instance = random_instance(10, 0.1, 4, np.random.default_rng(0))
    cramp.solve(instance, planner="policy", max_steps=5)
    solve_with_policy(instance, max_steps=5, threads=2)
    monkeypatch.setenv(THREADS_ENV, "3")
    cramp.solve(instance, planner="policy", max_steps=5)
    assert seen == [1, 2, 3]
    assert torch.get_num_threads() == 2


def test_a_bad_variable_fails_before_the_episode(monkeypatch) -> None:
    monkeypatch.setenv(THREADS_ENV, "many")
    monkeypatch.setattr(policy_planner, "run_episodes",
                        lambda *a, **k: pytest.fail("the episode must not run"))
    instance = random_instance(10, 0.1, 4, np.random.default_rng(0))
    with pytest.raises(ValueError, match=THREADS_ENV):
        cramp.solve(instance, planner="policy", max_steps=5)


def test_evaluation_sets_and_workers_start_with_the_count(two_threads, monkeypatch) -> None:
    from cramp.evaluation import policies, runner
    from cramp.evaluation.policies import baseline_provider, run_policy_on_set
    from cramp.evaluation.protocol import InstanceSet

    monkeypatch.delenv(THREADS_ENV, raising=False)
    seen = []
    run = policies.run_policy

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return run(*args, **kwargs)

    monkeypatch.setattr(policies, "run_policy", spy)
    instances = [random_instance(10, 0.1, 4, np.random.default_rng(s)) for s in range(2)]
    instance_set = InstanceSet(name="t", suite="t", num_agents=4, size=10, density=0.1,
                               instances=instances, max_steps=5, collision_system="priority")
    run_policy_on_set(baseline_provider("greedy"), instance_set)
    run_policy_on_set(baseline_provider("greedy"), instance_set, threads=2)
    assert seen == [1, 2]
    assert torch.get_num_threads() == 2
    # A worker's initializer: the variables first (read when torch loads), then torch.
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", THREADS_ENV):
        monkeypatch.setenv(name, "9")
    runner._init_worker(1)
    assert torch.get_num_threads() == 1
    assert all(os.environ[name] == "1" for name in ("OMP_NUM_THREADS", THREADS_ENV))
    with pytest.raises(ValueError, match="workers"):
        runner.worker_pool(0, 1)
    assert runner.worker_pool(1, 1) is None
