"""How far a patrol policy is from the best possible (issue 13).

Two answers, one per map size:

* **Small maps, short horizons: the exact optimum.** The dynamics are deterministic once the start
  cell is fixed, so an open-loop flight (a fixed sequence of moves) is as good as any policy, and
  the optimum of a figure of merit over ``horizon`` moves is the best over every legal flight of
  that length. :func:`optimum` enumerates them all and measures each with the package's own
  dynamics and evaluation (:class:`etnapatrol.problem.dynamics.PatrolDynamics` stepping many flights at
  once, measured as :func:`etnapatrol.measures.evaluation.evaluate_policy` measures any policy), so every
  metric the evaluation reports, today's and tomorrow's, has its optimum. :func:`ratio_to_optimum` then gives each policy as a ratio to it.
* **Etna and the Alps: the best known and a lower bound.** Exhaustive search is out of reach
  (about 5^300 flights), so the best classical policy on each figure is the anchor
  (:func:`best_known`, :func:`reference_rows`) and :func:`t_eff_lower_bound`,
  :func:`idleness_lower_bound`, :func:`weighted_idleness_lower_bound` and
  :func:`worst_idleness_lower_bound` say how far below it no flight can go.

Why enumeration rather than dynamic programming over states: a memo on the exact state (agent cell,
previous cell, every cell's S, R_abs, visit count, last visit and longest wait) merges two flights
only when they leave the same visit log, and two different walks almost never do; merging on less
than the full state would be wrong for T_eff and idleness, which depend on every visit time. So the
search is the plain enumeration of the legal walks (an illegal move is a rejected command: the drone
stays put and the thesis counts it as an error; the optimum is over flights that make none).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..problem.dynamics import N_ACTIONS, PatrolDynamics, neighbour_table
from ..problem.env import PatrolEnv
from ..problem.maps import PatrolMap

#: Metrics where more is better; every other metric the evaluation reports is taken as
#: lower-is-better (waits, idleness, illegal moves, loops), except those in UNRANKED.
HIGHER_IS_BETTER = frozenset({"kappa", "coverage", "return"})
#: Metrics given as the share of the way from the worst flight to the best (they can be negative).
FROM_THE_WORST = frozenset({"return"})
#: Metrics that rank no flight (the step at which coverage was reached is -1 when it was not).
UNRANKED = frozenset({"full_coverage_step"})
#: Metrics for which an optimum is computed by default, when the evaluation reports them. Not
#: ``worst_idleness``: at the horizons an exact search reaches it hardly separates policies (every
#: baseline was optimal on the 2x3 in 6 moves and the ring in 8); ask for it with ``metrics=``.
DEFAULT_OBJECTIVES = ("kappa", "t_eff", "return", "avg_idleness", "weighted_idleness")

#: Small maps for the exact search: (flyable grid, R_abs0). The interest values are arbitrary but
#: unequal, so that relevance matters; the 3x4 ring has a two-cell hole in its middle.
SMALL_MAPS = {
    "2x3": ([[1, 1, 1], [1, 1, 1]],
            [[40, 255, 90], [170, 20, 130]]),
    "3x3": ([[1, 1, 1], [1, 1, 1], [1, 1, 1]],
            [[200, 30, 120], [60, 255, 10], [90, 150, 40]]),
    "3x4-ring": ([[1, 1, 1, 1], [1, 0, 0, 1], [1, 1, 1, 1]],
                 [[255, 40, 90, 170], [20, 0, 0, 60], [130, 10, 200, 80]]),
}


def small_map(name: str) -> PatrolMap:
    """One of :data:`SMALL_MAPS` as a :class:`PatrolMap`."""
    if name not in SMALL_MAPS:
        raise ValueError(f"unknown small map {name!r}: choose one of {', '.join(SMALL_MAPS)}")
    grid, interest = SMALL_MAPS[name]
    return PatrolMap.from_arrays(np.array(grid, dtype=bool), np.array(interest, dtype=np.float64), name=name)


def higher_is_better(metric: str) -> bool:
    return metric in HIGHER_IS_BETTER


# ------------------------------------------------------------------------------------------
# Exact optimum on small maps
# ------------------------------------------------------------------------------------------


def legal_walks(grid: np.ndarray, start: int, horizon: int, limit: int = 5_000_000) -> np.ndarray:
    """Every sequence of ``horizon`` legal moves from the flat cell ``start``, (K, horizon) int8.

    Raises ValueError when there are more than ``limit`` (the search would not end in reasonable
    time): use a shorter horizon or a smaller map.
    """
    neighbours = neighbour_table(np.asarray(grid, dtype=bool))
    # Count first (walks of length h from each cell = A^h summed), so a hopeless search fails at once.
    adjacency = np.zeros((len(neighbours),) * 2, dtype=np.float64)
    for action in range(N_ACTIONS):
        ok = neighbours[:, action] >= 0
        adjacency[np.flatnonzero(ok), neighbours[ok, action]] += 1
    count = np.linalg.matrix_power(adjacency, horizon)[start].sum()
    if count > limit:
        raise ValueError(f"{int(count)} legal flights of {horizon} moves from cell {start}: more than the "
                         f"limit of {limit}; use a shorter horizon or a smaller map")
    actions = np.zeros((1, 0), dtype=np.int8)
    cells = np.array([start], dtype=np.int64)
    for _ in range(horizon):
        targets = neighbours[cells]  # (K, 8)
        walk, action = np.nonzero(targets >= 0)
        actions = np.concatenate([actions[walk], action[:, None].astype(np.int8)], axis=1)
        cells = targets[walk, action]
    return actions


class ActionSequences:
    """A batched 'policy' that flies given move sequences, one per episode (for evaluate_policy)."""

    name = "sequence"

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, dtype=np.int64)
        self._t = 0

    def predict(self, obs, deterministic=True, action_mask=None):
        move = self.actions[:, self._t]
        self._t += 1
        return move, None


def _env(patrol_map: PatrolMap, start: int, horizon: int, relevance: str, params: dict) -> PatrolEnv:
    """An env whose every episode starts on ``start`` and lasts ``horizon`` moves."""
    started = dataclasses.replace(patrol_map, takeoff=divmod(int(start), patrol_map.grid.shape[1]))
    return PatrolEnv(map=started, relevance=relevance,
                     **{"obs": "position", **params, "max_steps": horizon, "start": "takeoff"})


def flight_metrics(patrol_map: PatrolMap, start: int, actions: np.ndarray, relevance: str = "interest",
                   chunk: int = 100_000, **params) -> dict[str, np.ndarray]:
    """Every metric of :func:`etnapatrol.measures.evaluation.evaluate_policy` for each move sequence in
    ``actions`` (K, horizon), flown from the flat cell ``start``: metric name -> (K,).

    The flights are stepped as one batch of the env's own dynamics and measured by the evaluation's
    own ``_result``, exactly as ``evaluate_policy(..., batched=True)`` does (a test holds them equal);
    only the vector env's per-episode random generators, which cost more than the flights themselves
    and which fixed starts do not need, are left out.
    """
    from .evaluation import _result

    horizon = actions.shape[1]
    env = _env(patrol_map, start, horizon, relevance, params)
    policy = ActionSequences(actions[:0])
    parts: list[dict[str, np.ndarray]] = []
    for first in range(0, len(actions), chunk):
        batch = np.asarray(actions[first:first + chunk], dtype=np.int64)
        n = len(batch)
        d = PatrolDynamics(env.patrol_map, env.params, n, relevance)
        d.reset(np.arange(n), np.full(n, start))
        returns = np.zeros(n)
        paths = np.zeros((n, horizon + 1, 2), dtype=np.int16)
        paths[:, 0] = divmod(start, d.width)
        for t in range(horizon):
            rewards, _ = d.step(np.ascontiguousarray(batch[:, t]))
            returns += rewards
            paths[:, t + 1] = np.stack(np.divmod(d.positions, d.width), axis=1)
        res = _result(policy, env, 0, False, d.visit_log(), returns, d.visit_counts(),
                      d.relative_interest(), paths)
        parts.append(res.metrics)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@dataclass(frozen=True)
class Optimum:
    """The best value of one metric over every legal flight of ``horizon`` moves from ``start``."""

    metric: str
    value: float
    actions: tuple[int, ...]
    """One flight that reaches it (the first in enumeration order)."""
    start: int
    horizon: int
    n_flights: int
    """How many flights the optimum was taken over (all legal ones, or those with kappa = 1)."""
    worst: float = float("nan")
    """The worst value over the same flights (the floor of :func:`ratio` for the return)."""
    full_coverage: bool = False
    """For ``t_eff``: the optimum is over flights with kappa = 1 (False: none reaches it, so it is over all)."""


def optimum(patrol_map: PatrolMap, start: int, horizon: int, relevance: str = "interest",
            metrics: tuple[str, ...] | None = None, **params) -> dict[str, Optimum]:
    """The exact optimum of each figure of merit over ``horizon`` moves from the flat cell ``start``.

    ``metrics``: names reported by the evaluation (default: those of :data:`DEFAULT_OBJECTIVES` it
    reports). kappa and the return are maximised, the others minimised; T_eff is minimised among
    the flights that cover every cell (kappa = 1) when one does, since a flight that skips cells
    can lower T_eff by skipping (``Optimum.full_coverage`` says which). ``params``: env parameters.
    """
    actions = legal_walks(patrol_map.grid, start, horizon)
    values = flight_metrics(patrol_map, start, actions, relevance, **params)
    names = metrics if metrics is not None else tuple(m for m in DEFAULT_OBJECTIVES if m in values)
    out = {}
    for name in names:
        if name not in values:
            raise ValueError(f"metric {name!r} is not measured; choose from {', '.join(values)}")
        v = values[name]
        pool = np.ones(len(v), dtype=bool)
        covered = False
        if name == "t_eff":
            full = np.isclose(values["kappa"], 1.0)
            covered = bool(full.any())
            if covered:
                pool = full
        candidates = np.where(pool, v, -np.inf if higher_is_better(name) else np.inf)
        best = int(np.argmax(candidates) if higher_is_better(name) else np.argmin(candidates))
        worst = float(np.min(v[pool]) if higher_is_better(name) else np.max(v[pool]))
        out[name] = Optimum(metric=name, value=float(v[best]), actions=tuple(int(a) for a in actions[best]),
                            start=int(start), horizon=horizon, n_flights=int(pool.sum()), worst=worst,
                            full_coverage=covered)
    return out


def ratio(value: float, best: Optimum | float, metric: str) -> float:
    """A policy's value as a share of the optimum: 1 is optimal, less is worse.

    value / best where more is better, best / value where less is better (0 / 0 counts as 1). The
    return can be negative, so a ratio means nothing there; it is given as the share of the way
    from the worst legal flight to the best, (value - worst) / (best - worst) (needs an
    :class:`Optimum`, which knows both). NaN when no ratio applies.
    """
    if metric in FROM_THE_WORST:
        if not isinstance(best, Optimum) or best.value == best.worst:
            return float("nan") if not isinstance(best, Optimum) else 1.0
        return float((value - best.worst) / (best.value - best.worst))
    best = best.value if isinstance(best, Optimum) else float(best)
    if higher_is_better(metric):
        return float(value / best) if best > 0 else float("nan")
    if value == 0:
        return 1.0 if best == 0 else float("nan")
    return float(best / value)


@dataclass
class RatioTable:
    """Each policy's ratio to the optimum on one small map, averaged over the start cells."""

    map_name: str
    horizon: int
    relevance: str
    optima: dict[int, dict[str, Optimum]]
    """start cell -> metric -> optimum."""
    values: dict[str, dict[int, dict[str, float]]]
    """policy -> start cell -> metric -> the policy's mean over its episodes from that start."""
    episode_values: dict[str, dict[int, dict[str, np.ndarray]]] = field(default_factory=dict)
    """policy -> start cell -> metric -> (n_episodes,): every episode, to check optimum >= policy."""

    @property
    def metrics(self) -> list[str]:
        return list(next(iter(self.optima.values())))

    def ratios(self, policy: str, metric: str) -> np.ndarray:
        """The policy's ratio to the optimum from each start cell."""
        return np.array([ratio(self.values[policy][s][metric], self.optima[s][metric], metric)
                         for s in self.optima])

    def mean_ratio(self, policy: str, metric: str) -> float:
        return float(np.nanmean(self.ratios(policy, metric)))

    def rows(self) -> list[dict]:
        """One dict per policy: ``policy``, then per metric the mean and the worst ratio over starts."""
        rows = []
        for policy in self.values:
            row = {"map": self.map_name, "horizon": self.horizon, "relevance": self.relevance, "policy": policy}
            for m in self.metrics:
                r = self.ratios(policy, m)
                row[m] = float(np.nanmean(r))
                row[f"{m}_worst"] = float(np.nanmin(r))
            rows.append(row)
        return rows

    def markdown(self) -> str:
        """The table as Markdown: mean ratio over start cells (worst start in brackets)."""
        head = f"| {self.map_name}, {self.horizon} moves | " + " | ".join(self.metrics) + " |"
        lines = [head, "|" + "---|" * (len(self.metrics) + 1)]
        optimum_row = "| optimum (mean over starts) | " + " | ".join(
            f"{np.mean([self.optima[s][m].value for s in self.optima]):.3f}" for m in self.metrics) + " |"
        lines.append(optimum_row)
        for row in self.rows():
            cells = [f"{row[m]:.3f} ({row[m + '_worst']:.3f})" for m in self.metrics]
            lines.append(f"| {row['policy']} | " + " | ".join(cells) + " |")
        return "\n".join(lines)


