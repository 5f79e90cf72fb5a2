"""Training runs (etnapatrol.runs.training): budgets, run folders, CSV, cache, checkpoints, resume.

Every run here is tiny (a 4 x 5 map, 20 moves, a position observation and a small MLP), so the
whole file takes seconds; the kill-and-resume test starts three short Python processes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from etnapatrol import files
from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.problem.maps import PatrolMap
from etnapatrol.runs import training
from etnapatrol.runs.budgets import BUDGETS, Budget, filter_rewards, get_budget
from etnapatrol.runs.config import RunConfig, infer_preset
from etnapatrol.runs.executors import TrainManyError, train_many
from etnapatrol.runs.progress import progress_enabled
from etnapatrol.runs.store import CheckpointError, EPISODE_COLUMNS, Run, format_runs_table, list_runs
from etnapatrol.runs.training import train
from killed_runs import HANGING_SCRIPT_HEAD, csv_without_timing, kill_when_hanging

torch.set_num_threads(1)

TINY = Budget("tiny", episodes=6, max_steps=20)


def tiny_map() -> PatrolMap:
    grid = np.ones((4, 5), dtype=int)
    grid[0, 0] = 0  # one cell outside the area: illegal moves exist
    interest = np.where(grid, 255.0, 0.0)
    interest[3, :] = 100.0
    return PatrolMap.from_arrays(grid, interest=interest, name="tiny")


def tiny_config(seed: int = 0, budget: Budget = TINY, obs: str = "position", **agent) -> RunConfig:
    agent = {"batch_size": 8, "memory_size": 200, "network_size": 0.1, **agent}
    return RunConfig.create(map=tiny_map(), preset="ddqn", obs=obs, relevance="interest",
                            budget=budget, seed=seed, agent=agent)


# ------------------------------------------------------------------------------- budgets


def test_named_budgets_follow_spec():
    assert (BUDGETS["thesis"].episodes, BUDGETS["thesis"].max_steps) == (1500, 300)
    # quick keeps the thesis' 300 moves, so its metrics compare with the thesis'
    assert BUDGETS["quick"].max_steps == 300
    # and fits 28 runs in under 45 minutes on 2 cores: few gradient steps, in bf16
    quick = BUDGETS["quick"]
    overrides = dict(quick.agent_overrides)
    assert quick.episodes * quick.max_steps * overrides["replay_ratio"] <= 4_800
    assert overrides["bf16"] is True
    assert BUDGETS["thesis"].agent_overrides == ()  # the thesis budget stays faithful (fp32)
    assert BUDGETS["smoke"].episodes * BUDGETS["smoke"].max_steps <= 200
    assert get_budget("smoke") is BUDGETS["smoke"]


def test_epsilon_decay_scales_with_episodes():
    # thesis: 7e-4 over 1500 episodes reaches the floor 0.01 at episode 1414 (94% of training)
    quick = Budget("q", episodes=150, max_steps=300)
    assert quick.scaled_decay(7e-4) == pytest.approx(7e-3)
    assert BUDGETS["thesis"].scaled_decay(7e-4) == pytest.approx(7e-4)
    # the floor is reached at the same fraction of training
    thesis_fraction = (1 - 0.01) / 7e-4 / 1500
    quick_fraction = (1 - 0.01) / quick.scaled_decay(7e-4) / 150
    assert quick_fraction == pytest.approx(thesis_fraction)


def test_agent_config_is_scaled_to_the_budget():
    dqn = RunConfig.create(map=tiny_map(), preset="dqn", budget=Budget("b", 150, 300))
    scaled = dqn.agent_config()
    assert scaled.epsilon_decay == pytest.approx(7e-3)
    assert scaled.target_update_every == 10  # 15 hard copies, as in 1500 episodes / 100
    assert dqn.agent.epsilon_decay == 7e-4  # the stored config stays at the thesis' scale
    thesis = dqn.replace(budget="thesis")
    assert thesis.agent_config() == thesis.agent


def test_a_preset_may_train_its_own_episodes_at_a_named_budget(monkeypatch):
    from etnapatrol.runs import config as runconfig

    monkeypatch.setitem(runconfig.PRESET_RUN, "patrol", {**runconfig.PRESET_RUN["patrol"], "episodes": {"quick": 7}})
    patrol = RunConfig.create(map=tiny_map(), preset="patrol", budget="quick")
    assert (patrol.budget.name, patrol.budget.episodes) == ("quick", 7)
    assert patrol.budget.max_steps == BUDGETS["quick"].max_steps
    assert patrol.budget.agent_overrides == BUDGETS["quick"].agent_overrides
    # epsilon reaches its floor at the same fraction of the preset's own episodes
    assert patrol.agent_config().epsilon_decay == pytest.approx(patrol.agent.epsilon_decay * 1500 / 7)
    # other budgets, custom budgets and other presets are as given
    assert RunConfig.create(map=tiny_map(), preset="patrol", budget="smoke").budget is BUDGETS["smoke"]
    custom = Budget("quick", episodes=3, max_steps=300)
    assert RunConfig.create(map=tiny_map(), preset="patrol", budget=custom).budget == custom
    assert RunConfig.create(map=tiny_map(), preset="tuned", budget="quick").budget is BUDGETS["quick"]
    # the episodes are in the config and so in its hash, and survive the round trip
    assert RunConfig.from_dict(patrol.to_dict()).budget == patrol.budget
    assert patrol.run_hash() != patrol.replace(budget="quick").run_hash()


def test_unknown_budget_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown budget 'fast'.*thesis.*quick.*smoke"):
        get_budget("fast")
    with pytest.raises(ValueError, match="episodes"):
        Budget("bad", episodes=0, max_steps=10)


# ------------------------------------------------------------------------------- reward filter


def test_filtered_reward_by_hand():
    # f0 = r0; f = 0.95 f + 0.05 r
    assert filter_rewards([2.0, 4.0, -6.0]).tolist() == pytest.approx([2.0, 2.1, 1.695])


# ------------------------------------------------------------------------------- run config


def test_run_config_round_trips_and_hashes_what_matters():
    config = tiny_config()
    data = json.loads(json.dumps(config.to_dict()))  # survives JSON
    again = RunConfig.from_dict(data)
    assert again.run_hash() == config.run_hash()
    assert again.agent == config.agent and again.budget == config.budget
    assert len(config.run_hash()) == 12
    assert tiny_config(seed=1).run_hash() != config.run_hash()
    assert tiny_config(learning_rate=1e-4).run_hash() != config.run_hash()
    assert config.replace(env={**config.env, "recovery_rate": 0.1}).run_hash() != config.run_hash()
    # a preset name and its explicit config are the same run
    explicit = RunConfig(env=config.env, agent=dataclasses.asdict(config.agent), budget=TINY)
    assert explicit.run_hash() == config.run_hash()


def test_step_implementation_fields_keep_older_hashes():
    """fused_update and target_cache came after runs were cached: at their defaults they leave a
    run's hash as it was (a config dict without them); set otherwise, they make a new run."""
    config = tiny_config()
    agent = dataclasses.asdict(config.agent)
    older = {k: v for k, v in agent.items() if k not in ("fused_update", "target_cache")}
    assert RunConfig(env=config.env, agent=older, budget=TINY).run_hash() == config.run_hash()
    assert tiny_config(fused_update=False).run_hash() != config.run_hash()
    assert tiny_config(target_cache=False).run_hash() != config.run_hash()


