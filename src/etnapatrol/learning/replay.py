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

Observations are stored by the codec that :func:`observation_codec` picks from the observation
space, always losslessly: ``uint8`` images stay ``uint8``; float images (rgb, channels, ego) are
one int32 palette code a cell (:class:`PaletteCodec`; the patrol preset's 10^5 ego transitions
take 0.72 GB instead of 3.6 GB); anything else is ``float32``. A sampled batch is decoded to the
exact float32 values the env produced. Rewards are stored as ``float32``: a peer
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
from numba import njit

__all__ = ["PaletteCodec", "RawCodec", "ReplayMemory", "ReplaySample", "observation_codec"]


def observation_codec(obs_shape: Sequence[int], obs_dtype: Any = np.float32) -> "RawCodec | PaletteCodec":
    """How the memory stores observations of this space, exactly: the one place that decides.

    ``uint8`` observations (the ``rgb255`` images) stay ``uint8``; float images ``(C, H, W)``
    (the rgb, channels and ego views, alone or per drone of a fleet) go through a
    :class:`PaletteCodec`, 4 bytes a cell instead of ``4 C``; anything else (the position) is
    stored as ``float32``. Each is lossless for float32 observations: a sampled batch holds the
    very bits the env produced, so the learning is the same, bit for bit (tested).
    """
    shape = tuple(int(n) for n in obs_shape)
    dtype = np.dtype(obs_dtype)
    if dtype == np.uint8:
        return RawCodec(shape, np.uint8)
    if dtype.kind == "f" and len(shape) == 3:
        return PaletteCodec(shape)
    return RawCodec(shape, np.float32)


class RawCodec:
    """Observations stored as they are, in ``dtype`` (a float64 observation is cast to float32)."""

    kind = "raw"

    def __init__(self, obs_shape: tuple[int, ...], dtype: Any) -> None:
        self.dtype = self.stored_dtype = np.dtype(dtype)
        self.stored_shape = obs_shape

    def encode(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=self.dtype)

    def gather(self, stored: np.ndarray, indices: np.ndarray, out: np.ndarray) -> None:
        # mode="clip": the indices are valid by construction, and numpy's default mode="raise"
        # with out= goes through a buffered copy that is about 3x slower
        np.take(stored, indices, axis=0, out=out, mode="clip")

    def state_dict(self) -> dict:
        return {"kind": self.kind}

    def load_state_dict(self, state: dict) -> None:
        pass


class PaletteCodec:
    """A float image ``(C, H, W)`` stored as one int32 code a cell: the row of its channel vector
    in a palette of the distinct vectors seen so far (``(P, C)``, grown as new ones arrive).

    Lossless by construction: vectors are told apart by their float32 bit patterns, and decoding
    gives back those bits. It pays because the patrol views take few distinct values per cell:
    flags, R/255 and R_abs/255 (from visit counts and whole recovery steps) and the battery
    1 - t/T. The ego view on Etna, 5 x 31 x 29, goes from 17,980 bytes to 3,596, and a full
    patrol memory's palette held 73,250 vectors (1.5 MB; ``benchmarks/patrol_checkpoint.py``).
    Nothing needs to be known up front: a map whose interest takes many values grows the
    palette, never an error. The palette is never pruned: it is bounded by the distinct vectors
    the env can produce, not by the memory's capacity.
    """

    kind = "palette"

    def __init__(self, obs_shape: tuple[int, ...]) -> None:
        self.channels = obs_shape[0]
        self.dtype = np.dtype(np.float32)
        self.stored_dtype = np.dtype(np.int32)
        self.stored_shape = obs_shape[1:]
        self._clear(64)

    def _clear(self, rows: int) -> None:
        self.size = 0
        self._table = np.zeros((rows, self.channels), dtype=np.uint32)  # the vectors' bits
        self._slots = np.full(2 * rows, -1, dtype=np.int32)  # hash slot -> palette row

    def __len__(self) -> int:
        return self.size

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """Codes ``(N, H, W)`` of observations ``(N, C, H, W)``; unseen vectors join the palette."""
        bits = np.ascontiguousarray(obs, dtype=np.float32).view(np.uint32)
        out = np.empty(bits.shape[:1] + self.stored_shape, dtype=np.int32)
        self._reserve(self.size + out.size)
        self.size = _palette_encode_kernel(bits, self._table, self._slots, self.size, out)
        return out

    def _reserve(self, rows: int) -> None:
        """Room for ``rows`` palette rows, with the hash at most half full."""
        if rows <= len(self._table):
            return
        table, size = self._table[:self.size], self.size
        self._clear(1 << int(np.ceil(np.log2(rows))))
        self.size = _palette_encode_kernel(table[:, :, None, None], self._table, self._slots, 0,
                                           np.empty((size, 1, 1), dtype=np.int32))

    def gather(self, stored: np.ndarray, indices: np.ndarray, out: np.ndarray) -> None:
        """Decode the observations at slots ``indices`` of ``stored`` into ``out`` (B, C, H, W)."""
        _palette_gather_kernel(stored, indices, self._table.view(np.float32), out)

    def state_dict(self) -> dict:
        return {"kind": self.kind, "palette": torch.from_numpy(self._table[:self.size].view(np.int32).copy())}

    def load_state_dict(self, state: dict) -> None:
        palette = np.ascontiguousarray(state["palette"].numpy()).view(np.uint32)
        self._clear(64)
        self._reserve(len(palette))
        self.size = _palette_encode_kernel(palette[:, :, None, None], self._table, self._slots, 0,
                                           np.empty((len(palette), 1, 1), dtype=np.int32))


