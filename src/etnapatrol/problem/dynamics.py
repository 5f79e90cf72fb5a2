"""The patrol dynamics of thesis chapter 4 (SPEC §2), written once over a batch of environments.

State of one environment (thesis 4.2.1):

* the agent cell ``p`` and the cell it just left,
* the recovery matrix ``S`` in [0, 1] (eq. 4.2),
* the current absolute interest ``R_abs`` and the original ``R_abs0``,
* the visit log: visit counts, last visit time, longest wait, from which the metrics of
  thesis 4.3 follow (see :mod:`etnapatrol.problem.metrics`).

``S`` is stored lazily: each cell keeps the value it was last set to and the step at which that
happened, so that ``S(t) = min(S_anchor + delta * (t - t_anchor), 1)``. This is exactly eq. 4.2
(recover by ``delta`` everywhere, reset under the agent) without touching every cell on every step.

Every array is batched: per-cell state has shape ``(B, fields, N)`` with ``N = H * W`` cells in
row-major order, per-env state ``(B, fields)``. The kernels below loop over the batch and the
affected cells only, compiled by numba; :class:`PatrolDynamics` owns the arrays. The single
Gymnasium env is this code with a batch of one (see :mod:`etnapatrol.problem.env`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numba import njit

from .maps import PatrolMap

# Actions 0..7 = N, NE, E, SE, S, SW, W, NW; rows grow southwards (thesis Fig. 4.2).
ACTION_NAMES = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
ACTION_DELTAS = np.array(
    [(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)], dtype=np.int64
)
N_ACTIONS = 8


def _mirror_permutation(row_sign: int, col_sign: int) -> np.ndarray:
    deltas = [tuple(d) for d in ACTION_DELTAS.tolist()]
    return np.array([deltas.index((row_sign * dr, col_sign * dc)) for dr, dc in deltas], dtype=np.int64)


#: The mirror symmetries of the grid world: (image axes to flip, the action each action becomes).
#: Mirroring a map mirrors every transition on it, so (flip(s), perm[a], r, flip(s')) is a
#: transition of the mirrored map (used by ``DQNConfig.augment="mirrors"``).
MIRRORS = (
    ((-1,), _mirror_permutation(1, -1)),      # left-right: E <-> W, NE <-> NW, SE <-> SW
    ((-2,), _mirror_permutation(-1, 1)),      # up-down: N <-> S, NE <-> SE, NW <-> SW
    ((-2, -1), _mirror_permutation(-1, -1)),  # both: a half turn
)
#: The ancestor's reward at a zero gradient: r = (5.505 / 255) (dR - 255) + 5 at dR = 0 (SPEC §2).
ANCESTOR_ZERO_REWARD = 5.0 - 5.505
RUNNING_METRICS = ("kappa", "t_mean", "t_eff", "coverage", "illegal_moves")


@dataclass(frozen=True)
class PatrolParams:
    """Parameters of the patrol dynamics and reward (SPEC §2; thesis 4.2, Table 4.1).

    Defaults are the thesis values; ``PatrolParams.preset("ancestor")`` gives the values of the
    public 2020 ancestor of the thesis code for cross-checking.
    """

    max_steps: int = 300
    """Moves per episode: the battery (thesis Table 4.2). ``truncated`` is set after this many."""
    start: Literal["random", "takeoff"] = "random"
    """Start cell: uniformly random flyable cell (seeded by ``reset(seed=...)``) or the map's take-off cell."""
    recovery_rate: float = 0.05
    """delta in eq. 4.2: S recovers by this much per move everywhere (full recovery in 1/delta moves)."""
    s_reset: float = 0.0
    """Value S takes under the agent (0 in eq. 4.2; 0.1 in the ancestor)."""
    visit_decay: float = 0.2
    """Share of R_abs0 removed from R_abs by each visit (thesis 4.2.1: five visits empty a cell)."""
    decay_floor: bool = True
    """Floor R_abs at 0 (the ancestor lets it go negative)."""
    decay_cell: Literal["entered", "left"] = "entered"
    """Which cell a legal move decays: the cell entered (thesis) or the cell left (ancestor)."""
    r_max: float = 1.0
    """Reward of the largest interest gradient (an unvisited cell of interest 255; thesis 4.2.1)."""
    r_min: float = -0.5
    """Lowest reward of a legal move: a zero or negative gradient and moving back to the cell just
    left (Table 4.1)."""
    zero_reward: float | None = None
    """Reward of a zero gradient (of an empty cell under ``reward="relevance"``); None = ``r_min``
    (thesis 4.2.1: 0 -> -0.5). The reward is the line through (0, zero_reward) and
    (interest_scale, r_max), clipped to [r_min, r_max]; the ancestor's law,
    r = (5.505 / 255) (dR - 255) + 5 clipped to [-6, 5], is ``zero_reward=-0.505``."""
    reward: Literal["gradient", "relevance", "idleness"] = "gradient"
    """What the reward line is read at: "gradient" = R(p') - R(p), the thesis' law (eqs. 4.3-4.4);
    "relevance" = R(p'), the relevance the move collects. With the thesis' s_reset = 0 the two are
    the same law: the drone's own cell was reset when it arrived, so R(p) is 0 at every move (a
    finding, tested). They differ where s_reset > 0 (the ancestor's 0.1). "idleness" (beyond the
    thesis; issue 21) = the drop in weighted idleness the visit causes, as a share of the
    largest: w(p') * min(I(p') / idleness_horizon, 1), with w = R_abs0 / max(R_abs0) and I the
    moves since p' was last visited (the horizon before its first visit), the weights and
    idleness of ``weighted_idleness`` (etnapatrol.problem.metrics). The line then runs through
    (0, zero_reward) and (1, r_max); S and the visit decay do not enter it."""
    idleness_horizon: float | None = None
    """``reward="idleness"``: the idleness (moves since the last visit) at which a visit earns the
    cell's full weight; None = the number of cells counted in the metrics, the period of a tour
    that visits each once (174 on Etna, whose shortest tour is 174 moves), where the relevance law
    saturates after 1 / recovery_rate = 20 moves."""
    illegal_penalty: float = 5.0
    """C_illegal in eq. 4.4: an illegal move is rewarded -C_illegal (five times a new cell, thesis 4.2)."""
    first_visit_reward: Literal["gradient", "max"] = "gradient"
    """"gradient": a first visit is rewarded by eq. 4.4 like any move; "max": r_max for any first visit (literal Table 4.1)."""
    backtrack_reward: Literal["min", "gradient"] = "min"
    """"min": moving back to the cell just left gives r_min (Table 4.1); "gradient": eq. 4.4 as for any move."""
    terminate_on_illegal: bool = False
    """End the episode (``terminated``) on an illegal move. Patrolling has no goal state otherwise."""
    interest_scale: float = 255.0
    """The gradient that maps to r_max (R_max - R_min of Table 4.1: interest lies in 0..255)."""

    @classmethod
    def preset(cls, name: str = "thesis", **overrides) -> "PatrolParams":
        """``"thesis"`` (the defaults) or ``"ancestor"`` (the 2020 lake-patrolling code), then overrides."""
        presets = {
            "thesis": {},
            "ancestor": dict(s_reset=0.1, decay_cell="left", decay_floor=False,
                             r_max=5.0, r_min=-6.0, zero_reward=ANCESTOR_ZERO_REWARD, illegal_penalty=10.0),
        }
        if name not in presets:
            raise ValueError(f"unknown dynamics preset {name!r}: choose one of {sorted(presets)}")
        return cls(**{**presets[name], **overrides}).validate()

    def validate(self) -> "PatrolParams":
        """Raise ValueError naming the parameter and the fix for an impossible value; return self."""
        def bad(field: str, why: str) -> ValueError:
            return ValueError(f"invalid environment parameter {field}={getattr(self, field)!r}: {why}")

        if not isinstance(self.max_steps, (int, np.integer)) or self.max_steps < 1:
            raise bad("max_steps", "it must be a whole number of moves >= 1")
        if self.start not in ("random", "takeoff"):
            raise bad("start", 'use "random" or "takeoff"')
        if not 0.0 <= self.recovery_rate <= 1.0:
            raise bad("recovery_rate", "S lies in [0, 1], so delta must lie in [0, 1]")
        if not 0.0 <= self.s_reset <= 1.0:
            raise bad("s_reset", "S lies in [0, 1]")
        if not 0.0 <= self.visit_decay <= 1.0:
            raise bad("visit_decay", "it is a share of R_abs0: use a value in [0, 1]")
        if self.decay_cell not in ("entered", "left"):
            raise bad("decay_cell", 'use "entered" or "left"')
        if not self.r_max > self.r_min:
            raise bad("r_max", f"r_max must be larger than r_min={self.r_min}")
        if self.zero_reward is not None and not self.zero_reward < self.r_max:
            raise bad("zero_reward", f"a zero gradient must earn less than r_max={self.r_max}")
        if self.reward not in ("gradient", "relevance", "idleness"):
            raise bad("reward", 'use "gradient" (thesis), "relevance" or "idleness"')
        if self.idleness_horizon is not None and not self.idleness_horizon > 0:
            raise bad("idleness_horizon", "use a positive number of moves (or None: the map's metric cells)")
        if self.illegal_penalty < 0:
            raise bad("illegal_penalty", "it is the size of a penalty: use a value >= 0")
        if self.first_visit_reward not in ("gradient", "max"):
            raise bad("first_visit_reward", 'use "gradient" or "max"')
        if self.backtrack_reward not in ("min", "gradient"):
            raise bad("backtrack_reward", 'use "min" or "gradient"')
        if not self.interest_scale > 0:
            raise bad("interest_scale", "use a positive value (255 for interest in 0..255)")
        return self

    def replace(self, **changes) -> "PatrolParams":
        return dataclasses.replace(self, **changes).validate()

    def as_kernel_array(self) -> np.ndarray:
        """The scalar parameters in the order the kernels read them (see ``_P_*``)."""
        return np.array([
            self.recovery_rate, self.s_reset, self.visit_decay, self.r_max, self.r_min,
            self.illegal_penalty, self.interest_scale,
            float(self.first_visit_reward == "max"), float(self.backtrack_reward == "min"),
            float(self.decay_floor), float(self.decay_cell == "left"),
            self.r_min if self.zero_reward is None else self.zero_reward, float(self.reward == "relevance"),
            float(self.reward == "idleness"), 0.0 if self.idleness_horizon is None else self.idleness_horizon,
        ], dtype=np.float64)


