"""Planning with the known model (issue 21): a depth-d search over the real patrol dynamics with a
learned Q at the leaves, as a policy wrapper (:class:`LookaheadPolicy`).

The simulator is the model. At each move the wrapper copies the env's state into a batch of
``8**depth`` environments of :class:`~etnapatrol.problem.dynamics.PatrolDynamics`, flies every
move sequence of length ``depth`` in it (one batched step a level, the same kernels as the env),
and scores a sequence by its discounted return plus ``gamma**depth * max_a Q(leaf, a)``:

    value(a_1) = max over a_2..a_d of  sum_k gamma**(k-1) r_k  +  gamma**d max_a Q(s_d, a)

It then flies the first move of the best sequence. Depth 1 with a zero Q is the one-step greedy
policy on the env's own reward law.

Illegal moves are handled as the env does: an illegal move costs ``illegal_penalty`` and leaves
the drone where it is (it is simply simulated). Where the wrapped policy masks illegal moves
(``masks_illegal``, the ``patrol`` preset) or a mask is passed, only legal moves are searched at
every level, and the leaf's max is over its legal moves, as the agent itself acts. An episode that
ends inside the search (``max_steps``, or an illegal move under ``terminate_on_illegal``) ends
the return there: nothing is added beyond it, the patrol preset's ``bootstrap_truncation=False``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..problem.dynamics import N_ACTIONS, PatrolDynamics
from .policy import own_mask

__all__ = ["LookaheadPolicy"]

#: The deepest search offered: 8**4 = 4,096 simulated envs a move.
MAX_DEPTH = 4


class LookaheadPolicy:
    """Search ``depth`` moves ahead on the env's own dynamics, with ``policy``'s Q at the leaves.

    Args:
        policy: a Q-policy: ``q_values(obs) -> (B, 8)`` on the env's observations, ``name``, and
            optionally ``masks_illegal``, ``action_start`` and ``training_epsilon``
            (a :class:`~etnapatrol.learning.policy.QPolicy` or a ``DQNAgent``).
        depth: moves searched (1 .. MAX_DEPTH); 8**depth sequences are simulated at each move.
        gamma: the discount of the search; use the agent's (``DQNConfig.gamma``) so that the
            leaves' Q and the simulated rewards are on one scale.

    It follows the ``PatrolPolicy`` interface (``reset(env)``, ``act(obs, env, action_mask)``);
    it needs the env itself (``env.dynamics``), so :func:`etnapatrol.measures.evaluation.evaluate_policy`
    flies its episodes one after the other.
    """

    def __init__(self, policy: Any, depth: int = 2, gamma: float = 0.98, name: str | None = None) -> None:
        if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or not 1 <= depth <= MAX_DEPTH:
            raise ValueError(f"lookahead depth={depth!r}: use a whole number of moves in 1..{MAX_DEPTH} "
                             f"(8**depth move sequences are simulated a move)")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"lookahead gamma={gamma!r}: use the agent's discount, in [0, 1]")
        if not callable(getattr(policy, "q_values", None)):
            raise TypeError(f"LookaheadPolicy needs a policy with q_values(obs) (a trained agent's), "
                            f"got {type(policy).__name__}")
        self.policy = policy
        self.depth = int(depth)
        self.gamma = float(gamma)
        self.name = name or f"{getattr(policy, 'name', 'agent')} + lookahead {self.depth}"
        self.masks_illegal = bool(getattr(policy, "masks_illegal", False))
        self.training_epsilon = getattr(policy, "training_epsilon", None)
        self.action_start = int(getattr(policy, "action_start", 0))
        # Row j flies the moves sequences[j] (the first move varies slowest).
        self.sequences = np.stack(np.unravel_index(np.arange(N_ACTIONS ** self.depth),
                                                   (N_ACTIONS,) * self.depth), axis=1).astype(np.int64)
        self._sim: PatrolDynamics | None = None
        self._sim_of: Any = None

    def reset(self, env: Any) -> None:
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset(env)
        self._simulator(env)

    def _simulator(self, env: Any) -> PatrolDynamics:
        """The batch of 8**depth envs the search flies in, built once per env."""
        base = env.unwrapped.dynamics if hasattr(env, "unwrapped") else env.dynamics
        if self._sim_of is not base:
            self._sim = PatrolDynamics(base.map, base.params, len(self.sequences), base.relevance)
            self._sim_of = base
            self._obs = np.zeros((len(self.sequences), *env.unwrapped.observation_space.shape), dtype=np.float32)
        return self._sim

    def action_values(self, env: Any, action_mask: Any = None) -> np.ndarray:
        """(8,) the searched value of each first move from the env's state now; -inf where a
        move is masked out."""
        base_env = env.unwrapped if hasattr(env, "unwrapped") else env
        base, sim = base_env.dynamics, self._simulator(env)
        params = base.params
        masked = action_mask is not None or self.masks_illegal
        sim.broadcast_from(base)  # every row starts from the env's state
        rows = np.arange(len(self.sequences))
        returns = np.zeros(len(rows))
        allowed = np.ones(len(rows), dtype=bool)
        running = sim.elapsed < params.max_steps  # the episode goes on
        discount = 1.0
        for level in range(self.depth):
            moves = self.sequences[:, level]
            if masked:
                legal = sim.legal_moves()[rows, moves]
                if level == 0 and action_mask is not None:
                    legal &= np.asarray(action_mask, dtype=bool)[moves]
                allowed &= legal | ~running  # a move after the episode's end is not flown
            active = running & allowed
            rewards, illegal = sim.step(moves, active)
            returns += np.where(active, discount * rewards, 0.0)
            discount *= self.gamma
            running = active & (sim.elapsed < params.max_steps)
            if params.terminate_on_illegal:
                running &= ~illegal
        # Q only where a leaf counts: a searched sequence whose episode goes on (the network's
        # forward pass is most of the cost).
        leaves = np.flatnonzero(running & allowed)
        if leaves.size:
            obs = sim.observe(base_env.obs_kind, self._obs)[leaves]
            q = np.asarray(self.policy.q_values(obs), dtype=np.float64)
            if masked:
                q = np.where(sim.legal_moves()[leaves], q, -np.inf)
            leaf = q.max(axis=1)
            returns[leaves] += discount * np.where(np.isfinite(leaf), leaf, 0.0)
        values = np.where(allowed, returns, -np.inf)
        return values.reshape(N_ACTIONS, -1).max(axis=1)

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        """The first move of the best searched sequence (the lowest move on a tie)."""
        if env is None:
            raise ValueError("LookaheadPolicy.act needs the env (it searches the env's own dynamics)")
        mask = own_mask(self, env, action_mask)
        values = self.action_values(env, mask)
        if not np.isfinite(values).any():  # no legal move at all (a one-cell area): as the agent would
            return int(self.policy.act(obs, env, action_mask=action_mask))
        return int(np.argmax(values)) + self.action_start