@njit(cache=True)
def _same_vector(table, row, bits, n, r, col):
    for c in range(table.shape[1]):
        if table[row, c] != bits[n, c, r, col]:
            return False
    return True


@njit(cache=True)
def _palette_encode_kernel(bits, table, slots, size, out):
    """Codes out (N, H, W) of the cells of bits (N, C, H, W), the uint32 view of float32 images:
    each cell's C words are looked up in an open-addressing hash (``slots`` -> row of ``table``)
    and appended to ``table`` when unseen. Returns the palette's new size. The caller keeps
    ``slots`` at most half full and ``table`` large enough for every cell to be new."""
    n_obs, channels, height, width = bits.shape
    mask = np.uint64(slots.shape[0] - 1)
    for n in range(n_obs):
        last = -1  # the previous cell's code: neighbours often share a vector (outside the map)
        for r in range(height):
            for col in range(width):
                if last >= 0 and _same_vector(table, last, bits, n, r, col):
                    out[n, r, col] = last
                    continue
                h = np.uint64(14695981039346656037)  # FNV-1a over the cell's words
                for c in range(channels):
                    h = (h ^ np.uint64(bits[n, c, r, col])) * np.uint64(1099511628211)
                j = h & mask
                while True:
                    code = slots[j]
                    if code < 0:  # unseen: a new palette row
                        for c in range(channels):
                            table[size, c] = bits[n, c, r, col]
                        slots[j] = size
                        code = size
                        size += 1
                        break
                    if _same_vector(table, code, bits, n, r, col):
                        break
                    j = (j + np.uint64(1)) & mask
                out[n, r, col] = code
                last = code
    return size


