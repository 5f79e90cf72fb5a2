"""scripts/study_runs.py: the shards of the study's plan and their order (issue 18). No training."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("study_runs", ROOT / "scripts" / "study_runs.py")
study_runs = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(study_runs)

ONLY = ["02", "03", "04", "05"]


def _arms():
    from etnapatrol.study.reproduce import plan_configs

    arms = {}
    for notebook, experiment, config in plan_configs("study", only=ONLY):
        arms.setdefault(config.run_hash(), (notebook, experiment))
    return arms


def test_shards_split_the_plan_once_each(tmp_path):
    shards = [study_runs.shard_configs("study", ONLY, (k, 3), tmp_path) for k in range(3)]
    hashes = [c.run_hash() for shard in shards for c in shard]
    assert len(hashes) == len(set(hashes)) == len(_arms())


def test_seed_order_takes_the_headline_arms_seed_by_seed_before_the_sweeps(tmp_path):
    arms = _arms()
    configs = study_runs.shard_configs("study", ONLY, (0, 1), tmp_path)
    seeds_of = {}
    for h, arm in arms.items():
        seeds_of.setdefault(arm, 0)
        seeds_of[arm] += 1
    tiers = [-seeds_of[arms[c.run_hash()]] for c in configs]
    keys = [(t, c.seed) for t, c in zip(tiers, configs)]
    assert keys == sorted(keys)
    assert tiers[0] < tiers[-1]  # five-seed headline arms first, three-seed sweeps after
    plan = study_runs.shard_configs("study", ONLY, (0, 1), tmp_path, order="plan")
    assert [c.run_hash() for c in plan] == list(arms)  # the plan's own order
    assert sorted(c.run_hash() for c in plan) == sorted(c.run_hash() for c in configs)


@pytest.mark.parametrize("text", ["2", "a/b", "2/2", "0/0"])
def test_bad_shard_is_named(text):
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="--shard"):
        study_runs.parse_shard(text)