# Indices into the kernel arrays. Per-cell integer state cells_i[b, field, cell]:
_T_ANCHOR, _VISITS, _LAST_VISIT, _MAX_GAP = 0, 1, 2, 3
# per-cell float state cells_f[b, field, cell]:
_S_ANCHOR, _INTEREST = 0, 1
# per-env integer state env_i[b, field]:
_POS, _PREV, _T, _COVERED, _ILLEGAL, _FULL_COVERAGE_STEP = 0, 1, 2, 3, 4, 5
# per-env float state env_f[b, field]:
_KAPPA_NUM, _MU_W_SUM, _IDLE_CLOSED = 0, 1, 2
# parameters (PatrolParams.as_kernel_array):
(_P_DELTA, _P_S_RESET, _P_DECAY, _P_RMAX, _P_RMIN, _P_ILLEGAL, _P_SCALE,
 _P_FIRST_MAX, _P_BACKTRACK_MIN, _P_FLOOR, _P_DECAY_LEFT, _P_RZERO, _P_RELEVANCE,
 _P_IDLENESS, _P_IDLE_HORIZON) = range(15)


@njit(cache=True, inline="always")
def _recovery(cells_i, cells_f, b, c, t, delta):
    """S of cell c in env b at step t (eq. 4.2, lazily)."""
    s = cells_f[b, _S_ANCHOR, c] + delta * (t - cells_i[b, _T_ANCHOR, c])
    return s if s < 1.0 else 1.0


