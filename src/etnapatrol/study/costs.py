"""What a study run costs, read from the records (issue 18).

A run's wall time depends mostly on what one gradient step costs: the network's input (the
observation), its size and the batch. Runs of one *cost class* at one budget take about the same
time on the same machine, so the recorded runs of a class estimate the runs of that class still to
train. A class with no recorded run is estimated from the classes of its observation that have one,
by its *step load* (the batch times the network's parameters, what a gradient step's products
grow with): interpolated between the two nearest loads, or scaled in proportion beyond the largest
(a network x2 has four times the parameters of x1: its run takes about four times as long, not
the mean of all runs). ``scripts/thesis_tables.py`` sums the estimates into the study's remaining cost, and
``scripts/study_runs.py --until`` starts only the runs that fit before a deadline.

>>> from etnapatrol.runs.config import RunConfig
>>> cost_class(RunConfig.create(map="etna", preset="tuned", budget="study"))
'rgb obs, batch 32, network x1'
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..runs.budgets import Budget

__all__ = ["cost_class", "step_load", "measured_times", "measured_loads", "estimate_seconds"]


def cost_class(config: Any) -> str:
    """The class of runs whose gradient step costs the same: observation, batch, network size."""
    agent = config.agent_config()
    return f"{config.env.get('obs')} obs, batch {agent.batch_size}, network x{agent.network_size:g}"


def step_load(config: Any) -> float:
    """The batch times the Q-network's parameter count: what one gradient step's cost grows with."""
    from ..learning.networks import build_q_network, count_parameters

    agent = config.agent_config()
    env = config.make_env()
    try:
        shape = env.observation_space.shape
        n_actions = int(env.action_space.n)
    finally:
        env.close()
    network = build_q_network(agent.network, shape, n_actions, size=agent.network_size,
                              dueling=agent.dueling, conv_padding=agent.conv_padding)
    return float(agent.batch_size * count_parameters(network))


def _recorded(results_dir: str | Path, budget: Budget):
    """``(config, wall time s)`` of each finished run recorded under ``results_dir`` at ``budget``."""
    from ..runs.config import RunConfig
    from ..runs.store import CONFIG_FILE, DONE_FILE
    from .run_records import RUN_RECORDS_DIR

    root = Path(results_dir) / RUN_RECORDS_DIR
    for folder in sorted(root.iterdir()) if root.is_dir() else ():
        if not (folder / DONE_FILE).is_file():
            continue
        data = json.loads((folder / CONFIG_FILE).read_text())
        config = RunConfig.from_dict(data.get("run", data))
        wall = json.loads((folder / DONE_FILE).read_text()).get("wall_time")
        if config.budget == budget and wall:
            yield config, float(wall)


def measured_times(results_dir: str | Path, budget: Budget) -> dict[str, list[float]]:
    """Wall times (s, from ``done.json``) of the recorded runs at ``budget``, by cost class."""
    times: dict[str, list[float]] = {}
    for config, wall in _recorded(results_dir, budget):
        times.setdefault(cost_class(config), []).append(wall)
    return times


def measured_loads(results_dir: str | Path, budget: Budget) -> dict[str, float]:
    """The step load (:func:`step_load`) of each cost class recorded at ``budget``."""
    loads: dict[str, float] = {}
    for config, _ in _recorded(results_dir, budget):
        key = cost_class(config)
        if key not in loads:
            loads[key] = step_load(config)
    return loads


def estimate_seconds(config: Any, measured: Mapping[str, Sequence[float]],
                     loads: Mapping[str, float] | None = None) -> tuple[float, bool] | None:
    """``(seconds, like_for_like)``: the mean time of ``config``'s class if one is recorded
    (``like_for_like`` True); else (False) an estimate by step load (:func:`step_load`) from the
    recorded classes of the same observation (``loads`` maps a class to its load; every class of
    ``measured`` needs one, else the mean of every recorded run is the estimate); None with no
    record at all."""
    key = cost_class(config)
    times = measured.get(key)
    if times:
        return sum(times) / len(times), True
    every = [t for ts in measured.values() for t in ts]
    if not every:
        return None
    obs = key.split(" obs,")[0]
    points = sorted((loads[k], sum(ts) / len(ts)) for k, ts in measured.items()
                    if ts and k.split(" obs,")[0] == obs and loads is not None and k in loads)
    if not points:
        return sum(every) / len(every), False
    load = step_load(config)
    below = [p for p in points if p[0] <= load]
    above = [p for p in points if p[0] >= load]
    if below and above:
        (x0, y0), (x1, y1) = below[-1], above[0]
        return (y0 if x1 == x0 else y0 + (y1 - y0) * (load - x0) / (x1 - x0)), False
    x, y = points[-1] if below else points[0]
    return y * load / x, False
