"""A family of idleness planners scored by a few features of each cell (issue 21).

The idleness planner (:class:`~etnapatrol.classical.rollout.IdlenessPlanner`) flies toward the
cell of highest ``w_c I_c / d(here, c)``. :class:`ScoredPlanner` flies toward the cell of highest

    w_c**a_w * (I_c + a_arrive d) * d**-a_d * max(T - t - d, 1)**a_left * (1e-3 + N_c)**a_near

with ``d`` the moves from here to ``c`` on a shortest path, ``I_c`` the weighted idleness' own
idleness, ``T - t`` the moves left, and ``N_c = sum_c' exp(-d(c, c') / ell) w_c' I_c' / sum w``
the idle weight around ``c`` (length scale ``ell = exp(log_ell)`` moves). The coefficients
(:class:`Coefficients`) at :data:`HAND` are the idleness planner itself, move for move
(tests/test_scored.py); others come from policy search on the weighted idleness
(:mod:`etnapatrol.runs.policy_search`). Like the idleness planner it keeps no target between
moves and reads only the env's visit log, so a whole batch of envs flies at once; it only makes
first moves of shortest paths, and ties go to the lowest cell index.
"""

from __future__ import annotations

import math
from dataclasses import asdict, astuple, dataclass, fields

import numpy as np
from numba import njit

from ..problem.dynamics import _LAST_VISIT, _POS, _T, _VISITS, N_ACTIONS, PatrolDynamics, _step_kernel
from .rollout import IdlenessPlanner, RolloutPlanner, _IdlenessScores, _move_toward
from .routing import routing

__all__ = ["Coefficients", "HAND", "CellScores", "ScoredPlanner", "ScoredRollout"]


@dataclass(frozen=True)
class Coefficients:
    """The planner's coefficients (see the module's formula). Default: the idleness planner's."""

    weight: float = 1.0   # a_w: how much a cell's relevance w_c counts
    arrive: float = 0.0   # a_arrive: 0 scores the idleness now, 1 the idleness on arrival
    distance: float = 1.0  # a_d: how strongly distance discounts
    left: float = 0.0     # a_left: the moves left once there (a late, far cell is worth less)
    near: float = 0.0     # a_near: the idle weight around the cell
    log_ell: float = math.log(3.0)  # the length scale of "around", in log moves

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
                raise ValueError(f"coefficient {f.name}={value!r}: use a finite number")
        if self.arrive < 0:
            raise ValueError(f"coefficient arrive={self.arrive!r}: use a number >= 0 (I_c + arrive * d "
                             f"must stay positive)")

    @classmethod
    def from_vector(cls, vector) -> "Coefficients":
        return cls(*(float(v) for v in vector))

    def vector(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Coefficients":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown coefficients {unknown}: the planner's are {sorted(names)}")
        return cls(**{k: float(v) for k, v in data.items()})


#: The idleness planner's coefficients: ``w_c I_c / d``.
HAND = Coefficients()


