"""Stacked training (etnapatrol.learning.stacked, etnapatrol.runs.stacking): K runs of one shape
in one process end exactly as their solo runs, run folder for run folder.

The agent-level test uses the patrol preset's own network (conv, x0.5) on Etna's ego view, a few
short episodes; the run-level tests a 4 x 5 map, so that the file takes about a minute.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.learning.stacked import SharedVectorEnv, StackedLearner, StackedQUpdate
from etnapatrol.problem.env import PatrolVectorEnv
from etnapatrol.problem.maps import PatrolMap
from etnapatrol.runs.budgets import Budget
from etnapatrol.runs.config import RunConfig, preset_env
from etnapatrol.runs.stacking import stack_groups, stack_key, train_stacked
from etnapatrol.runs.store import Run
from etnapatrol.runs.training import train
from killed_runs import HANGING_SCRIPT_HEAD, csv_without_timing, kill_when_hanging

torch.set_num_threads(1)


def _records(log: list):
    return lambda agent, record: log.append({k: v for k, v in record.items() if k not in ("wall_time", "sps")})


def _assert_same_agent(solo: DQNAgent, stacked: DQNAgent) -> None:
    for which in ("q_net", "target_net"):
        mine, theirs = getattr(stacked, which).state_dict(), getattr(solo, which).state_dict()
        for name, tensor in theirs.items():
            assert torch.equal(mine[name], tensor), (which, name)
    for mine, theirs in zip(stacked.optimizer.state.values(), solo.optimizer.state.values()):
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(mine[key], theirs[key]), key
    n = len(solo.memory)
    assert len(stacked.memory) == n and stacked.memory.pos == solo.memory.pos
    assert np.array_equal(stacked.memory.obs[:n], solo.memory.obs[:n])
    assert np.array_equal(stacked.memory.actions[:n], solo.memory.actions[:n])
    assert stacked.rng.bit_generator.state == solo.rng.bit_generator.state
    assert (stacked.episode, stacked.env_steps, stacked.gradient_steps) == \
        (solo.episode, solo.env_steps, solo.gradient_steps)


def test_stacked_agents_equal_their_solo_runs_bit_for_bit():
    # the patrol preset's network and settings, short: two seeds and a sweep arm (own learning
    # rate, gamma and epsilon decay), 2 envs each, 24 moves, learning from the 64th transition
    env_kwargs = {**preset_env("patrol"), "map": "etna", "relevance": "interest", "max_steps": 24}
    base = DQNConfig.preset("patrol", memory_size=2000, learning_starts=64, target_update_every=50)
    configs = [base, base, DQNConfig.preset("patrol", memory_size=2000, learning_starts=64,
                                            target_update_every=50, learning_rate=1e-3, gamma=0.9,
                                            epsilon_decay=0.2)]
    seeds, n_envs, episodes = [0, 1, 2], 2, 4
    solo, solo_logs = [], []
    for config, seed in zip(configs, seeds):
        agent, log = DQNAgent(PatrolVectorEnv(num_envs=n_envs, **env_kwargs), config, seed=seed), []
        solo.append(agent.learn(episodes, callback=_records(log)))
        solo_logs.append(log)
    shared = SharedVectorEnv(PatrolVectorEnv(num_envs=n_envs * len(seeds), **env_kwargs), len(seeds))
    stacked = []
    for k, (config, seed) in enumerate(zip(configs, seeds)):
        agent = DQNAgent(None, config, seed=seed, observation_space=shared.env.single_observation_space,
                         action_space=shared.env.single_action_space)
        agent.set_env(shared.blocks[k])
        stacked.append(agent)
    logs = [[] for _ in seeds]
    StackedLearner(stacked, shared).learn(episodes, callbacks=[_records(log) for log in logs])
    for k in range(len(seeds)):
        assert logs[k] == solo_logs[k], k  # rewards, losses, epsilons, metrics, every episode
        _assert_same_agent(solo[k], stacked[k])
    assert solo[0].gradient_steps > 20  # it did learn
    losses = [r["loss"] for r in logs[2] if not np.isnan(r["loss"])]
    assert losses != [r["loss"] for r in logs[0] if not np.isnan(r["loss"])][:len(losses)]


def test_stacked_update_is_the_fused_update_of_each_network():
    # one step from the same weights and batch: the stacked gradients are each network's own
    torch.manual_seed(0)
    from etnapatrol.learning.fused import FusedQUpdate
    from etnapatrol.learning.networks import build_q_network

    nets = [build_q_network("conv", (5, 31, 29), 8, 0.5) for _ in range(3)]
    solo_nets = [build_q_network("conv", (5, 31, 29), 8, 0.5) for _ in range(3)]
    for solo_net, net in zip(solo_nets, nets):
        solo_net.load_state_dict(net.state_dict())
    update = StackedQUpdate(nets)
    k, batch = 3, 16
    obs, next_obs = torch.rand(k, batch, 5, 31, 29), torch.rand(k, batch, 5, 31, 29)
    actions = torch.randint(0, 8, (k, batch))
    rewards, discounts, q_next = torch.randn(k, batch), torch.full((k, batch), 0.98), torch.randn(k, batch, 8)
    losses, _ = update.step(obs, actions, rewards, discounts, next_obs, q_next, double=True, huber_delta=1.0)
    for i, solo_net in enumerate(solo_nets):
        fused = FusedQUpdate(solo_net, torch.optim.SGD(solo_net.parameters(), lr=0.0))
        loss, _ = fused.step(obs[i], actions[i], rewards[i], discounts[i], next_obs[i], q_next[i],
                             double=True, huber_delta=1.0)
        assert torch.equal(losses[i], loss)
        for param, grad in zip(fused.params, update.grads):
            assert torch.equal(param.grad, grad[i])
    # the networks' parameters are views of the stacked storage
    nets[1].body.fc1.weight.data.add_(1.0)
    assert torch.equal(update.params[2][1], nets[1].body.fc1.weight)


def test_agents_of_different_shapes_are_refused():
    env = PatrolVectorEnv(num_envs=4, map="etna", obs="ego", max_steps=10)
    shared = SharedVectorEnv(env, 2)
    agents = []
    for k, size in enumerate((0.5, 0.25)):
        agent = DQNAgent(None, DQNConfig.preset("patrol", network_size=size, memory_size=1500),
                         observation_space=env.single_observation_space, action_space=env.single_action_space)
        agent.set_env(shared.blocks[k])
        agents.append(agent)
    with pytest.raises(ValueError, match="network_size"):
        StackedLearner(agents, shared)


# ------------------------------------------------------------------------------ run folders


def tiny_map() -> PatrolMap:
    grid = np.ones((4, 5), dtype=int)
    grid[0, 0] = 0
    interest = np.where(grid, 255.0, 0.0)
    interest[3, :] = 100.0
    return PatrolMap.from_arrays(grid, interest=interest, name="tiny")


def patrol_config(seed: int, episodes: int = 8, **agent) -> RunConfig:
    agent = {"memory_size": 600, "learning_starts": 64, "batch_size": 16, "network_size": 0.1,
             "target_update_every": 40, "eval_every": 4, "eval_episodes": 1, **agent}
    return RunConfig.create(map=tiny_map(), preset="patrol", budget=Budget("tiny", episodes=episodes, max_steps=20),
                            seed=seed, num_envs=2, agent=agent)


def _assert_same_run_folder(mine: Path, theirs: Path) -> None:
    assert csv_without_timing(mine / "episodes.csv") == csv_without_timing(theirs / "episodes.csv")
    evaluations = [p / "evaluations.csv" for p in (mine, theirs)]
    assert evaluations[0].exists() == evaluations[1].exists()
    if evaluations[1].exists():
        assert evaluations[0].read_text() == evaluations[1].read_text()
    a, b = torch.load(mine / "agent.pt", weights_only=True), torch.load(theirs / "agent.pt", weights_only=True)
    assert (a["episode"], a["env_steps"], a["best_episode"]) == (b["episode"], b["env_steps"], b["best_episode"])
    for which in ("online", "target", "best"):
        for name, tensor in b["state_dicts"][which].items():
            assert torch.equal(a["state_dicts"][which][name], tensor), (which, name)
    config_a, config_b = (json.loads((p / "config.json").read_text()) for p in (mine, theirs))
    for volatile in ("created", "git", "versions"):
        config_a.pop(volatile), config_b.pop(volatile)
    assert config_a == config_b


def test_stack_keys_and_groups():
    seeds = [patrol_config(s) for s in range(4)]
    arm = patrol_config(0, learning_rate=1e-3, gamma=0.9)
    other_shape = patrol_config(0, network_size=0.25)
    solo_only = RunConfig.create(map=tiny_map(), preset="patrol", budget=Budget("tiny", 8, 20), num_envs=1)
    assert len({stack_key(c) for c in seeds + [arm]}) == 1
    assert stack_key(other_shape) != stack_key(arm) and stack_key(solo_only) is None
    plan = {c.run_hash(): c for c in seeds + [arm, other_shape, solo_only]}
    hashes = list(plan)
    assert stack_groups(plan, max_stack=3) == [hashes[:3], hashes[3:5], [hashes[5]], [hashes[6]]]
    assert stack_groups(plan, max_stack=1) == [[h] for h in hashes]


def test_train_stacked_writes_the_run_folders_of_solo_runs(tmp_path):
    configs = [patrol_config(0), patrol_config(1), patrol_config(2, learning_rate=2e-3, epsilon_decay=0.1)]
    runs = train_stacked(configs, tmp_path / "stacked")
    for config, run in zip(configs, runs):
        solo = train(config, tmp_path / "solo", progress=False)
        _assert_same_run_folder(run.path, solo.path)
        done = json.loads((run.path / "done.json").read_text())
        assert sorted(done["stacked_with"]) == sorted(r.hash for r in runs if r.hash != run.hash)
        assert "stacked_with" not in json.loads((solo.path / "done.json").read_text())
        assert Run(run.path).is_done
    # finished runs are cache hits
    mtime = (runs[0].path / "agent.pt").stat().st_mtime_ns
    train_stacked(configs, tmp_path / "stacked")
    assert (runs[0].path / "agent.pt").stat().st_mtime_ns == mtime


_STACKED_SCRIPT = HANGING_SCRIPT_HEAD + textwrap.dedent(
    """
    from etnapatrol.runs.stacking import train_stacked
    configs = [RunConfig.from_dict(c) for c in json.load(open(sys.argv[1]))]
    train_stacked(configs, runs_dir, checkpoint_every=4)
    """
)


def test_a_killed_stack_resumes_to_the_solo_results(tmp_path):
    configs = [patrol_config(0, episodes=12), patrol_config(1, episodes=12)]
    config_file = tmp_path / "configs.json"
    config_file.write_text(json.dumps([c.to_dict() for c in configs]))
    script = tmp_path / "stacked_script.py"
    script.write_text(_STACKED_SCRIPT)
    killed = tmp_path / "killed"
    killed.mkdir()
    proc = subprocess.Popen([sys.executable, str(script), str(config_file), str(killed), "7"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    kill_when_hanging(proc, killed / "HANGING", 180, "episode 7")
    first = killed / configs[0].run_hash()
    assert not (first / "done.json").exists()
    assert torch.load(first / "checkpoint.pt", weights_only=True)["csv_rows"] == 4
    resumed = subprocess.run([sys.executable, str(script), str(config_file), str(killed), "0"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    for config in configs:
        solo = train(config, tmp_path / "solo", progress=False, checkpoint_every=4)
        _assert_same_run_folder(killed / config.run_hash(), solo.path)


def test_train_many_stacks_the_runs_of_one_shape_and_reports_each_as_it_finishes(tmp_path, monkeypatch):
    from etnapatrol.runs.executors import stacking_enabled, train_many

    seeds = [patrol_config(s, episodes=4) for s in (0, 1, 2)]
    alone = RunConfig.create(map=tiny_map(), preset="ddqn", obs="position", budget=Budget("tiny", 4, 20),
                             agent={"batch_size": 8, "memory_size": 200, "network_size": 0.1})
    cached = train(seeds[2], tmp_path / "stacked", progress=False)
    reported = []

    def on_run(run):
        assert run.is_done  # reported once finished, not at the end of the plan
        reported.append(run.hash)

    runs = train_many(seeds + [alone], tmp_path / "stacked", workers=1, progress=False, on_run=on_run)
    assert [r.hash for r in runs] == [c.run_hash() for c in seeds + [alone]]
    assert reported[0] == cached.hash and sorted(reported) == sorted(r.hash for r in runs)
    done = [json.loads((r.path / "done.json").read_text()) for r in runs]
    assert done[0]["stacked_with"] == [runs[1].hash] and done[1]["stacked_with"] == [runs[0].hash]
    assert "stacked_with" not in done[2] and "stacked_with" not in done[3]  # cached; not stackable
    solo = train_many(seeds + [alone], tmp_path / "solo", workers=1, progress=False, stack=False)
    monkeypatch.setenv("ETNAPATROL_STACK", "0")
    assert not stacking_enabled() and stacking_enabled(True)
    for mine, theirs in zip(runs, solo):
        _assert_same_run_folder(mine.path, theirs.path)
        assert "stacked_with" not in json.loads((theirs.path / "done.json").read_text())
