"""Classical patrol policies, which the thesis lacks and the field's practice asks for.

Every policy follows the shared interface of :mod:`etnapatrol.measures.evaluation` (the DQN agents follow
it too)::

    policy.reset(env)                          # after env.reset(), before the first move
    action = policy.act(obs, env, action_mask=None)

* :class:`RandomLegalWalk` - a uniformly random legal move (the ancestor study's strongest rival).
* :class:`GreedyPolicy` - the legal move of highest immediate reward (a one-step planner).
* :class:`LawnmowerPolicy` - a boustrophedon sweep of the flyable cells, row by row, repeated.
* :class:`TourPolicy` - the shortest closed tour of all flyable cells that OR-Tools' routing
  solver finds on shortest-path distances (:func:`etnapatrol.classical.tours.closed_tour`), repeated.

The last two move along shortest 8-connected paths between their waypoints, over the cells the
start cell can reach, so they never make an illegal move, whatever the shape of the area (a map of
several areas too: see :mod:`etnapatrol.problem.maps`, "Reachability").
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .routing import routing
from .tours import closed_tour


@runtime_checkable
class PatrolPolicy(Protocol):
    """What :func:`etnapatrol.measures.evaluation.evaluate_policy` needs of a policy."""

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


class _WaypointPolicy:
    """Follows a cyclic list of waypoint cells along shortest paths; subclasses choose the list.

    The list covers the metric cells the start cell can reach (its 8-connected area), so that the
    policy never heads for a cell it cannot get to, on a map of several areas too.
    """

    name = "waypoints"

    def __init__(self):
        self._routes: dict = {}

    def _waypoints(self, env, distance: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """The cyclic list of waypoints over ``cells`` (flat indices, all reachable from each other)."""
        raise NotImplementedError

    def reset(self, env) -> None:
        grid = env.patrol_map.grid
        self._distance, self._first_move = routing(grid)
        here = int(env.dynamics.positions[0])
        reachable = self._distance[here] >= 0
        cells = np.flatnonzero(env.dynamics.metric_mask & reachable)
        if cells.size == 0:  # an area of transit cells only: sweep its flyable cells
            cells = np.flatnonzero(reachable)
        # One route per map and area (the area is named by its first cell).
        key = (grid.tobytes(), grid.shape, env.dynamics.metric_mask.tobytes(), int(cells[0]))
        if key not in self._routes:
            self._routes[key] = self._waypoints(env, self._distance, cells)
        self._route = self._routes[key]
        # Join the route at its nearest waypoint.
        self._next = int(np.argmin(self._distance[here, self._route]))

    def act(self, obs, env, action_mask=None) -> int:
        here = int(env.dynamics.positions[0])
        if self._route[self._next] == here:
            self._next = (self._next + 1) % len(self._route)
        move = self._first_move[here, self._route[self._next]]
        return int(move) if move >= 0 else 0


class LawnmowerPolicy(_WaypointPolicy):
    """A boustrophedon sweep: the metric cells row by row, alternating direction, repeated."""

    name = "lawnmower"

    def _waypoints(self, env, distance, cells):
        mask = np.zeros(env.patrol_map.grid.size, dtype=bool)
        mask[cells] = True
        mask = mask.reshape(env.patrol_map.shape)
        order = []
        for row in range(mask.shape[0]):
            cols = np.flatnonzero(mask[row])
            order.extend(row * mask.shape[1] + (cols if row % 2 == 0 else cols[::-1]))
        return np.array(order, dtype=np.int64)


class TourPolicy(_WaypointPolicy):
    """The shortest closed tour of every metric cell that OR-Tools finds
    (:func:`~etnapatrol.classical.tours.closed_tour`), flown again and again: a classical planning
    answer to patrolling. It is the cyclic fleet strategy's tour, and shorter than the nearest
    neighbour and 2-opt tour this baseline flew before (174 moves against 179 on Etna, 147 against
    150 on the Alps: docs/fleet.md)."""

    name = "tour"

    def _waypoints(self, env, distance, cells):
        return cells[closed_tour(distance[np.ix_(cells, cells)])]  # all reachable: one area


__all__ = ["GreedyPolicy", "LawnmowerPolicy", "PatrolPolicy", "RandomLegalWalk", "TourPolicy"]
