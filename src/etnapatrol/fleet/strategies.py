"""The classical fleet strategies of the multi-agent patrolling literature (issue 20).

A fleet policy follows the single policies' interface, one action a drone::

    policy.reset(env)                     # after env.reset(), before the first move
    actions = policy.act(observations, env)   # int (N,), drone k's move at index k

* :class:`CyclicFleet` (``cyclic``): every drone on one shortest closed tour of the area
  (OR-Tools, :func:`etnapatrol.classical.tours.closed_tour`), spaced evenly along it. On one
  cycle it is near-optimal for the worst idleness (Chevaleyre 2004): a cell waits L / N moves.
* :class:`PartitionFleet` (``partition``): the area split into N regions of balanced routes
  (:func:`~etnapatrol.classical.tours.balanced_regions`), each drone flying a shortest closed
  tour of its own region.
* :class:`ReservationPlanner` (``planner``): the relevance-first planner of
  :mod:`etnapatrol.planners` (``planner-revisit``: unvisited cells by R_abs0 / distance^2, then
  recovered relevance R / distance^2) for every drone, with reservations: a drone takes the best
  target that no other drone has claimed, and drops its target when another drone visits it first.
* :class:`GreedyFleet` (``greedy``) and :class:`RandomFleet` (``random``): each drone the
  single env's one-step greedy move or a random legal move, as if alone.

Every strategy plans over the metric cells the drones' area reaches (an 8-connected part: see
:mod:`etnapatrol.maps`, "Reachability") and moves along shortest paths, so the routed ones never
move illegally. Drones that do not start on their route first fly to it: the cyclic strategy
chooses where each drone joins the tour, and which slot it takes, so that the spacing is even
once all have joined (with the least wait for the last to join).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..classical.baselines import _SeededPolicy
from ..classical.routing import routing
from ..problem.dynamics import _LAST_VISIT
from ..classical.planners import RevisitAwarePlanner
from ..classical.tours import balanced_regions, closed_tour, walk

__all__ = ["FLEET_STRATEGIES", "CyclicFleet", "FleetPolicy", "GreedyFleet", "PartitionFleet",
           "RandomFleet", "ReservationPlanner", "make_fleet_strategy"]


@runtime_checkable
class FleetPolicy(Protocol):
    """What :func:`etnapatrol.fleet.evaluation.evaluate_fleet` needs of a fleet policy."""

    name: str

    def reset(self, env) -> None: ...

    def act(self, observations, env) -> np.ndarray: ...


def _area_cells(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance, first_move, cells): the routing tables and the metric cells the drones reach."""
    distance, first_move = routing(env.patrol_map.grid)
    here = env.dynamics.positions[0]
    reachable = (distance[here] >= 0).all(axis=0)
    cells = np.flatnonzero(env.dynamics.metric_mask & reachable)
    if cells.size == 0:  # an area of transit cells only: its flyable cells
        cells = np.flatnonzero(reachable)
    return distance, first_move, cells


class _Follower:
    """Flies a closed walk of cells: to ``walk[index]`` by a shortest path, then on round it."""

    def __init__(self, cells: np.ndarray, index: int):
        self.cells, self.index = cells, int(index)

    def move(self, here: int, first_move: np.ndarray, legal: np.ndarray) -> int:
        if self.cells[self.index] == here:
            self.index = (self.index + 1) % len(self.cells)
        move = first_move[here, self.cells[self.index]]
        if move < 0:  # a one-cell walk: step off and back
            return int(np.flatnonzero(legal)[0]) if legal.any() else 0
        return int(move)


class _RoutedFleet:
    """A fleet whose drones follow closed walks (:class:`_Follower`); subclasses place them."""

    name = "routed"

    def __init__(self):
        self._plans: dict = {}

    def _followers(self, env, distance, first_move, cells) -> list[_Follower]:
        raise NotImplementedError

    def reset(self, env) -> None:
        distance, self._first_move, cells = _area_cells(env)
        self._followers_now = self._followers(env, distance, self._first_move, cells)

    def act(self, observations, env) -> np.ndarray:
        legal = env.action_masks()
        return np.array([f.move(int(here), self._first_move, legal[k])
                         for k, (f, here) in enumerate(zip(self._followers_now, env.dynamics.positions[0]))],
                        dtype=np.int64)

    def _plan(self, key, make):
        """One plan per map, area and fleet size (the OR-Tools solve is the costly part)."""
        if key not in self._plans:
            self._plans[key] = make()
        return self._plans[key]


