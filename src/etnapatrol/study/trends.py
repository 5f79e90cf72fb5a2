"""The thesis' chapter-5 numbers and trends as tests over training seeds (issue 18).

:data:`THESIS_CLAIMS` lists every number chapter 5 reports for a learned agent (figure, the
experiment that reproduces it, the metric, how the thesis read it off its 20 tests) and
:data:`TRENDS` every comparison it draws (DDQN against DQN, RGB against position, each sweep's
direction, Etna against the Alps). :func:`claim_rows` and :func:`trend_rows` turn the evaluations
of the study's runs (one :class:`~etnapatrol.measures.evaluation.EvaluationResult` per training seed) into
the rows of the thesis-vs-ours tables: our value per seed, the mean over seeds with its 95%
percentile-bootstrap interval (within the metric's range), and a verdict. Nothing here holds a
number of ours: every row is computed from the results it is given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..measures.evaluation import difference_interval, seed_interval, trend_verdict

__all__ = [
    "Claim",
    "THESIS_CLAIMS",
    "TRENDS",
    "Trend",
    "TABLE_BUDGETS",
    "TABLE_PROTOCOLS",
    "best_recorded",
    "claim_rows",
    "baseline_groups",
    "classical_references",
    "REFERENCE_POLICIES",
    "format_thesis_table",
    "per_seed",
    "recorded_evaluations",
    "thesis_table",
    "trend_rows",
]

#: How a claim reads one seed's tests: their mean, their best (max kappa / min T_eff), or the
#: T_eff of the test with the best kappa (the thesis' "best found test", Figs. 5.9, 5.29, 5.34).
STATISTICS = ("mean", "max", "min", "t_eff_of_best_kappa")


@dataclass(frozen=True)
class Claim:
    """One number the thesis reports for a learned agent.

    Attributes:
        figure: the thesis' figure (``"5.18"``) or ``"conclusion"``.
        quantity: what it is, in the words of our tables (``"DDQN: kappa (max)"``).
        experiment: the study experiment (:data:`~etnapatrol.study.experiments.EXPERIMENTS`)
            whose runs reproduce it.
        metric: ``kappa`` or ``t_eff``.
        statistic: how one seed's tests give one number (:data:`STATISTICS`).
        thesis: the thesis' value.
        bound: ``"<"`` when the thesis gives only an upper bound (``"below 40%"``), else ``"="``.
        ratio_to: for a ratio claim (Alps / Etna T_eff), the experiment of the denominator.
    """

    figure: str
    quantity: str
    experiment: str
    metric: str
    statistic: str
    thesis: float
    bound: str = "="
    ratio_to: str | None = None


THESIS_CLAIMS: tuple[Claim, ...] = (
    Claim("5.3", "position: kappa (mean)", "dqn_position", "kappa", "mean", 0.40, bound="<"),
    Claim("5.8", "RGB: kappa (mean)", "dqn_rgb", "kappa", "mean", 0.62),
    Claim("5.9", "RGB: best test kappa", "dqn_rgb", "kappa", "max", 0.80),
    Claim("5.18", "DDQN: kappa (max)", "ddqn_interest", "kappa", "max", 0.91),
    Claim("5.18", "DDQN: T_eff (min)", "ddqn_interest", "t_eff", "min", 73.0),
    Claim("5.29", "tuned DDQN: best test kappa", "tuned_etna", "kappa", "max", 0.90),
    Claim("5.29", "tuned DDQN: best test T_eff", "tuned_etna", "t_eff", "t_eff_of_best_kappa", 83.0),
    Claim("5.33", "tuned DDQN, Etna: kappa (mean)", "tuned_etna", "kappa", "mean", 0.82),
    Claim("5.33", "tuned DDQN, Alps: kappa (mean)", "tuned_alps", "kappa", "mean", 0.80),
    Claim("5.33", "tuned DDQN: Alps / Etna T_eff (mean)", "tuned_alps", "t_eff", "mean", 1.15,
          ratio_to="tuned_etna"),
    Claim("5.34", "tuned DDQN, Alps: best test kappa", "tuned_alps", "kappa", "max", 0.85),
    Claim("conclusion", "DQN, position: kappa (mean)", "dqn_position", "kappa", "mean", 0.42),
    Claim("conclusion", "DQN, position: T_eff (mean)", "dqn_position", "t_eff", "mean", 124.0),
    Claim("conclusion", "DDQN, RGB: kappa (mean)", "tuned_etna", "kappa", "mean", 0.73),
    Claim("conclusion", "DDQN, RGB: T_eff (mean)", "tuned_etna", "t_eff", "mean", 81.0),
)


@dataclass(frozen=True)
class Trend:
    """One comparison the thesis draws: ``first`` against ``second`` on ``metric``.

    ``expected_sign`` +1: the thesis finds ``first`` higher; -1: lower; 0: no higher (a claim that
    a change "does not yield superior results": reproduced unless ours is significantly higher).
    """

    name: str
    figure: str
    first: str
    second: str
    metric: str
    expected_sign: int
    thesis: str


TRENDS: tuple[Trend, ...] = (
    Trend("RGB covers more than position", "5.12", "dqn_rgb", "dqn_position", "kappa", +1,
          "the complete RGB state improves the coverage and its uniformity (5.1.2)"),
    Trend("DDQN covers more than DQN", "5.18", "ddqn_interest", "dqn_interest", "kappa", +1,
          "the trained algorithm outperforms a simple DQN (5.3)"),
    Trend("DDQN revisits sooner than DQN", "5.18", "ddqn_interest", "dqn_interest", "t_eff", -1,
          "DDQN's minimum T_eff of 73 moves (5.3)"),
    Trend("batch 32 covers more than batch 256", "5.20", "ddqn_batch_size_32", "ddqn_interest", "kappa", +1,
          "a larger batch does not lead to better learning; Table 5.2 picks 32 (5.4.1)"),
    Trend("learning rate 1e-1 covers less than 1e-3", "5.22", "ddqn_learning_rate_0.1", "ddqn_interest",
          "kappa", -1, "an excessively large learning rate makes training unstable (5.4.2)"),
    Trend("learning rate 1e-4 covers more than 1e-3", "5.22", "ddqn_learning_rate_0.0001", "ddqn_interest",
          "kappa", +1, "keep it below the nominal value; Table 5.2 picks 1e-4 (5.4.2)"),
    Trend("epsilon-decay 2e-3 covers more than 7e-4", "5.24", "ddqn_epsilon_decay_0.002", "ddqn_interest",
          "kappa", +1, "Table 5.2 picks 2e-3 (5.4.3)"),
    Trend("network x0.5 covers less than x1", "5.27", "ddqn_network_size_0.5", "ddqn_interest", "kappa", -1,
          "a reduction in size leads to instability (5.4.4)"),
    Trend("network x0.1 covers less than x1", "5.27", "ddqn_network_size_0.1", "ddqn_interest", "kappa", -1,
          "a reduction in size leads to instability (5.4.4)"),
    Trend("network x2 covers no more than x1", "5.27", "ddqn_network_size_2", "ddqn_interest", "kappa", 0,
          "an increase in size does not yield superior results (5.4.4)"),
    Trend("the Alps are covered about as well as Etna", "5.33", "tuned_alps", "tuned_etna", "kappa", 0,
          "the decrease is negligible: 80% against 82% (5.5)"),
    Trend("the Alps' T_eff is higher than Etna's", "5.33", "tuned_alps", "tuned_etna", "t_eff", +1,
          "T_eff increases by 15% (5.5)"),
)


def per_seed(results: Sequence[Any], metric: str, statistic: str = "mean") -> np.ndarray:
    """One number per training seed: ``statistic`` of ``metric`` over that seed's tests."""
    if statistic not in STATISTICS:
        raise ValueError(f"statistic={statistic!r}: use one of {', '.join(STATISTICS)}")
    out = []
    for r in results:
        values = np.asarray(r.metrics[metric], dtype=float)
        if statistic == "mean":
            out.append(np.nanmean(values))
        elif statistic == "max":
            out.append(np.nanmax(values))
        elif statistic == "min":
            out.append(np.nanmin(values))
        else:
            out.append(float(np.asarray(r.metrics["t_eff"], dtype=float)[r.best_episode("kappa")]))
    return np.asarray(out, dtype=float)


