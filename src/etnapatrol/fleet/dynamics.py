"""The patrol dynamics of a fleet: N drones on one map, sharing one S and one R_abs (issue 20).

:class:`FleetDynamics` is :class:`etnapatrol.problem.dynamics.PatrolDynamics` with several agents per
environment. It owns the same arrays (``cells_i``, ``cells_f`` of every env, its ``env_i`` and
``env_f``: time, the joint visit log and the running metric sums) and adds one row per drone
(cell, cell just left, illegal moves, steps in a shared cell). Its kernels are built from the
single env's own pieces, :func:`~etnapatrol.problem.dynamics._move_reward` (eq. 4.4),
:func:`~etnapatrol.problem.dynamics._log_visit` (eq. 4.6) and the lazy S of eq. 4.2, so the model is
written once; with one drone a fleet makes exactly the single env's arithmetic, in the same
order (the N = 1 identity of the tests).

A joint step is simultaneous: every drone's reward is read from R = S * R_abs as it was before
the step (as for the single drone), then the cells the drones enter are reset and decayed, and
logged as visits of the fleet. A cell that several drones enter in one step is one visit (one
decay, one entry in the visit log): kappa, T_eff and idleness are figures of the fleet's joint
visits. An illegal move leaves its drone in place, as for one drone.

The same-cell rule (``same_cell``, :data:`SAME_CELL_RULES`):

* ``"penalized"`` (default): drones may share a cell, and each drone that ends a step in a cell
  with another drone is paid ``-collision_penalty`` for that step instead of its move's reward
  (default: C_illegal, so a shared cell costs what a move off the map costs). This is the
  practice of the thesis' ancestor line: the Ypacarai multi-agent DDQN replaces a colliding
  vehicle's reward by its collision penalty. It is the default because it teaches a shared
  network to spread the drones out (two drones on one cell collect its relevance once) while it
  leaves the flight dynamics of the single env untouched: visits, metrics and the classical
  strategies do not depend on it, only the reward does. The learned fleet's preset does not fly
  under it: two drones in one cell see the same view, so one shared greedy network moves them
  alike and the penalty cannot part them (:mod:`etnapatrol.fleet.learning`).
* ``"allowed"``: drones may share a cell at no cost (the reward ignores the others).
* ``"illegal"``: a move into a cell another drone holds is an illegal move (the drone stays and
  is paid -C_illegal). Drones are resolved in order: drone k may not enter a cell that a drone
  j < k holds after its move, nor one that a drone j > k holds before its move; so no two drones
  ever share a cell (the starts are distinct).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit

from ..problem.dynamics import (
    N_ACTIONS, _INTEREST, _P_DELTA, _P_SCALE, _LAST_VISIT, _P_DECAY, _P_DECAY_LEFT, _P_FLOOR, _P_ILLEGAL, _P_S_RESET,
    _POS, _PREV, _S_ANCHOR, _T, _T_ANCHOR, _ILLEGAL, _VISITS, _ego_obs_kernel, _log_visit, _visit_at_reset,
    _move_reward, PatrolDynamics, PatrolParams,
)
from ..problem.maps import PatrolMap

__all__ = ["FleetDynamics", "SAME_CELL_RULES", "SameCellRule"]

SameCellRule = Literal["penalized", "allowed", "illegal"]
#: The same-cell rules, the default first (see the module docstring).
SAME_CELL_RULES = ("penalized", "allowed", "illegal")
_RULE_PENALIZED, _RULE_ALLOWED, _RULE_ILLEGAL = 0, 1, 2

# Per-drone integer state drones[b, k, field]:
_D_POS, _D_PREV, _D_ILLEGAL, _D_SHARED = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _blocked(drones, targets, b, k, target):
    """Whether ``target`` is held by another drone (the ``illegal`` rule): a drone j < k where it
    is after its move, a drone j > k where it is before its move."""
    for j in range(drones.shape[1]):
        if j == k:
            continue
        held = drones[b, j, _D_POS]
        if j < k and targets[b, j] >= 0:
            held = targets[b, j]
        if held == target:
            return True
    return False


@njit(cache=True)
def _place_kernel(envs, starts, cells_i, cells_f, env_i, env_f, drones, rabs0, weight, metric,
                  n_metric, p):
    """After ``_reset_kernel`` placed drone 0: the other drones on their start cells, each a
    visit at t = 0 (S = s_reset, one decay) unless a drone already starts there."""
    for i in range(envs.shape[0]):
        b = envs[i]
        for k in range(starts.shape[1]):
            s = starts[i, k]
            drones[b, k, _D_POS] = s
            drones[b, k, _D_PREV] = -1
            drones[b, k, _D_ILLEGAL] = 0
            drones[b, k, _D_SHARED] = 0
            if k == 0 or cells_i[b, _VISITS, s] > 0:
                continue
            _visit_at_reset(cells_i, cells_f, env_i, env_f, b, s, rabs0, weight, metric, n_metric, p)


@njit(cache=True)
def _fleet_step_kernel(actions, active, cells_i, cells_f, env_i, env_f, drones, neighbours, rabs0,
                       weight, metric, n_metric, p, rule, collision_penalty, targets, rewards, illegal):
    """One simultaneous move of every drone in every active env (SPEC §2 steps 1 to 3 for each
    drone, then the same-cell rule). Writes rewards and illegal flags, (B, D)."""
    n_drones = actions.shape[1]
    for b in range(actions.shape[0]):
        if not active[b]:
            continue
        t = env_i[b, _T] + 1
        env_i[b, _T] = t
        # 1. Targets and rewards, every one read from the state before this step.
        for k in range(n_drones):
            pos = drones[b, k, _D_POS]
            target = neighbours[pos, actions[b, k]]
            if target >= 0 and rule == _RULE_ILLEGAL and _blocked(drones, targets, b, k, target):
                target = -1
            targets[b, k] = target
            if target < 0:
                rewards[b, k] = -p[_P_ILLEGAL]
                illegal[b, k] = True
                drones[b, k, _D_ILLEGAL] += 1
                env_i[b, _ILLEGAL] += 1
            else:
                illegal[b, k] = False
                env_i[b, _PREV] = drones[b, k, _D_PREV]  # the backtrack rule reads the drone's own last cell
                rewards[b, k] = _move_reward(cells_i, cells_f, env_i, weight, b, pos, target, t, p)
        # 2. Updates: S resets under every drone; each cell entered decays and is logged once.
        for k in range(n_drones):
            pos = drones[b, k, _D_POS]
            target = targets[b, k]
            if target < 0:
                cells_f[b, _S_ANCHOR, pos] = p[_P_S_RESET]
                cells_i[b, _T_ANCHOR, pos] = t
                continue
            first = cells_i[b, _LAST_VISIT, target] != t  # no drone entered it earlier in this step
            cells_f[b, _S_ANCHOR, target] = p[_P_S_RESET]
            cells_i[b, _T_ANCHOR, target] = t
            decayed = -1
            if p[_P_DECAY_LEFT] > 0:
                decayed = pos
                for j in range(k):  # the cell left decays once, however many drones left it
                    if targets[b, j] >= 0 and drones[b, j, _D_PREV] == pos:
                        decayed = -1
            elif first:
                decayed = target
            if decayed >= 0:
                interest = cells_f[b, _INTEREST, decayed] - p[_P_DECAY] * rabs0[decayed]
                cells_f[b, _INTEREST, decayed] = max(interest, 0.0) if p[_P_FLOOR] > 0 else interest
            if first:
                _log_visit(cells_i, env_i, env_f, b, target, t, rabs0, weight, metric, n_metric)
            drones[b, k, _D_PREV] = pos
            drones[b, k, _D_POS] = target
        # 3. The same-cell rule's penalty.
        if rule == _RULE_PENALIZED:
            for k in range(n_drones):
                for j in range(n_drones):
                    if j != k and drones[b, j, _D_POS] == drones[b, k, _D_POS]:
                        rewards[b, k] = -collision_penalty
                        drones[b, k, _D_SHARED] += 1
                        break
        # The single env's agent fields hold drone 0 (the kernels of etnapatrol.dynamics read them).
        env_i[b, _POS] = drones[b, 0, _D_POS]
        env_i[b, _PREV] = drones[b, 0, _D_PREV]


@njit(cache=True)
def _others_obs_kernel(drones, height, width, out):
    """out (B, D, 2H-1, 2W-1): the other drones' cells in drone k's centred view (1 where one or
    more other drones are)."""
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[b, k] = 0.0
            pos = drones[b, k, _D_POS]
            row0 = height - 1 - pos // width
            col0 = width - 1 - pos % width
            for j in range(drones.shape[1]):
                if j != k:
                    other = drones[b, j, _D_POS]
                    out[b, k, row0 + other // width, col0 + other % width] = 1.0


@njit(cache=True)
def _fleet_legal_kernel(drones, neighbours, block_held, out):
    """out (B, D, 8): legal moves of every drone (with ``block_held``, also not into a cell
    another drone holds now: the ``illegal`` rule)."""
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            pos = drones[b, k, _D_POS]
            for a in range(neighbours.shape[1]):
                target = neighbours[pos, a]
                ok = target >= 0
                if ok and block_held:
                    for j in range(drones.shape[1]):
                        if j != k and drones[b, j, _D_POS] == target:
                            ok = False
                out[b, k, a] = ok


class FleetDynamics(PatrolDynamics):
    """Batched state and dynamics of ``num_envs`` fleet episodes of ``n_drones`` drones each.

    Everything per cell and per env is :class:`PatrolDynamics`' (``relative_interest``,
    ``interest``, ``visit_counts``, ``running_metrics`` and ``visit_log`` describe the fleet's
    joint visits); per drone: :attr:`positions` (B, D), :attr:`drone_illegal_moves`,
    :attr:`drone_shared_steps`, and :meth:`step` takes actions (B, D) and returns rewards and
    illegal flags (B, D).

    Args:
        patrol_map, params, num_envs, relevance: as for :class:`PatrolDynamics`.
        n_drones: drones per env (>= 1).
        same_cell: the same-cell rule (module docstring): ``"penalized"``, ``"allowed"`` or
            ``"illegal"``.
        collision_penalty: what a drone in a shared cell is paid, negated, under
            ``"penalized"``; None = ``params.illegal_penalty`` (C_illegal, eq. 4.4).
    """

    def __init__(self, patrol_map: PatrolMap, params: PatrolParams, n_drones: int, num_envs: int = 1,
                 relevance: str = "interest", same_cell: SameCellRule = "penalized",
                 collision_penalty: float | None = None):
        super().__init__(patrol_map, params, num_envs, relevance)
        if same_cell not in SAME_CELL_RULES:
            raise ValueError(f"unknown same_cell rule {same_cell!r}: choose one of {', '.join(SAME_CELL_RULES)}")
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
            raise ValueError(f"n_drones={n_drones!r}: a fleet needs a whole number of drones >= 1")
        if collision_penalty is not None and not collision_penalty >= 0:
            raise ValueError(f"collision_penalty={collision_penalty!r}: it is the size of a penalty; "
                             f"use a value >= 0 (or None for C_illegal)")
        self.n_drones = int(n_drones)
        self.same_cell = same_cell
        self.collision_penalty = float(params.illegal_penalty if collision_penalty is None else collision_penalty)
        self._rule = SAME_CELL_RULES.index(same_cell)
        B, D = self.num_envs, self.n_drones
        self.drones = np.zeros((B, D, 4), dtype=np.int64)
        self.rewards = np.zeros((B, D), dtype=np.float64)
        self.illegal = np.zeros((B, D), dtype=np.bool_)
        self._targets = np.zeros((B, D), dtype=np.int64)

    # -- dynamics ---------------------------------------------------------------------------
    def reset(self, envs: np.ndarray, starts: np.ndarray) -> None:
        """Reset the envs listed in ``envs``; ``starts`` (len(envs), D) holds each drone's flat cell."""
        envs = np.asarray(envs, dtype=np.int64)
        starts = np.asarray(starts, dtype=np.int64).reshape(len(envs), self.n_drones)
        super().reset(envs, np.ascontiguousarray(starts[:, 0]))
        _place_kernel(envs, starts, self.cells_i, self.cells_f, self.env_i, self.env_f, self.drones,
                      self.interest0, self.weight, self.metric_mask, self.n_metric, self._p)

    def step(self, actions: np.ndarray, active: np.ndarray | None = None):
        """Move every drone of every active env; returns (rewards, illegal), (B, D), reused in place."""
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs, self.n_drones)
        _fleet_step_kernel(actions, self._all if active is None else active, self.cells_i, self.cells_f,
                           self.env_i, self.env_f, self.drones, self.neighbours, self.interest0, self.weight,
                           self.metric_mask, self.n_metric, self._p, self._rule, self.collision_penalty,
                           self._targets, self.rewards, self.illegal)
        return self.rewards, self.illegal

    # -- views ------------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """Flat cells of every drone, (B, D)."""
        return self.drones[:, :, _D_POS]

    @property
    def drone_illegal_moves(self) -> np.ndarray:
        """Illegal moves of each drone this episode, (B, D) (the env's ``illegal_moves`` is their sum)."""
        return self.drones[:, :, _D_ILLEGAL]

    @property
    def drone_shared_steps(self) -> np.ndarray:
        """Steps each drone ended in a cell with another drone, (B, D) (counted under ``penalized``)."""
        return self.drones[:, :, _D_SHARED]

    def observation_shape(self, kind: str = "ego") -> tuple[int, ...]:
        """(6, 2H-1, 2W-1): the single env's ``ego`` view and the other drones' cells."""
        if kind != "ego":
            raise ValueError(f"a fleet observes the drone-centred view only: use obs='ego', not {kind!r}")
        channels, height, width = super().observation_shape("ego")
        return (channels + 1, height, width)

    def observe(self, kind: str, out: np.ndarray) -> np.ndarray:
        """Write every drone's observation into ``out`` (B, D, 6, 2H-1, 2W-1)."""
        shape = self.observation_shape(kind)
        delta, scale = self._p[_P_DELTA], self._p[_P_SCALE]
        for k in range(self.n_drones):
            # The ego kernel draws the view around env_i's agent cell: drone k's, for a moment.
            self.env_i[:, _POS] = self.drones[:, k, _D_POS]
            _ego_obs_kernel(self.cells_i, self.cells_f, self.env_i, self.flyable, self.height, self.width,
                            delta, scale, float(self.params.max_steps), out[:, k, :shape[0] - 1])
        self.env_i[:, _POS] = self.drones[:, 0, _D_POS]
        _others_obs_kernel(self.drones, self.height, self.width, out[:, :, shape[0] - 1])
        return out

    def legal_moves(self) -> np.ndarray:
        """Boolean (B, D, 8): each drone's legal moves (under ``illegal``, not into another drone's cell)."""
        out = np.empty((self.num_envs, self.n_drones, N_ACTIONS), dtype=np.bool_)
        _fleet_legal_kernel(self.drones, self.neighbours, self._rule == _RULE_ILLEGAL, out)
        return out

    def preview_rewards(self) -> np.ndarray:
        """(B, D, 8): the reward each drone's moves would get now, each drone alone (the others
        standing still and the same-cell rule aside); the state is unchanged."""
        out = np.empty((self.num_envs, self.n_drones, N_ACTIONS), dtype=np.float64)
        for k in range(self.n_drones):
            self.env_i[:, _POS] = self.drones[:, k, _D_POS]
            self.env_i[:, _PREV] = self.drones[:, k, _D_PREV]
            out[:, k] = super().preview_rewards()
        self.env_i[:, _POS] = self.drones[:, 0, _D_POS]
        self.env_i[:, _PREV] = self.drones[:, 0, _D_PREV]
        return out
