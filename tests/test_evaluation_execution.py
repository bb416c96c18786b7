"""Execution keys through the evaluation and render apps (in process): a shielded, sampled
policy and ``planner=pibt`` on a tiny suite, the row kinds and the execution recorded, zero
collisions for both, and every bad execution value named before anything runs."""

from __future__ import annotations

import csv

import pytest

from cramp.evaluation import config as eval_config
from cramp.evaluation.config import EvaluationConfig
from cramp.evaluation.runner import _summary_rows, evaluate, write_outputs
from cramp.policy import decoding
from cramp.render import parse_overrides, render


def _tiny(**overrides) -> EvaluationConfig:
    options = {"size": 10, "densities": [0.1], "agents": [6], "count": 3, "seed": 5}
    return EvaluationConfig(suite="random", planners=["policy", "pibt"], progress=False,
                            suite_options=options, **overrides)


def test_shielded_policy_and_pibt_rows(tmp_path) -> None:
    result = evaluate(_tiny(decode="sample", temperature=0.5, shield="pibt", seed=2))
    write_outputs(result, tmp_path)
    with open(tmp_path / "summary.csv", newline="") as handle:
        rows = {row["planner"]: row for row in csv.DictReader(handle)}
    assert rows["policy"]["kind"] == "shielded"
    assert rows["policy"]["execution"] == "sample(T=0.5)/valid+pibt"
    assert rows["pibt"]["kind"] == "no learning"
    for row in rows.values():
        assert float(row["collisions_total_all"]) == 0.0
    assert float(rows["pibt"]["success_rate"]) == 100.0
    table = (tmp_path / "table.md").read_text()
    assert "Execution: sample(T=0.5)/valid+pibt." in table
    again = evaluate(_tiny(decode="sample", temperature=0.5, shield="pibt", seed=2))
    assert [r.paths.tolist() for r in again.records] == [r.paths.tolist() for r in result.records]


def test_pure_policy_row_is_pure() -> None:
    result = evaluate(_tiny())
    assert {r.planner for r in result.records} == {"policy", "pibt"}
    kinds = {row["planner"]: row["kind"] for row in _summary_rows(result)}
    assert kinds == {"policy": "pure", "pibt": "no learning"}


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        ({"decode": "beam"}, "decode: unknown value 'beam'; allowed: greedy, sample"),
        ({"mask": "soft"}, "mask: unknown value 'soft'; allowed: valid, walls, none"),
        ({"shield": "cbs"}, "shield: unknown value 'cbs'; allowed: none, pibt"),
        ({"temperature": 0}, "temperature must be a finite number > 0"),
        ({"planners": ["lacam"], "shield": "pibt"}, "apply only to planner=policy"),
    ],
)
def test_bad_execution_values_are_config_problems(overrides, named) -> None:
    config = EvaluationConfig(**{"planners": ["policy"], **overrides})
    assert any(named in problem for problem in config.problems()), config.problems()
    with pytest.raises(ValueError, match="invalid evaluation config"):
        evaluate(config)


def test_the_apps_allow_what_the_decoder_allows() -> None:
    assert eval_config.DECODES == decoding.DECODES
    assert eval_config.MASKS == decoding.MASKS
    assert eval_config.SHIELDS == decoding.SHIELDS


def test_render_with_shield_and_pibt(tmp_path) -> None:
    out = tmp_path / "ep"
    options = parse_overrides(["planner=[policy,pibt]", "shield=pibt", "decode=sample",
                               "cell=6", "format=svg", f"out={out}",
                               "set=8_agents_20_size_0.1_density", "index=0"])
    assert render(options) == [f"{out}.svg"]
    with pytest.raises(ValueError, match="shield"):
        parse_overrides(["planner=lacam", "shield=pibt"])
    with pytest.raises(ValueError, match="decode"):
        parse_overrides(["decode=argmax"])


def test_render_reports_every_bad_argument_at_once() -> None:
    with pytest.raises(ValueError) as caught:
        parse_overrides(["bogus=1", "planner=nope", "format=png", "decode=argmax", "novalue"])
    message = str(caught.value)
    for part in ("unknown key 'bogus'", "format must be", "planner: unknown ['nope']",
                 "decode: unknown value 'argmax'", "'novalue': expected key=value"):
        assert part in message, (part, message)