def _claim_verdict(claim: Claim, low: float, high: float) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "not measured"
    if claim.bound == "<":
        return "reproduced" if high < claim.thesis else "contradicted" if low >= claim.thesis else "not distinguishable"
    if low <= claim.thesis <= high:
        return "reproduced"
    return "ours lower" if high < claim.thesis else "ours higher"


def _point_verdict(claim: Claim, value: float) -> str:
    if claim.bound == "<":
        return "below the bound" if value < claim.thesis else "above the bound"
    return "ours lower" if value < claim.thesis else "ours higher" if value > claim.thesis else "equal"


def claim_rows(evaluations: Mapping[str, Sequence[Any]], claims: Sequence[Claim] = THESIS_CLAIMS) -> list[dict]:
    """The thesis-vs-ours rows for one reading: ``evaluations`` maps an experiment to its runs'
    results (one per seed, all under one protocol). A claim whose experiment has no results is
    a row that says so (``not measured``), never dropped.

    Verdicts: ``reproduced`` when the thesis' value lies in our 95% interval over seeds (or, for
    an upper bound, our interval lies below it); else ``ours lower`` / ``ours higher``.
    """
    rows = []
    for c in claims:
        results = list(evaluations.get(c.experiment, ()))
        row: dict[str, Any] = {"figure": c.figure, "quantity": c.quantity, "thesis": c.thesis, "bound": c.bound,
                               "experiment": c.experiment, "n_seeds": len(results)}
        denominator = list(evaluations.get(c.ratio_to, ())) if c.ratio_to else None
        if not results or (c.ratio_to and not denominator):
            row.update(mean=float("nan"), ci_low=float("nan"), ci_high=float("nan"), seed_values=[],
                       verdict="not measured")
            rows.append(row)
            continue
        values = per_seed(results, c.metric, c.statistic)
        if c.ratio_to:
            # the ratio of the two arms' means over seeds, its interval from each arm resampled
            base = per_seed(denominator, c.metric, c.statistic)
            mean, low, high = _ratio_interval(values, base)
        else:
            mean = float(np.nanmean(values))
            low, high = seed_interval(values)
        verdict = _claim_verdict(c, low, high)
        if len(values) < 2 or (denominator is not None and len(denominator) < 2):
            verdict = f"{_point_verdict(c, mean)}, one seed: no interval"
            low = high = float("nan")  # one seed says nothing of the spread between seeds
        row.update(mean=mean, ci_low=low, ci_high=high, seed_values=[round(float(v), 4) for v in values],
                   verdict=verdict)
        rows.append(row)
    return rows