def test_a_changed_map_is_a_new_run():
    config = tiny_config()
    other = tiny_map()
    interest = np.array(other.interest)
    interest[1, 1] = 50.0
    changed = config.replace(env={**config.env, "map": PatrolMap.from_arrays(other.grid, interest, name="tiny")})
    assert changed.run_hash() != config.run_hash()


def test_run_config_rejects_max_steps_in_env():
    with pytest.raises(ValueError, match="budget"):
        RunConfig(env={"map": tiny_map(), "max_steps": 50}, agent="ddqn", budget=TINY)


# ------------------------------------------------------------------------------- train


def test_train_writes_a_complete_run_folder(tmp_path):
    run = train(tiny_config(), tmp_path, checkpoint_every=4, progress=False)
    assert run.path == tmp_path / tiny_config().run_hash()
    names = sorted(p.name for p in run.path.iterdir() if not p.name.startswith("."))
    assert names == ["agent.pt", "checkpoint.pt", "config.json", "done.json", "episodes.csv"]
    header = (run.path / "episodes.csv").read_text().splitlines()[0]
    assert header.split(",") == list(EPISODE_COLUMNS)

    ep = run.episodes
    assert ep["episode"].tolist() == [1, 2, 3, 4, 5, 6]
    assert ep["steps"].tolist() == [20] * 6
    assert ep["env_steps"].tolist() == [20, 40, 60, 80, 100, 120]
    np.testing.assert_array_equal(ep["filtered_reward"], filter_rewards(ep["reward"]))
    assert np.all((ep["kappa"] > 0) & (ep["kappa"] <= 1))
    # epsilon falls by the scaled decay each episode: 7e-4 * 1500 / 6
    np.testing.assert_allclose(ep["epsilon"], 1 - 0.175 * np.arange(6))
    assert np.all(np.diff(ep["wall_time"]) > 0)

    info = json.loads((run.path / "config.json").read_text())
    assert info["run_hash"] == run.hash
    assert set(info["versions"]) >= {"numpy", "torch", "gymnasium", "etnapatrol"}
    assert info["versions"]["torch"] == torch.__version__.split("+")[0] or info["versions"]["torch"] == torch.__version__
    assert "created" in info and "git" in info
    assert info["agent_config_scaled"]["epsilon_decay"] == pytest.approx(0.175)
    assert RunConfig.from_dict(info["run"]).run_hash() == run.hash

    done = run.done_info
    assert done["episodes"] == 6 and done["best_reward"] == pytest.approx(ep["reward"].max())
    checkpoint = torch.load(run.path / "checkpoint.pt", weights_only=True)
    assert checkpoint["episode"] == 6 and checkpoint["csv_rows"] == 6

    agent = run.load_agent("best")
    assert agent.best_reward == pytest.approx(ep["reward"].max())
    assert run.load_agent("last").episode == 6
    assert run.make_env().params.max_steps == 20
    assert run.env_kwargs["max_steps"] == 20


