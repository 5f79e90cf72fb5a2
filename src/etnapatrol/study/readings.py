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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .trends import THESIS_CLAIMS, Claim, claim_rows

__all__ = [
    "CHOSEN_READING",
    "PROTOCOL_READINGS",
    "READING_CLAIMS",
    "SETTINGS",
    "START_READINGS",
    "closest_reading",
    "evaluate_reading",
    "MeritComparison",
    "merit_comparison",
    "reference_results",
    "thesis_marks",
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

#: The reading the study's thesis figures use: the combination of settings, protocol and start
#: that the reading table of results/thesis_vs_ours.md measures closest to the thesis' numbers
#: (tests/test_thesis_tables.py fails when the records name another). The greedy test is drawn
#: beside it in every merit figure as the strict one. The figures read its protocol and start
#: only: the study's runs train in the text's settings (the ``study`` budget was chosen on them),
#: whatever settings come closest at the thesis budget.
CHOSEN_READING: dict[str, str] = {"setting": "appendix", "protocol": "thesis", "start": "takeoff"}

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


def evaluate_reading(runs: Sequence[Any], n_episodes: int = 20, *, label: str | None = None,
                     protocol: str | None = None, start: str | None = None) -> list[Any] | None:
    """The runs under the study's chosen reading (:data:`CHOSEN_READING`'s protocol and start,
    or those given): one EvaluationResult per run, or ``None`` where a run's record lacks this
    evaluation and has no weights to compute it from. It never trains a run again for it (the
    figure then says the reading is not recorded for these runs): the strict greedy evaluation
    stays the one a notebook needs."""
    from .analysis import evaluate_runs
    from .run_records import RecordMissingError

    protocol = protocol or CHOSEN_READING["protocol"]
    start = start or CHOSEN_READING["start"]
    try:
        return evaluate_runs(runs, n_episodes, label=label, protocol=protocol, start=start, retrain=False)
    except RecordMissingError:
        return None


#: The classical policies drawn as reference lines in every merit figure (on the agent's law).
REFERENCE_LABELS: dict[str, str] = {"random walk": "random", "greedy policy": "greedy"}


def reference_results(runs: Sequence[Any], n_episodes: int = 20, *, start: str | None = None,
                      names: Mapping[str, str] = REFERENCE_LABELS) -> dict[str, list[Any]]:
    """The classical reference lines of a merit figure: each policy of ``names`` (label ->
    baseline) flown on the environment of ``runs[0]`` (its map, relevance and reward law, so
    greedy is greedy on the agent's own law) from the chosen reading's ``start``, one group of
    ``n_episodes`` per run (evaluation seeds 0, 1, ...: a group stands where a seed stands)."""
    from .trends import baseline_groups

    start = start or CHOSEN_READING["start"]
    groups = baseline_groups(runs[0].config.make_env(obs="position"), list(names.values()), max(1, len(runs)),
                             n_episodes, start=start)
    out = {}
    for label, name in names.items():
        for r in groups[name]:
            r.policy = label
        out[label] = groups[name]
    return out


def thesis_marks(labels: Mapping[str, str], figure: str | None = None) -> dict[str, dict[str, float]]:
    """label -> {metric: the thesis' mean} for a merit figure whose bars are ``labels`` (label ->
    study experiment): the claims of :data:`~etnapatrol.study.trends.THESIS_CLAIMS` that are a
    mean over the thesis' 20 tests (bounds, best tests and ratios are not a bar's height);
    ``figure`` keeps the claims of that figure and the conclusion's."""
    out: dict[str, dict[str, float]] = {}
    for label, experiment in labels.items():
        for c in THESIS_CLAIMS:
            if c.experiment != experiment or c.statistic != "mean" or c.bound != "=" or c.ratio_to:
                continue
            if figure is not None and c.figure not in (figure, "conclusion"):
                continue
            out.setdefault(label, {}).setdefault(c.metric, c.thesis)
    return out


@dataclass
class MeritComparison:
    """What a thesis merit figure shows: ``bars`` are the keyword arguments of
    :func:`~etnapatrol.plotting.merit_bars` (the agents under the chosen reading, the greedy test
    hatched beside them, the classical reference lines on the agents' own law, the thesis' marks),
    ``numbers`` the same as the figure record's "ours"."""

    bars: dict[str, Any]
    numbers: dict[str, Any] = field(default_factory=dict)
    reading_recorded: bool = True


def merit_comparison(arms: Mapping[str, tuple[str, Sequence[Any], Sequence[Any]]], n_episodes: int, *,
                     metrics: Sequence[str] = ("kappa", "t_eff"), references: bool = True,
                     xlabel: str | None = None) -> MeritComparison:
    """A thesis merit figure's content. ``arms``: label -> (study experiment, its runs, their
    greedy evaluations). Under the chosen reading when every arm's runs have it (recorded, or
    weights to compute it), with the greedy test as the strict one beside it; else the greedy
    test alone, and the title says that the thesis' protocol is not recorded for these runs."""
    from .analysis import merit_numbers

    greedy = {label: list(g) for label, (_, _, g) in arms.items()}
    reading = {label: evaluate_reading(runs, n_episodes, label=label) for label, (_, runs, _) in arms.items()}
    recorded = all(v is not None for v in reading.values())
    protocol, start = CHOSEN_READING["protocol"], CHOSEN_READING["start"]
    if recorded:
        results, strict = reading, greedy
        title_protocol = (f"bars: the {protocol} protocol (epsilon-greedy at each run's final training epsilon), "
                          f"{start} starts")
    else:
        results, strict, start = greedy, None, "random"
        title_protocol = (f"bars: the greedy test, random starts (the {protocol} protocol is not recorded "
                          "for these runs)")
    refs: dict[str, list[Any]] = {}
    if references:
        by_map: dict[str, tuple[str, Sequence[Any]]] = {}  # map -> (the first bar on it, its runs)
        for bar, (_, runs, _) in arms.items():
            by_map.setdefault(str(runs[0].config.env_kwargs().get("map")), (bar, runs))
        for bar, runs in by_map.values():
            for label, values in reference_results(runs, n_episodes, start=start).items():
                # one map: lines across the panel; several: each map's lines over its own bar
                refs[label if len(by_map) == 1 else f"{label}, {bar}"] = values
    numbers = merit_numbers(results, metrics)
    if strict:
        numbers.update(merit_numbers({f"{k}, greedy test": v for k, v in strict.items()}, metrics))
    numbers.update(merit_numbers(refs, metrics))
    bars = {"results": results, "metrics": tuple(metrics), "strict": strict, "references": refs,
            "thesis": thesis_marks({label: e for label, (e, _, _) in arms.items()}), "protocol": title_protocol,
            "xlabel": xlabel}
    return MeritComparison(bars=bars, numbers=numbers, reading_recorded=recorded)