@njit(cache=True, inline="always")
def _log_visit(cells_i, env_i, env_f, b, c, t, rabs0, weight, metric, n_metric):
    """Record a visit of cell c at step t: visit count, waits (eq. 4.6) and running metric sums."""
    n = cells_i[b, _VISITS, c]
    last = cells_i[b, _LAST_VISIT, c]  # 0 before the first visit: tau_0 = t_0 - 0
    gap = t - last
    if gap > cells_i[b, _MAX_GAP, c]:
        cells_i[b, _MAX_GAP, c] = gap
    if metric[c]:
        env_f[b, _IDLE_CLOSED] += gap * (gap - 1) / 2.0
        # mu = (sum of the waits) / n = t_last / n, since the waits telescope (eq. 4.6).
        if n == 0:
            env_f[b, _KAPPA_NUM] += rabs0[c]
            env_f[b, _MU_W_SUM] += weight[c] * t
            env_i[b, _COVERED] += 1
            if env_i[b, _COVERED] == n_metric and env_i[b, _FULL_COVERAGE_STEP] < 0:
                env_i[b, _FULL_COVERAGE_STEP] = t
        else:
            env_f[b, _MU_W_SUM] += weight[c] * (t / (n + 1.0) - last / n)
    cells_i[b, _VISITS, c] = n + 1
    cells_i[b, _LAST_VISIT, c] = t