def test_a_finished_run_is_returned_from_the_cache(tmp_path, monkeypatch):
    first = train(tiny_config(), tmp_path, progress=False)
    csv_stat = (first.path / "episodes.csv").stat()

    def no_training(*args, **kwargs):
        raise AssertionError("a cached run must not train")

    monkeypatch.setattr(DQNAgent, "learn", no_training)
    monkeypatch.setattr(training, "prepare", no_training)
    start = time.perf_counter()
    again = train(tiny_config(), tmp_path, progress=False)
    assert time.perf_counter() - start < 1.0
    assert again.path == first.path
    assert (first.path / "episodes.csv").stat().st_mtime_ns == csv_stat.st_mtime_ns
    assert len(again.episodes["reward"]) == TINY.episodes
    # Run.open finds it by folder or by hash prefix
    assert Run.open(first.path).hash == first.hash
    assert Run.open(first.hash[:6], tmp_path).hash == first.hash


def test_resume_false_and_force_retrain(tmp_path):
    run = train(tiny_config(), tmp_path, progress=False)
    before = run.episodes["reward"]
    again = train(tiny_config(), tmp_path, progress=False, force=True)
    np.testing.assert_array_equal(again.episodes["reward"], before)  # same seed, same run


_TRAIN_SCRIPT = HANGING_SCRIPT_HEAD + textwrap.dedent(
    """
    config = RunConfig.from_dict(json.load(open(sys.argv[1])))
    training.train(config, runs_dir, checkpoint_every=3, progress=False)
    """
)


