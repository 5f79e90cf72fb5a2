"""A run is named by the hash of its config, so a run trained by older code stays found.

The committed run records (``results/records/runs/<hash>/``) and kept weights
(``results/weights/*.pt``) were written by earlier versions of the package (the flat layout before
issue 19 among them): each must read back, and its config must hash to the name it was saved
under. A config field renamed, a default changed or a hashed value spelled differently breaks
these, and with them every cached run.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
import torch

from etnapatrol.runs.config import RunConfig, infer_preset

RESULTS = Path(__file__).resolve().parents[1] / "results"
RECORDS = sorted((RESULTS / "records" / "runs").glob("*/config.json"))
WEIGHTS = sorted((RESULTS / "weights").glob("*.pt"))

#: Hashes computed with the flat layout of commit 43e578d (before issue 19's move), for configs
#: made by ``RunConfig.create`` as the study and the CLI make them.
CREATED = [
    (dict(map="etna", preset="dqn", obs="rgb", budget="quick", seed=0, relevance="interest"), "de5bd4e3c4d7"),
    (dict(map="etna", preset="ddqn", obs="rgb", budget="quick", seed=1, relevance="homogeneous"), "0bfc62c4e93f"),
    (dict(map="etna", preset="tuned", obs="rgb", budget="thesis", seed=0, relevance="interest"), "3c291e53653b"),
    (dict(map="alps", preset="tuned", obs="rgb", budget="quick", seed=2, relevance="interest"), "bb197d804f02"),
    (dict(map="etna", preset="appendix-tuned", obs="rgb", budget="thesis", seed=0, relevance="interest"), "19ad06aa2582"),
    (dict(map="alps", preset="patrol", obs="ego", budget="quick", seed=3, relevance="interest"), "d595070ea740"),
    (dict(map="etna", preset="patrol", obs="ego", budget="smoke", seed=0, relevance="interest"), "d629e06712bd"),
]


@pytest.mark.parametrize("kwargs, expected", CREATED, ids=[f"{k['preset']}-{k['budget']}-{k['map']}" for k, _ in CREATED])
def test_a_created_config_hashes_as_before(kwargs, expected):
    assert RunConfig.create(**kwargs).run_hash() == expected


def test_every_committed_run_record_hashes_to_its_folder_name():
    assert len(RECORDS) >= 10, f"expected the committed run records under {RECORDS and RECORDS[0].parents[1]}"
    covered = Counter()
    for path in RECORDS:
        info = json.loads(path.read_text(encoding="utf-8"))
        config = RunConfig.from_dict(info["run"])
        assert config.run_hash() == path.parent.name == info["run_hash"], path
        covered[infer_preset(config.agent).rstrip("*"), config.budget.name] += 1
    # several presets and both budgets of the study, so the test covers what the records hold
    assert {"dqn", "ddqn", "tuned", "patrol"} <= {preset for preset, _ in covered}
    assert {"quick", "thesis"} <= {budget for _, budget in covered}


@pytest.mark.parametrize("path", WEIGHTS, ids=[p.stem for p in WEIGHTS])
def test_kept_weights_load_and_name_their_run(path):
    """Plain tensors and values (``weights_only``): no class is pickled by its module path, so a
    module's move cannot break a saved file."""
    from etnapatrol.study import load_kept_policy

    data = torch.load(path, map_location="cpu", weights_only=True)
    assert RunConfig.from_dict(data["run_config"]).run_hash() == data["run"]
    policy, env = load_kept_policy(path)
    obs, _ = env.reset(seed=0)
    assert 0 <= policy.act(obs, env) < env.action_space.n


def test_a_map_reached_by_another_path_is_the_same_run(tmp_path, monkeypatch):
    """The hash names a map by its folder's name and content, not by the path typed."""
    from etnapatrol.problem.maps import maps_dir

    kwargs = dict(preset="ddqn", obs="rgb", budget="quick", seed=0, relevance="interest")
    by_name = RunConfig.create(map="etna", **kwargs).run_hash()
    assert RunConfig.create(map=str((maps_dir() / "etna").resolve()), **kwargs).run_hash() == by_name
    monkeypatch.chdir(maps_dir())
    assert RunConfig.create(map="./etna", **kwargs).run_hash() == by_name
    assert RunConfig.create(map="alps", **kwargs).run_hash() != by_name


def test_each_records_budget_label_says_how_its_agent_trains():
    """The label beside the hashed config names the budget as the run trains at it: a preset that
    opts out of the quick budget's bf16 and replay ratio (``patrol``) is not labelled with them."""
    import json

    patrol = 0
    for path in RECORDS:
        data = json.loads(path.read_text())
        if "run" not in data or "budget" not in data:
            continue
        config = RunConfig.from_dict(data["run"])
        assert data["budget"] == config.budget_label(), path
        agent = config.agent_config()
        for key, value in config.budget.agent_overrides:
            if getattr(agent, key) != value:
                assert f"{key}={value!r}" not in data["budget"].split(";")[0], path
                assert f"{key}={getattr(agent, key)!r}" in data["budget"], path
        patrol += infer_preset(config.agent) == "patrol"
    assert patrol >= 5  # the records hold the patrol runs that the audit found mislabelled