class CellScores(_IdlenessScores):
    """The planner's rule over every env of a :class:`PatrolDynamics` at once: the idleness
    planner's move rule and rollout cost (``moves``, ``cost``) over these scores."""

    def __init__(self, dynamics: PatrolDynamics, coefficients: Coefficients = HAND):
        # the base's own table (w / d**exponent) is not built: ``static`` and ``scores`` replace it
        c = self.coefficients = coefficients
        distance, self.first_move = routing(dynamics.map.grid)
        self.weight = dynamics.weight
        self.horizon = float(dynamics.params.max_steps)
        d = distance.astype(np.float64)
        target = (d > 0) & dynamics.metric_mask[None, :] & (self.weight > 0)[None, :]
        self.distance = np.where(target, d, 1.0)
        # (N, N), row = the drone's cell: the factors that do not change, d**-a_d * w**a_w (in the
        # idleness planner's order of products, so that HAND flies it to the last bit); 0 where
        # no target
        relevance = np.where(self.weight > 0, self.weight, 1.0) ** c.weight
        self.static = np.where(target, self.distance ** -c.distance, 0.0) * relevance[None, :]
        self.kernel = None
        if c.near:
            reach = d >= 0
            # (N, N): exp(-d(c, c') / ell) w_c' / sum w, over the cells c' that count
            self.kernel = np.where(reach, np.exp(-np.where(reach, d, 0.0) / math.exp(c.log_ell)), 0.0)
            self.kernel *= (self.weight / max(self.weight.sum(), 1e-12))[None, :]

    def scores(self, dynamics: PatrolDynamics) -> np.ndarray:
        """(B, N) each cell's score (the module's formula) from each env's drone; 0 for a cell
        that is no target."""
        c = self.coefficients
        here = dynamics.positions
        idle = dynamics.idleness()
        s = self.static[here] * (idle + c.arrive * self.distance[here] if c.arrive else idle)
        if c.left:
            left = np.maximum(self.horizon - dynamics.elapsed[:, None] - self.distance[here], 1.0)
            s *= left ** c.left
        if self.kernel is not None:
            s *= (1e-3 + idle @ self.kernel.T) ** c.near
        return s

    def compiled_costs(self, sim: PatrolDynamics, legal: np.ndarray, steps: int) -> np.ndarray:
        """(8,) what the rollout's NumPy loop accumulates over this rule, in one compiled call
        (``_scored_rollout_kernel``): the same moves where no two cells' scores lie within a few
        units in the last place (the idle weight around a cell is kept up to date move by move, not
        summed again; tests/test_scored.py holds the two paths to the same costs and moves)."""
        return self._fly(sim, legal, steps, forced=True)

    def fly(self, dynamics: PatrolDynamics, steps: int) -> np.ndarray:
        """Fly the rule ``steps`` moves in every env of ``dynamics`` (in place), in one compiled
        call: the moves of ``steps`` calls of ``dynamics.step(self.moves(dynamics))``; returns (B,)
        ``sum_c w_c I_c`` summed over the moves (cell by cell in index order), the weighted
        idleness of the flight times ``steps * sum w``."""
        return self._fly(dynamics, np.ones(dynamics.num_envs, dtype=np.bool_), steps, forced=False)

    def _fly(self, sim: PatrolDynamics, legal: np.ndarray, steps: int, forced: bool) -> np.ndarray:
        c, cost = self.coefficients, np.zeros(sim.num_envs)
        kernel_t = np.ascontiguousarray(self.kernel.T) if self.kernel is not None else np.zeros((1, 1))
        _scored_rollout_kernel(int(steps), legal, forced, self.static, self.distance, float(c.arrive),
                               float(c.left), self.horizon, kernel_t,
                               float(c.near) if self.kernel is not None else 0.0, self.first_move,
                               sim.neighbours, sim.params.max_steps, sim.cells_i, sim.cells_f, sim.env_i,
                               sim.env_f, sim.interest0, sim.weight, sim.metric_mask, sim.n_metric, sim._p,
                               sim.rewards, sim.illegal, cost)
        return cost


@njit(cache=True)
def _idle(cells_i, b, c, t, max_steps):
    """Cell ``c``'s idleness in env ``b`` at step ``t``, as ``PatrolDynamics.idleness`` gives it."""
    return float(t - cells_i[b, _LAST_VISIT, c]) if cells_i[b, _VISITS, c] > 0 else float(max_steps)


