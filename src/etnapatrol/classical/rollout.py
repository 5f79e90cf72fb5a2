"""An idleness planner, and rollout improvement over it on the real dynamics (issue 21).

The planners of :mod:`etnapatrol.classical.planners` chase relevance; the figure the patrol is
judged by is the weighted idleness (:mod:`etnapatrol.problem.metrics`): the mean over moves of
``sum_c w_c I_c(t) / sum_c w_c``. These two policies aim at it directly.

* :class:`IdlenessPlanner` (``planner-idleness``): at every move, fly toward the cell of highest
  ``w_c * I_c / d(here, c)**exponent`` by a shortest path, with ``I_c`` the metric's own idleness
  (moves since the last visit; the episode's length before the first). It keeps no target between
  moves: it reads the env's visit log only, so it flies a whole batch of simulated envs at once.
* :class:`RolloutPlanner` (``rollout``): rollout policy improvement (Bertsekas, Tsitsiklis and Wu
  1997; Tesauro and Galperin 1996) with the idleness planner as the base policy. At each move it
  copies the env's state into one simulated env per legal move, flies that move and then the base
  policy for ``horizon - 1`` moves, all in one batch of
  :class:`~etnapatrol.problem.dynamics.PatrolDynamics`, and flies the move whose rollout
  accumulates the least weighted idleness, ``sum_k sum_c w_c I_c(t + k)``. The simulator is the
  model; nothing is learned. The rollout is cut at the episode's end. Over the idleness planner
  the whole rollout is one compiled call (about 6 microseconds a simulated move of the batch;
  ``benchmarks/bench_planners.py``), as over the scored planners of
  :mod:`etnapatrol.classical.scored` (their own kernel); over another base rule, a loop of
  batched NumPy moves.
* :class:`MultiBaseRollout`: rollout over several base policies at once (Bertsekas, Tsitsiklis and
  Wu 1997's "superheuristic"): each first move is scored by the best of its base policies'
  rollouts, so it improves on whichever base continues best from each state.

Both only make the first moves of shortest paths (or legal first moves), so they never make an
illegal move; ties go to the lowest cell index or move. Neither draws a random number: a flight is
determined by its start cell.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..problem.dynamics import _LAST_VISIT, _POS, _T, _VISITS, N_ACTIONS, PatrolDynamics, _step_kernel
from .routing import routing

__all__ = ["IdlenessPlanner", "MultiBaseRollout", "RolloutPlanner"]


def _dynamics(env) -> PatrolDynamics:
    return env.unwrapped.dynamics if hasattr(env, "unwrapped") else env.dynamics


class _IdlenessScores:
    """The idleness planner's rule over every env of a :class:`PatrolDynamics` at once."""

    def __init__(self, dynamics: PatrolDynamics, exponent: float):
        distance, self.first_move = routing(dynamics.map.grid)
        self.weight = dynamics.weight
        distance = distance.astype(np.float64)
        target = (distance > 0) & dynamics.metric_mask[None, :] & (self.weight > 0)[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            # (N, N): row = the drone's cell; w_c / d**exponent, 0 where a cell is no target
            # (itself, unreachable, outside the metric, no relevance)
            self.weighted_discount = np.where(target, distance ** -float(exponent), 0.0) * self.weight[None, :]

    def scores(self, dynamics: PatrolDynamics) -> np.ndarray:
        """(B, N) each cell's score from each env's drone, ``w_c I_c / d**exponent``; 0 where no target."""
        return self.weighted_discount[dynamics.positions] * dynamics.idleness()

    def moves(self, dynamics: PatrolDynamics) -> np.ndarray:
        """(B,) the planner's move in each env: the first move toward its best cell; where no cell
        scores (nothing else reachable), the first legal move."""
        here = dynamics.positions
        scores = self.scores(dynamics)
        best = np.argmax(scores, axis=1)  # the first maximum: the lowest cell index wins a tie
        moves = self.first_move[here, best]
        stuck = scores[np.arange(len(here)), best] <= 0
        if stuck.any():
            legal = dynamics.legal_moves()[stuck]
            moves[stuck] = np.where(legal.any(axis=1), np.argmax(legal, axis=1), 0)
        return moves

    def cost(self, dynamics: PatrolDynamics) -> np.ndarray:
        """(B,) ``sum_c w_c I_c`` now: one move's term of the weighted idleness (times sum w),
        summed cell by cell in index order (``cumsum``, not a BLAS dot whose order depends on the
        machine), as the compiled rollout sums it: two moves whose rollouts tie go to the lower
        move on every machine and in both code paths."""
        return np.cumsum(dynamics.idleness() * self.weight, axis=1)[:, -1]

    def compiled_costs(self, sim: PatrolDynamics, legal: np.ndarray, steps: int) -> np.ndarray:
        """(8,) what :meth:`RolloutPlanner._move_costs_numpy` accumulates over this rule, in one
        compiled call (``_idleness_rollout_kernel``), from ``sim``'s envs (each a copy of one state)."""
        cost = np.zeros(N_ACTIONS)
        _idleness_rollout_kernel(steps, legal, self.weighted_discount, self.first_move, sim.neighbours,
                                 sim.params.max_steps, sim.cells_i, sim.cells_f, sim.env_i, sim.env_f,
                                 sim.interest0, sim.weight, sim.metric_mask, sim.n_metric, sim._p,
                                 sim.rewards, sim.illegal, cost)
        return cost


@njit(cache=True, inline="always")
def _move_toward(best, best_score, pos, first_move, neighbours):
    """The planners' move from ``pos``: the first move toward the best cell where it scores, else
    (nothing scores: nothing else reachable) the first legal move, else 0; shared by the kernels."""
    if best_score > 0:
        return first_move[pos, best]
    for a in range(neighbours.shape[1]):
        if neighbours[pos, a] >= 0:
            return a
    return 0


@njit(cache=True)
def _idleness_rollout_kernel(steps, legal, weighted_discount, first_move, neighbours, max_steps,
                             cells_i, cells_f, env_i, env_f, rabs0, weight, metric, n_metric, p,
                             rewards, illegal, cost):
    """The rollout of :class:`RolloutPlanner` over the idleness planner, all ``steps`` moves in one
    call: env ``b`` flies move ``b`` (only where ``legal[b]``), then the planner's move
    (:meth:`_IdlenessScores.moves`, its ties and its stuck rule included) for the rest, and ``cost``
    accumulates ``sum_c w_c I_c`` after every move. The same moves as the NumPy loop it replaces
    (``RolloutPlanner._move_costs_numpy``; a test holds them equal), without its per-move overhead."""
    n_envs, n_cells = env_i.shape[0], cells_i.shape[2]
    moves = np.arange(n_envs)
    for k in range(steps):
        if k:
            for b in range(n_envs):
                pos, t = env_i[b, _POS], env_i[b, _T]
                best, best_score = 0, -1.0
                for c in range(n_cells):
                    idle = t - cells_i[b, _LAST_VISIT, c] if cells_i[b, _VISITS, c] > 0 else max_steps
                    score = weighted_discount[pos, c] * idle
                    if score > best_score:
                        best, best_score = c, score
                moves[b] = _move_toward(best, best_score, pos, first_move, neighbours)
        _step_kernel(moves, legal, cells_i, cells_f, env_i, env_f, neighbours, rabs0, weight,
                     metric, n_metric, p, rewards, illegal)
        for b in range(n_envs):
            t = env_i[b, _T]
            total = 0.0
            for c in range(n_cells):
                idle = t - cells_i[b, _LAST_VISIT, c] if cells_i[b, _VISITS, c] > 0 else max_steps
                total += idle * weight[c]
            cost[b] += total


def _check_exponent(exponent) -> float:
    if isinstance(exponent, bool) or not isinstance(exponent, (int, float)) or not exponent >= 0:
        raise ValueError(f"exponent={exponent!r}: use a number >= 0 (1: a cell twice as far needs "
                         f"twice the weighted idleness to be chosen)")
    return float(exponent)


class IdlenessPlanner:
    """Fly toward the cell of highest ``w_c * I_c / d(here, c)**exponent``, re-chosen every move.

    Args:
        exponent: how strongly distance discounts a cell's weighted idleness (1 by default; 0:
            the most idle weighted cell wherever it is).
    """

    name = "planner-idleness"

    def __init__(self, exponent: float = 1.0):
        self.exponent = _check_exponent(exponent)
        self._rule: _IdlenessScores | None = None
        self._of = None

    def reset(self, env) -> None:
        dynamics = _dynamics(env)
        if self._of is not dynamics:
            self._rule, self._of = self._make_rule(dynamics), dynamics

    def _make_rule(self, dynamics: PatrolDynamics) -> _IdlenessScores:
        """The batched rule it flies (a subclass's scores: :mod:`etnapatrol.classical.scored`)."""
        return _IdlenessScores(dynamics, self.exponent)

    def act(self, obs, env, action_mask=None) -> int:
        return int(self._rule.moves(_dynamics(env))[0])


class RolloutPlanner:
    """Rollout improvement over :class:`IdlenessPlanner` on the env's own dynamics.

    Args:
        horizon: moves each rollout flies (its first move included); 1 is the one-step choice of
            the neighbour that leaves the least weighted idleness. Each move costs about
            ``horizon`` batched steps of 8 simulated envs. 100 by default, the shortest horizon of
            ``scripts/rollout_table.py`` that keeps kappa at 0.95 or more on Etna, the Alps and
            the unseen map (60 does not on the unseen map).
        exponent: the base planner's distance exponent.
    """

    name = "rollout"

    def __init__(self, horizon: int = 100, exponent: float = 1.0):
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"rollout horizon={horizon!r}: use a whole number of moves >= 1 "
                             f"(100 by default; each move simulates about that many batched steps)")
        self.horizon = int(horizon)
        self.exponent = _check_exponent(exponent)
        self._of = None

    def reset(self, env) -> None:
        dynamics = _dynamics(env)
        if self._of is not dynamics:
            self._sim = PatrolDynamics(dynamics.map, dynamics.params, N_ACTIONS, dynamics.relevance)
            self._rule = self._make_rule(dynamics)
            self._of = dynamics

    def _make_rule(self, dynamics: PatrolDynamics) -> _IdlenessScores:
        """The base policy's batched rule (a subclass's: :class:`etnapatrol.classical.scored.ScoredRollout`)."""
        return _IdlenessScores(dynamics, self.exponent)

    def move_costs(self, env) -> np.ndarray:
        """(8,) the weighted idleness (times sum w) each first move's rollout accumulates; inf for
        an illegal move. A base rule whose class defines its own ``compiled_costs`` (the idleness
        planner's, the scored planner's) flies the whole rollout in one compiled call; any other
        (a subclass that changes the scores) flies the batched NumPy loop."""
        compiled = type(self._rule).__dict__.get("compiled_costs")
        if compiled is None:
            return self._move_costs_numpy(env)
        base, sim = _dynamics(env), self._sim
        sim.broadcast_from(base)
        legal = sim.legal_moves()[0].copy()
        cost = compiled(self._rule, sim, legal, self._steps(base))
        return np.where(legal, cost, np.inf)

    def _steps(self, base: PatrolDynamics) -> int:
        """Moves a rollout flies from ``base``'s state: the horizon, cut at the episode's end (1 at least)."""
        return max(min(self.horizon, base.params.max_steps - int(base.elapsed[0])), 1)

    def _move_costs_numpy(self, env) -> np.ndarray:
        """:meth:`move_costs` as a loop of batched NumPy moves, for any base rule."""
        base, sim = _dynamics(env), self._sim
        sim.broadcast_from(base)
        legal = sim.legal_moves()[0].copy()
        cost = np.zeros(N_ACTIONS)
        moves = np.arange(N_ACTIONS)
        for k in range(self._steps(base)):
            if k:
                moves = self._rule.moves(sim)
            sim.step(moves, legal)
            cost += self._rule.cost(sim)
        return np.where(legal, cost, np.inf)

    def act(self, obs, env, action_mask=None) -> int:
        cost = self.move_costs(env)
        if action_mask is not None:
            cost = np.where(np.asarray(action_mask, dtype=bool), cost, np.inf)
        if not np.isfinite(cost).any():  # no legal move (a one-cell area)
            return 0
        return int(np.argmin(cost))


class MultiBaseRollout:
    """Rollout over several base policies: each first move costs the least of what the
    ``rollouts`` (each a :class:`RolloutPlanner`, with its own base and horizon) accumulate after
    it, and the cheapest move is flown. With one rollout it is that rollout, move for move; each
    move costs the sum of theirs.
    """

    def __init__(self, rollouts, name: str = "rollout-multi"):
        self.rollouts = list(rollouts)
        if not self.rollouts or not all(isinstance(r, RolloutPlanner) for r in self.rollouts):
            raise ValueError("MultiBaseRollout: give one or more RolloutPlanner (or ScoredRollout) "
                             "instances, one per base policy")
        self.name = name

    def reset(self, env) -> None:
        for rollout in self.rollouts:
            rollout.reset(env)

    def move_costs(self, env) -> np.ndarray:
        """(8,) each first move's least cost over the base policies; inf for an illegal move."""
        return np.min([rollout.move_costs(env) for rollout in self.rollouts], axis=0)

    act = RolloutPlanner.act
