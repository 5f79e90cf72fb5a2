"""What a study run costs, read from the records (issue 18).

A run's wall time depends mostly on what one gradient step costs: the network's input (the
observation), its size and the batch. Runs of one *cost class* at one budget take about the same
time on the same machine, so the recorded runs of a class estimate the runs of that class still to
train. ``scripts/thesis_tables.py`` sums the estimates into the study's remaining cost, and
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

__all__ = ["cost_class", "measured_times", "estimate_seconds"]


def cost_class(config: Any) -> str:
    """The class of runs whose gradient step costs the same: observation, batch, network size."""
    agent = config.agent_config()
    return f"{config.env.get('obs')} obs, batch {agent.batch_size}, network x{agent.network_size:g}"


def measured_times(results_dir: str | Path, budget: Budget) -> dict[str, list[float]]:
    """Wall times (s, from ``done.json``) of the recorded runs at ``budget``, by cost class."""
    from ..runs.config import RunConfig
    from ..runs.store import CONFIG_FILE, DONE_FILE
    from .run_records import RUN_RECORDS_DIR

    root = Path(results_dir) / RUN_RECORDS_DIR
    times: dict[str, list[float]] = {}
    for folder in sorted(root.iterdir()) if root.is_dir() else ():
        if not (folder / DONE_FILE).is_file():
            continue
        data = json.loads((folder / CONFIG_FILE).read_text())
        config = RunConfig.from_dict(data.get("run", data))
        wall = json.loads((folder / DONE_FILE).read_text()).get("wall_time")
        if config.budget == budget and wall:
            times.setdefault(cost_class(config), []).append(float(wall))
    return times


def estimate_seconds(config: Any, measured: Mapping[str, Sequence[float]]) -> tuple[float, bool] | None:
    """``(seconds, like_for_like)``: the mean time of ``config``'s class if one is recorded
    (``like_for_like`` True), else the mean of every recorded run (False); None with no record."""
    times = measured.get(cost_class(config))
    if times:
        return sum(times) / len(times), True
    every = [t for ts in measured.values() for t in ts]
    return (sum(every) / len(every), False) if every else None
