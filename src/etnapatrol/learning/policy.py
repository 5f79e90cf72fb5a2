"""The greedy policy of a fixed Q-network (:class:`QPolicy`) and the helpers of a greedy act:
the observation batch, the masked argmax and the env's legal moves (``mask_illegal``)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch

from .networks import QNetwork

__all__ = ["QPolicy", "action_masks_of", "as_batch", "masked_argmax", "own_mask"]


class QPolicy:
    """Greedy policy of a fixed Q-network: the shared ``PatrolPolicy`` interface
    (``name``, ``reset(env)``, ``act(obs, env, action_mask=None)``), e.g. the best weights."""

    def __init__(self, network: QNetwork, name: str, device: torch.device, bf16: bool = False,
                 action_start: int = 0, masks_illegal: bool = False, training_epsilon: float | None = None) -> None:
        self.network = network.eval()
        self.name = name
        self.device = device
        self.bf16 = bf16
        self.action_start = action_start
        #: picks the best legal move by itself (``DQNConfig.mask_illegal``): ``act`` reads the
        #: env's mask when none is passed, and ``evaluate_policy`` always passes one
        self.masks_illegal = bool(masks_illegal)
        #: the agent's epsilon when the policy was taken (after training: its final epsilon), the
        #: epsilon the ``thesis`` test protocol acts at (:mod:`etnapatrol.measures.evaluation`)
        self.training_epsilon = training_epsilon

    def reset(self, env: Any = None) -> None:
        """Nothing to reset: the greedy policy is memoryless."""

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values (B, n_actions) of a batch of observations, as float32 numpy."""
        with torch.inference_mode():
            q = self.network(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        return q.cpu().numpy()

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        """Greedy action(s) for one observation or a batch, SB3 style: ``(action, None)``."""
        obs, single = as_batch(obs, self.network.obs_shape)
        actions = masked_argmax(self.q_values(obs), action_mask) + self.action_start
        return (actions[0] if single else actions), None

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        """Greedy action for one observation; with a mask (or ``masks_illegal`` and an env),
        the best legal move."""
        return int(self.predict(obs, True, own_mask(self, env, action_mask))[0])


def as_batch(obs: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    """(batch, was_single) of one observation of ``shape`` or a batch (B, *shape)."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.shape == shape:
        return obs[None], True
    if obs.ndim == len(shape) + 1 and obs.shape[1:] == shape:
        return obs, False
    raise ValueError(f"observation shape {obs.shape} fits neither one observation {shape} "
                     f"nor a batch (B, *{shape}); pass observations of the agent's env")


def masked_argmax(q: np.ndarray, action_mask: Any) -> np.ndarray:
    if action_mask is None:
        return q.argmax(axis=1)
    mask = np.broadcast_to(np.asarray(action_mask, dtype=bool), q.shape)
    if not mask.any(axis=1).all():
        raise ValueError("action_mask allows no action for some observation; pass a mask with at "
                         "least one True per row")
    return np.where(mask, q, -np.inf).argmax(axis=1)


def own_mask(policy: Any, env: Any, action_mask: Any) -> Any:
    """The mask a greedy ``act`` uses: the one given, else the env's for a self-masking policy."""
    if action_mask is None and policy.masks_illegal and env is not None:
        return action_masks_of(env)()
    return action_mask


def action_masks_of(env: Any) -> Callable[[], np.ndarray]:
    """``env.action_masks`` (or the unwrapped env's), with the fix when it has none."""
    for candidate in (env, getattr(env, "unwrapped", None)):
        method = getattr(candidate, "action_masks", None)
        if callable(method):
            return method
    raise ValueError(f"mask_illegal=True needs an env with action_masks() (every etnapatrol env has it); "
                     f"{type(env).__name__} has none: set mask_illegal=False or add the method")