@njit(cache=True)
def _palette_gather_kernel(stored, indices, table, out):
    """out[b, c] = table[stored[indices[b]], c]: decode the sampled slots (B, C, H, W)."""
    _, height, width = stored.shape
    channels = table.shape[1]
    for b in range(indices.shape[0]):
        i = indices[b]
        for c in range(channels):  # a channel plane at a time: the writes run contiguous
            for r in range(height):
                for col in range(width):
                    out[b, c, r, col] = table[stored[i, r, col], c]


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
        Shape and dtype of one observation (stored by :func:`observation_codec`).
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
        self.codec = observation_codec(self.obs_shape, obs_dtype)
        self.obs_dtype = self.codec.dtype  # of a sampled batch
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.n_envs = int(n_envs)
        self.prioritized = bool(prioritized)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.priority_eps = float(priority_eps)

        # as the codec stores them (codes for images): read them with observations(). np.zeros,
        # not zeros_like: calloc'd pages are touched only once written (zeros_like writes every
        # byte of the buffer before any step)
        self.obs = np.zeros((self.capacity, *self.codec.stored_shape), dtype=self.codec.stored_dtype)
        self.next_obs = np.zeros(self.obs.shape, dtype=self.obs.dtype)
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
        obs = self.codec.encode(np.asarray(obs).reshape(-1, *self.obs_shape))
        next_obs = self.codec.encode(np.asarray(next_obs).reshape(-1, *self.obs_shape))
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
        self.codec.gather(self.obs, indices, self._b_obs)
        self.codec.gather(self.next_obs, indices, self._b_next_obs)
        np.take(self.actions, indices, out=self._b_actions, mode="clip")
        np.take(self.rewards, indices, out=self._b_rewards, mode="clip")
        np.take(self.terminated, indices, out=self._b_terminated, mode="clip")
        np.take(self.discounts, indices, out=self._b_discounts, mode="clip")
        return ReplaySample(self._b_obs, self._b_actions, self._b_rewards, self._b_next_obs,
                            self._b_terminated, self._b_discounts, indices, self._b_weights)

    def observations(self, slots: np.ndarray) -> np.ndarray:
        """The observations stored in ``slots``, decoded (a new array)."""
        return self._decoded(self.obs, slots)

    def next_observations(self, slots: np.ndarray) -> np.ndarray:
        """The next observations stored in ``slots``, decoded (a new array)."""
        return self._decoded(self.next_obs, slots)

    def _decoded(self, stored: np.ndarray, slots: np.ndarray) -> np.ndarray:
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        out = np.empty((len(slots), *self.obs_shape), dtype=self.obs_dtype)
        self.codec.gather(stored, slots, out)
        return out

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
            "codec": self.codec.state_dict(),  # obs, next_obs and pending hold its stored form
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
        """Restore a :meth:`state_dict` of a memory with the same capacity and shapes.

        A state from before the codecs (no ``"codec"``: observations as float32 or uint8) is
        encoded on the way in, so an older checkpoint resumes to the same result.
        """
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay state has capacity {state['capacity']}, this memory "
                             f"{self.capacity}; build the memory with the same config")
        codec = state.get("codec", {"kind": "raw"})
        if codec["kind"] == self.codec.kind:
            self.codec.load_state_dict(codec)
            stored = lambda array: array  # noqa: E731
        elif codec["kind"] == "raw":
            stored = self._encode_rows
        else:
            raise ValueError(f"replay state stores observations as {codec['kind']!r}, this memory "
                             f"as {self.codec.kind!r}; build the memory for the same observation space")
        n = int(state["size"])
        self.pos, self.size = int(state["pos"]), n
        self.writes = int(state.get("writes", n))  # (older checkpoints lack it: a cache only loses its hits)
        for name in ("obs", "next_obs"):
            getattr(self, name)[:n] = stored(state[name].numpy())
        for name in ("actions", "rewards", "terminated", "discounts"):
            getattr(self, name)[:n] = state[name].numpy()
        def one(observation: torch.Tensor) -> np.ndarray:
            return stored(observation.numpy()[None])[0].copy()

        self._pending = [[(one(o), int(a), float(r), one(no), bool(t)) for (o, a, r, no, t) in env_pending]
                         for env_pending in state["pending"]]
        if self.prioritized:
            self.priorities[:] = 0.0
            self.priorities[:n] = state["priorities"].numpy()
            self.max_priority = float(state["max_priority"])

    def _encode_rows(self, observations: np.ndarray, chunk: int = 256) -> np.ndarray:
        """Stored form of raw observations, a chunk at a time (an old checkpoint's 10^5 rows)."""
        out = np.empty((len(observations), *self.codec.stored_shape), dtype=self.codec.stored_dtype)
        for start in range(0, len(observations), chunk):
            out[start:start + chunk] = self.codec.encode(observations[start:start + chunk])
        return out