@njit(cache=True)
def _scored_rollout_kernel(steps, legal, forced, static, distance, arrive, left, horizon, kernel_t, near,
                           first_move, neighbours, max_steps, cells_i, cells_f, env_i, env_f, rabs0,
                           weight, metric, n_metric, p, rewards, illegal, cost):
    """The rollout over :class:`CellScores`, all ``steps`` moves in one call: env ``b`` flies move
    ``b`` first where ``forced`` (only where ``legal[b]``), then the rule's move
    (:meth:`CellScores.scores` and the idleness planner's choice of a cell, ties and stuck rule
    included) for the rest (every move, without ``forced``: a flight of the rule); ``cost``
    accumulates ``sum_c w_c I_c`` after every move, in index order as the NumPy loop sums it.

    The idle weight around each cell, ``N = K @ I`` with ``kernel_t = K.T``, is summed once from
    each env's start and then kept up to date in O(N) a move rather than O(N^2): a move adds one to
    the idleness of every visited cell (``visited_k``, the sum of ``K``'s columns over them) and
    resets the cell flown to."""
    n_envs, n_cells = env_i.shape[0], cells_i.shape[2]
    moves = np.arange(n_envs)
    use_near = near != 0.0
    around = np.zeros((n_envs, n_cells))
    visited_k = np.zeros((n_envs, n_cells))
    if use_near:
        for b in range(n_envs):
            same = b > 0 and env_i[b, _T] == env_i[0, _T]
            for c in range(n_cells):
                if not same:
                    break
                same = (cells_i[b, _VISITS, c] > 0) == (cells_i[0, _VISITS, c] > 0) and \
                    cells_i[b, _LAST_VISIT, c] == cells_i[0, _LAST_VISIT, c]
            if same:  # a copy of env 0's state (``broadcast_from``): its sums
                around[b] = around[0]
                visited_k[b] = visited_k[0]
                continue
            t = env_i[b, _T]
            for c2 in range(n_cells):
                idle = _idle(cells_i, b, c2, t, max_steps)
                seen = cells_i[b, _VISITS, c2] > 0
                for c in range(n_cells):
                    around[b, c] += kernel_t[c2, c] * idle
                    if seen:
                        visited_k[b, c] += kernel_t[c2, c]
    target = np.empty(n_envs, dtype=np.int64)
    reset_by = np.zeros(n_envs)
    # the moves left once there, max(T - t - d, 1), are whole numbers: their power, looked up
    left_power = np.ones(int(horizon) + 2)
    if left != 0.0:
        for n in range(1, left_power.shape[0]):
            left_power[n] = float(n) ** left
    part = np.zeros(n_cells)  # a cell's score before the factor of the idle weight around it
    for k in range(steps):
        if k or not forced:
            for b in range(n_envs):
                pos, t = env_i[b, _POS], env_i[b, _T]
                best, best_score = 0, -1.0
                top, top_part, low, high = -1, 0.0, np.inf, -np.inf
                for c in range(n_cells):
                    st = static[pos, c]
                    score = 0.0
                    if st != 0.0:
                        idle = _idle(cells_i, b, c, t, max_steps)
                        score = st * (idle + arrive * distance[pos, c]) if arrive != 0.0 else st * idle
                        if left != 0.0:
                            score *= left_power[int(max(horizon - t - distance[pos, c], 1.0))]
                        if use_near:
                            low, high = min(low, around[b, c]), max(high, around[b, c])
                            if score > top_part:
                                top, top_part = c, score
                    part[c] = score
                    if not use_near and score > best_score:
                        best, best_score = c, score
                if use_near:
                    # the factor (1e-3 + N_c)**near at its largest over the cells: a cell whose
                    # part times it stays below the exact score of the cell of the largest part
                    # cannot be the best, and its power is not taken (the margin covers rounding)
                    bound = (1e-3 + (high if near > 0 else low)) ** near if top >= 0 else 0.0
                    floor = top_part * (1e-3 + around[b, top]) ** near if top >= 0 else 0.0
                    for c in range(n_cells):
                        score = part[c]
                        if score != 0.0:
                            if score * bound * (1.0 + 1e-9) < floor:
                                continue
                            score *= (1e-3 + around[b, c]) ** near
                        if score > best_score:
                            best, best_score = c, score
                moves[b] = _move_toward(best, best_score, pos, first_move, neighbours)
        if use_near:  # the cell each env flies to, and what its idleness drops by
            for b in range(n_envs):
                v = neighbours[env_i[b, _POS], moves[b]]
                target[b] = v
                if v >= 0:
                    seen = cells_i[b, _VISITS, v] > 0
                    reset_by[b] = _idle(cells_i, b, v, env_i[b, _T], max_steps) + 1.0 if seen else float(max_steps)
        _step_kernel(moves, legal, cells_i, cells_f, env_i, env_f, neighbours, rabs0, weight,
                     metric, n_metric, p, rewards, illegal)
        for b in range(n_envs):
            if use_near and legal[b]:
                v = target[b]
                for c in range(n_cells):
                    around[b, c] += visited_k[b, c]
                if v >= 0:
                    for c in range(n_cells):
                        around[b, c] -= kernel_t[v, c] * reset_by[b]
                    if cells_i[b, _VISITS, v] == 1:  # its first visit: now among the visited
                        for c in range(n_cells):
                            visited_k[b, c] += kernel_t[v, c]
            t = env_i[b, _T]
            total = 0.0
            for c in range(n_cells):
                total += _idle(cells_i, b, c, t, max_steps) * weight[c]
            cost[b] += total


class ScoredPlanner(IdlenessPlanner):
    """Fly toward the cell of highest score under ``coefficients`` (a :class:`Coefficients`, or a
    dict of them), re-chosen every move. ``name`` says where the coefficients came from."""

    def __init__(self, coefficients: Coefficients | dict = HAND, name: str = "planner-scored"):
        super().__init__()
        self.coefficients = _coefficients(coefficients)
        self.name = name

    def _make_rule(self, dynamics: PatrolDynamics) -> CellScores:
        return CellScores(dynamics, self.coefficients)


class ScoredRollout(RolloutPlanner):
    """Rollout improvement (:class:`~etnapatrol.classical.rollout.RolloutPlanner`) with the scored
    planner under ``coefficients`` as its base policy; at :data:`HAND`, the ``rollout`` itself."""

    def __init__(self, coefficients: Coefficients | dict = HAND, horizon: int = 100, name: str = "rollout-scored"):
        super().__init__(horizon=horizon)
        self.coefficients = _coefficients(coefficients)
        self.name = name

    def _make_rule(self, dynamics: PatrolDynamics) -> CellScores:
        return CellScores(dynamics, self.coefficients)


def _coefficients(coefficients) -> Coefficients:
    if isinstance(coefficients, dict):
        coefficients = Coefficients.from_dict(coefficients)
    if not isinstance(coefficients, Coefficients):
        raise TypeError(f"coefficients: a Coefficients or a dict of them, not {type(coefficients).__name__}")
    return coefficients