def ratio_to_optimum(patrol_map: PatrolMap | str, horizon: int, policies=None, relevance: str = "interest",
                     n_episodes: int = 10, seed: int = 0, starts=None, metrics: tuple[str, ...] | None = None,
                     **params) -> RatioTable:
    """Each policy as a ratio to the exact optimum on a small map, from every start cell.

    Args:
        patrol_map: a :class:`PatrolMap` or a name of :data:`SMALL_MAPS`.
        policies: ``{name: policy}`` or names of :data:`etnapatrol.classical.BASELINES` (default:
            all of them); an agent with ``reset``/``act`` or ``predict`` works as well.
        n_episodes: episodes per start cell (a random policy's value is its mean over them).
        starts: flat start cells (default: every metric cell).
        params: environment parameters, ``obs`` included (the observation the policies see).
    """
    from ..classical import BASELINES, make_baseline
    from .evaluation import evaluate_policy

    if isinstance(patrol_map, str):
        patrol_map = small_map(patrol_map)
    if policies is None:
        policies = list(BASELINES)
    if not isinstance(policies, dict):
        policies = {name: make_baseline(name) for name in policies}
    metric_cells = (patrol_map.grid & ~patrol_map.transit).reshape(-1)
    starts = np.flatnonzero(metric_cells) if starts is None else np.asarray(starts)
    optima, values, episodes = {}, {p: {} for p in policies}, {p: {} for p in policies}
    for start in starts:
        start = int(start)
        optima[start] = optimum(patrol_map, start, horizon, relevance, metrics, **params)
        env = _env(patrol_map, start, horizon, relevance, params)
        for name, policy in policies.items():
            res = evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed)
            episodes[name][start] = {m: res.metrics[m] for m in optima[start]}
            values[name][start] = {m: float(np.mean(res.metrics[m])) for m in optima[start]}
    return RatioTable(map_name=patrol_map.name, horizon=horizon, relevance=relevance, optima=optima,
                      values=values, episode_values=episodes)