@njit(cache=True, inline="always")
def _move_reward(cells_i, cells_f, env_i, weight, b, pos, target, t, p):
    """Reward of the legal move pos -> target at step t: the gradient of R = S * R_abs
    (eqs. 4.3, 4.4; or R(target) alone, ``reward="relevance"``), taken before this step's
    updates, on the line through (0, zero_reward) and (scale, r_max), clipped to [r_min, r_max];
    or, ``reward="idleness"``, the share w * min(I / horizon, 1) of the largest idleness drop on
    the line through (0, zero_reward) and (1, r_max) (``PatrolParams.reward``)."""
    if p[_P_IDLENESS] > 0:
        horizon = p[_P_IDLE_HORIZON]
        idle = horizon if cells_i[b, _VISITS, target] == 0 else t - cells_i[b, _LAST_VISIT, target]
        rho = p[_P_RZERO] + (p[_P_RMAX] - p[_P_RZERO]) * weight[target] * min(idle / horizon, 1.0)
    else:
        delta = p[_P_DELTA]
        r_target = _recovery(cells_i, cells_f, b, target, t - 1, delta) * cells_f[b, _INTEREST, target]
        if p[_P_RELEVANCE] > 0:
            x = r_target
        else:
            x = r_target - _recovery(cells_i, cells_f, b, pos, t - 1, delta) * cells_f[b, _INTEREST, pos]
        rho = p[_P_RZERO] + (p[_P_RMAX] - p[_P_RZERO]) * x / p[_P_SCALE]
    rho = min(max(rho, p[_P_RMIN]), p[_P_RMAX])
    if p[_P_BACKTRACK_MIN] > 0 and target == env_i[b, _PREV]:
        rho = p[_P_RMIN]
    if p[_P_FIRST_MAX] > 0 and cells_i[b, _VISITS, target] == 0:
        rho = p[_P_RMAX]
    return rho


@njit(cache=True)
def _preview_rewards_kernel(cells_i, cells_f, env_i, neighbours, weight, p, out):
    """out (B, 8): the reward each move would get now, without moving (for one-step planners)."""
    for b in range(out.shape[0]):
        pos = env_i[b, _POS]
        t = env_i[b, _T] + 1
        for a in range(neighbours.shape[1]):
            target = neighbours[pos, a]
            out[b, a] = (-p[_P_ILLEGAL] if target < 0
                         else _move_reward(cells_i, cells_f, env_i, weight, b, pos, target, t, p))


@njit(cache=True)
def _reset_kernel(envs, starts, cells_i, cells_f, env_i, env_f, rabs0, weight, metric, n_metric, p):
    """Reset the listed envs: S = 1, R_abs = R_abs0, the agent on its start cell as a visit at t = 0."""
    n_cells = rabs0.shape[0]
    for k in range(envs.shape[0]):
        b = envs[k]
        for c in range(n_cells):
            cells_i[b, _T_ANCHOR, c] = 0
            cells_i[b, _VISITS, c] = 0
            cells_i[b, _LAST_VISIT, c] = 0
            cells_i[b, _MAX_GAP, c] = 0
            cells_f[b, _S_ANCHOR, c] = 1.0
            cells_f[b, _INTEREST, c] = rabs0[c]
        for f in range(env_i.shape[1]):
            env_i[b, f] = 0
        for f in range(env_f.shape[1]):
            env_f[b, f] = 0.0
        s = starts[k]
        env_i[b, _POS] = s
        env_i[b, _PREV] = -1
        env_i[b, _FULL_COVERAGE_STEP] = -1
        _visit_at_reset(cells_i, cells_f, env_i, env_f, b, s, rabs0, weight, metric, n_metric, p)


@njit(cache=True)
def _visit_at_reset(cells_i, cells_f, env_i, env_f, b, s, rabs0, weight, metric, n_metric, p):
    """The start cell's visit at t = 0 (SPEC §2 reset): S there = s_reset, one visit decay of
    R_abs, logged. Shared by the single env's reset and the fleet's (one copy of the model)."""
    cells_f[b, _S_ANCHOR, s] = p[_P_S_RESET]
    interest = cells_f[b, _INTEREST, s] - p[_P_DECAY] * rabs0[s]
    cells_f[b, _INTEREST, s] = max(interest, 0.0) if p[_P_FLOOR] > 0 else interest
    _log_visit(cells_i, env_i, env_f, b, s, 0, rabs0, weight, metric, n_metric)


@njit(cache=True)
def _step_kernel(actions, active, cells_i, cells_f, env_i, env_f, neighbours, rabs0, weight,
                 metric, n_metric, p, rewards, illegal):
    """One move in every active env (SPEC §2 steps 1 to 3). Writes rewards and illegal flags."""
    for b in range(actions.shape[0]):
        if not active[b]:
            continue
        pos = env_i[b, _POS]
        t = env_i[b, _T] + 1
        env_i[b, _T] = t
        target = neighbours[pos, actions[b]]
        if target < 0:
            # 1. Illegal: the agent stays; not a visit, but S still recovers and resets under it.
            rewards[b] = -p[_P_ILLEGAL]
            illegal[b] = True
            env_i[b, _ILLEGAL] += 1
            cells_f[b, _S_ANCHOR, pos] = p[_P_S_RESET]
            cells_i[b, _T_ANCHOR, pos] = t
            continue
        illegal[b] = False
        # 2. Reward of the legal move (eq. 4.4 scaled as in Table 4.1).
        rewards[b] = _move_reward(cells_i, cells_f, env_i, weight, b, pos, target, t, p)
        # 3. Updates: S resets under the agent (the others recover lazily); a visit decays R_abs.
        cells_f[b, _S_ANCHOR, target] = p[_P_S_RESET]
        cells_i[b, _T_ANCHOR, target] = t
        decayed = pos if p[_P_DECAY_LEFT] > 0 else target
        interest = cells_f[b, _INTEREST, decayed] - p[_P_DECAY] * rabs0[decayed]
        cells_f[b, _INTEREST, decayed] = max(interest, 0.0) if p[_P_FLOOR] > 0 else interest
        _log_visit(cells_i, env_i, env_f, b, target, t, rabs0, weight, metric, n_metric)
        env_i[b, _PREV] = pos
        env_i[b, _POS] = target


