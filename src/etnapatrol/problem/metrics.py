"""Figures of merit of a patrol episode (thesis 4.3, eqs. 4.5 to 4.7; SPEC §3), and beyond.

For each cell with visit times t_0 < t_1 < ... < t_(n-1) in an episode of T moves:

* waits tau_0 = t_0 - 0 (from the episode start) and tau_k = t_k - t_(k-1); mu = mean wait
  (eq. 4.6). The waits telescope, so mu = t_(n-1) / n.
* kappa = sum of R_abs0 over visited cells / sum of R_abs0 (eq. 4.5); homogeneous: m / N.
* T_mean = (1/m) sum over visited cells of mu * R_abs0 / max(R_abs0); T_eff = T_mean / kappa (eq. 4.7).

Beyond the thesis: unweighted ``coverage`` (m / N), ``avg_idleness`` (the mean over cells and
moves 1..T of the moves since the cell was last visited, counting from the episode start),
``worst_idleness`` (the longest wait of any cell, the open wait up to the end included),
``illegal_moves`` and ``full_coverage_step`` (the move at which every cell had been visited, or -1).
Cells outside the area and transit cells count in no metric.

From the path of an episode (:func:`path_metrics`), the measures a stuck drone cannot fool. The
thesis' T_eff is 0 for a drone that never leaves its start cell and small for one caught in an
A-B loop, since it averages only over the cells visited; these are not:

* ``weighted_idleness``: the mean over moves 1..T of sum_c w_c I_c(t) / sum_c w_c, with
  w = R_abs0 / max(R_abs0) and I_c(t) the moves since cell c was last visited, or the horizon T
  while c has not been visited yet. A drone that stays put scores about T; lower is better.
* ``reversal_share``: the share of legal moves (from the second on) that go back to the cell
  just left.
* ``longest_loop``: the longest stretch of moves spent on at most two cells (an A-B loop, or
  standing still against an edge).
* ``stuck_steps``: the moves spent in such stretches of at least ``STUCK_MIN_MOVES`` moves.

:func:`longest_cycle` widens ``longest_loop`` from two cells to a few: the longest stretch of a
path that repeats one short cycle of cells (period 2 .. ``max_period``), e.g. a drone going round
the same 4 cells for its last 150 moves.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Mapping, Sequence

import numpy as np

METRIC_NAMES = ("kappa", "t_mean", "t_eff", "coverage", "avg_idleness", "worst_idleness",
                "illegal_moves", "full_coverage_step")
PATH_METRIC_NAMES = ("weighted_idleness", "reversal_share", "longest_loop", "stuck_steps")
#: Metrics of which less is better (every other one: more is better).
LOWER_IS_BETTER = frozenset({"t_mean", "t_eff", "avg_idleness", "worst_idleness", "illegal_moves",
                             "weighted_idleness", "reversal_share", "longest_loop", "stuck_steps"})
#: A stretch on at most two cells this long counts as stuck (``stuck_steps``).
STUCK_MIN_MOVES = 10


@dataclass(frozen=True)
class EpisodeMetrics:
    """The metrics of one episode; see the module docstring for the definitions."""

    kappa: float
    t_mean: float
    t_eff: float
    coverage: float
    avg_idleness: float
    worst_idleness: float
    illegal_moves: int
    full_coverage_step: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _weights(interest0: np.ndarray, metric_mask: np.ndarray) -> tuple[np.ndarray, float]:
    top = float(interest0[metric_mask].max()) if metric_mask.any() else 0.0
    weight = np.where(metric_mask, interest0 / top if top > 0 else 0.0, 0.0)
    return weight, float(interest0[metric_mask].sum())


def metrics_from_log(log: Mapping[str, np.ndarray], interest0: np.ndarray,
                     metric_mask: np.ndarray) -> list[EpisodeMetrics]:
    """Metrics of a batch of episodes from their visit logs (``PatrolDynamics.visit_log()``).

    ``log`` holds ``visits``, ``last_visit``, ``max_gap`` (B, H, W), ``elapsed``, ``illegal_moves``,
    ``idle_closed`` (the idleness summed over the closed waits) and ``full_coverage_step`` (B,).
    """
    interest0 = np.asarray(interest0, dtype=np.float64)
    metric_mask = np.asarray(metric_mask, dtype=bool)
    weight, total = _weights(interest0, metric_mask)
    n_metric = int(metric_mask.sum())
    visits, last = log["visits"], log["last_visit"]
    elapsed = np.asarray(log["elapsed"])
    visited = (visits > 0) & metric_mask
    m = visited.sum(axis=(1, 2))
    kappa = (interest0 * visited).sum(axis=(1, 2)) / total if total > 0 else np.zeros(len(m))
    mu = np.divide(last, visits, out=np.zeros(visits.shape), where=visited)
    t_mean = np.divide((mu * weight).sum(axis=(1, 2)), m, out=np.zeros(len(m)), where=m > 0)
    t_eff = np.divide(t_mean, kappa, out=np.full(len(m), np.inf), where=kappa > 0)
    open_wait = np.where(metric_mask, elapsed[:, None, None] - last, 0)
    idle_open = (open_wait * (open_wait + 1) / 2.0).sum(axis=(1, 2))
    steps = np.maximum(elapsed, 1) * max(n_metric, 1)
    avg_idle = np.where(elapsed > 0, (log["idle_closed"] + idle_open) / steps, 0.0)
    worst = np.where(metric_mask, np.maximum(log["max_gap"], open_wait), 0).max(axis=(1, 2))
    return [
        EpisodeMetrics(kappa=float(kappa[b]), t_mean=float(t_mean[b]), t_eff=float(t_eff[b]),
                       coverage=float(m[b] / n_metric) if n_metric else 0.0,
                       avg_idleness=float(avg_idle[b]), worst_idleness=float(worst[b]),
                       illegal_moves=int(log["illegal_moves"][b]),
                       full_coverage_step=int(log["full_coverage_step"][b]))
        for b in range(len(m))
    ]


def metrics_from_visit_times(visit_times: Mapping[tuple[int, int], Sequence[int]], interest0: np.ndarray,
                             metric_mask: np.ndarray, elapsed: int, illegal_moves: int = 0) -> EpisodeMetrics:
    """Reference implementation, straight from the definitions: ``visit_times[(row, col)]`` lists
    the steps at which a cell was visited (0 for the start cell) in an episode of ``elapsed`` moves.

    Slow and obvious on purpose: the tests hold the batched :func:`metrics_from_log` to it.
    """
    interest0 = np.asarray(interest0, dtype=np.float64)
    metric_mask = np.asarray(metric_mask, dtype=bool)
    weight, total = _weights(interest0, metric_mask)
    cells = [tuple(c) for c in np.argwhere(metric_mask)]
    visited = [c for c in cells if visit_times.get(c)]
    kappa = sum(interest0[c] for c in visited) / total if total > 0 else 0.0
    mu_weighted = 0.0
    for c in visited:
        times = sorted(visit_times[c])
        waits = [times[0] - 0] + [b - a for a, b in zip(times, times[1:])]
        mu_weighted += float(np.mean(waits)) * weight[c]
    t_mean = mu_weighted / len(visited) if visited else 0.0
    idle_sum, worst = 0, 0
    for c in cells:
        times = set(visit_times.get(c, ()))
        last = 0
        for t in range(1, elapsed + 1):
            if t in times:
                worst = max(worst, t - last)
                last = t
            idle_sum += t - last
        worst = max(worst, elapsed - last)
    full = -1
    first_visits = [min(visit_times[c]) for c in visited]
    if len(visited) == len(cells) and cells:
        full = max(first_visits)
    return EpisodeMetrics(
        kappa=float(kappa), t_mean=float(t_mean), t_eff=float(t_mean / kappa) if kappa > 0 else float("inf"),
        coverage=len(visited) / len(cells) if cells else 0.0,
        avg_idleness=idle_sum / (elapsed * len(cells)) if elapsed and cells else 0.0,
        worst_idleness=float(worst), illegal_moves=int(illegal_moves), full_coverage_step=int(full))


def path_metrics(paths: np.ndarray, interest0: np.ndarray, metric_mask: np.ndarray,
                 stuck_min_moves: int = STUCK_MIN_MOVES) -> dict[str, np.ndarray]:
    """The stuck-proof measures of the module docstring, for a batch of episodes.

    ``paths`` is (B, T + 1, 2): the agent's (row, col) at the start and after each move (an
    illegal move repeats the cell). Returns name -> (B,) arrays.
    """
    paths = np.asarray(paths, dtype=np.int64)
    interest0 = np.asarray(interest0, dtype=np.float64)
    metric_mask = np.asarray(metric_mask, dtype=bool)
    n_episodes, length = paths.shape[:2]
    horizon = length - 1
    width = metric_mask.shape[1]
    flat = paths[..., 0] * width + paths[..., 1]  # (B, T + 1)
    weight, _ = _weights(interest0, metric_mask)
    weight = weight.reshape(-1)
    rows = np.arange(n_episodes)

    # weighted idleness: a cell's idleness is the moves since its last visit, T before the first
    last = np.full((n_episodes, weight.size), -1, dtype=np.int64)
    last[rows, flat[:, 0]] = 0
    total = np.zeros(n_episodes)
    for t in range(1, length):
        last[rows, flat[:, t]] = t
        idle = np.where(last >= 0, t - last, horizon)
        total += idle @ weight
    weight_sum = weight.sum()
    weighted_idleness = (total / (horizon * weight_sum) if horizon > 0 and weight_sum > 0
                         else np.zeros(n_episodes))

    # reversals, and stretches on at most two cells: position t equal to position t - 2
    moved = flat[:, 1:] != flat[:, :-1]  # (B, T): legal moves
    two_back = flat[:, 2:] == flat[:, :-2]  # (B, T - 1): position t == position t - 2, t >= 2
    reversals = (two_back & moved[:, 1:]).sum(axis=1)
    legal_after_first = moved[:, 1:].sum(axis=1)
    reversal_share = np.divide(reversals, legal_after_first, out=np.zeros(n_episodes),
                               where=legal_after_first > 0)
    longest = np.zeros(n_episodes, dtype=np.int64)
    stuck = np.zeros(n_episodes, dtype=np.int64)
    for b in range(n_episodes):
        run = 0
        for t in range(two_back.shape[1] + 1):
            if t < two_back.shape[1] and two_back[b, t]:
                run += 1
                continue
            if run:
                moves = run + 1  # a run of k repeats spans k + 1 moves on two cells
                longest[b] = max(longest[b], moves)
                if moves >= stuck_min_moves:
                    stuck[b] += moves
            run = 0
    return {"weighted_idleness": weighted_idleness, "reversal_share": reversal_share,
            "longest_loop": longest.astype(np.float64), "stuck_steps": stuck.astype(np.float64)}


def longest_cycle(path: np.ndarray, max_period: int) -> tuple[int, int, int]:
    """(moves, period, start step) of the longest stretch of one path spent going round a cycle
    of ``period`` cells (2 <= period <= ``max_period``): position t equal to position t - period
    all along it. ``path`` is (T + 1, 2), (row, col) at the start and after each move; (0, 0, 0)
    for a path that repeats no cycle. The stretch begins at ``path[start]``. With period 2 the stretch is ``longest_loop``'s.

    A stretch of k repeats of period p spans k + p - 1 moves on at most p cells; the shortest
    period wins a tie (an A-B loop is also a cycle of period 4).
    """
    path = np.asarray(path, dtype=np.int64)
    flat = path[:, 0] * (int(path[:, 1].max(initial=0)) + 1) + path[:, 1]
    best = (0, 0, 0)
    for period in range(2, min(int(max_period), len(flat) - 1) + 1):
        repeat = np.concatenate([[False], flat[period:] == flat[:-period], [False]])
        edges = np.flatnonzero(np.diff(repeat.astype(np.int8)))
        starts, stops = edges[::2], edges[1::2]   # runs of repeats: [start, stop) in repeat index
        if not len(starts):
            continue
        k = int(np.argmax(stops - starts))
        moves = int(stops[k] - starts[k]) + period - 1
        if moves > best[0]:
            best = (moves, period, int(starts[k]))
    return best