def _ratio_interval(a: np.ndarray, b: np.ndarray, n_resamples: int = 10_000, seed: int = 0
                    ) -> tuple[float, float, float]:
    from scipy import stats

    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    ratio = float(a.mean() / b.mean())
    if a.size < 2 or b.size < 2:
        return ratio, ratio, ratio
    res = stats.bootstrap((a, b), lambda x, y, axis=-1: np.mean(x, axis=axis) / np.mean(y, axis=axis),
                          n_resamples=n_resamples, method="percentile", vectorized=True, paired=False,
                          rng=np.random.default_rng(seed))
    return ratio, float(res.confidence_interval.low), float(res.confidence_interval.high)


def trend_rows(evaluations: Mapping[str, Sequence[Any]], trends: Sequence[Trend] = TRENDS) -> list[dict]:
    """One row per thesis trend: the difference of seed means (first minus second), its 95%
    bootstrap interval (each arm's seeds resampled on their own), and the verdict
    (:func:`~etnapatrol.measures.evaluation.trend_verdict`); ``not measured`` where an arm has no results."""
    rows = []
    for t in trends:
        a, b = list(evaluations.get(t.first, ())), list(evaluations.get(t.second, ()))
        row: dict[str, Any] = {"trend": t.name, "figure": t.figure, "metric": t.metric, "first": t.first,
                               "second": t.second, "thesis": t.thesis, "n_seeds": [len(a), len(b)]}
        if not a or not b:
            row.update(difference=float("nan"), ci_low=float("nan"), ci_high=float("nan"), verdict="not measured")
        else:
            diff, low, high = difference_interval(per_seed(a, t.metric), per_seed(b, t.metric))
            verdict = trend_verdict(low, high, t.expected_sign) if np.isfinite(low) else \
                "not distinguishable (one seed: no interval)"
            row.update(difference=diff, ci_low=low, ci_high=high, verdict=verdict)
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# The thesis-vs-ours table, from the committed run records
# --------------------------------------------------------------------------------------------

