"""Q(s', . ; theta^-) kept per replay slot between target updates (``DQNConfig.target_cache``)."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
import torch

from .replay import ReplayMemory, ReplaySample

__all__ = ["TargetQCache"]


class TargetQCache:
    """Q(s', . ; theta^-) of every replay slot, computed once per target network.

    The target network changes only at a target update (once per episode in the presets), while
    each gradient step evaluates it on a batch of next observations drawn from a memory of
    ``memory_size`` transitions: over an episode, every slot is drawn many times with the same
    weights. The cache keeps the values per slot, forgets a slot when the memory overwrites it and
    everything at a target update. When a batch needs a slot it lacks, it evaluates *every* slot
    it lacks in one forward pass, as long as they are at most ``eager_rows``: the whole memory
    after a target update, then the few new transitions since the last pass (a forward of a few
    rows costs about what one row costs: the weights are read either way). A larger memory
    evaluates only the batch's missing rows. The target values are those of the uncached computation (same
    weights, same inputs, to float32 rounding); the cache is part of the checkpoint, so that a
    resumed run evaluates the same rows.
    """

    def __init__(self, capacity: int, n_actions: int, device: torch.device,
                 eager_rows: int = 1024) -> None:
        self.eager_rows = int(eager_rows)
        self.values = torch.zeros((capacity, n_actions), dtype=torch.float32, device=device)
        self.valid = np.zeros(capacity, dtype=bool)
        self.n_valid = 0  # valid.sum(), kept so that a large memory is not scanned at every step
        self.writes_seen = 0  # memory.writes when the cache last looked at the memory
        self.hits = 0  #: batch rows served from the cache
        self.evaluated = 0  #: slots evaluated

    def clear(self) -> None:
        """Forget every value (the target network changed)."""
        self.valid[:] = False
        self.n_valid = 0

    def lookup(self, memory: ReplayMemory, batch: ReplaySample,
               evaluate: Callable[[np.ndarray], torch.Tensor]) -> torch.Tensor:
        """Q-values (B, n_actions) of the next observations of ``batch`` (slots ``batch.indices``
        of ``memory``); ``evaluate(next_obs)`` computes missing ones (the memory's, in a batch)."""
        if memory.writes != self.writes_seen:
            stale = memory.slots_written_since(self.writes_seen)
            self.n_valid -= int(np.count_nonzero(self.valid[stale]))
            self.valid[stale] = False
            self.writes_seen = memory.writes
        indices = batch.indices
        missing = ~self.valid[indices]
        if missing.any():
            if len(memory) - self.n_valid <= self.eager_rows:
                slots = np.flatnonzero(~self.valid[:len(memory)])
                next_obs = memory.next_observations(slots)
            else:
                slots, first = np.unique(indices[missing], return_index=True)
                next_obs = batch.next_obs[np.flatnonzero(missing)[first]]
            self.values[torch.from_numpy(slots)] = evaluate(next_obs).float()
            self.valid[slots] = True
            self.n_valid += len(slots)
            self.evaluated += len(slots)
        self.hits += int(len(indices) - missing.sum())
        return self.values[torch.from_numpy(indices)]

    def state_dict(self) -> dict[str, Any]:
        return {"values": self.values.cpu().clone(), "valid": torch.from_numpy(self.valid.copy()),
                "writes_seen": self.writes_seen}

    def load_state_dict(self, state: Mapping[str, Any] | None) -> None:
        """Restore a :meth:`state_dict`; ``None`` (a checkpoint without one) starts empty."""
        if state is None or tuple(state["values"].shape) != tuple(self.values.shape):
            self.clear()
            return
        self.values.copy_(state["values"])
        self.valid[:] = state["valid"].numpy()
        self.n_valid = int(np.count_nonzero(self.valid))
        self.writes_seen = int(state["writes_seen"])
