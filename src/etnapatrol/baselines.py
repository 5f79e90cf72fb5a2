"""Classical patrol policies, which the thesis lacks and the field's practice asks for.

Every policy follows the shared interface of :mod:`etnapatrol.evaluation` (the DQN agents follow
it too)::

    policy.reset(env)                          # after env.reset(), before the first move
    action = policy.act(obs, env, action_mask=None)

* :class:`RandomLegalWalk` - a uniformly random legal move (the ancestor study's strongest rival).
* :class:`GreedyPolicy` - the legal move of highest immediate reward (a one-step planner).
* :class:`LawnmowerPolicy` - a boustrophedon sweep of the flyable cells, row by row, repeated.
* :class:`TourPolicy` - a short closed tour of all flyable cells (nearest neighbour + 2-opt on
  shortest-path distances), repeated.

The last two move along shortest 8-connected paths between their waypoints, so they never make an
illegal move, whatever the shape of the area.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

from .dynamics import ACTION_DELTAS, N_ACTIONS, neighbour_table


@runtime_checkable
class PatrolPolicy(Protocol):
    """What :func:`etnapatrol.evaluation.evaluate_policy` needs of a policy."""

    name: str

    def reset(self, env) -> None: ...

    def act(self, obs, env, action_mask=None) -> int: ...


class _SeededPolicy:
    """A policy with its own generator, drawn from the env's at each reset, so that an episode is
    fully determined by the seed of ``env.reset``."""

    def __init__(self):
        self._rng = np.random.default_rng(0)

    def reset(self, env) -> None:
        self._rng = np.random.default_rng(env.np_random.integers(2**63))


class RandomLegalWalk(_SeededPolicy):
    """A uniformly random legal move."""

    name = "random"

    def act(self, obs, env, action_mask=None) -> int:
        legal = np.flatnonzero(env.action_masks())
        return int(self._rng.choice(legal)) if legal.size else 0


class GreedyPolicy(_SeededPolicy):
    """The legal move of highest immediate reward (ties broken at random)."""

    name = "greedy"

    def act(self, obs, env, action_mask=None) -> int:
        rewards = np.where(env.action_masks(), env.preview_rewards(), -np.inf)
        best = np.flatnonzero(rewards == rewards.max())
        return int(self._rng.choice(best))


@lru_cache(maxsize=32)
def _routing(grid_bytes: bytes, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """All-pairs shortest 8-connected paths over the flyable cells, by one BFS from each cell.

    Returns ``distance`` (N, N) in moves (-1 when unreachable) and ``first_move`` (N, N): the
    action that starts a shortest path from the row cell to the column cell (-1 when none).
    """
    grid = np.frombuffer(grid_bytes, dtype=bool).reshape(shape)
    neighbours = neighbour_table(grid)
    n = grid.size
    distance = np.full((n, n), -1, dtype=np.int64)
    first_move = np.full((n, n), -1, dtype=np.int64)
    for source in np.flatnonzero(grid.reshape(-1)):
        distance[source, source] = 0
        queue = deque()
        for action in range(N_ACTIONS):
            cell = neighbours[source, action]
            if cell >= 0 and distance[source, cell] < 0:
                distance[source, cell] = 1
                first_move[source, cell] = action
                queue.append(cell)
        while queue:
            cell = queue.popleft()
            for action in range(N_ACTIONS):
                nxt = neighbours[cell, action]
                if nxt >= 0 and distance[source, nxt] < 0:
                    distance[source, nxt] = distance[source, cell] + 1
                    first_move[source, nxt] = first_move[source, cell]
                    queue.append(nxt)
    return distance, first_move


def routing(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cached :func:`_routing` for a flyable mask."""
    grid = np.ascontiguousarray(grid, dtype=bool)
    return _routing(grid.tobytes(), grid.shape)