def _tour_walk(cells: np.ndarray, distance: np.ndarray, first_move: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    tour = closed_tour(distance[np.ix_(cells, cells)])
    return walk(cells[tour], first_move, neighbours)


class CyclicFleet(_RoutedFleet):
    """Every drone on one shortest closed tour, evenly spaced (Chevaleyre 2004's cyclic strategy).

    The tour is OR-Tools' (:func:`~etnapatrol.classical.tours.closed_tour`), expanded into the walk
    of L cells a drone flies round. Drone k joins it at walk index j after d moves of approach, so
    it runs at phase j - d (mod L); the slots are ``phase0 + round(i L / N)``. Over every phase0,
    the drones are assigned to slots and joins (Hungarian method) so that the spacing is exact
    where it can be (a phase off by one costs as much as L moves of approach), with the shortest
    approaches.
    """

    name = "cyclic"

    def _followers(self, env, distance, first_move, cells):
        d = env.dynamics
        key = (env.patrol_map.grid.tobytes(), d.metric_mask.tobytes(), int(cells[0]))
        cycle = self._plan(key, lambda: _tour_walk(cells, distance, first_move, d.neighbours))
        starts = d.positions[0]
        n, length = len(starts), len(cycle)
        approach = distance[np.ix_(starts, cycle)].astype(np.float64)  # (N, L): moves to each walk cell
        phase = (np.arange(length)[None, :] - approach) % length  # phase when joining there
        # cost[k, e, j]: joining at j for the phase e; off-phase joins cost L a step of phase error
        e = np.arange(length)[:, None]
        gap = np.abs(phase[:, None, :] - e[None])
        off = np.minimum(gap, length - gap)
        cost = approach[:, None, :] + length * off  # (N, L, L)
        best_join = cost.argmin(axis=2)  # (N, L): the best join for drone k at phase e
        best_cost = np.take_along_axis(cost, best_join[:, :, None], axis=2)[:, :, 0]
        slots = np.round(np.arange(n) * length / n).astype(np.int64)
        best = None
        for phase0 in range(length):
            targets = (phase0 + slots) % length
            c = best_cost[:, targets]  # (drone, slot)
            rows, cols = linear_sum_assignment(c)
            score = (c[rows, cols].max(), c[rows, cols].sum())
            if best is None or score < best[0]:
                best = (score, targets[cols])
        joins = [int(best_join[k, best[1][k]]) for k in range(n)]
        return [_Follower(cycle, j) for j in joins]


class PartitionFleet(_RoutedFleet):
    """Each drone patrols a region of its own: the area split into N regions of balanced routes
    (:func:`~etnapatrol.classical.tours.balanced_regions`), each flown as a shortest closed tour.
    Drones are assigned to regions by the least total approach (Hungarian method) and join their
    region's tour at its nearest cell."""

    name = "partition"

    def _followers(self, env, distance, first_move, cells):
        d = env.dynamics
        starts = d.positions[0]
        n = len(starts)
        key = (env.patrol_map.grid.tobytes(), d.metric_mask.tobytes(), int(cells[0]), n)

        def plan():
            regions = balanced_regions(distance[np.ix_(cells, cells)], n)
            return [_tour_walk(cells[r], distance, first_move, d.neighbours) for r in regions]

        walks = self._plan(key, plan)
        approach = np.array([[distance[s, w].min() for w in walks] for s in starts], dtype=np.float64)
        rows, cols = linear_sum_assignment(approach)
        followers = [None] * n
        for k, r in zip(rows, cols):
            w = walks[r]
            followers[k] = _Follower(w, int(np.argmin(distance[starts[k], w])))
        return followers


class _DroneView:
    """What a single planner reads of its env, for drone k of a fleet (shared S, R, visit log)."""

    def __init__(self, env, k: int):
        self._env, self.k = env, k
        self.patrol_map = env.patrol_map
        self.dynamics = _DroneDynamics(env.dynamics, k)

    def relative_interest(self) -> np.ndarray:
        return self._env.relative_interest()

    def action_masks(self) -> np.ndarray:
        return self._env.action_masks()[self.k]


class _DroneDynamics:
    def __init__(self, dynamics, k: int):
        self._d, self._k = dynamics, k

    @property
    def positions(self) -> np.ndarray:
        return self._d.positions[:, self._k]

    def __getattr__(self, name):
        return getattr(self._d, name)


class ReservationPlanner:
    """The relevance-first planner with reservations: drone k flies to the cell of highest
    R_abs0 / distance^2 among the cells no drone has visited and no other drone has claimed; once
    the fleet has visited every cell, to the cell of highest recovered relevance R / distance^2
    (``planner-revisit``'s rule, on the fleet's shared R) no other drone has claimed. A drone
    re-plans on arrival, and when another drone visits its target first.

    Args:
        exponent: how strongly distance discounts relevance (as :class:`~etnapatrol.planners.RelevanceFirstPlanner`).
    """

    name = "planner"

    def __init__(self, exponent: float = 2.0):
        RevisitAwarePlanner(exponent)  # checks the exponent
        self.exponent = float(exponent)

    def reset(self, env) -> None:
        n = env.n_drones
        self._views = [_DroneView(env, k) for k in range(n)]
        self._planners = [RevisitAwarePlanner(self.exponent) for _ in range(n)]
        for planner, view in zip(self._planners, self._views):
            planner.reset(view)
        self._visited = np.zeros(env.dynamics.n_cells, dtype=bool)
        self._visited[env.dynamics.positions[0]] = True
        for planner in self._planners:
            planner._visited = self._visited  # the fleet's joint visits
        self._candidates = self._planners[0]._candidates
        self._first_move = self._planners[0]._first_move
        self._targets = np.full(n, -1, dtype=np.int64)
        self._chosen_at = np.zeros(n, dtype=np.int64)

    def act(self, observations, env) -> np.ndarray:
        d = env.dynamics
        here_all = d.positions[0]
        self._visited[here_all] = True
        t = int(d.elapsed[0])
        last_visit = d.cells_i[0, _LAST_VISIT]  # the joint visit log's last visit of every cell
        legal = env.action_masks()
        actions = np.zeros(len(here_all), dtype=np.int64)
        for k, here in enumerate(here_all):
            here = int(here)
            target = self._targets[k]
            if target < 0 or target == here or last_visit[target] > self._chosen_at[k]:
                covered = bool(self._visited[self._candidates].all())
                scores = self._planners[k]._scores(self._views[k], here, covered)
                others = np.delete(self._targets, k)
                scores[others[others >= 0]] = -np.inf
                best = int(np.argmax(scores))
                target = best if np.isfinite(scores[best]) else -1
                self._targets[k], self._chosen_at[k] = target, t
            if target < 0:
                actions[k] = int(np.flatnonzero(legal[k])[0]) if legal[k].any() else 0
            else:
                actions[k] = int(self._first_move[here, target])
        return actions


class GreedyFleet(_SeededPolicy):
    """Each drone the legal move of highest immediate reward as if alone (ties at random)."""

    name = "greedy"

    def act(self, observations, env) -> np.ndarray:
        rewards = np.where(env.action_masks(), env.preview_rewards(), -np.inf)
        return np.array([int(self._rng.choice(np.flatnonzero(row == row.max()))) for row in rewards], dtype=np.int64)


class RandomFleet(_SeededPolicy):
    """Each drone a uniformly random legal move."""

    name = "random"

    def act(self, observations, env) -> np.ndarray:
        return np.array([int(self._rng.choice(np.flatnonzero(row))) if row.any() else 0
                         for row in env.action_masks()], dtype=np.int64)


FLEET_STRATEGIES = {cls.name: cls for cls in (CyclicFleet, PartitionFleet, ReservationPlanner, GreedyFleet,
                                              RandomFleet)}


def make_fleet_strategy(name: str, **kwargs) -> FleetPolicy:
    """A classical fleet strategy by name: ``cyclic``, ``partition``, ``planner``, ``greedy`` or ``random``."""
    if name not in FLEET_STRATEGIES:
        raise ValueError(f"unknown fleet strategy {name!r}: choose one of {', '.join(FLEET_STRATEGIES)}")
    return FLEET_STRATEGIES[name](**kwargs)
