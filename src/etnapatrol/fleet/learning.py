"""A learned fleet (issue 20): one shared-parameter Double DQN for every drone.

The Ypacarai multi-agent DDQN of the thesis' ancestor line trains one network for every vehicle:
each vehicle acts greedily on its own view (decentralized acting) and every vehicle's transition
enters one replay memory (centralized replay). Here that is :class:`etnapatrol.learning.agent.DQNAgent`
unchanged on a :class:`~etnapatrol.fleet.env.FleetVectorEnv`, whose rows are the drones of
``num_envs`` fleet episodes: the agent cannot tell a drone from an env.

The ``fleet`` preset (:func:`fleet_config`) is the ``patrol`` preset (the agent that learns the
single patrol: drone-centred view with the battery, relevance reward with r_max for a first
visit, Double DQN, 3-step returns, mirrored transitions, a greedy choice among legal moves,
weights of the best periodic evaluation), read per drone:

* the agent counts a drone's episode as an episode, so a fleet episode of N drones is N of them:
  ``episodes`` below are drone-episodes, and epsilon reaches its floor at the same share of them;
* a run collects with about 8 rows like ``patrol`` (``num_envs = max(1, 8 // N)`` fleet episodes
  at once) and trains for ``patrol``'s 160 drone-episodes at ``quick`` (48,000 transitions and
  gradient steps, 160 / N fleet episodes), as many steps as a single ``patrol`` run;
* the same-cell rule is ``"illegal"``, not the env's default ``"penalized"``: two drones in one
  cell see the same view (the others' channel marks the centre for both), so one shared greedy
  network moves them alike, and once together they fly as one drone to the episode's end, whatever
  the penalty. The one run measured under ``"penalized"`` (Etna, N = 2, seed 0: 55 minutes beside
  two other training runs on 2 cores) did that: 84 of its 300 test steps shared, kappa 0.81, a
  weighted idleness of one drone (docs/fleet.md). Under ``"illegal"`` no two drones share a cell.
  The classical strategies' figures are measured under ``"penalized"``, which never constrains
  them more, so the comparison cannot flatter the learned fleet.

:func:`train_fleet` trains one such run into a folder (``agent.pt``, ``checkpoint.pt`` every
``checkpoint_every`` fleet episodes, ``episodes.csv``, ``evaluations.csv``) and resumes from
its checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..learning.agent import DQNAgent
from ..learning.config import DQNConfig
from ..runs.budgets import get_budget
from ..problem.metrics import LOWER_IS_BETTER
from ..runs.config import preset_budget, preset_env, scale_agent_config
from .env import FleetEnv, FleetVectorEnv
from .evaluation import SharedPolicy, evaluate_fleet

__all__ = ["FLEET_ROWS", "FLEET_SAME_CELL", "fleet_config", "fleet_env_kwargs", "fleet_num_envs", "make_fleet_learner", "train_fleet"]

#: The fleet preset's same-cell rule (module docstring: with one shared network, two drones in one
#: cell see the same view and make the same move, so under "penalized" they never part again).
FLEET_SAME_CELL = "illegal"
#: Rows (drones of parallel fleet episodes) a fleet run collects with, like the patrol preset's 8 envs.
FLEET_ROWS = 8
#: Seed of the first held-out start of the periodic evaluations (as training.EVAL_SEED).
EVAL_SEED = 1_000_003


def fleet_env_kwargs(**overrides: Any) -> dict[str, Any]:
    """The fleet env's parameters of the ``fleet`` preset: the patrol preset's (its ``obs`` is the
    fleet's only one) and the same-cell rule ``"illegal"``, then ``overrides``."""
    env = {k: v for k, v in preset_env("fleet").items() if k != "obs"}
    return {**env, "same_cell": FLEET_SAME_CELL, **overrides}


def fleet_num_envs(n_drones: int) -> int:
    """Fleet episodes collected at once: about :data:`FLEET_ROWS` rows in all."""
    return max(1, FLEET_ROWS // int(n_drones))


def fleet_config(n_drones: int, budget: str = "quick", **overrides: Any) -> tuple[DQNConfig, int]:
    """``(agent config, drone-episodes)`` of the ``fleet`` preset for ``n_drones`` at ``budget``:
    the patrol preset scaled to the budget, epsilon's decay per drone-episode as the patrol run's."""
    resolved = preset_budget("fleet", budget)
    config = scale_agent_config(DQNConfig.preset("fleet"), resolved)
    config = dataclasses.replace(config, **overrides) if overrides else config
    return config.validate(), int(resolved.episodes)


def make_fleet_learner(map: Any, n_drones: int, *, budget: str = "quick", seed: int = 0,
                       num_envs: int | None = None, agent: dict | None = None,
                       **env_params: Any) -> tuple[FleetVectorEnv, DQNAgent, int]:
    """The training env, the shared agent and its drone-episodes for one fleet run (``max_steps``
    in ``env_params`` overrides the budget's moves)."""
    config, episodes = fleet_config(n_drones, budget, **(agent or {}))
    max_steps = env_params.pop("max_steps", get_budget(budget).max_steps)
    env = FleetVectorEnv(fleet_num_envs(n_drones) if num_envs is None else num_envs, map, n_drones=n_drones,
                         max_steps=max_steps, **fleet_env_kwargs(**env_params))
    return env, DQNAgent(env, config, seed=seed), episodes


class _FleetLog:
    """The learn() callback: a CSV row a drone-episode, periodic held-out evaluations of the
    shared greedy policy (keep_best="evaluation"), a checkpoint every ``checkpoint_every``
    fleet episodes."""

    def __init__(self, folder: Path, agent: DQNAgent, eval_env: FleetEnv, n_drones: int, checkpoint_every: int):
        self.folder, self.agent, self.eval_env, self.n_drones = folder, agent, eval_env, n_drones
        self.checkpoint_every = checkpoint_every
        cfg = agent.config
        self.every, self.n_eval = int(cfg.eval_every) * n_drones, int(cfg.eval_episodes)
        self.metric = cfg.eval_metric
        self.sign = -1.0 if self.metric in LOWER_IS_BETTER else 1.0
        self.rows_per_step = agent.n_envs

    def __call__(self, agent: DQNAgent, record: dict) -> None:
        path = self.folder / "episodes.csv"
        new = not path.exists()
        with open(path, "a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(["episode", "reward", "kappa", "t_eff", "epsilon", "loss", "env_steps", "wall_time"])
            writer.writerow([record["episode"], f"{record['reward']:.6g}", f"{record.get('kappa', float('nan')):.6g}",
                             f"{record.get('t_eff', float('nan')):.6g}", f"{record['epsilon']:.6g}",
                             f"{record['loss']:.6g}", record["env_steps_total"], f"{record['wall_time']:.3f}"])
        if self.agent.config.keep_best == "evaluation" and agent.episode % self.every == 0:
            result = evaluate_fleet(SharedPolicy(agent), self.eval_env, n_episodes=self.n_eval, seed=EVAL_SEED)
            value = float(np.mean(result.metrics[self.metric]))
            kept = agent.offer_best(self.sign * value)
            with open(self.folder / "evaluations.csv", "a") as f:
                f.write(f"{agent.episode},{self.metric},{value:.9g},{np.mean(result.metrics['kappa']):.9g},{int(kept)}\n")
        # checkpoint only between fleet episodes (every row has ended its episode)
        if agent.episode % (self.checkpoint_every * self.rows_per_step) == 0:
            save_checkpoint(agent, self.folder)


def _keep_rows(path: Path, episode: int) -> None:
    if path.exists():
        lines = path.read_text().splitlines(keepends=True)
        head = lines[:1] if lines and not lines[0][0].isdigit() else []
        path.write_text("".join(head + [ln for ln in lines[len(head):] if int(ln.split(",", 1)[0]) <= episode]))


def save_checkpoint(agent: DQNAgent, folder: Path) -> None:
    agent.save(folder / "agent.pt")
    tmp = folder / "checkpoint.pt.tmp"
    torch.save(agent.checkpoint_state(), tmp)
    os.replace(tmp, folder / "checkpoint.pt")


def _check_same_run(folder: Path, env: FleetVectorEnv, map: Any, n_drones: int, budget: str, seed: int) -> None:
    """A folder that holds another run (another map, fleet, budget, seed or env parameter, such as
    an earlier preset's same-cell rule) is not resumed: a ValueError says so and how to go on."""
    path = folder / "config.json"
    if not path.is_file():
        return
    saved = json.loads(path.read_text())
    wanted = {"map": getattr(env.patrol_map, "name", str(map)), "n_drones": n_drones, "budget": budget, "seed": seed,
              "env": json.loads(json.dumps({k: v for k, v in env.init_kwargs.items() if k != "map"}, default=str))}
    differ = [k for k, v in wanted.items() if saved.get(k) != v]
    if differ:
        detail = "; ".join(f"{k}: {saved.get(k)!r} there, {wanted[k]!r} now" for k in differ if k != "env")
        if "env" in differ:
            keys = sorted(k for k in set(saved.get("env", {})) | set(wanted["env"])
                          if saved.get("env", {}).get(k) != wanted["env"].get(k))
            detail = "; ".join(filter(None, [detail, "env " + ", ".join(
                f"{k}={saved.get('env', {}).get(k)!r} there, {wanted['env'].get(k)!r} now" for k in keys)]))
        raise ValueError(f"fleet run folder {folder} holds another run ({detail}): move or delete it to train "
                         f"this one there, or give another folder")


def train_fleet(folder: str | os.PathLike, map: Any = "etna", n_drones: int = 2, *, budget: str = "quick",
                seed: int = 0, episodes: int | None = None, num_envs: int | None = None,
                agent: dict | None = None, checkpoint_every: int = 5, **env_params: Any) -> DQNAgent:
    """Train (or resume) one shared-parameter fleet run into ``folder``; returns the agent.

    ``episodes``: drone-episodes to train (default: the preset's at ``budget``). A folder with a
    ``checkpoint.pt`` resumes from it (the collector restarts its episodes from the restored RNGs,
    as a resumed vector-env run of :func:`etnapatrol.runs.training.train` does).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    env, learner, preset_episodes = make_fleet_learner(map, n_drones, budget=budget, seed=seed, num_envs=num_envs,
                                                       agent=agent, **env_params)
    total = preset_episodes if episodes is None else int(episodes)
    checkpoint = folder / "checkpoint.pt"
    _check_same_run(folder, env, map, n_drones, budget, seed)
    if checkpoint.exists():
        learner.restore_checkpoint(torch.load(checkpoint, weights_only=False))
        for name in ("episodes.csv", "evaluations.csv"):  # drop the rows written after the checkpoint
            _keep_rows(folder / name, learner.episode)
    else:
        (folder / "config.json").write_text(json.dumps({
            "map": getattr(env.patrol_map, "name", str(map)), "n_drones": n_drones, "budget": budget, "seed": seed,
            "episodes": total, "num_envs": env.n_episodes, "agent": dataclasses.asdict(learner.config),
            "env": {k: v for k, v in env.init_kwargs.items() if k != "map"}, "created": time.time()},
            indent=2, default=str))
    eval_env = FleetEnv(**env.init_kwargs)
    log = _FleetLog(folder, learner, eval_env, n_drones, checkpoint_every)
    remaining = total - learner.episode
    if remaining > 0:
        learner.learn(remaining, callback=log)
    save_checkpoint(learner, folder)
    return learner

