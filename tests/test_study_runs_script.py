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


def _record(results, config, wall_time):
    import json

    folder = results / "records" / "runs" / config.run_hash()
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"run": config.to_dict()}))
    (folder / "done.json").write_text(json.dumps({"wall_time": wall_time}))


def test_until_takes_the_next_run_that_fits_and_counts_what_its_checkpoint_did(tmp_path):
    import datetime as dt

    from etnapatrol.runs.config import RunConfig

    results, runs = tmp_path / "results", tmp_path / "runs"
    long = RunConfig.create(map="etna", preset="dqn", obs="rgb", budget="study", seed=0)
    short = RunConfig.create(map="etna", preset="tuned", obs="rgb", budget="study", seed=0)
    _record(results, long.replace(seed=9), 7200.0)   # batch 256: two hours
    _record(results, short.replace(seed=9), 2400.0)  # batch 32: forty minutes
    now = dt.datetime.now(dt.timezone.utc)
    in_an_hour = now + dt.timedelta(hours=1)
    assert study_runs.fitting([long, short], None, runs, results, "study") is long
    assert study_runs.fitting([long, short], in_an_hour, runs, results, "study") is short
    assert study_runs.fitting([long], in_an_hour, runs, results, "study") is None
    # a long run three quarters done fits: 30 of its 120 minutes are left
    folder = runs / long.run_hash()
    folder.mkdir(parents=True)
    rows = ["episode,reward"] + [f"{i},0" for i in range(1, 451)]
    (folder / "episodes.csv").write_text("\n".join(rows) + "\n")
    assert abs(study_runs.seconds_left(long, runs, {"x": [1.0]}) - 0.25) < 1e-9  # the mean of all, 1 s
    assert study_runs.fitting([long, short], in_an_hour, runs, results, "study") is long


def test_fill_takes_the_run_with_the_least_time_left_and_needs_until(tmp_path, capsys):
    from etnapatrol.runs.config import RunConfig

    results, runs = tmp_path / "results", tmp_path / "runs"
    long = RunConfig.create(map="etna", preset="dqn", obs="rgb", budget="study", seed=0)
    short = RunConfig.create(map="etna", preset="tuned", obs="rgb", budget="study", seed=0)
    _record(results, long.replace(seed=9), 7200.0)
    _record(results, short.replace(seed=9), 2400.0)
    assert study_runs.filler([long, short], runs, results, "study") is short
    folder = runs / long.run_hash()  # the long run nine tenths done: 12 of its 120 minutes left
    folder.mkdir(parents=True)
    (folder / "episodes.csv").write_text("\n".join(["episode,reward"] + [f"{i},0" for i in range(1, 541)]) + "\n")
    assert study_runs.filler([short, long], runs, results, "study") is long
    assert study_runs.filler([], runs, results, "study") is None
    with pytest.raises(SystemExit):
        study_runs.main(["--queue", "--fill", "--results-dir", str(results), "--runs-dir", str(runs)])
    assert "--fill fills the time after the last run that fits before --until" in capsys.readouterr().err


def test_until_with_no_record_to_go_by_starts_nothing(tmp_path):
    import datetime as dt

    from etnapatrol.runs.config import RunConfig

    config = RunConfig.create(map="etna", preset="dqn", obs="rgb", budget="study")
    later = dt.datetime.now(dt.timezone.utc) + dt.timedelta(hours=10)
    assert study_runs.fitting([config], later, tmp_path / "runs", tmp_path / "results", "study") is None


@pytest.mark.parametrize("text", ["8pm", "20", "25:00"])
def test_bad_until_is_named(text):
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="--until"):
        study_runs.parse_until(text)


def test_until_is_the_next_such_time_even_past_midnight():
    """A session that starts at 22:26 and ends at 01:21 writes --until 01:05: that is tomorrow's
    01:05, not this morning's (this read as the past once and started nothing)."""
    import datetime as dt

    now = dt.datetime.now(dt.timezone.utc)
    for minutes in (1, 60, 23 * 60 + 58):
        target = now + dt.timedelta(minutes=minutes)
        deadline = study_runs.parse_until(f"{target:%H:%M}")
        assert now < deadline <= now + dt.timedelta(days=1)
        assert (deadline.hour, deadline.minute) == (target.hour, target.minute)


def test_a_class_with_no_record_is_estimated_by_its_step_load(tmp_path):
    """A network x2 run has four times the parameters of x1, so its gradient step costs about four
    times as much: it is estimated at about four times the x1 runs' time, not at the mean of all
    (which once put it at 57 minutes and started it in a session that could not finish it)."""
    import datetime as dt

    from etnapatrol.runs.budgets import get_budget
    from etnapatrol.runs.config import RunConfig
    from etnapatrol.study.costs import estimate_seconds, measured_loads, measured_times, step_load

    results, runs = tmp_path / "results", tmp_path / "runs"
    def sized(size):
        return RunConfig.create(map="etna", preset="ddqn", obs="rgb", budget="study", seed=9,
                                agent={"network_size": size})

    base, small, half, big = sized(1.0), sized(0.1), sized(0.5), sized(2.0)
    _record(results, base, 3600.0)
    _record(results, small, 300.0)
    measured = measured_times(results, get_budget("study"))
    loads = measured_loads(results, get_budget("study"))
    ratio = step_load(big) / step_load(base)
    assert 3.5 < ratio < 4.5
    assert estimate_seconds(big, measured, loads) == (pytest.approx(3600.0 * ratio), False)
    seconds, like = estimate_seconds(half, measured, loads)
    assert 300.0 < seconds < 3600.0 and not like  # between its neighbours' loads
    assert estimate_seconds(base, measured, loads) == (3600.0, True)
    assert estimate_seconds(big, measured) == (1950.0, False)  # no loads given: the mean of all
    in_three_hours = dt.datetime.now(dt.timezone.utc) + dt.timedelta(hours=3)
    assert study_runs.fitting([big.replace(seed=0), half.replace(seed=0)], in_three_hours, runs, results,
                              "study") == half.replace(seed=0)


def test_queue_skips_the_runs_another_process_is_training(tmp_path):
    from etnapatrol.runs.store import is_locked, run_lock

    results, runs = tmp_path / "results", tmp_path / "runs"
    plan = study_runs.queue_configs("study", ONLY, results, runs)
    assert [c.run_hash() for c in plan] == [c.run_hash() for c in study_runs.shard_configs("study", ONLY, (0, 1), results)]
    first = runs / plan[0].run_hash()
    first.mkdir(parents=True)
    assert not is_locked(first) and not is_locked(runs / "absent")
    with run_lock(first):  # held as a training process holds it (another open file: flock conflicts)
        assert is_locked(first)
        left = study_runs.queue_configs("study", ONLY, results, runs)
        assert [c.run_hash() for c in left] == [c.run_hash() for c in plan[1:]]
    assert not is_locked(first)  # released, as the OS releases it when a process dies


def test_queue_and_a_shard_together_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        study_runs.main(["--queue", "--shard", "0/2", "--dry-run", "--results-dir", str(tmp_path)])
    assert "--queue takes the whole plan" in capsys.readouterr().err