#: The small maps and horizons of the README's ratio tables: 3.9, 2.5 and 4.0 million flights.
README_SETTINGS = (("2x3", 10), ("3x3", 8), ("3x4-ring", 12))


def ratio_tables(settings=README_SETTINGS, n_episodes: int = 10, policies=None, **params) -> str:
    """The README's ratio-to-optimum tables, as Markdown (about a minute a setting on one core)."""
    return "\n\n".join(ratio_to_optimum(name, horizon, policies, n_episodes=n_episodes, **params).markdown()
                        for name, horizon in settings)


# ------------------------------------------------------------------------------------------
# Etna and the Alps: the best known and lower bounds
# ------------------------------------------------------------------------------------------


def t_eff_lower_bound(interest0: np.ndarray, n_moves: int) -> float:
    """A lower bound on the thesis' T_eff (eq. 4.7) of any flight of ``n_moves`` moves that visits
    every one of the N cells (kappa = 1). ``interest0``: R_abs0 of the metric cells.

    Proof sketch. With kappa = 1, T_eff = T_mean = (1/N) sum_c w_c L_c / n_c, where cell c is visited
    n_c >= 1 times, last at step L_c, and mu_c = L_c / n_c (the waits telescope, tau_0 counted from
    step 0; eq. 4.6); w_c = R_abs0_c / max R_abs0. (i) One agent is on one cell at each of the steps
    0..T, so sum_c n_c <= T + 1. (ii) Two cells are never last visited at the same step, so the L_c
    are N distinct integers >= 0. By Cauchy-Schwarz, (sum_c sqrt(w_c L_c))^2 =
    (sum_c sqrt(w_c L_c / n_c) sqrt(n_c))^2 <= (sum_c w_c L_c / n_c) (sum_c n_c), so
    sum_c w_c L_c / n_c >= (sum_c sqrt(w_c L_c))^2 / (T + 1). By the rearrangement inequality
    sum_c sqrt(w_c) sqrt(L_c) is smallest when the largest w meets the smallest L, and the L_c are at
    least 0, 1, ..., N-1: so with w sorted in decreasing order,
    T_eff >= (sum_k sqrt(w_(k) k))^2 / (N (T + 1)), k = 0..N-1.

    The bound drops the map's geometry (any cell may follow any other) and the integrality of the
    visit counts, so no flight need reach it. It says nothing of a flight with kappa < 1: there
    T_eff can be made small by visiting few cells (two cells, then illegal moves on the spot), which
    is the gaming the issue warns of; no useful bound holds there.
    """
    w = np.asarray(interest0, dtype=np.float64).reshape(-1)
    w = np.sort(w[w > 0] / w.max())[::-1] if w.size and w.max() > 0 else w
    n = len(w)
    if n == 0:
        return 0.0
    return float(np.sum(np.sqrt(w * np.arange(n))) ** 2 / (n * (n_moves + 1)))


