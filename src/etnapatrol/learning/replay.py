"""Replay memory of the DQN agents (thesis 3.5, Fig. 3.12; SPEC §4).

:class:`ReplayMemory` is a preallocated numpy ring buffer of the last ``capacity`` transitions
(thesis Table 4.2: 1000). Sampling is vectorised (one ``Generator.integers`` call and one
``np.take`` per array into preallocated batch arrays) and draws from the generator it is given,
so that the agent's own ``np.random.Generator`` alone decides every sample.

Options:

- ``n_step > 1``: n-step returns, accumulated per environment at insertion time. A stored
  transition then holds the discounted return ``r_t + gamma r_{t+1} + ... + gamma^{k-1} r_{t+k-1}``,
  the observation ``k`` steps later, whether the episode *terminated* within those steps and the
  bootstrap discount ``gamma^k`` (``k <= n``; shorter at an episode end). A truncation ends the
  accumulation but still bootstraps (patrolling has no goal: the battery limit is a time limit).
- ``prioritized=True``: proportional prioritized replay (Schaul et al. 2016): stratified
  sampling by ``searchsorted`` on the cumulative priorities (one vectorised pass; at the thesis'
  1000 transitions this is several times faster than walking a sum tree level by level in
  numpy), importance weights ``(N P(i))^-beta`` normalised by their batch maximum.

Observations are stored in the observation space's dtype: ``uint8`` images stay ``uint8`` (exact
and 4x smaller), anything else is stored as ``float32``. Rewards are stored as ``float32``: a peer
implementation cast them to ``int``, which turns the patrol reward -0.5 into 0.

``state_dict()`` / ``load_state_dict()`` capture the memory exactly (contents, write position,
pending n-step transitions, priorities) as tensors and Python scalars, so that a checkpoint
holding it loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

__all__ = ["ReplayMemory", "ReplaySample", "storage_dtype"]


def storage_dtype(obs_dtype: Any) -> np.dtype:
    """dtype in which observations of ``obs_dtype`` are stored exactly: uint8 or float32."""
    dtype = np.dtype(obs_dtype)
    return np.dtype(np.uint8) if dtype == np.uint8 else np.dtype(np.float32)


@dataclass
class ReplaySample:
    """A sampled batch. The arrays are views of preallocated buffers, overwritten by the next
    :meth:`ReplayMemory.sample` call (copy them to keep them)."""

    obs: np.ndarray  #: (B, *obs_shape), storage dtype
    actions: np.ndarray  #: (B,) int64
    rewards: np.ndarray  #: (B,) float32, n-step discounted returns
    next_obs: np.ndarray  #: (B, *obs_shape), observation to bootstrap from
    terminated: np.ndarray  #: (B,) float32, 1 where the episode terminated (no bootstrap)
    discounts: np.ndarray  #: (B,) float32, gamma^k of the bootstrap term
    indices: np.ndarray  #: (B,) int64, slots in the memory (for priority updates)
    weights: np.ndarray  #: (B,) float32, importance weights (all 1 for uniform sampling)


class ReplayMemory:
    """Preallocated ring buffer of transitions with uniform or prioritized sampling.

    Parameters
    ----------
    capacity:
        Number of transitions kept (the oldest are overwritten), thesis ``N_replay``.
    obs_shape, obs_dtype:
        Shape and dtype of one observation (stored as :func:`storage_dtype`).
    n_step, gamma:
        n-step returns (1 = the thesis' one-step target) and the discount used to accumulate them.
    n_envs:
        Number of environments feeding the memory (n-step returns are accumulated per env).
    prioritized, alpha, beta, priority_eps:
        Proportional prioritized replay: P(i) ~ (|delta_i| + eps)^alpha, weights (N P(i))^-beta.
    """

    def __init__(self, capacity: int, obs_shape: Sequence[int], obs_dtype: Any = np.float32, *,
                 n_step: int = 1, gamma: float = 0.99, n_envs: int = 1, prioritized: bool = False,
                 alpha: float = 0.6, beta: float = 0.4, priority_eps: float = 1e-6) -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity={capacity!r} must be a positive number of transitions")
        if int(n_step) < 1:
            raise ValueError(f"n_step={n_step!r} must be at least 1 (1 = one-step target)")
        self.capacity = int(capacity)
        self.obs_shape = tuple(int(n) for n in obs_shape)
        self.obs_dtype = storage_dtype(obs_dtype)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.n_envs = int(n_envs)
        self.prioritized = bool(prioritized)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.priority_eps = float(priority_eps)

        self.obs = np.zeros((self.capacity, *self.obs_shape), dtype=self.obs_dtype)
        # np.zeros, not zeros_like: calloc'd pages are touched only once written (zeros_like writes
        # every byte: 1.8 GB and 10 s for the patrol preset's 100,000 ego views, before any step)
        self.next_obs = np.zeros(self.obs.shape, dtype=self.obs_dtype)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=np.float32)
        self.discounts = np.zeros(self.capacity, dtype=np.float32)
        self.pos = 0  # next slot to write
        self.size = 0  # filled slots
        self.writes = 0  # transitions written so far: the last ``k`` writes fill the ``k`` slots before pos
        self._pending: list[list[tuple]] = [[] for _ in range(self.n_envs)]
        self._batch_size = 0
        if self.prioritized:
            #: p_i^alpha of every slot (0 for empty slots)
            self.priorities = np.zeros(self.capacity, dtype=np.float64)
            self.max_priority = 1.0

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ writing
    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray, env_indices: np.ndarray | None = None) -> None:
        """Add a batch of transitions (one row per environment step).

        ``next_obs`` must be the true next observation (the final one at an episode end, never an
        auto-reset observation). ``env_indices`` says which environment made each row (default:
        with one env, rows in time order; with ``n_envs`` envs, row i from env i); it only
        matters for ``n_step > 1``.
        """
        obs = np.asarray(obs).reshape(-1, *self.obs_shape)
        next_obs = np.asarray(next_obs).reshape(-1, *self.obs_shape)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
        terminated = np.asarray(terminated, dtype=bool).reshape(-1)
        truncated = np.asarray(truncated, dtype=bool).reshape(-1)
        if self.n_step == 1:
            discounts = np.where(terminated, 0.0, self.gamma).astype(np.float32)
            self._write(obs, actions, rewards, next_obs, terminated, discounts)
            return
        if env_indices is None:  # one env: rows in time order; several: one row per env
            env_indices = np.zeros(len(actions), int) if self.n_envs == 1 else np.arange(len(actions))
        for row, env in enumerate(np.asarray(env_indices).reshape(-1)):
            pending = self._pending[int(env)]
            pending.append((obs[row].copy(), int(actions[row]), float(rewards[row]),
                            next_obs[row].copy(), bool(terminated[row])))
            if terminated[row] or truncated[row]:
                while pending:
                    self._emit(pending)
                    pending.pop(0)
            elif len(pending) == self.n_step:
                self._emit(pending)
                pending.pop(0)

    def _emit(self, pending: list[tuple]) -> None:
        """Write the n-step transition that starts at ``pending[0]`` and ends at ``pending[-1]``."""
        ret = 0.0
        for k, (_, _, reward, _, _) in enumerate(pending):
            ret += self.gamma ** k * reward
        first, last = pending[0], pending[-1]
        terminated = last[4]
        discount = 0.0 if terminated else self.gamma ** len(pending)
        self._write(first[0][None], np.array([first[1]]), np.array([ret], dtype=np.float32),
                    last[3][None], np.array([terminated]), np.array([discount], dtype=np.float32))

    def _write(self, obs, actions, rewards, next_obs, terminated, discounts) -> None:
        count = len(actions)
        if count == 0:
            return
        if count > self.capacity:  # only the newest capacity rows survive anyway
            obs, actions, rewards, next_obs = obs[-self.capacity:], actions[-self.capacity:], \
                rewards[-self.capacity:], next_obs[-self.capacity:]
            terminated, discounts = terminated[-self.capacity:], discounts[-self.capacity:]
            count = self.capacity
        if self.pos + count <= self.capacity:  # contiguous: slice assignment, no index array
            slots = slice(self.pos, self.pos + count)
        else:
            slots = (self.pos + np.arange(count)) % self.capacity
        self.obs[slots] = obs
        self.next_obs[slots] = next_obs
        self.actions[slots] = actions
        self.rewards[slots] = rewards
        self.terminated[slots] = terminated
        self.discounts[slots] = discounts
        if self.prioritized:
            self.priorities[slots] = self.max_priority ** self.alpha
        self.pos = (self.pos + count) % self.capacity
        self.size = min(self.size + count, self.capacity)
        self.writes += count

    def slots_written_since(self, writes: int) -> np.ndarray | slice:
        """Slots (over)written after the memory had made ``writes`` writes (all when more than a
        capacity ago): what a per-slot cache kept since then must forget."""
        new = self.writes - int(writes)
        if new >= self.capacity:
            return slice(None)
        return (self.pos - new + np.arange(new)) % self.capacity

    # ----------------------------------------------------------------- sampling
    def _allocate_batch(self, batch_size: int) -> None:
        self._batch_size = batch_size
        self._b_obs = np.zeros((batch_size, *self.obs_shape), dtype=self.obs_dtype)
        self._b_next_obs = np.zeros_like(self._b_obs)
        self._b_actions = np.zeros(batch_size, dtype=np.int64)
        self._b_rewards = np.zeros(batch_size, dtype=np.float32)
        self._b_terminated = np.zeros(batch_size, dtype=np.float32)
        self._b_discounts = np.zeros(batch_size, dtype=np.float32)
        self._b_weights = np.ones(batch_size, dtype=np.float32)

    def use_batch_buffers(self, buffers: ReplaySample) -> None:
        """Sample into ``buffers`` (arrays of one batch size: views of a larger array, say, as
        the stacked learner's (K, B, ...) batch) instead of buffers of the memory's own."""
        self._batch_size = len(buffers.actions)
        self._b_obs, self._b_next_obs = buffers.obs, buffers.next_obs
        self._b_actions, self._b_rewards = buffers.actions, buffers.rewards
        self._b_terminated, self._b_discounts = buffers.terminated, buffers.discounts
        self._b_weights = buffers.weights
        self._b_weights[:] = 1.0

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplaySample:
        """Draw ``batch_size`` transitions (with replacement) using ``rng``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory; add transitions first")
        if batch_size != self._batch_size:
            self._allocate_batch(batch_size)
        if self.prioritized:
            indices = self._sample_proportional(batch_size, rng)
        else:
            indices = rng.integers(0, self.size, size=batch_size)
        # mode="clip": the indices are valid by construction, and numpy's default mode="raise"
        # with out= goes through a buffered copy that is about 3x slower
        np.take(self.obs, indices, axis=0, out=self._b_obs, mode="clip")
        np.take(self.next_obs, indices, axis=0, out=self._b_next_obs, mode="clip")
        np.take(self.actions, indices, out=self._b_actions, mode="clip")
        np.take(self.rewards, indices, out=self._b_rewards, mode="clip")
        np.take(self.terminated, indices, out=self._b_terminated, mode="clip")
        np.take(self.discounts, indices, out=self._b_discounts, mode="clip")
        return ReplaySample(self._b_obs, self._b_actions, self._b_rewards, self._b_next_obs,
                            self._b_terminated, self._b_discounts, indices, self._b_weights)

    # -------------------------------------------------------------- prioritized
    def _sample_proportional(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        cumulative = np.cumsum(self.priorities[:self.size])
        total = cumulative[-1]
        # stratified: one uniform draw in each of batch_size equal slices of the total priority
        mass = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
        indices = np.minimum(np.searchsorted(cumulative, mass, side="right"), self.size - 1)
        probs = self.priorities[indices] / total
        weights = (self.size * np.maximum(probs, 1e-12)) ** (-self.beta)
        self._b_weights[:] = weights / weights.max()
        return indices

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priorities of sampled ``indices`` from their TD errors (prioritized only)."""
        if not self.prioritized:
            return
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64)) + self.priority_eps
        self.max_priority = max(self.max_priority, float(priorities.max()))
        # a slot sampled twice keeps the last error, as in the reference implementations
        self.priorities[np.asarray(indices, dtype=np.int64)] = priorities ** self.alpha

    # ------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Everything needed to continue exactly, as tensors and Python scalars."""
        n = self.size
        state = {
            "capacity": self.capacity, "pos": self.pos, "size": n, "writes": self.writes,
            "obs": torch.from_numpy(self.obs[:n].copy()),
            "next_obs": torch.from_numpy(self.next_obs[:n].copy()),
            "actions": torch.from_numpy(self.actions[:n].copy()),
            "rewards": torch.from_numpy(self.rewards[:n].copy()),
            "terminated": torch.from_numpy(self.terminated[:n].copy()),
            "discounts": torch.from_numpy(self.discounts[:n].copy()),
            "pending": [[(torch.from_numpy(o.copy()), a, r, torch.from_numpy(no.copy()), t)
                         for (o, a, r, no, t) in env_pending] for env_pending in self._pending],
        }
        if self.prioritized:
            state["priorities"] = torch.from_numpy(self.priorities[:n].copy())
            state["max_priority"] = self.max_priority
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` of a memory with the same capacity and shapes."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay state has capacity {state['capacity']}, this memory "
                             f"{self.capacity}; build the memory with the same config")
        n = int(state["size"])
        self.pos, self.size = int(state["pos"]), n
        self.writes = int(state.get("writes", n))  # (older checkpoints lack it: a cache only loses its hits)
        for name in ("obs", "next_obs", "actions", "rewards", "terminated", "discounts"):
            getattr(self, name)[:n] = state[name].numpy()
        self._pending = [[(o.numpy().copy(), int(a), float(r), no.numpy().copy(), bool(t))
                          for (o, a, r, no, t) in env_pending] for env_pending in state["pending"]]
        if self.prioritized:
            self.priorities[:] = 0.0
            self.priorities[:n] = state["priorities"].numpy()
            self.max_priority = float(state["max_priority"])