@njit(cache=True)
def _relative_interest_kernel(cells_i, cells_f, env_i, delta, out):
    """R = S * R_abs for every cell (eq. 4.3); out has shape (B, N)."""
    for b in range(out.shape[0]):
        t = env_i[b, _T]
        for c in range(out.shape[1]):
            out[b, c] = _recovery(cells_i, cells_f, b, c, t, delta) * cells_f[b, _INTEREST, c]


@njit(cache=True)
def _position_obs_kernel(env_i, width, row_scale, col_scale, out):
    for b in range(out.shape[0]):
        pos = env_i[b, _POS]
        out[b, 0] = (pos // width) * row_scale
        out[b, 1] = (pos % width) * col_scale


@njit(cache=True)
def _rgb_obs_kernel(cells_i, cells_f, env_i, flyable, delta, scale, out):
    """Thesis 5.1.1 image, out (B, 3, H, W): impassable green, agent red, unvisited black,
    visited grey at 1 - R/255 (white when just visited, darkening as its interest recovers)."""
    width = out.shape[3]
    for b in range(out.shape[0]):
        t = env_i[b, _T]
        for c in range(flyable.shape[0]):
            r, col = c // width, c % width
            if not flyable[c]:
                out[b, 0, r, col] = 0.0
                out[b, 1, r, col] = 1.0
                out[b, 2, r, col] = 0.0
            elif cells_i[b, _VISITS, c] > 0:
                level = 1.0 - _recovery(cells_i, cells_f, b, c, t, delta) * cells_f[b, _INTEREST, c] / scale
                level = min(max(level, 0.0), 1.0)
                out[b, 0, r, col] = level
                out[b, 1, r, col] = level
                out[b, 2, r, col] = level
            else:
                out[b, 0, r, col] = 0.0
                out[b, 1, r, col] = 0.0
                out[b, 2, r, col] = 0.0
        pos = env_i[b, _POS]
        r, col = pos // width, pos % width
        out[b, 0, r, col] = 1.0
        out[b, 1, r, col] = 0.0
        out[b, 2, r, col] = 0.0


@njit(cache=True)
def _channels_obs_kernel(cells_i, cells_f, env_i, flyable, delta, scale, out):
    """out (B, 5, H, W): flyable mask, agent one-hot, visited mask, R/255, R_abs/255."""
    width = out.shape[3]
    for b in range(out.shape[0]):
        t = env_i[b, _T]
        for c in range(flyable.shape[0]):
            r, col = c // width, c % width
            interest = cells_f[b, _INTEREST, c]
            out[b, 0, r, col] = 1.0 if flyable[c] else 0.0
            out[b, 1, r, col] = 0.0
            out[b, 2, r, col] = 1.0 if cells_i[b, _VISITS, c] > 0 else 0.0
            out[b, 3, r, col] = _recovery(cells_i, cells_f, b, c, t, delta) * interest / scale
            out[b, 4, r, col] = interest / scale
        pos = env_i[b, _POS]
        out[b, 1, pos // width, pos % width] = 1.0


@njit(cache=True)
def _ego_obs_kernel(cells_i, cells_f, env_i, flyable, height, width, delta, scale, max_steps, out):
    """The drone-centred view, out (B, 5, 2Hw-1, 2Ww-1) for a window of Hw x Ww cells
    (Hw >= H, Ww >= W; the map's own size by default): flyable mask, visited mask, R/255 and
    R_abs/255 shifted so that the drone sits at the centre (Hw-1, Ww-1), and the battery left
    (1 - t / max_steps, the same everywhere). Everything beyond the map's edge reads as
    impassable (flyable 0), so every cell of the map is in view from anywhere and a move's
    effect looks the same wherever the drone is; with the battery, the state is Markov in the
    episode's time limit. A window larger than the map is the same view with more blocked cells
    around it, so one network reads every map up to the window's size."""
    window_h = (out.shape[2] + 1) // 2
    window_w = (out.shape[3] + 1) // 2
    for b in range(out.shape[0]):
        t = env_i[b, _T]
        pos = env_i[b, _POS]
        row0 = window_h - 1 - pos // width
        col0 = window_w - 1 - pos % width
        out[b] = 0.0
        out[b, 4] = 1.0 - t / max_steps
        for c in range(flyable.shape[0]):
            if not flyable[c]:
                continue
            r, col = row0 + c // width, col0 + c % width
            interest = cells_f[b, _INTEREST, c]
            out[b, 0, r, col] = 1.0
            out[b, 1, r, col] = 1.0 if cells_i[b, _VISITS, c] > 0 else 0.0
            out[b, 2, r, col] = _recovery(cells_i, cells_f, b, c, t, delta) * interest / scale
            out[b, 3, r, col] = interest / scale


@njit(cache=True)
def _running_metrics_kernel(env_i, env_f, total_interest, n_metric, out):
    """out (B, 5): kappa (eq. 4.5), T_mean, T_eff (eq. 4.7), coverage, illegal moves so far."""
    for b in range(out.shape[0]):
        covered = env_i[b, _COVERED]
        kappa = env_f[b, _KAPPA_NUM] / total_interest if total_interest > 0 else 0.0
        t_mean = env_f[b, _MU_W_SUM] / covered if covered > 0 else 0.0
        out[b, 0] = kappa
        out[b, 1] = t_mean
        out[b, 2] = t_mean / kappa if kappa > 0 else np.inf
        out[b, 3] = covered / n_metric if n_metric > 0 else 0.0
        out[b, 4] = env_i[b, _ILLEGAL]


@njit(cache=True)
def _legal_moves_kernel(env_i, neighbours, out):
    for b in range(out.shape[0]):
        pos = env_i[b, _POS]
        for a in range(neighbours.shape[1]):
            out[b, a] = neighbours[pos, a] >= 0


def neighbour_table(grid: np.ndarray) -> np.ndarray:
    """(N, 8) table of the cell each action leads to from each cell, or -1 where illegal."""
    height, width = grid.shape
    rows, cols = np.divmod(np.arange(height * width), width)
    target_rows = rows[:, None] + ACTION_DELTAS[None, :, 0]
    target_cols = cols[:, None] + ACTION_DELTAS[None, :, 1]
    inside = (target_rows >= 0) & (target_rows < height) & (target_cols >= 0) & (target_cols < width)
    flat = np.where(inside, target_rows * width + target_cols, 0)
    legal = inside & grid.reshape(-1)[flat]
    return np.where(legal, flat, -1).astype(np.int64)


def nearest_cells(neighbours: np.ndarray, first: int, n: int) -> np.ndarray:
    """``first`` and the n - 1 flyable cells nearest to it (8-connected BFS over the neighbour
    table, ties to the lowest index): where a fleet takes off."""
    order, seen, frontier = [int(first)], {int(first)}, [int(first)]
    while frontier and len(order) < n:
        ring = sorted({int(c) for cell in frontier for c in neighbours[cell] if c >= 0 and c not in seen})
        seen.update(ring)
        order.extend(ring)
        frontier = ring
    return np.array(order[:n], dtype=np.int64)


class PatrolDynamics:
    """Batched state and dynamics of ``num_envs`` patrol episodes on one map (SPEC §2).

    This class knows nothing of Gymnasium: :class:`etnapatrol.problem.env.PatrolEnv` (a batch of one) and
    :class:`etnapatrol.problem.env.PatrolVectorEnv` wrap it. Randomness (start cells) is the caller's.
    """

    OBS_KINDS = ("position", "rgb", "channels", "ego")

    def __init__(self, patrol_map: PatrolMap, params: PatrolParams, num_envs: int = 1,
                 relevance: str = "interest"):
        self.map = patrol_map
        self.params = params.validate()
        self.num_envs = int(num_envs)
        self.relevance = relevance
        self.height, self.width = patrol_map.grid.shape
        self.n_cells = self.height * self.width
        self.flyable = patrol_map.grid.reshape(-1).astype(np.bool_)
        self.metric_mask = (patrol_map.grid & ~patrol_map.transit).reshape(-1).astype(np.bool_)
        self.n_metric = int(self.metric_mask.sum())
        self.interest0 = np.ascontiguousarray(patrol_map.relevance(relevance).reshape(-1), dtype=np.float64)
        top = self.interest0[self.metric_mask].max() if self.n_metric else 0.0
        # w = R_abs0 / max(R_abs0) of eq. 4.7, zero on cells that count in no metric.
        self.weight = np.where(self.metric_mask, self.interest0 / top if top > 0 else 0.0, 0.0)
        self.total_interest = float(self.interest0[self.metric_mask].sum())
        self.neighbours = neighbour_table(patrol_map.grid)
        self.start_cells = np.flatnonzero(self.metric_mask if self.n_metric else self.flyable)
        self.takeoff_cell = patrol_map.takeoff[0] * self.width + patrol_map.takeoff[1]
        self._p = self.params.as_kernel_array()
        if self.params.idleness_horizon is None:  # the map's own: one visit of each metric cell
            self._p[_P_IDLE_HORIZON] = max(self.n_metric, 1)

        B, N = self.num_envs, self.n_cells
        self.cells_i = np.zeros((B, 4, N), dtype=np.int64)
        self.cells_f = np.zeros((B, 2, N), dtype=np.float64)
        self.env_i = np.zeros((B, 6), dtype=np.int64)
        self.env_f = np.zeros((B, 3), dtype=np.float64)
        self.rewards = np.zeros(B, dtype=np.float64)
        self.illegal = np.zeros(B, dtype=np.bool_)
        self._all = np.ones(B, dtype=np.bool_)
        self._metrics = np.zeros((B, len(RUNNING_METRICS)), dtype=np.float64)

    def draw_starts(self, rng: np.random.Generator, n_drones: int = 1) -> np.ndarray:
        """Distinct start cells (n_drones,) for one episode, shared by PatrolEnv and the fleet: the
        take-off cell and its nearest cells under ``start="takeoff"`` (no draw), else drone 0 drawn
        from ``start_cells`` with one ``rng.integers`` (a single drone's draw) and each further
        drone among the cells left."""
        if self.params.start == "takeoff":
            return nearest_cells(self.neighbours, self.takeoff_cell, n_drones)
        pool = self.start_cells
        chosen = [int(rng.integers(len(pool)))]
        for _ in range(1, n_drones):
            free = np.delete(np.arange(len(pool)), chosen)
            chosen.append(int(free[rng.integers(len(free))]))
        return pool[np.array(chosen)]

    # -- dynamics ---------------------------------------------------------------------------
    def reset(self, envs: np.ndarray, starts: np.ndarray) -> None:
        """Reset the envs listed in ``envs`` with the agent on the flat cells ``starts``."""
        _reset_kernel(np.asarray(envs, dtype=np.int64), np.asarray(starts, dtype=np.int64),
                      self.cells_i, self.cells_f, self.env_i, self.env_f, self.interest0,
                      self.weight, self.metric_mask, self.n_metric, self._p)

    def step(self, actions: np.ndarray, active: np.ndarray | None = None):
        """Move every active env; returns (rewards, illegal) arrays of shape (B,), reused in place."""
        _step_kernel(actions, self._all if active is None else active, self.cells_i, self.cells_f,
                     self.env_i, self.env_f, self.neighbours, self.interest0, self.weight,
                     self.metric_mask, self.n_metric, self._p, self.rewards, self.illegal)
        return self.rewards, self.illegal

    # -- views ------------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """Flat agent cells, (B,)."""
        return self.env_i[:, _POS]

    @property
    def elapsed(self) -> np.ndarray:
        """Moves made this episode, (B,)."""
        return self.env_i[:, _T]

    @property
    def illegal_moves(self) -> np.ndarray:
        return self.env_i[:, _ILLEGAL]

    def observation_shape(self, kind: str, window: tuple[int, int] | None = None) -> tuple[int, ...]:
        """The shape of one observation of ``kind``; ``window`` (``"ego"`` only): the (rows,
        columns) of the largest map the view must hold (default: this map's own size)."""
        if window is not None and kind != "ego":
            raise ValueError(f"window={tuple(window)!r} sizes the drone-centred view only; use obs=\"ego\" "
                             f"or leave window out")
        if kind == "position":
            return (2,)
        if kind == "rgb":
            return (3, self.height, self.width)
        if kind == "channels":
            return (5, self.height, self.width)
        if kind == "ego":
            rows, cols = self.check_window(window)
            return (5, 2 * rows - 1, 2 * cols - 1)
        raise ValueError(f"unknown observation {kind!r}: choose one of {self.OBS_KINDS}")

    def check_window(self, window: tuple[int, int] | None) -> tuple[int, int]:
        """The ego window (rows, columns): ``window``, or the map's own size for None; raises
        ValueError naming the map and the fix when the map does not fit in it."""
        if window is None:
            return self.height, self.width
        try:
            rows, cols = (int(v) for v in window)
        except (TypeError, ValueError):
            raise ValueError(f"window={window!r}: give the largest map's (rows, columns), e.g. (20, 20)") from None
        if rows < 1 or cols < 1:
            raise ValueError(f"window={window!r}: use at least one row and one column")
        if self.height > rows or self.width > cols:
            raise ValueError(f"map {self.map.name!r} has {self.height} x {self.width} cells, more than the "
                             f"observation window of {rows} x {cols}: use a map of at most {rows} x {cols} "
                             f"cells (a larger cell size in `etnapatrol gridmap --cell-size`), or an agent "
                             f"trained with a larger window")
        return rows, cols

    def observe(self, kind: str, out: np.ndarray) -> np.ndarray:
        """Write the observations of every env into ``out`` (B, *observation_shape(kind)); the
        ego view's window is ``out``'s own size."""
        delta, scale = self._p[_P_DELTA], self._p[_P_SCALE]
        if kind == "position":
            _position_obs_kernel(self.env_i, self.width, 1.0 / max(self.height - 1, 1),
                                 1.0 / max(self.width - 1, 1), out)
        elif kind == "rgb":
            _rgb_obs_kernel(self.cells_i, self.cells_f, self.env_i, self.flyable, delta, scale, out)
        elif kind == "channels":
            _channels_obs_kernel(self.cells_i, self.cells_f, self.env_i, self.flyable, delta, scale, out)
        elif kind == "ego":
            _ego_obs_kernel(self.cells_i, self.cells_f, self.env_i, self.flyable, self.height, self.width,
                            delta, scale, float(self.params.max_steps), out)
        else:
            raise ValueError(f"unknown observation {kind!r}: choose one of {self.OBS_KINDS}")
        return out

    def relative_interest(self) -> np.ndarray:
        """R = S * R_abs (eq. 4.3), (B, H, W)."""
        out = np.empty((self.num_envs, self.n_cells))
        _relative_interest_kernel(self.cells_i, self.cells_f, self.env_i, self._p[_P_DELTA], out)
        return out.reshape(self.num_envs, self.height, self.width)

    def interest(self) -> np.ndarray:
        """Current absolute interest R_abs, (B, H, W)."""
        return self.cells_f[:, _INTEREST].reshape(self.num_envs, self.height, self.width).copy()

    def visit_counts(self) -> np.ndarray:
        return self.cells_i[:, _VISITS].reshape(self.num_envs, self.height, self.width).copy()

    def preview_rewards(self) -> np.ndarray:
        """(B, 8): the reward each move would get from the current state (the state is unchanged)."""
        out = np.empty((self.num_envs, N_ACTIONS), dtype=np.float64)
        _preview_rewards_kernel(self.cells_i, self.cells_f, self.env_i, self.neighbours, self.weight, self._p, out)
        return out

    def broadcast_from(self, other: "PatrolDynamics", row: int = 0) -> None:
        """Put env ``row`` of ``other`` (same map and parameters) into every env of this batch: the
        searches over the real dynamics (the lookahead, the rollout) start each simulated env from
        the env's state so."""
        self.cells_i[:] = other.cells_i[row]
        self.cells_f[:] = other.cells_f[row]
        self.env_i[:] = other.env_i[row]
        self.env_f[:] = other.env_f[row]

    def idleness(self, rows: Any = slice(None)) -> np.ndarray:
        """(B, N) float: each cell's idleness now as ``weighted_idleness`` counts it
        (:mod:`etnapatrol.problem.metrics`): the moves since its last visit, or the episode's
        ``max_steps`` while it has not been visited yet. ``rows`` selects envs (default all)."""
        visits = self.cells_i[rows, _VISITS]
        since = self.env_i[rows, _T][:, None] - self.cells_i[rows, _LAST_VISIT]
        return np.where(visits > 0, since, self.params.max_steps).astype(np.float64)

    def legal_moves(self) -> np.ndarray:
        """Boolean (B, 8): which moves are legal from each agent cell."""
        out = np.empty((self.num_envs, N_ACTIONS), dtype=np.bool_)
        _legal_moves_kernel(self.env_i, self.neighbours, out)
        return out

    def running_metrics(self) -> np.ndarray:
        """(B, 5) array of each env's kappa, T_mean, T_eff, coverage and illegal moves so far
        (eqs. 4.5 to 4.7; columns named by ``RUNNING_METRICS``). Reused in place."""
        _running_metrics_kernel(self.env_i, self.env_f, self.total_interest, self.n_metric, self._metrics)
        return self._metrics

    def visit_log(self) -> dict[str, np.ndarray]:
        """The per-env visit log that :func:`etnapatrol.problem.metrics.metrics_from_log` reads."""
        shape = (self.num_envs, self.height, self.width)
        return {
            "visits": self.cells_i[:, _VISITS].reshape(shape).copy(),
            "last_visit": self.cells_i[:, _LAST_VISIT].reshape(shape).copy(),
            "max_gap": self.cells_i[:, _MAX_GAP].reshape(shape).copy(),
            "elapsed": self.env_i[:, _T].copy(),
            "illegal_moves": self.env_i[:, _ILLEGAL].copy(),
            "idle_closed": self.env_f[:, _IDLE_CLOSED].copy(),
            "full_coverage_step": self.env_i[:, _FULL_COVERAGE_STEP].copy(),
        }
