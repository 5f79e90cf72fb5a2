"""Notebook 07's fleet study (issue 20): the classical fleet strategies for every fleet size, the
learned fleet read from its run records, and what they show against the ideal 1/N line.

The learned fleet is not trained here: ``scripts/fleet_study.py --train`` trains and tests each run
(one shared Double DQN for every drone, ``--preset fleet``) and records its test under
``results/records/fleet/<map>-n<N>-<budget>-s<seed>/``; this module reads those records, so the
notebook renders the learned fleet on a clone without ``runs/``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FLEET_METRICS",
    "LearnedFleet",
    "fleet_goal_verdict",
    "fleet_note",
    "fleet_records_dir",
    "fleet_numbers",
    "fleet_run_name",
    "fleet_seeds",
    "fleet_summary_table",
    "fleet_tables",
    "largest_fleet",
    "learned_fleet",
]

#: The figures of merit of notebook 07, in its order (metric, decimals).
FLEET_METRICS: tuple[tuple[str, int], ...] = (("kappa", 3), ("t_eff", 1), ("weighted_idleness", 1))


def fleet_run_name(map_name: str, n_drones: int, seed: int, budget: str = "quick") -> str:
    """The folder name of a learned-fleet run, in ``runs/fleet/`` and ``results/records/fleet/``."""
    return f"{map_name}-n{int(n_drones)}-{budget}-s{int(seed)}"


def fleet_records_dir(ctx: Any) -> Path:
    """Where a notebook context reads the learned fleet's records: ``<results>/records/fleet/``,
    the results being those the context reads its run records from (``--from-records --records
    DIR``'s folder, else its own results folder)."""
    return Path(ctx.records_dir or ctx.output_dir) / "records" / "fleet"


def fleet_tables(maps: Sequence[str], drones: Sequence[int], strategies: Sequence[str], n_episodes: int,
                 max_steps: int, seed: int = 0) -> dict[str, list[dict]]:
    """map -> :func:`etnapatrol.fleet.fleet_table` rows (every strategy at every fleet size) on
    interest relevance, ``n_episodes`` episodes of ``max_steps`` moves from seeds ``seed...``."""
    from ..fleet import fleet_table

    return {m: fleet_table(m, tuple(drones), tuple(strategies), n_episodes=n_episodes, seed=seed, max_steps=max_steps)
            for m in maps}


@dataclass(frozen=True)
class LearnedFleet:
    """The learned fleet on one map at one fleet size, from its run records: the training seeds,
    each seed's test mean of every metric, and their training times."""

    map: str
    n_drones: int
    seeds: tuple[int, ...]
    seed_means: Mapping[str, np.ndarray]
    train_s: tuple[float, ...]

    def mean(self, metric: str) -> float:
        return float(np.mean(self.seed_means[metric]))

    def interval(self, metric: str) -> tuple[float, float]:
        """95% percentile-bootstrap interval over the seed means (nan with one seed)."""
        from ..measures.evaluation import seed_interval

        values = np.asarray(self.seed_means[metric], dtype=float)
        if values.size < 2:
            return float("nan"), float("nan")
        return seed_interval(values)

    def upper(self, metric: str) -> float:
        """The interval's upper end over the seeds, or the mean with one seed: what the goal holds
        below a classical strategy's mean."""
        return self.interval(metric)[1] if len(self.seeds) > 1 else self.mean(metric)


def fleet_goal_verdict(n_seeds: int, kappa: float, wi_high: float, best_name: str | None, best: float | None,
                       kappa_goal: float = 0.95, n_seeds_goal: int = 5) -> str:
    """Issue 20's goal at one (map, N): ``pending`` below ``n_seeds_goal`` seeds, else ``met`` when
    the seed mean of kappa reaches ``kappa_goal`` and the weighted idleness's upper end
    (:meth:`LearnedFleet.upper`) lies below the best classical strategy's mean, else ``not met:``
    with each shortfall and by how much."""
    if n_seeds < n_seeds_goal:
        return f"pending ({n_seeds} of {n_seeds_goal} seeds)"
    shortfalls = []
    if kappa < kappa_goal:
        shortfalls.append(f"kappa {kappa_goal - kappa:.3f} short of {kappa_goal}")
    if best is None:
        shortfalls.append("no classical table recorded")
    elif not wi_high < best:
        shortfalls.append(f"weighted idleness {100 * (wi_high / best - 1):.0f}% above {best_name}'s "
                          f"{best:.1f} (the interval's upper end)")
    return "met" if not shortfalls else "not met: " + "; ".join(shortfalls)


def learned_fleet(records_dir: str | os.PathLike, maps: Iterable[str], drones: Iterable[int],
                  seeds: Iterable[int] = (0, 1, 2, 3, 4), budget: str = "quick",
                  moves: int | None = None) -> dict[tuple[str, int], LearnedFleet]:
    """(map, N) -> :class:`LearnedFleet` for every fleet size with at least one whole record
    (``done.json`` written last) under ``records_dir`` (``results/records/fleet/``) of a run
    trained at ``budget``; with ``moves``, only the records whose test flew that many moves (so
    that a learned fleet is never drawn beside strategies tested on episodes of another length)."""
    root = Path(records_dir)
    out: dict[tuple[str, int], LearnedFleet] = {}
    for m in maps:
        for n in drones:
            found = []  # (seed, folder, its test)
            for s in seeds:
                folder = root / fleet_run_name(m, n, s, budget)
                if not ((folder / "done.json").is_file() and (folder / "evaluation.json").is_file()):
                    continue
                test = json.loads((folder / "evaluation.json").read_text())
                if moves is None or test["moves"] == moves:
                    found.append((s, folder, test))
            if not found:
                continue
            times = tuple(float(json.loads((f / "done.json").read_text())["train_wall_time_s"]) for _, f, _ in found)
            means = {metric: np.array([t["summary"][metric]["mean"] for _, _, t in found]) for metric, _ in FLEET_METRICS}
            out[m, int(n)] = LearnedFleet(m, int(n), tuple(s for s, _, _ in found), means, times)
    return out


def fleet_seeds(learned: Mapping[tuple[str, int], LearnedFleet]) -> dict[str, list[int]]:
    """The training seeds behind a notebook 07 figure, for its record: the learned fleet's, per map
    and fleet size (the classical strategies train nothing); an empty list where none is recorded."""
    if not learned:
        return {"learned fleet (none recorded)": []}
    return {f"learned fleet, {m}, N = {n}": list(f.seeds) for (m, n), f in sorted(learned.items())}


def fleet_numbers(tables: Mapping[str, Sequence[dict]], learned: Mapping[tuple[str, int], LearnedFleet]) -> dict[str, float]:
    """The record's numbers: every strategy's mean of each metric at each N, and the learned
    fleet's seed mean where it has records (``"etna, N = 2, cyclic: weighted_idleness"``)."""
    out: dict[str, float] = {}
    for m, rows in tables.items():
        for r in rows:
            for metric, digits in FLEET_METRICS:
                out[f"{m}, N = {r['n_drones']}, {r['strategy']}: {metric}"] = round(float(r["summary"][metric]["mean"]), digits + 1)
    for (m, n), fleet in sorted(learned.items()):
        for metric, digits in FLEET_METRICS:
            out[f"{m}, N = {n}, learned fleet ({len(fleet.seeds)} seeds): {metric}"] = round(fleet.mean(metric), digits + 1)
    return out


def fleet_summary_table(tables: Mapping[str, Sequence[dict]], learned: Mapping[tuple[str, int], LearnedFleet],
                        n_episodes: int, max_steps: int) -> Any:
    """One row a (map, N, policy): kappa, T_eff and weighted idleness with 95% intervals (the
    strategies' over episodes, the learned fleet's over its seed means), and the share of the ideal
    I(1) / (N I(N)) of the weighted idleness, I(1) being the best single drone's."""
    from ..plotting import Table

    def cell(mean: float, low: float, high: float, digits: int) -> str:
        if not np.isfinite(low):
            return f"{mean:.{digits}f}"
        return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"

    rows = []
    for m, table in tables.items():
        singles = [float(r["summary"]["weighted_idleness"]["mean"]) for r in table if r["n_drones"] == 1]
        best_one = min(singles) if singles else None
        for n in sorted({r["n_drones"] for r in table}):
            entries = [(r["strategy"], {k: (r["summary"][k]["mean"], r["summary"][k]["ci_low"], r["summary"][k]["ci_high"])
                                        for k, _ in FLEET_METRICS}, f"{n_episodes} episodes")
                       for r in table if r["n_drones"] == n]
            if (m, n) in learned:
                fleet = learned[m, n]
                entries.append(("learned fleet", {k: (fleet.mean(k), *fleet.interval(k)) for k, _ in FLEET_METRICS},
                                f"{len(fleet.seeds)} seed{'s' if len(fleet.seeds) > 1 else ''}"))
            for name, values, over in entries:
                wi = values["weighted_idleness"][0]
                share = f"{best_one / (n * wi):.2f}" if best_one is not None and wi > 0 else "-"
                rows.append([m, n, name, over, *(cell(*values[k], d) for k, d in FLEET_METRICS), share])
    return Table(["map", "N", "policy", "over", "kappa", "T_eff", "weighted idleness", "share of ideal"], rows,
                 title=f"The fleet: classical strategies and the learned fleet ({max_steps} moves, interest relevance)",
                 notes=["Mean [95% interval]: the strategies' percentile bootstrap over their episodes, the learned "
                        "fleet's over its training seeds' means (none with one seed).",
                        "Share of ideal: I(1) / (N I(N)) for the weighted idleness, I(1) the best single drone's; "
                        "1 is the ideal N-fold drop."])


def largest_fleet(tables: Mapping[str, Sequence[dict]]) -> tuple[int, dict[str, dict[str, Any]], dict[str, Any]]:
    """(N, map -> strategy -> its evaluation at N, map -> PatrolMap) for the largest fleet size
    of the tables: what :func:`etnapatrol.plotting.fleet_joint_visits` draws."""
    from ..problem.maps import load_map

    n = max(int(r["n_drones"]) for rows in tables.values() for r in rows)
    results = {m: {r["strategy"]: r["result"] for r in rows if r["n_drones"] == n} for m, rows in tables.items()}
    return n, results, {m: load_map(m) for m in tables}


def fleet_note(tables: Mapping[str, Sequence[dict]], learned: Mapping[tuple[str, int], LearnedFleet],
               kappa_goal: float = 0.95, n_seeds_goal: int = 5) -> str:
    """One sentence a (map, N) with a learned fleet: its seed mean of kappa and weighted idleness
    against the best classical strategy's at the same N, and the goal's verdict (issue 20: kappa of
    at least ``kappa_goal`` and a weighted idleness below every classical strategy, over
    ``n_seeds_goal`` seeds); the fleet sizes without records are named as not trained."""
    parts = []
    for m, rows in tables.items():
        for n in sorted({int(r["n_drones"]) for r in rows if r["n_drones"] > 1}):
            by = {r["strategy"]: float(r["summary"]["weighted_idleness"]["mean"]) for r in rows if r["n_drones"] == n}
            best = min(by, key=by.get)
            fleet = learned.get((m, n))
            if fleet is None:
                parts.append(f"{m}, N = {n}: the learned fleet has no record yet (scripts/fleet_study.py --train).")
                continue
            wi, kappa = fleet.mean("weighted_idleness"), fleet.mean("kappa")
            verdict = fleet_goal_verdict(len(fleet.seeds), kappa, fleet.upper("weighted_idleness"), best, by[best],
                                         kappa_goal, n_seeds_goal)
            verdict = verdict if verdict.startswith("pending") else f"goal {verdict}"
            parts.append(f"{m}, N = {n}: the learned fleet ({len(fleet.seeds)} seed{'s' if len(fleet.seeds) > 1 else ''}) "
                         f"kappa {kappa:.3f}, weighted idleness {wi:.1f}, "
                         f"{abs(100 * (wi / by[best] - 1)):.0f}% {'below' if wi < by[best] else 'above'} the best "
                         f"classical strategy's ({best}, {by[best]:.1f}): {verdict}.")
    return " ".join(parts)
