"""Figures of merit of a fleet episode (issue 20): the single drone's, read over joint visits.

A fleet shares one visit log (:class:`~etnapatrol.fleet.dynamics.FleetDynamics`): a cell is
visited when any drone enters it, and one cell entered by several drones in one step is one
visit. So kappa (eq. 4.5), T_mean and T_eff (eq. 4.7), coverage and idleness are
:func:`etnapatrol.problem.metrics.metrics_from_log` of that log, unchanged; the weighted idleness is
:func:`etnapatrol.problem.metrics.path_metrics`' definition with "last visited" meaning "by any drone"
(:func:`joint_weighted_idleness`). With N drones the ideal is an idleness N times lower than one
drone's.

Per drone, the path figures that catch a stuck drone (``reversal_share``, ``longest_loop``,
``stuck_steps``: :func:`etnapatrol.problem.metrics.path_metrics` of each drone's own path), its illegal
moves and the steps it ended in a cell shared with another drone. An episode's fleet value of
these is the sum over drones (``stuck_steps``, ``illegal_moves``, ``shared_steps``), the largest
(``longest_loop``) or the mean (``reversal_share``).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..problem.metrics import METRIC_NAMES, _weights, metrics_from_log, path_metrics, STUCK_MIN_MOVES

__all__ = ["DRONE_METRIC_NAMES", "FLEET_METRIC_NAMES", "REVISIT_WINDOW", "drone_path_metrics", "fleet_metrics",
           "joint_weighted_idleness", "revisit_shares"]

#: Per-drone figures, (episodes, drones) each.
DRONE_METRIC_NAMES = ("reversal_share", "longest_loop", "stuck_steps", "drone_illegal_moves", "shared_steps")
#: Per-episode figures of the fleet, (episodes,) each.
FLEET_METRIC_NAMES = METRIC_NAMES + ("weighted_idleness", "reversal_share", "longest_loop", "stuck_steps",
                                     "shared_steps")


def joint_weighted_idleness(paths: np.ndarray, interest0: np.ndarray, metric_mask: np.ndarray) -> np.ndarray:
    """The weighted idleness of :func:`etnapatrol.problem.metrics.path_metrics` over a fleet's joint visits.

    ``paths`` is (B, D, T + 1, 2): every drone's (row, col) at the start and after each move. The
    idleness of cell c at move t is the moves since any drone was last on it (the horizon T while
    no drone has been); the result (B,) is its mean over moves 1..T weighted by R_abs0 / max.
    With D = 1 it is ``path_metrics(paths[:, 0], ...)["weighted_idleness"]`` exactly.
    """
    paths = np.asarray(paths, dtype=np.int64)
    n_episodes, _drones, length = paths.shape[:3]
    horizon = length - 1
    weight, _ = _weights(np.asarray(interest0, dtype=np.float64), np.asarray(metric_mask, dtype=bool))
    weight = weight.reshape(-1)
    flat = paths[..., 0] * np.asarray(metric_mask).shape[1] + paths[..., 1]  # (B, D, T + 1)
    rows = np.arange(n_episodes)[:, None]
    last = np.full((n_episodes, weight.size), -1, dtype=np.int64)
    last[rows, flat[:, :, 0]] = 0
    total = np.zeros(n_episodes)
    for t in range(1, length):
        last[rows, flat[:, :, t]] = t
        idle = np.where(last >= 0, t - last, horizon)
        total += idle @ weight
    weight_sum = weight.sum()
    return total / (horizon * weight_sum) if horizon > 0 and weight_sum > 0 else np.zeros(n_episodes)


#: The revisit window of :func:`revisit_shares`: the relevance law's recovery horizon, 1 / delta
#: moves (SPEC, delta = 0.05). A cell entered again within it pays the drone less than a full
#: recovery, and past it the law pays every gap alike.
REVISIT_WINDOW = 20


def revisit_shares(paths: np.ndarray, window: int = REVISIT_WINDOW) -> dict[str, np.ndarray]:
    """Where a fleet's moves go: each share is of the B episodes' D x T moves, (B,) each.

    A move enters a cell. It is a ``first_visit`` when no drone had been on the cell (the start
    cells count as visited at move 0); a ``self_revisit`` when the cell was last visited at most
    ``window`` moves before, by the same drone; an ``other_revisit`` when it was, by another drone
    (within one step the drones are read in order, so two drones entering one cell together make
    the second an other-revisit at gap 0); otherwise a ``late_revisit``. ``median_gap`` is the
    median number of moves since the cell's last visit over every revisit (NaN when none). A
    fleet on one shortest tour, spaced evenly, has neither kind of recent revisit; a drone that
    backtracks through its own trail has self-revisits, two drones that serve the same cells
    have other-revisits.
    """
    paths = np.asarray(paths, dtype=np.int64)
    if paths.ndim != 4 or paths.shape[-1] != 2:
        raise ValueError(f"paths of shape {paths.shape}: expected (episodes, drones, moves + 1, 2)")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"window={window!r}: give a number of moves, 0 or more")
    n_episodes, n_drones, length = paths.shape[:3]
    width = int(paths[..., 1].max()) + 1 if paths.size else 1
    flat = paths[..., 0] * width + paths[..., 1]
    cells = int(flat.max()) + 1 if flat.size else 1
    rows = np.arange(n_episodes)
    last = np.full((n_episodes, cells), -1, dtype=np.int64)
    who = np.full((n_episodes, cells), -1, dtype=np.int64)
    for d in range(n_drones):
        last[rows, flat[:, d, 0]] = 0
        who[rows, flat[:, d, 0]] = d
    counts = {name: np.zeros(n_episodes) for name in ("first_visit", "self_revisit", "other_revisit", "late_revisit")}
    gaps = np.full((n_episodes, length - 1, n_drones), np.nan)
    for t in range(1, length):
        for d in range(n_drones):
            cell = flat[:, d, t]
            before, by = last[rows, cell], who[rows, cell]
            gap = t - before
            seen = before >= 0
            recent = seen & (gap <= window)
            counts["first_visit"] += ~seen
            counts["self_revisit"] += recent & (by == d)
            counts["other_revisit"] += recent & (by != d)
            counts["late_revisit"] += seen & ~recent
            gaps[:, t - 1, d] = np.where(seen, gap, np.nan)
            last[rows, cell] = t
            who[rows, cell] = d
    moves = max(n_drones * (length - 1), 1)
    out = {name: value / moves for name, value in counts.items()}
    gaps = gaps.reshape(n_episodes, -1)
    out["median_gap"] = np.array([np.median(g[~np.isnan(g)]) if (~np.isnan(g)).any() else np.nan for g in gaps])
    return out


def drone_path_metrics(paths: np.ndarray, interest0: np.ndarray, metric_mask: np.ndarray,
                       stuck_min_moves: int = STUCK_MIN_MOVES) -> dict[str, np.ndarray]:
    """:func:`etnapatrol.problem.metrics.path_metrics` of every drone's own path: name -> (B, D)
    (``reversal_share``, ``longest_loop``, ``stuck_steps``, and ``own_weighted_idleness``, the
    idleness of the cells as this drone alone visits them)."""
    paths = np.asarray(paths, dtype=np.int64)
    n_episodes, n_drones = paths.shape[:2]
    flat = path_metrics(paths.reshape(n_episodes * n_drones, *paths.shape[2:]), interest0, metric_mask,
                        stuck_min_moves)
    out = {name: values.reshape(n_episodes, n_drones) for name, values in flat.items()}
    out["own_weighted_idleness"] = out.pop("weighted_idleness")
    return out


def fleet_metrics(log: Mapping[str, np.ndarray], paths: np.ndarray, interest0: np.ndarray,
                  metric_mask: np.ndarray, drone_illegal_moves: np.ndarray | None = None,
                  shared_steps: np.ndarray | None = None,
                  stuck_min_moves: int = STUCK_MIN_MOVES) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The figures of a batch of fleet episodes: ``(fleet, drones)``.

    ``log`` is the fleet's joint visit log (``FleetDynamics.visit_log()``), ``paths`` (B, D, T+1, 2)
    every drone's cells, ``drone_illegal_moves`` and ``shared_steps`` (B, D) from the dynamics.
    ``fleet`` maps each of :data:`FLEET_METRIC_NAMES` to (B,); ``drones`` each of
    :data:`DRONE_METRIC_NAMES` (and ``own_weighted_idleness``) to (B, D).
    """
    episodes = metrics_from_log(log, interest0, metric_mask)
    fleet = {name: np.array([getattr(m, name) for m in episodes], dtype=np.float64) for name in METRIC_NAMES}
    fleet["weighted_idleness"] = joint_weighted_idleness(paths, interest0, metric_mask)
    drones = drone_path_metrics(paths, interest0, metric_mask, stuck_min_moves)
    shape = np.asarray(paths).shape[:2]
    drones["drone_illegal_moves"] = (np.zeros(shape) if drone_illegal_moves is None
                                     else np.asarray(drone_illegal_moves, dtype=np.float64).reshape(shape))
    drones["shared_steps"] = (np.zeros(shape) if shared_steps is None
                              else np.asarray(shared_steps, dtype=np.float64).reshape(shape))
    fleet["reversal_share"] = drones["reversal_share"].mean(axis=1)
    fleet["longest_loop"] = drones["longest_loop"].max(axis=1)
    fleet["stuck_steps"] = drones["stuck_steps"].sum(axis=1)
    fleet["shared_steps"] = drones["shared_steps"].sum(axis=1)
    return fleet, drones
