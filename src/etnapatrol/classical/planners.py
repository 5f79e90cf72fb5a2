"""Relevance-first patrol planners: the classical answer a rescue team would fly (issue 13).

Both planners pick a target cell, fly to it along a shortest 8-connected path
(:func:`etnapatrol.classical.routing.routing`), and pick the next target when they arrive:

* :class:`RelevanceFirstPlanner` (``planner``): the unvisited cell of highest
  ``R_abs0 / distance**exponent``; once every cell has been visited, the same rule over every cell.
* :class:`RevisitAwarePlanner` (``planner-revisit``): the same until the area is covered, then the
  cell of highest *recovered* relevance ``R / distance**exponent``, with ``R = S * R_abs``
  (eq. 4.3) as the env holds it now: a cell just flown over has S = 0 and waits its turn.

Only metric cells reachable from the drone's cell are candidates, so a planner never aims at a
cell of another 8-connected part of the area, and every move it makes is the first move of a
shortest path: it never makes an illegal move. Ties go to the lowest cell index (row-major), so a
planner's flight is determined by its start cell.

The post-coverage rule of ``planner`` leans on the static R_abs0: on a map where two neighbouring
cells hold the highest interest it may settle into flying back and forth between them. The thesis'
T_eff rewards that (it lowers the mean wait of the cells it keeps visiting), which is why the
planners are to be read beside idleness, not on T_eff alone.
"""

from __future__ import annotations

import numpy as np

from .routing import routing


class RelevanceFirstPlanner:
    """Fly to the unvisited cell of highest ``R_abs0 / distance**exponent`` by a shortest path;
    once all are visited, to the cell of highest ``R_abs0 / distance**exponent`` among all.

    Args:
        exponent: how strongly distance discounts relevance (2: a cell twice as far needs four
            times the relevance to be chosen; 0: relevance alone).
    """

    name = "planner"

    def __init__(self, exponent: float = 2.0):
        if not exponent >= 0:
            raise ValueError(f"planner exponent={exponent!r}: use a number >= 0 (2 is the default)")
        self.exponent = float(exponent)
        self._target = -1

    def reset(self, env) -> None:
        self._distance, self._first_move = routing(env.patrol_map.grid)
        here = int(env.dynamics.positions[0])
        reachable = self._distance[here] >= 0
        self._candidates = env.dynamics.metric_mask & reachable
        self._relevance0 = env.dynamics.interest0
        self._visited = np.zeros(env.dynamics.n_cells, dtype=bool)
        self._visited[here] = True
        self._target = -1

    def _scores(self, env, here: int, covered: bool) -> np.ndarray:
        """The value of each candidate cell (higher is better); -inf for non-candidates."""
        relevance = self._relevance0 if covered else np.where(self._visited, -np.inf, self._relevance0)
        return self._discount(relevance, here)

    def _discount(self, relevance: np.ndarray, here: int) -> np.ndarray:
        distance = self._distance[here].astype(np.float64)
        ok = self._candidates & (distance > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            score = relevance / distance ** self.exponent
        return np.where(ok, score, -np.inf)

    def _choose(self, env, here: int) -> int:
        covered = bool(self._visited[self._candidates].all())
        scores = self._scores(env, here, covered)
        best = int(np.argmax(scores))  # the first maximum: the lowest cell index wins a tie
        return best if np.isfinite(scores[best]) else -1

    def act(self, obs, env, action_mask=None) -> int:
        here = int(env.dynamics.positions[0])
        self._visited[here] = True
        if self._target < 0 or self._target == here:
            self._target = self._choose(env, here)
        if self._target < 0:
            # No other cell reachable (a one-cell area): any legal move, if there is one.
            legal = np.flatnonzero(env.action_masks())
            return int(legal[0]) if legal.size else 0
        return int(self._first_move[here, self._target])


class RevisitAwarePlanner(RelevanceFirstPlanner):
    """:class:`RelevanceFirstPlanner` until every reachable cell is visited; then fly to the cell of
    highest recovered relevance ``R / distance**exponent`` (R = S * R_abs, eq. 4.3).

    R falls to 0 under the drone and recovers by delta a move (eq. 4.2), so the planner goes where
    relevance has come back the most rather than where it was highest at the start. Once visits have
    emptied R_abs everywhere (five visits a cell, thesis 4.2.1) R is 0 on every cell; the planner then
    falls back to ``S * R_abs0``, the recovery alone, so that it keeps patrolling.
    """

    name = "planner-revisit"

    def _scores(self, env, here: int, covered: bool) -> np.ndarray:
        if not covered:
            return super()._scores(env, here, covered)
        recovered = env.relative_interest().reshape(-1)
        scores = self._discount(recovered, here)
        if not (scores > 0).any():
            scores = self._discount(self._recovery(env) * self._relevance0, here)
        return scores

    @staticmethod
    def _recovery(env) -> np.ndarray:
        """S of every cell now (eq. 4.2), from the last visit times the env logs (a planner makes no
        illegal move, the only other event that resets S)."""
        d = env.dynamics
        log = d.visit_log()
        t = int(d.elapsed[0])
        last = log["last_visit"][0].reshape(-1)
        visited = log["visits"][0].reshape(-1) > 0
        s = np.minimum(d.params.s_reset + d.params.recovery_rate * (t - last), 1.0)
        return np.where(visited, s, 1.0)


__all__ = ["RelevanceFirstPlanner", "RevisitAwarePlanner"]
