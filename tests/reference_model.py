"""A deliberately plain, per-cell Python model of SPEC §2, to hold the batched kernels to.

It stores S as a full matrix and applies eq. 4.2 literally on every move (recover everywhere,
reset under the agent), keeps explicit lists of visit times, and computes the reward from the
equations. Slow, obvious, and written separately from src/.
"""

from __future__ import annotations

import numpy as np

MOVES = [(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)]


class ReferencePatrol:
    def __init__(self, grid, interest0, start, *, recovery_rate=0.05, s_reset=0.0, visit_decay=0.2,
                 r_max=1.0, r_min=-0.5, illegal_penalty=5.0, first_visit_reward="gradient",
                 backtrack_reward="min", decay_floor=True, decay_cell="entered", interest_scale=255.0,
                 zero_reward=None, reward="gradient", idleness_horizon=None):
        self.grid = np.asarray(grid, bool)
        self.interest0 = np.asarray(interest0, float)
        self.p = dict(recovery_rate=recovery_rate, s_reset=s_reset, visit_decay=visit_decay, r_max=r_max,
                      r_min=r_min, illegal_penalty=illegal_penalty, first_visit_reward=first_visit_reward,
                      backtrack_reward=backtrack_reward, decay_floor=decay_floor, decay_cell=decay_cell,
                      interest_scale=interest_scale,
                      zero_reward=r_min if zero_reward is None else zero_reward, reward=reward,
                      # reward="idleness": every flyable cell counts in the metrics here
                      idleness_horizon=idleness_horizon or int(self.grid.sum()))
        self.S = np.ones(self.grid.shape)
        self.R_abs = self.interest0.copy()
        self.pos = tuple(start)
        self.prev = None
        self.t = 0
        self.visit_times = {self.pos: [0]}
        self.illegal = 0
        self.S[self.pos] = s_reset
        self._decay(self.pos)

    def _decay(self, cell):
        self.R_abs[cell] -= self.p["visit_decay"] * self.interest0[cell]
        if self.p["decay_floor"]:
            self.R_abs[cell] = max(self.R_abs[cell], 0.0)

    @property
    def R(self):
        return self.S * self.R_abs

    def step(self, action):
        p = self.p
        self.t += 1
        r, c = self.pos[0] + MOVES[action][0], self.pos[1] + MOVES[action][1]
        legal = 0 <= r < self.grid.shape[0] and 0 <= c < self.grid.shape[1] and self.grid[r, c]
        if not legal:
            reward = -p["illegal_penalty"]
            self.illegal += 1
            new = self.pos
        else:
            new = (r, c)
            # the reward line through (0, zero_reward) and (interest_scale, r_max)
            if p["reward"] == "idleness":
                h = p["idleness_horizon"]
                idle = self.t - self.visit_times[new][-1] if new in self.visit_times else h
                share = self.interest0[new] / self.interest0[self.grid].max() * min(idle / h, 1.0)
                reward = p["zero_reward"] + (p["r_max"] - p["zero_reward"]) * share
            else:
                x = self.R[new] if p["reward"] == "relevance" else self.R[new] - self.R[self.pos]
                reward = p["zero_reward"] + (p["r_max"] - p["zero_reward"]) * x / p["interest_scale"]
            reward = min(max(reward, p["r_min"]), p["r_max"])
            if p["backtrack_reward"] == "min" and new == self.prev:
                reward = p["r_min"]
            if p["first_visit_reward"] == "max" and new not in self.visit_times:
                reward = p["r_max"]
        # eq. 4.2, literally: every cell recovers, the agent's cell resets.
        self.S = np.minimum(self.S + p["recovery_rate"], 1.0)
        self.S[new] = p["s_reset"]
        if legal:
            self._decay(self.pos if p["decay_cell"] == "left" else new)
            self.visit_times.setdefault(new, []).append(self.t)
            self.prev, self.pos = self.pos, new
        return reward, not legal
