"""Which reading of the thesis reproduces its numbers (issue 18): its text's settings or its
appendix code's (SPEC §4.1), tested by the strict ``greedy`` protocol or by the thesis' own
epsilon-greedy ``thesis`` protocol, from random start cells or from the take-off cell.

:func:`reading_rows` crosses the settings with the protocols and start readings on the tuned
DDQN's runs and scores each combination by its distance to the thesis' numbers of that agent
(:data:`READING_CLAIMS`: Figs. 5.29 and 5.33 and the conclusion); :func:`closest_reading` picks
the smallest. Every number is computed from the evaluations given, never stored here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .trends import THESIS_CLAIMS, Claim, claim_rows

__all__ = [
    "PROTOCOL_READINGS",
    "READING_CLAIMS",
    "SETTINGS",
    "START_READINGS",
    "closest_reading",
    "reading_evaluations",
    "reading_rows",
    "tuned_run_config",
]

#: The tuned DDQN in the two readings of the thesis (SPEC §4.1): the text's Tables 4.2 / 5.2
#: (the study's ``tuned`` preset) and its appendix code (``appendix-tuned``, the ancestor's
#: reward scale).
SETTINGS: dict[str, dict[str, Any]] = {
    "text": {"preset": "tuned"},
    "appendix": {"preset": "appendix-tuned", "env_preset": "ancestor"},
}
#: The protocols crossed: the thesis' own test first.
PROTOCOL_READINGS: tuple[str, ...] = ("thesis", "greedy")
#: The start readings crossed: the env's random flyable cells, the map's take-off cell.
START_READINGS: tuple[str, ...] = ("random", "takeoff")

#: The thesis' numbers of its tuned DDQN on Etna, the ones a reading is scored on.
READING_CLAIMS: tuple[Claim, ...] = tuple(c for c in THESIS_CLAIMS if c.experiment == "tuned_etna")


def tuned_run_config(setting: str, budget: Any, seed: int, map: str = "etna") -> Any:
    """The RunConfig of the tuned DDQN in ``setting`` (``text``: the study's ``tuned_etna`` /
    ``tuned_alps``, the same hash)."""
    from ..runs.config import RunConfig

    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; use one of {', '.join(SETTINGS)}")
    s = SETTINGS[setting]
    return RunConfig.create(map=map, preset=s["preset"], obs="rgb", relevance="interest", budget=budget,
                            seed=int(seed), env_preset=s.get("env_preset"))


def reading_evaluations(runs: Sequence[Any], n_episodes: int = 20, seed: int = 0, which: str = "best"
                        ) -> dict[tuple[str, str], list[Any]]:
    """(protocol, start) -> one EvaluationResult per run, for every protocol and start reading
    (recorded in each run's record when it has one, :func:`~etnapatrol.study.analysis.evaluate_runs`)."""
    from .analysis import evaluate_runs

    return {(p, s): evaluate_runs(runs, n_episodes, seed=seed, which=which, protocol=p, start=s)
            for p in PROTOCOL_READINGS for s in START_READINGS}


def reading_rows(evaluations: Mapping[str, Mapping[tuple[str, str], Sequence[Any]]],
                 claims: Sequence[Claim] = READING_CLAIMS) -> list[dict]:
    """One row per (setting, protocol, start): each claim's mean over seeds with its interval and
    verdict, and ``distance``: the mean over the claims of |ours - thesis| / thesis (smaller is
    closer). ``evaluations`` maps a setting to :func:`reading_evaluations`' result."""
    rows = []
    for setting, by_reading in evaluations.items():
        for (protocol, start), results in by_reading.items():
            claimed = claim_rows({"tuned_etna": results}, claims)
            errors = [abs(r["mean"] - r["thesis"]) / abs(r["thesis"]) for r in claimed if np.isfinite(r["mean"])]
            rows.append({"setting": setting, "protocol": protocol, "start": start,
                         "n_seeds": len(results), "claims": claimed,
                         "distance": float(np.mean(errors)) if errors else float("nan")})
    return rows


def closest_reading(rows: Sequence[Mapping[str, Any]]) -> Mapping[str, Any]:
    """The row of :func:`reading_rows` closest to the thesis (smallest ``distance``)."""
    measured = [r for r in rows if np.isfinite(r["distance"])]
    if not measured:
        raise ValueError("no reading has been measured: evaluate the tuned DDQN's runs first")
    return min(measured, key=lambda r: r["distance"])
