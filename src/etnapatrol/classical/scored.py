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

from ..problem.dynamics import PatrolDynamics
from .rollout import IdlenessPlanner, RolloutPlanner, _IdlenessScores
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