def idleness_lower_bound(weights: np.ndarray, n_moves: int) -> float:
    """A lower bound on the weighted mean idleness of any flight of ``n_moves`` moves, over the cells
    with ``weights`` w_c > 0: (sum_c w_c sum_{t=1..T} I_c(t)) / (T sum_c w_c), where I_c(t) is the
    number of moves since cell c was last visited, counted from step 0 when it has not been (the
    package's ``avg_idleness`` is the case w = 1).

    Proof sketch. A cell visited n_c times cuts [0, T] into n_c + 1 waits g_0..g_n of total length T
    (the first from step 0, the last still open at T). A closed wait of g moves adds 1 + ... + (g-1)
    = g(g-1)/2 to the sum of I_c, the open one g(g+1)/2; together at least sum_i g_i^2 / 2 - T/2 >=
    T^2 / (2 (n_c + 1)) - T/2 (convexity: equal waits are best). Visits are one a step, at steps
    0..T, so sum_c (n_c + 1) <= T + 1 + N. By Cauchy-Schwarz, sum_c w_c / (n_c + 1) >=
    (sum_c sqrt(w_c))^2 / (T + 1 + N). Hence the weighted mean idleness is at least
    T (sum_c sqrt(w_c))^2 / (2 (T + 1 + N) sum_c w_c) - 1/2, whatever the coverage (unvisited cells
    are charged their whole wait), so this bound cannot be gamed. It ignores the map's geometry.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    w = w[w > 0]
    if w.size == 0 or n_moves < 1:
        return 0.0
    n, t = len(w), float(n_moves)
    return float(max(t * np.sqrt(w).sum() ** 2 / (2 * (t + 1 + n) * w.sum()) - 0.5, 0.0))


def weighted_idleness_lower_bound(weights: np.ndarray, n_moves: int) -> float:
    """A lower bound on :mod:`etnapatrol.problem.metrics`' ``weighted_idleness`` of any flight of ``n_moves``
    moves: the mean over moves 1..T of sum_c w_c I_c(t) / sum_c w_c, where I_c(t) is the moves since
    cell c was last visited, or the whole horizon T while it has not been visited yet.

    Proof sketch. (i) I_c(t) is at least the idleness counted from step 0, so
    :func:`idleness_lower_bound` holds. (ii) A cell first visited at step t_c >= 1 is charged T at
    each of the steps 1..t_c - 1, a cell never visited T at all T steps; one new cell at most is
    reached a step, the start cell at step 0, so the first visits, sorted, come no earlier than
    0, 1, 2, ...; the charge sum_c w_c T (t_c - 1)+ is smallest with the heaviest cells first,
    hence weighted_idleness >= sum_k w_(k) min((k - 1)+, T) / sum_c w_c, w in decreasing order.
    The bound is the larger of (i) and (ii); it ignores the map's geometry.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    w = np.sort(w[w > 0])[::-1]
    if w.size == 0 or n_moves < 1:
        return 0.0
    first_visits = np.minimum(np.maximum(np.arange(len(w)) - 1, 0), n_moves)
    return float(max(idleness_lower_bound(w, n_moves), (w * first_visits).sum() / w.sum()))


