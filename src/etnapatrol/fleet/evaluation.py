"""Evaluation of a fleet (issue 20): N drones, ``n_episodes`` seeded episodes, the fleet's figures.

Episode ``i`` starts from ``env.reset(seed=seed + i)``: drone 0 where a single ``PatrolEnv``
seeded alike starts (:mod:`etnapatrol.fleet.env`), so fleets of every size and the single drone
are compared from the same first start. A fleet policy is a classical strategy
(:mod:`etnapatrol.fleet.strategies`) or a shared network (:class:`SharedPolicy`: one Q-network,
every drone acting greedily on its own view).

:func:`fleet_table` measures strategies for several fleet sizes, and :func:`format_fleet_table`
prints them with 95% bootstrap intervals over episodes and the share of the ideal N-fold gain
each strategy reaches: ``efficiency = I(1) / (N I(N))`` with I the weighted idleness of the same
strategy flown by one drone and by N (1 is the ideal; lower means the drones duplicate work).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..measures.evaluation import EvaluationResult, summarize
from .env import FleetEnv
from .metrics import fleet_metrics
from .strategies import make_fleet_strategy

__all__ = ["FleetEvaluationResult", "SharedPolicy", "evaluate_fleet", "fleet_table", "format_fleet_table",
           "TABLE_METRICS"]

#: The columns of the fleet table.
TABLE_METRICS = ("kappa", "t_eff", "weighted_idleness", "worst_idleness")


class SharedPolicy:
    """One Q-network for every drone (decentralized acting): drone k's move is the greedy action
    of the network on drone k's observation, the best legal one when the agent masks illegal moves
    (``masks_illegal``, an agent trained with ``mask_illegal=True``)."""

    def __init__(self, agent: Any, name: str | None = None):
        self.agent = agent
        self.name = name or getattr(agent, "name", type(agent).__name__)

    def reset(self, env) -> None:
        pass

    def act(self, observations: Mapping[str, np.ndarray], env) -> np.ndarray:
        obs = np.stack([observations[a] for a in env.possible_agents])
        mask = env.action_masks() if getattr(self.agent, "masks_illegal", False) else None
        actions, _ = self.agent.predict(obs, deterministic=True, action_mask=mask)
        return np.asarray(actions, dtype=np.int64).reshape(env.n_drones)


@dataclass
class FleetEvaluationResult(EvaluationResult):
    """What :func:`evaluate_fleet` measured: ``metrics`` are the fleet's per episode (joint
    visits, :data:`etnapatrol.fleet.metrics.FLEET_METRIC_NAMES`, and the fleet's ``return``, the
    sum of its drones'), ``drone_metrics`` each drone's, (episodes, drones); ``paths`` is
    (episodes, drones, moves + 1, 2) and ``visit_counts`` the joint visits."""

    n_drones: int = 1
    drone_metrics: dict[str, np.ndarray] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {**super().to_dict(), "n_drones": self.n_drones,
                "drone_episodes": {k: np.asarray(v).tolist() for k, v in self.drone_metrics.items()}}

    @classmethod
    def load(cls, path: str | Path) -> "FleetEvaluationResult":
        base = EvaluationResult.load(path)
        extra = dict(base.extra)
        n_drones = int(extra.pop("n_drones", 1))
        drones = {k: np.asarray(v, dtype=float) for k, v in extra.pop("drone_episodes", {}).items()}
        return cls(policy=base.policy, seed=base.seed, masked=base.masked, metrics=base.metrics,
                   visit_counts=base.visit_counts, final_interest=base.final_interest, paths=base.paths,
                   map_name=base.map_name, extra=extra, n_drones=n_drones, drone_metrics=drones)


def evaluate_fleet(policy: Any, env: FleetEnv, n_episodes: int = 20, seed: int = 0) -> FleetEvaluationResult:
    """Fly ``n_episodes`` episodes of the fleet with ``policy`` and measure them.

    ``policy`` has ``reset(env)`` and ``act(observations, env) -> (N,)`` (a fleet strategy or a
    :class:`SharedPolicy`); an agent with ``predict`` is wrapped in a :class:`SharedPolicy`.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes!r}: evaluate at least one episode")
    if not isinstance(env, FleetEnv):
        raise TypeError("evaluate_fleet needs an etnapatrol.fleet.FleetEnv")
    if not hasattr(policy, "act") or hasattr(policy, "predict"):
        policy = SharedPolicy(policy)
    d = env.dynamics
    steps, n = env.params.max_steps, env.n_drones
    paths = np.zeros((n_episodes, n, steps + 1, 2), dtype=np.int16)
    returns = np.zeros(n_episodes)
    logs, visits, interest, illegal, shared = [], [], [], [], []
    for i in range(n_episodes):
        observations, _ = env.reset(seed=seed + i)
        policy.reset(env)
        paths[i, :, 0] = np.column_stack(np.divmod(d.positions[0], d.width))
        for t in range(1, steps + 1):
            actions = policy.act(observations, env)
            observations, rewards, _term, truncations, _ = env.step(
                {a: int(actions[k]) for k, a in enumerate(env.possible_agents)})
            returns[i] += sum(rewards.values())
            paths[i, :, t] = np.column_stack(np.divmod(d.positions[0], d.width))
            if all(truncations.values()):
                break
        logs.append(d.visit_log())
        visits.append(d.visit_counts()[0])
        interest.append(env.relative_interest())
        illegal.append(d.drone_illegal_moves[0].copy())
        shared.append(d.drone_shared_steps[0].copy())
    log = {k: np.concatenate([lg[k] for lg in logs]) for k in logs[0]}
    shape = env.patrol_map.shape
    fleet, drones = fleet_metrics(log, paths, d.interest0.reshape(shape), d.metric_mask.reshape(shape),
                                  np.stack(illegal), np.stack(shared))
    fleet["return"] = returns
    return FleetEvaluationResult(policy=getattr(policy, "name", type(policy).__name__), seed=int(seed),
                                 masked=bool(getattr(getattr(policy, "agent", policy), "masks_illegal", False)),
                                 metrics=fleet, visit_counts=np.stack(visits), final_interest=np.stack(interest),
                                 paths=paths, map_name=env.patrol_map.name, n_drones=n, drone_metrics=drones,
                                 extra={"same_cell": env.same_cell})


