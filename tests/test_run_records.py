"""Run records: what a record holds, that results of a run's weights are read back from it equal to
what was computed, and what happens when a record lacks one (trained again, or one clear error)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from etnapatrol import study
from etnapatrol.classical import make_baseline
from etnapatrol.measures.evaluation import EvaluationResult, evaluate_policy
from etnapatrol.problem.env import PatrolEnv
from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.store import Run
from etnapatrol.runs.training import train


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("records")
    config = RunConfig.create(map="etna", preset="ddqn", budget="smoke", seed=0)
    return root, config, train(config, root / "runs", progress=False)


def test_an_evaluation_reads_back_equal(tmp_path):
    env = PatrolEnv(map="etna")
    result = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=5)
    result.extra["note"] = "kept"
    back = EvaluationResult.load(result.save(tmp_path / "e.json", atomic=True))
    assert (back.policy, back.seed, back.masked, back.map_name, back.extra) == \
        (result.policy, 5, False, result.map_name,
         {"note": "kept", "protocol": "greedy", "epsilon": 0.0, "start": "random"})
    for name, values in result.metrics.items():
        np.testing.assert_array_equal(back.metrics[name], values, err_msg=name)
    for field in ("visit_counts", "final_interest", "paths"):
        np.testing.assert_array_equal(getattr(back, field), getattr(result, field), err_msg=field)
        assert getattr(back, field).dtype == getattr(result, field).dtype
    assert not list(tmp_path.glob("*.tmp*"))


def test_a_record_holds_the_small_files_and_opens_as_a_finished_run(finished):
    root, config, run = finished
    folder = study.write_record(run, root / "results")
    assert folder == study.record_path(root / "results", run.hash)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "done.json", "episodes.csv"]
    record = study.open_record(root / "results", config)
    assert record.is_done and record.hash == run.hash
    np.testing.assert_array_equal(record.episodes["reward"], run.episodes["reward"])
    assert study.open_record(root / "elsewhere", config) is None


def test_a_record_of_another_training_of_the_config_is_replaced(finished, tmp_path):
    import shutil

    root, config, run = finished
    folder = study.write_record(run, tmp_path / "results")
    (folder / "derived").mkdir()
    (folder / "derived" / "evaluation-x.json").write_text("{}")  # a result of those weights
    assert study.write_record(run, tmp_path / "results") == folder and (folder / "derived").is_dir()

    again = tmp_path / "again" / run.hash  # the same config trained again, to the same episodes
    shutil.copytree(run.path, again)
    done = json.loads((again / "done.json").read_text())
    (again / "done.json").write_text(json.dumps({**done, "finished": "2099-01-01T00:00:00+00:00"}))
    episodes = (again / "episodes.csv").read_text().splitlines()
    header = episodes[0].split(",")
    timing = [header.index("wall_time"), header.index("sps")]
    retimed = [",".join("9" if j in timing else v for j, v in enumerate(row.split(","))) for row in episodes[1:]]
    (again / "episodes.csv").write_text("\n".join([episodes[0], *retimed]) + "\n")
    assert study.write_record(Run(again, config), tmp_path / "results") == folder
    assert (folder / "derived").is_dir()  # the same training: its record and results stay

    learned_otherwise = [row.split(",") for row in retimed]
    learned_otherwise[-1][header.index("loss")] = "0.5"
    (again / "episodes.csv").write_text("\n".join([episodes[0], *map(",".join, learned_otherwise)]) + "\n")
    assert study.write_record(Run(again, config), tmp_path / "results") == folder
    assert json.loads((folder / "done.json").read_text())["finished"].startswith("2099")
    assert not (folder / "derived").exists()  # another training's results went with its record


def test_results_of_the_weights_come_back_from_the_record(finished, monkeypatch):
    root, config, run = finished
    run.record = study.write_record(run, root / "results")
    first = study.evaluate_runs([run], 3, seed=2, label="DDQN")[0]
    stored = list((run.record / "derived").glob("evaluation-*.json"))
    assert len(stored) == 1 and json.loads(stored[0].read_text())["n_episodes"] == 3

    # the record alone: no weights, and any attempt to load them fails the test
    record = study.open_record(root / "results", config)
    record.record = run.record
    monkeypatch.setattr(Run, "load_agent", lambda *a, **k: pytest.fail("the weights were loaded"))
    again = study.evaluate_runs([record], 3, seed=2, label="DDQN")[0]
    assert again.policy == "DDQN"
    for name, values in first.metrics.items():
        np.testing.assert_array_equal(again.metrics[name], values, err_msg=name)
    np.testing.assert_array_equal(again.paths, first.paths)

    # another evaluation the record lacks: one clear error naming the run and the fix
    with pytest.raises(study.RecordMissingError, match=f"run {run.hash}: its record has no evaluation.*"
                                                       "run without --from-records"):
        study.evaluate_runs([record], 4, seed=2)


def test_a_record_without_the_result_trains_its_run_again_for_it(finished):
    root, config, run = finished
    record = study.open_record(root / "results", config) or Run(study.write_record(run, root / "results"), config)
    record.record = study.record_path(root / "results", run.hash)
    calls = []

    def again():
        calls.append(1)
        return run  # what train_many returns for the same config: the run with its weights

    record.weights_source = again
    replay = study.best_test(record, study.evaluate_runs([run], 2, seed=7)[0])
    assert calls == [1] and replay.visit_counts.sum() > 0
    assert study.best_test(record, study.evaluate_runs([run], 2, seed=7)[0]).metrics == replay.metrics
    assert calls == [1]  # the second time from the record
    layers = study.run_network_layers(record)
    assert layers[0].kind == "Input" and layers[0].out_shape == tuple(layers[0].out_shape)


def test_a_record_without_kept_weights_is_trained_again_only_when_asked(finished, tmp_path):
    root, config, run = finished
    record = study.open_record(root / "results", config) or Run(study.write_record(run, root / "results"), config)
    calls = []

    def again():
        calls.append(1)
        return run

    record.weights_source = again
    ctx = study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    assert ctx.keep_weights("ddqn", [record]) == [] and calls == []  # a record holds no weights
    (path,) = ctx.keep_weights("ddqn", [record], retrain=True)
    assert calls == [1] and path.name == "ddqn-smoke-seed0-best.pt"
    assert ctx.keep_weights("ddqn", [record]) == [path] and calls == [1]  # kept already: its run's