def worst_idleness_lower_bound(n_cells: int, n_moves: int) -> float:
    """A lower bound on the package's ``worst_idleness`` (the longest wait of any cell, the open wait
    at the end included) of any flight of ``n_moves`` moves over ``n_cells`` metric cells.

    Proof sketch. The T + 1 visits of steps 0..T fall on N cells, so some cell has at most
    floor((T + 1) / N) of them; its waits (from step 0, between visits, and the open one to T) are at
    most n + 1 and add up to T, so the longest is at least ceil(T / (n + 1)).
    """
    if n_cells < 1 or n_moves < 1:
        return 0.0
    visits = (n_moves + 1) // n_cells
    return float(-(-n_moves // (visits + 1)))


def lower_bounds(env: PatrolEnv, n_moves: int | None = None) -> dict[str, float]:
    """The provable lower bounds above for an env's map and relevance (metric name -> bound).

    ``t_eff`` holds for flights with kappa = 1 only; the idleness bounds for every flight.
    """
    d = env.dynamics
    n_moves = env.params.max_steps if n_moves is None else n_moves
    interest0 = d.interest0[d.metric_mask]
    return {"t_eff": t_eff_lower_bound(interest0, n_moves),
            "avg_idleness": idleness_lower_bound(np.ones(d.n_metric), n_moves),
            "weighted_idleness": weighted_idleness_lower_bound(interest0, n_moves),
            "worst_idleness": worst_idleness_lower_bound(d.n_metric, n_moves)}


PLANNERS = ("planner", "planner-revisit")


def best_known(env: PatrolEnv, policies=None, n_episodes: int = 20, seed: int = 0) -> dict[str, dict]:
    """The anchor on a large map: for each metric the evaluation reports, the best of ``policies``
    (names of :data:`etnapatrol.classical.BASELINES` or ``{name: policy}``; default: every classical
    baseline, planners included), its summary (mean, std, 95% interval) and, where one is proved,
    the lower bound. The best is not the same policy for every metric: on Etna the relevance-first
    planner has the lowest T_eff by flying back and forth between two cells, the revisit-aware
    planner or the closed tour the lowest weighted idleness.

    Returns metric name -> ``{"policy", "mean", "std", "ci_low", "ci_high", "lower_bound"}``.
    """
    from ..classical import BASELINES, make_baseline
    from .evaluation import evaluate_policy

    if policies is None:
        policies = list(BASELINES)
    if not isinstance(policies, dict):
        policies = {name: make_baseline(name) for name in policies}
    summaries = {name: evaluate_policy(p, env, n_episodes=n_episodes, seed=seed).summary()
                 for name, p in policies.items()}
    bounds = lower_bounds(env)
    out = {}
    for metric in next(iter(summaries.values())):
        if metric in UNRANKED:
            continue
        pick = max if higher_is_better(metric) else min
        name = pick(summaries, key=lambda p: summaries[p][metric]["mean"])
        out[metric] = {"policy": name, **summaries[name][metric], "lower_bound": bounds.get(metric)}
    return out


def reference_rows(env: PatrolEnv, policies=PLANNERS, n_episodes: int = 20, seed: int = 0) -> list[dict]:
    """Rows for a table or figure of merit: one per policy (default: the planners), with every metric
    the evaluation reports as ``<metric>`` (the mean), ``<metric>_std``, ``<metric>_ci_low`` and
    ``<metric>_ci_high``, and the map, relevance and episode count; then one row ``policy="lower
    bound"`` holding :func:`lower_bounds` (NaN where none is proved). ``pandas.DataFrame(rows)``
    makes the table.
    """
    from ..classical import make_baseline
    from .evaluation import evaluate_policy

    if not isinstance(policies, dict):
        policies = {name: make_baseline(name) for name in policies}
    base = {"map": env.patrol_map.name, "relevance": env.relevance, "episodes": n_episodes,
            "moves": env.params.max_steps}
    rows = []
    for name, policy in policies.items():
        row = {**base, "policy": name}
        for metric, s in evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed).summary().items():
            row.update({metric: s["mean"], f"{metric}_std": s["std"], f"{metric}_ci_low": s["ci_low"],
                        f"{metric}_ci_high": s["ci_high"]})
        rows.append(row)
    bounds = lower_bounds(env)
    rows.append({**base, "policy": "lower bound",
                 **{m: bounds.get(m, float("nan")) for m in rows[0] if m not in base and m != "policy"
                    and not m.endswith(("_std", "_ci_low", "_ci_high"))}})
    return rows


__all__ = ["ActionSequences", "best_known", "DEFAULT_OBJECTIVES", "flight_metrics", "HIGHER_IS_BETTER",
           "higher_is_better", "idleness_lower_bound", "legal_walks", "lower_bounds", "Optimum", "optimum",
           "ratio", "ratio_tables", "ratio_to_optimum", "RatioTable", "README_SETTINGS", "reference_rows",
           "small_map", "SMALL_MAPS", "t_eff_lower_bound", "weighted_idleness_lower_bound",
           "worst_idleness_lower_bound"]