def fleet_table(map: Any = "etna", drones: Iterable[int] = (1, 2, 3, 4),
                strategies: Iterable[str] = ("cyclic", "partition", "planner"), n_episodes: int = 20,
                seed: int = 0, **env_kwargs: Any) -> list[dict]:
    """Evaluate every strategy for every fleet size: one row a (strategy, N) with its result's
    summary (mean, std, 95% interval of every metric), ``wall_time_s`` and the result itself
    (``"result"``). ``env_kwargs`` go to :class:`FleetEnv` (``max_steps``, ``relevance``, ...)."""
    import time

    rows = []
    for n in drones:
        env = FleetEnv(map, n_drones=int(n), **env_kwargs)
        for name in strategies:
            start = time.perf_counter()
            result = evaluate_fleet(make_fleet_strategy(name), env, n_episodes=n_episodes, seed=seed)
            rows.append({"strategy": name, "n_drones": int(n), "summary": result.summary(),
                         "wall_time_s": time.perf_counter() - start, "result": result})
    return rows


def _efficiency(rows: list[dict], row: dict, metric: str = "weighted_idleness") -> float | None:
    one = [r for r in rows if r["strategy"] == row["strategy"] and r["n_drones"] == 1]
    if not one:
        return None
    mine = row["summary"][metric]["mean"]
    return one[0]["summary"][metric]["mean"] / (row["n_drones"] * mine) if mine > 0 else float("nan")


def format_fleet_table(rows: list[dict], metrics: Iterable[str] = TABLE_METRICS) -> str:
    """The rows of :func:`fleet_table` as text: mean [95% bootstrap interval] of each metric, and
    the efficiency I(1) / (N I(N)) of the weighted idleness where N = 1 was measured too."""
    metrics = tuple(metrics)
    decimals = {"kappa": 3, "coverage": 3}
    header = f"{'strategy':<12}{'N':>3}" + "".join(f"{m:>28}" for m in metrics) + f"{'ideal share':>13}"
    lines = [header, "-" * len(header)]
    for row in rows:
        cells = []
        for m in metrics:
            s, dec = row["summary"][m], decimals.get(m, 1)
            cells.append(f"{s['mean']:.{dec}f} [{s['ci_low']:.{dec}f}, {s['ci_high']:.{dec}f}]")
        eff = _efficiency(rows, row)
        lines.append(f"{row['strategy']:<12}{row['n_drones']:>3}" + "".join(f"{c:>28}" for c in cells)
                     + (f"{eff:>13.2f}" if eff is not None else f"{'-':>13}"))
    return "\n".join(lines)


def rows_to_json(rows: list[dict]) -> str:
    """The rows of :func:`fleet_table` as JSON (each result's summary and episodes)."""
    return json.dumps([{k: (v.to_dict() if k == "result" else v) for k, v in r.items()} for r in rows],
                      indent=2, default=float)