def _run_script(script: Path, config_file: Path, runs_dir: Path, hang_after: int = 0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(script), str(config_file), str(runs_dir), str(hang_after)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.parametrize("obs", ["position", "ego"])  # ego: its replay is palette codes
def test_a_killed_run_resumes_to_exactly_the_uninterrupted_result(tmp_path, obs):
    config = tiny_config(budget=Budget("tiny", episodes=12, max_steps=20), obs=obs)
    config_file = tmp_path / "config.json"
    config_file.write_text(json.dumps(config.to_dict()))
    script = tmp_path / "train_script.py"
    script.write_text(_TRAIN_SCRIPT)
    killed_dir, clean_dir = tmp_path / "killed", tmp_path / "clean"
    killed_dir.mkdir()
    run_dir = killed_dir / config.run_hash()

    proc = _run_script(script, config_file, killed_dir, hang_after=7)
    clean = _run_script(script, config_file, clean_dir)  # the uninterrupted run, meanwhile
    kill_when_hanging(proc, killed_dir / "HANGING", 120, "episode 7")
    # killed after episode 7 was logged; the last checkpoint holds 6
    assert not (run_dir / "done.json").exists()
    assert len(csv_without_timing(run_dir / "episodes.csv")) == 1 + 7
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["csv_rows"] == 6
    assert Run(run_dir).status == "partial"

    resumed = _run_script(script, config_file, killed_dir)
    assert resumed.wait(timeout=120) == 0, resumed.communicate()[0]
    assert clean.wait(timeout=120) == 0, clean.communicate()[0]

    clean_run = clean_dir / config.run_hash()
    assert csv_without_timing(run_dir / "episodes.csv") == csv_without_timing(clean_run / "episodes.csv")
    assert len(csv_without_timing(run_dir / "episodes.csv")) == 1 + 12
    mine = torch.load(run_dir / "agent.pt", weights_only=True)
    theirs = torch.load(clean_run / "agent.pt", weights_only=True)
    assert (mine["episode"], mine["env_steps"]) == (theirs["episode"], theirs["env_steps"]) == (12, 240)
    for which in ("online", "target", "best"):
        for name, tensor in theirs["state_dicts"][which].items():
            assert torch.equal(mine["state_dicts"][which][name], tensor), (which, name)
    # the resumed run's wall time continues from the checkpoint's instead of restarting at 0
    wall = Run(run_dir).episodes["wall_time"]
    assert np.all(np.diff(wall) > 0)


def test_checkpoint_is_replaced_atomically(tmp_path, monkeypatch):
    target = tmp_path / "checkpoint.pt"
    files.torch_save_atomic({"episode": torch.tensor(1)}, target)
    real_save = torch.save

    def crashing_save(obj, path, *args, **kwargs):
        Path(path).write_bytes(b"PK\x03\x04 half a zip file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        files.torch_save_atomic({"episode": torch.tensor(2)}, target)
    monkeypatch.setattr(torch, "save", real_save)
    assert torch.load(target, weights_only=True)["episode"].item() == 1  # the old one, whole
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary file left


def test_a_run_folder_never_holds_temporary_files(tmp_path):
    run = train(tiny_config(), tmp_path, checkpoint_every=1, progress=False)
    assert not [p.name for p in run.path.iterdir() if ".tmp" in p.name]


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_corrupt_checkpoint_is_named_with_the_fix(tmp_path, damage):
    run = train(tiny_config(), tmp_path, checkpoint_every=3, progress=False)
    (run.path / "done.json").unlink()
    checkpoint = run.path / "checkpoint.pt"
    data = checkpoint.read_bytes()
    checkpoint.write_bytes(b"not a checkpoint" if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(CheckpointError) as error:
        train(tiny_config(), tmp_path, progress=False)
    message = str(error.value)
    assert str(checkpoint) in message and "delete it" in message and "resume=False" in message
    fresh = train(tiny_config(), tmp_path, progress=False, resume=False)
    assert fresh.is_done and len(fresh.episodes["reward"]) == TINY.episodes


def test_list_runs_reports_done_and_partial_runs(tmp_path):
    done = train(tiny_config(seed=0), tmp_path, progress=False)
    partial = train(tiny_config(seed=1), tmp_path, progress=False)
    (partial.path / "done.json").unlink()
    rows = {r["hash"]: r for r in list_runs(tmp_path)}
    assert set(rows) == {done.hash, partial.hash}
    row = rows[done.hash]
    assert (row["map"], row["preset"], row["obs"], row["relevance"], row["budget"], row["seed"]) == (
        "tiny", "ddqn*", "position", "interest", "tiny", 0)  # ddqn* : the preset with overrides
    assert (row["episodes_done"], row["episodes_total"], row["status"]) == (6, 6, "done")
    assert row["best_reward"] == pytest.approx(done.episodes["reward"].max())
    assert rows[partial.hash]["status"] == "partial"
    table = format_runs_table(list_runs(tmp_path))
    assert table.splitlines()[0].split() == ["hash", "map", "preset", "obs", "relevance", "budget", "seed",
                                             "episodes", "status", "best_reward"]
    assert done.hash in table and "6/6" in table
    assert list_runs(tmp_path / "nothing") == []


def test_preset_is_recognised_exactly():
    config = RunConfig.create(map=tiny_map(), preset="tuned", budget=TINY)
    assert infer_preset(config.agent) == "tuned"
    assert infer_preset(DQNConfig.preset("dqn", learning_rate=5e-4)) == "dqn*"


def test_train_many_runs_in_parallel_and_reports_failures_by_hash(tmp_path):
    good = [tiny_config(seed=0), tiny_config(seed=1)]
    bad = tiny_config(seed=2, learning_rate=-1.0)  # fails in its worker, at validation
    with pytest.raises(TrainManyError) as error:
        train_many([good[0], bad, good[1], good[0]], tmp_path, workers=2, progress=False)
    assert list(error.value.failures) == [bad.run_hash()]
    assert bad.run_hash() in str(error.value) and "learning_rate" in str(error.value)
    runs = error.value.runs
    assert runs[1] is None
    assert [r.hash for r in (runs[0], runs[2], runs[3])] == [good[0].run_hash(), good[1].run_hash(),
                                                            good[0].run_hash()]
    assert all(r.is_done for r in (runs[0], runs[2]))
    # both are cached now: no process is started, the Runs come back in input order
    again = train_many(list(reversed(good)), tmp_path, workers=2, progress=False)
    assert [r.hash for r in again] == [good[1].run_hash(), good[0].run_hash()]
    # the worker's result equals one trained here
    solo = train(good[1], tmp_path / "solo", progress=False)
    np.testing.assert_array_equal(solo.episodes["reward"], again[0].episodes["reward"])


def test_progress_switch(monkeypatch):
    assert progress_enabled(False) is False
    monkeypatch.setenv("ETNAPATROL_PROGRESS", "0")
    assert progress_enabled(True) is False
    monkeypatch.setenv("ETNAPATROL_PROGRESS", "1")
    assert progress_enabled(True) is True


def test_run_config_from_dict_names_unknown_fields():
    data = tiny_config().to_dict()
    data["agent"]["lerning_rate"] = 1.0
    with pytest.raises(ValueError, match="lerning_rate"):
        RunConfig.from_dict(data)


def test_checkpoint_of_another_run_is_refused(tmp_path):
    run = train(tiny_config(), tmp_path, progress=False)
    other = train(tiny_config(seed=5), tmp_path, progress=False)
    (other.path / "done.json").unlink()
    (other.path / "checkpoint.pt").write_bytes((run.path / "checkpoint.pt").read_bytes())
    with pytest.raises(CheckpointError, match=f"belongs to run {run.hash}"):
        train(tiny_config(seed=5), tmp_path, progress=False)


def test_math_sanity_of_nan_loss_column(tmp_path):
    # before the memory holds a batch the episode has no gradient step: loss is empty -> NaN
    run = train(tiny_config(batch_size=64, memory_size=200), tmp_path, progress=False)
    loss = run.episodes["loss"]
    assert math.isnan(loss[0]) and math.isnan(loss[2])  # 20 and 60 transitions < 64
    assert np.isfinite(loss[-1])


def test_vector_env_runs_checkpoint_when_no_sub_episode_is_in_flight(tmp_path, monkeypatch):
    taken = []
    original = training._EpisodeLog.checkpoint

    def record(self, agent):
        taken.append((self.rows, agent.episode))
        original(self, agent)

    monkeypatch.setattr(training._EpisodeLog, "checkpoint", record)
    config = tiny_config().replace(num_envs=2)
    run = train(config, tmp_path, checkpoint_every=3, progress=False)
    # due after 3 episodes, taken after 4, when both sub-envs have ended; then after 6 (the end)
    assert taken == [(4, 4), (6, 6)]
    ep = run.episodes
    assert ep["episode"].tolist() == [1, 2, 3, 4, 5, 6]
    assert ep["env_steps"].tolist() == [40, 40, 80, 80, 120, 120]  # two envs step together


def test_a_budget_can_set_agent_fields():
    cheap = Budget("cpu", episodes=150, max_steps=300, agent_overrides={"replay_ratio": 0.25, "bf16": True})
    assert cheap.agent_overrides == (("bf16", True), ("replay_ratio", 0.25))
    config = RunConfig.create(map=tiny_map(), preset="ddqn", budget=cheap)
    scaled = config.agent_config()
    assert (scaled.replay_ratio, scaled.bf16, scaled.epsilon_decay) == (0.25, True, pytest.approx(7e-3))
    assert config.agent.replay_ratio == 1.0
    assert RunConfig.from_dict(json.loads(json.dumps(config.to_dict()))).budget == cheap
    assert config.run_hash() != config.replace(budget=Budget("cpu", 150, 300)).run_hash()
    with pytest.raises(ValueError, match="unknown DQNConfig fields \\['replay_rate'\\]"):
        RunConfig.create(map=tiny_map(), budget=Budget("x", 10, 10, agent_overrides={"replay_rate": 1}))