#: The budgets a claim is read at, the largest first: the first with a recorded run wins.
TABLE_BUDGETS: tuple[str, ...] = ("study", "thesis", "quick")
#: The protocols of the table's two columns of ours: the thesis' own test, and the strict one.
TABLE_PROTOCOLS: tuple[str, ...] = ("thesis", "greedy")


def recorded_evaluations(results_dir: Any, experiment: str, budget: str, seeds: Sequence[int], *,
                         protocol: str = "greedy", start: str | None = None, n_episodes: int = 20
                         ) -> list[Any]:
    """The recorded evaluations of ``experiment``'s runs at ``budget`` (one per seed that has a
    record holding this evaluation; seeds without one are left out: the row counts its seeds)."""
    from .analysis import evaluate_runs
    from .experiments import EXPERIMENTS
    from .run_records import RecordMissingError, open_record

    out = []
    for seed in seeds:
        config = EXPERIMENTS[experiment].run_config(budget, seed)
        run = open_record(results_dir, config)
        if run is None:
            continue
        run.record = run.path
        try:
            out.extend(evaluate_runs([run], n_episodes, protocol=protocol, start=start))
        except RecordMissingError:
            continue
    return out


def best_recorded(results_dir: Any, experiments: Sequence[str], seeds: Sequence[int], *, protocol: str = "greedy",
                  start: str | None = None, min_seeds: int = 3) -> tuple[str | None, dict[str, list[Any]]]:
    """(budget, experiment -> its recorded evaluations) at the largest budget of
    :data:`TABLE_BUDGETS` where every one of ``experiments`` has at least ``min_seeds`` seeds
    recorded (an interval over seeds), else where the fewest of them has the most: a study budget
    with one seed recorded does not hide a thesis budget with three. (None, {}) where no budget
    has them all."""
    found = []
    for budget in TABLE_BUDGETS:
        evaluations = {name: recorded_evaluations(results_dir, name, budget, seeds, protocol=protocol, start=start)
                       for name in experiments}
        n = min(len(v) for v in evaluations.values())
        if n >= min_seeds:
            return budget, evaluations
        if n:
            found.append((n, budget, evaluations))
    if not found:
        return None, {}
    n, budget, evaluations = max(found, key=lambda f: f[0])  # max keeps the first (larger budget) on a tie
    return budget, evaluations


def thesis_table(results_dir: Any, seeds: Sequence[int] = (0, 1, 2, 3, 4), claims: Sequence[Claim] = THESIS_CLAIMS,
                 start: str | Mapping[str, str | None] | None = None) -> list[dict]:
    """Every chapter-5 claim beside ours under each of :data:`TABLE_PROTOCOLS` (``row["ours"][protocol]``),
    read from the run records under ``results_dir`` at the budget :func:`best_recorded` picks
    (a cell says its budget and its seeds). ``start``: the start reading of every protocol, or
    protocol -> its start reading."""
    rows = []
    for c in claims:
        row: dict[str, Any] = {"figure": c.figure, "quantity": c.quantity, "thesis": c.thesis, "bound": c.bound,
                               "ours": {}}
        for protocol in TABLE_PROTOCOLS:
            found: dict[str, Any] = {"budget": None, "n_seeds": 0, "mean": float("nan"), "ci_low": float("nan"),
                                     "ci_high": float("nan"), "seed_values": [], "verdict": "not measured"}
            budget, evaluations = best_recorded(results_dir, [n for n in (c.experiment, c.ratio_to) if n], seeds,
                                                protocol=protocol,
                                                start=start.get(protocol) if isinstance(start, Mapping) else start)
            if budget is not None:
                (found,) = claim_rows(evaluations, [c])
                found["budget"] = budget
            row["ours"][protocol] = found
        rows.append(row)
    return rows


#: The classical policies every claim is read against: what a learned agent must at least beat
#: (the thesis' figures show none). ``greedy`` is greedy on the experiment's own reward law.
REFERENCE_POLICIES: tuple[str, ...] = ("random", "greedy")