class _WaypointPolicy:
    """Follows a cyclic list of waypoint cells along shortest paths; subclasses choose the list."""

    name = "waypoints"

    def __init__(self):
        self._route: np.ndarray | None = None
        self._grid_key = None

    def _waypoints(self, env, distance: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reset(self, env) -> None:
        grid = env.patrol_map.grid
        key = (grid.tobytes(), grid.shape)
        self._distance, self._first_move = routing(grid)
        if self._grid_key != key:
            self._route = self._waypoints(env, self._distance)
            self._grid_key = key
        here = int(env.dynamics.positions[0])
        reachable = self._distance[here, self._route]
        # Join the route at its nearest waypoint.
        self._next = int(np.argmin(np.where(reachable >= 0, reachable, np.iinfo(np.int64).max)))

    def act(self, obs, env, action_mask=None) -> int:
        here = int(env.dynamics.positions[0])
        if self._route[self._next] == here:
            self._next = (self._next + 1) % len(self._route)
        move = self._first_move[here, self._route[self._next]]
        return int(move) if move >= 0 else 0


class LawnmowerPolicy(_WaypointPolicy):
    """A boustrophedon sweep: the metric cells row by row, alternating direction, repeated."""

    name = "lawnmower"

    def _waypoints(self, env, distance):
        mask = env.dynamics.metric_mask.reshape(env.patrol_map.shape)
        order = []
        for row in range(mask.shape[0]):
            cols = np.flatnonzero(mask[row])
            order.extend(row * mask.shape[1] + (cols if row % 2 == 0 else cols[::-1]))
        return np.array(order, dtype=np.int64)


class TourPolicy(_WaypointPolicy):
    """A short closed tour of every metric cell (nearest neighbour, then 2-opt on shortest-path
    distances), flown again and again: a classical planning answer to patrolling."""

    name = "tour"

    def __init__(self, two_opt_rounds: int = 20):
        super().__init__()
        self.two_opt_rounds = two_opt_rounds

    def _waypoints(self, env, distance):
        cells = np.flatnonzero(env.dynamics.metric_mask)
        d = distance[np.ix_(cells, cells)].astype(np.float64)
        d[d < 0] = 1e6  # unreachable pairs (disconnected areas) are avoided by the tour
        tour = [0]
        unvisited = set(range(1, len(cells)))
        while unvisited:
            last = tour[-1]
            nxt = min(unvisited, key=lambda j: (d[last, j], j))
            tour.append(nxt)
            unvisited.remove(nxt)
        tour = np.array(tour)
        n = len(tour)
        for _ in range(self.two_opt_rounds):
            improved = False
            for i in range(1, n - 1):
                # Reversing tour[i..j] swaps edges (a, b), (c, e) for (a, c), (b, e): all j at once.
                js = np.arange(i + 1, n)
                a, b = tour[i - 1], tour[i]
                c, e = tour[js], tour[(js + 1) % n]
                gain = d[a, b] + d[c, e] - d[a, c] - d[b, e]
                k = int(np.argmax(gain))
                if gain[k] > 1e-9:
                    j = js[k]
                    tour[i:j + 1] = tour[i:j + 1][::-1].copy()
                    improved = True
            if not improved:
                break
        return cells[tour]


BASELINES = {cls.name: cls for cls in (RandomLegalWalk, GreedyPolicy, LawnmowerPolicy, TourPolicy)}


def make_baseline(name: str, **kwargs) -> PatrolPolicy:
    """A classical policy by name: ``random``, ``greedy``, ``lawnmower``, ``tour``, ``planner`` or
    ``planner-revisit`` (see :mod:`etnapatrol.planners`)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}: choose one of {', '.join(BASELINES)}")
    return BASELINES[name](**kwargs)


__all__ = ["BASELINES", "GreedyPolicy", "LawnmowerPolicy", "PatrolPolicy", "RandomLegalWalk",
           "TourPolicy", "make_baseline", "routing", "ACTION_DELTAS"]

# The planners (etnapatrol.planners) are classical baselines too; registered here so that
# make_baseline, the CLI and the study list them with the others.
from .planners import RelevanceFirstPlanner, RevisitAwarePlanner  # noqa: E402

BASELINES.update({cls.name: cls for cls in (RelevanceFirstPlanner, RevisitAwarePlanner)})