def baseline_groups(env: Any, names: Sequence[str], n_groups: int, n_episodes: int, start: str | None = None
                    ) -> dict[str, list]:
    """name -> ``n_groups`` evaluations of that classical baseline on ``env``, ``n_episodes``
    each, with evaluation seeds ``0..n_groups-1``: groups that stand where training seeds stand."""
    from ..classical import make_baseline
    from ..measures.evaluation import evaluate_policy

    return {name: [evaluate_policy(make_baseline(name), env, n_episodes=n_episodes, seed=g, start=start)
                   for g in range(n_groups)] for name in names}


def classical_references(claims: Sequence[Claim] = THESIS_CLAIMS, names: Sequence[str] = REFERENCE_POLICIES, *,
                         n_groups: int = 5, n_episodes: int = 20, budget: str = "study") -> dict[str, dict[str, list]]:
    """policy name -> experiment -> ``n_groups`` evaluations of ``n_episodes`` each.

    Each classical policy flies the environment of each claim's experiment (its map, relevance
    and reward law, ``budget``'s episode length; the state representation does not matter to a
    baseline) under the same test as the agents' (seeded random starts), in ``n_groups`` groups
    of 20 episodes with evaluation seeds ``0..n_groups-1``: a group stands where an agent's
    training seed stands, so :func:`claim_rows` reads a "best of 20 tests" claim the same way
    for both, and its interval is over the groups.
    """
    from ..problem.env import PatrolEnv
    from .experiments import EXPERIMENTS

    experiments = sorted({n for c in claims for n in (c.experiment, c.ratio_to) if n})
    by_env: dict[str, dict[str, list]] = {}
    out: dict[str, dict[str, list]] = {name: {} for name in names}
    for experiment in experiments:
        env_kwargs = dict(EXPERIMENTS[experiment].run_config(budget, 0).env_kwargs(), obs="position")
        key = repr(sorted(env_kwargs.items()))
        if key not in by_env:
            by_env[key] = baseline_groups(PatrolEnv(**env_kwargs), names, n_groups, n_episodes)
        for name in names:
            out[name][experiment] = by_env[key][name]
    return out


def format_thesis_table(rows: Sequence[Mapping[str, Any]],
                        references: Mapping[str, Mapping[str, Sequence[Any]]] | None = None,
                        start: Mapping[str, str | None] | None = None) -> str:
    """The rows of :func:`thesis_table` as a markdown table; ``references`` (from
    :func:`classical_references`) adds a column with each classical policy's value of the claim;
    ``start`` (protocol -> start reading, as given to :func:`thesis_table`) names each column's."""
    starts = {p: f", {s or 'random'} starts" for p, s in (start or {}).items()}
    def ours(cell: Mapping[str, Any]) -> str:
        if cell["verdict"] == "not measured":
            return "not measured"
        interval = (f" [{cell['ci_low']:.3g}, {cell['ci_high']:.3g}]"
                    if np.isfinite(cell["ci_low"]) and np.isfinite(cell["ci_high"]) else "")
        return (f"{cell['mean']:.3g}{interval}, "
                f"{cell['n_seeds']} seed{'s' if cell['n_seeds'] != 1 else ''} at {cell['budget']}: {cell['verdict']}")

    names = list(references or {})
    by_claim = {name: {(r["figure"], r["quantity"]): r for r in claim_rows(references[name])} for name in names}
    header = f"| figure | quantity | thesis | ours, thesis protocol{starts.get('thesis', '')} | ours, greedy{starts.get('greedy', '')} |"
    rule = "|---|---|---|---|---|"
    if names:
        header += f" {' / '.join('random walk' if n == 'random' else n for n in names)}, random starts |"
        rule += "---|"
    lines = [header, rule]
    for r in rows:
        thesis = f"{'< ' if r['bound'] == '<' else ''}{r['thesis']:g}"
        line = (f"| {r['figure']} | {r['quantity']} | {thesis} | {ours(r['ours']['thesis'])} "
                f"| {ours(r['ours']['greedy'])} |")
        if names:
            line += " " + " / ".join(f"{by_claim[n][(r['figure'], r['quantity'])]['mean']:.3g}" for n in names) + " |"
        lines.append(line)
    return "\n".join(lines) + "\n"
