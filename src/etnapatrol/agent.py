"""DQN and Double DQN agents (thesis 3.5-3.6, Algorithms 3.3-3.4, Tables 4.2 and 5.2; SPEC §4).

One agent, two independent switches:

- ``target``: ``"max"`` is the DQN target of eq. 3.13, ``y = r + gamma max_a' Q(s', a'; theta^-)``;
  ``"double"`` is the Double-DQN target of eq. 3.17, ``y = r + gamma Q(s', argmax_a' Q(s', a';
  theta); theta^-)`` (online network selects, target network evaluates, per sample).
- ``target_update``: ``"hard"`` copies theta -> theta^- every ``target_update_every`` episodes
  (or env steps); ``"soft"`` moves theta^- <- tau theta + (1 - tau) theta^- with that period.

Presets (:meth:`DQNConfig.preset`): ``dqn`` = max target + hard copy every 100 episodes;
``ddqn`` = double target + soft update tau = 0.125 once per episode; ``tuned`` = ``ddqn`` with the
hyperparameters of Table 5.2. The thesis' code ancestor already used the double target in its
"DQN": there the comparison is ``preset("ddqn", target_update="hard", target_update_every=100)``.

The loop (:meth:`DQNAgent.learn`), as in Algorithm 3.4: epsilon-greedy acting with epsilon decayed
linearly *per episode* to a floor; every transition into the replay memory; once the memory holds
``learning_starts`` transitions (default: one batch), ``replay_ratio`` gradient steps (Huber loss
eq. 3.16, Adam) per environment step; bootstrap through truncation (the battery limit) but not
through termination; target update per episode (or per step); the weights of the best episode
(by episode reward, as the thesis) and the last weights are kept.

Works with any Gymnasium environment with a ``Box`` observation and ``Discrete`` actions, and
with a Gymnasium ``VectorEnv`` (gymnasium 1.x next-step or same-step autoreset: the transition
that crosses an auto-reset never enters the memory).

Two ways of computing the same update faster, on by default: :class:`TargetQCache` keeps the
target network's values per replay slot between target updates (``target_cache``), and
:class:`etnapatrol.fused.FusedQUpdate` writes the gradient step out layer by layer for the plain
conv and mlp networks (``fused_update``; a dueling head keeps autograd).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from .dynamics import MIRRORS
from .fused import FusedQUpdate, td_target
from .networks import QNetwork, build_q_network, check_network_input, layer_sizes
from .replay import ReplayMemory, ReplaySample

__all__ = ["DQNConfig", "DQNAgent", "QPolicy", "PRESETS", "AGENT_FILE_FORMAT"]

AGENT_FILE_FORMAT = "etnapatrol.DQNAgent/1"


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of a DQN / Double-DQN agent. Defaults: Table 4.2 and the ``ddqn`` preset.

    Build variants with :meth:`preset` (``"dqn"``, ``"ddqn"``, ``"tuned"``) and overrides, or with
    ``dataclasses.replace``. :meth:`validate` checks every value and raises one ``ValueError``
    naming the field and the fix.
    """

    # --- algorithm switches (SPEC §4) ---
    target: Literal["max", "double"] = "double"
    """Bootstrap target: "max" = DQN (eq. 3.13), "double" = Double DQN (eq. 3.17)."""
    target_update: Literal["hard", "soft"] = "soft"
    """How theta^- follows theta: "hard" copy, or "soft" Polyak average with ``tau``."""
    target_update_every: int = 1
    """Period of the target update, in units of ``target_update_per`` (thesis C = 100 episodes
    for the hard copy of the ``dqn`` preset; 1 for the per-episode soft update)."""
    target_update_per: Literal["episode", "step"] = "episode"
    """Unit of ``target_update_every``: finished episodes (thesis) or environment steps (SB3)."""
    tau: float = 0.125
    """Soft-update rate: theta^- <- tau theta + (1 - tau) theta^- (thesis code: 0.125)."""
    # --- Table 4.2 ---
    gamma: float = 0.99
    """Discount factor gamma (Table 4.2)."""
    learning_rate: float = 1e-3
    """Adam learning rate alpha (Table 4.2: 1e-3; Table 5.2: 1e-4)."""
    learning_rate_final: float | None = None
    """None = constant learning rate (thesis); else it falls linearly from ``learning_rate`` to
    this value over ``learning_rate_decay_steps`` env steps, then stays there."""
    learning_rate_decay_steps: int = 0
    """Length in env steps of the learning-rate decay (with ``learning_rate_final``)."""
    batch_size: int = 256
    """Transitions per gradient step (Table 4.2: 256; Table 5.2: 32)."""
    memory_size: int = 1000
    """Replay memory capacity N_replay in transitions (Tables 4.2 and 5.2: 1000)."""
    epsilon_start: float = 1.0
    """Exploration rate at episode 0."""
    epsilon_decay: float = 7e-4
    """Linear decrease of epsilon per finished episode (Table 4.2: 7e-4; Table 5.2: 2e-3)."""
    epsilon_floor: float = 0.01
    """Lowest epsilon (thesis 5.4: 0.01)."""
    # --- schedule of the updates ---
    learning_starts: int | None = None
    """Memory size at which gradient steps start; None = as soon as it holds one batch."""
    replay_ratio: float = 1.0
    """Gradient steps per environment step (1 = thesis; 0.5 = one step every two env steps)."""
    huber_delta: float = 1.0
    """Threshold delta of the Huber loss (eq. 3.16; Keras default 1)."""
    max_grad_norm: float | None = None
    """Clip the gradient norm to this value; None = no clipping (thesis; SB3 uses 10)."""
    adam_eps: float = 1e-7
    """Adam epsilon (Keras default 1e-7, as the thesis; torch and SB3 use 1e-8)."""
    # --- options beyond the thesis ---
    n_step: int = 1
    """n-step returns (1 = one-step target of the thesis)."""
    prioritized: bool = False
    """Proportional prioritized replay (Schaul et al. 2016)."""
    per_alpha: float = 0.6
    """Prioritized replay: priority exponent alpha."""
    per_beta: float = 0.4
    """Prioritized replay: importance-weight exponent beta (kept constant)."""
    per_eps: float = 1e-6
    """Prioritized replay: constant added to |TD error|."""
    dueling: bool = False
    """Dueling head Q = V + A - mean(A) instead of the last linear layer."""
    network: Literal["conv", "mlp", "auto"] = "auto"
    """Q-network kind: "conv" (thesis, image obs), "mlp" (vector obs), "auto" (from obs rank)."""
    network_size: float = 1.0
    """Table 5.1 size multiplier: 2, 1 (nominal F=8, L1=L2=1024), 0.5, 0.25, 0.1."""
    conv_padding: int = 0
    """Zero padding of the 5x5 convolution; 0 ("valid") gives the thesis' 1.35 M parameters."""
    # --- compute ---
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    """Torch device; "auto" = cuda when available."""
    bf16: bool = False
    """Gradient steps in bfloat16: the products of the written-out step run on bfloat16 copies of
    the online weights (torch.autocast in the autograd step), a bfloat16 copy of the target
    network is refreshed at every target update; loss, gradients, Adam and weights stay float32,
    and acting (a matrix-vector product, nothing to gain) stays float32. Uses AMX on this CPU:
    1.6x at batch 256, nothing at batch 32 (benchmarks/bench_train.py)."""
    torch_threads: int | None = None
    """torch.set_num_threads at construction (a process-wide setting); None = leave it."""
    adam_fused: bool | None = None
    """Adam(fused=True); None = fused where this torch supports it on the device."""
    fused_update: bool = True
    """The gradient step written out layer by layer (:class:`etnapatrol.fused.FusedQUpdate`: one
    forward for s and s', no autograd graph), for the conv and mlp networks without a dueling
    head; the autograd step otherwise. Same update to float32 rounding."""
    target_cache: bool = True
    """Keep Q(s', . ; theta^-) per replay slot between target updates (:class:`TargetQCache`):
    the same targets, without evaluating the target network on rows it has seen. Off by itself
    when the target network changes at every step."""
    bootstrap_truncation: bool = True
    """Bootstrap through a truncation (the battery limit), as SPEC §4 asks: right when the time
    left is not in the observation. False: a truncation ends the return like a termination,
    which is right when the observation carries the battery (the ``ego`` view; Pardo et al.
    2018, "Time limits in reinforcement learning")."""
    augment: Literal["none", "mirrors"] = "none"
    """"mirrors": store each transition four times, as flown and mirrored left-right, up-down and
    both (images, with the moves mirrored: :data:`etnapatrol.dynamics.MIRRORS`), so that what is
    learnt at one place and heading serves the mirrored ones (the drone-centred view makes them
    look alike). For image observations of the 8-move patrol env. Beyond the thesis."""
    mask_illegal: bool = False
    """The greedy policy picks the best *legal* move (the env's ``action_masks()``, the
    convention of SB3-contrib's MaskablePPO), in training and in every evaluation, so that it
    never asks for a move off the area (an illegal move leaves the view nearly unchanged, and
    a greedy policy that picks one picks it again). Exploration still tries all moves, so every
    move's value is learnt and the target's maximum over all moves stays grounded. Needs an env
    with ``action_masks()`` (every etnapatrol env). Beyond the thesis."""
    budget_overrides: bool = True
    """Let a budget's ``agent_overrides`` apply (the quick budget's bf16 and one gradient step
    every 5 moves, which make the thesis' 1.35 M-parameter network affordable on a CPU). The
    patrol preset, whose small network fits the quick budget's time at its own settings, opts out."""
    # --- kept weights ---
    keep_best: Literal["reward", "evaluation"] = "reward"
    """Which weights are kept as "best": those of the training episode of highest reward (the
    thesis' rule: a noisy snapshot taken with exploration on), or those that scored best in a
    periodic greedy evaluation on held-out starts (the practice of SB3's EvalCallback; the
    training loop evaluates and calls :meth:`DQNAgent.offer_best`)."""
    eval_every: int = 10
    """With ``keep_best="evaluation"``: evaluate the greedy policy every this many episodes."""
    eval_episodes: int = 8
    """With ``keep_best="evaluation"``: held-out episodes per evaluation."""
    eval_metric: str = "weighted_idleness"
    """With ``keep_best="evaluation"``: the figure of merit that ranks the evaluations ("return"
    or any metric of :mod:`etnapatrol.metrics`; the stuck-proof weighted idleness by default)."""

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "DQNConfig":
        """Config of a named preset (``dqn``, ``ddqn``, ``tuned``) with field ``overrides``."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; use one of {sorted(PRESETS)}")
        values = dict(PRESETS[name])
        _check_field_names(overrides, f"DQNConfig.preset({name!r}, ...)")
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "DQNConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        _check_field_names(values, "DQNConfig.from_dict")
        return cls(**dict(values))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON- and ``weights_only``-safe)."""
        return dataclasses.asdict(self)

    @property
    def algorithm(self) -> str:
        """Short name: "DQN" (max target) or "DDQN" (double target)."""
        return "DDQN" if self.target == "double" else "DQN"

    def validate(self, obs_shape: tuple[int, ...] | None = None,
                 n_actions: int | None = None) -> "DQNConfig":
        """Raise ``ValueError`` naming the field and the fix for any impossible value.

        With ``obs_shape``, also check that the network can take such observations. Returns self.
        """
        choices = {"target": ("max", "double"), "target_update": ("hard", "soft"),
                   "keep_best": ("reward", "evaluation"), "augment": ("none", "mirrors"),
                   "target_update_per": ("episode", "step"), "network": ("conv", "mlp", "auto"),
                   "device": ("cpu", "cuda", "auto")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}={getattr(self, name)!r} is unknown; use one of {allowed}")

        def need(condition: bool, name: str, fix: str) -> None:
            if not condition:
                raise ValueError(f"{name}={getattr(self, name)!r} is impossible: {fix}")

        need(_is_int(self.batch_size) and self.batch_size >= 1, "batch_size", "use a positive integer")
        if obs_shape is not None and self.augment == "mirrors":
            need(len(obs_shape) == 3 and n_actions == 8, "augment",
                 "mirroring needs image observations (C, H, W) and the patrol env's 8 moves")
        need(_is_int(self.eval_every) and self.eval_every >= 1, "eval_every", "use a positive number of episodes")
        need(_is_int(self.eval_episodes) and self.eval_episodes >= 1, "eval_episodes", "use a positive number of episodes")
        need(_is_int(self.memory_size) and self.memory_size >= 1, "memory_size", "use a positive integer")
        need(self.batch_size <= self.memory_size, "batch_size",
             f"a batch cannot be larger than the replay memory (memory_size={self.memory_size}); "
             f"lower batch_size or raise memory_size")
        need(self.learning_rate > 0, "learning_rate", "the learning rate must be positive (thesis 1e-3)")
        need(self.learning_rate_final is None or self.learning_rate_final >= 0, "learning_rate_final",
             "use None (constant) or a non-negative final learning rate")
        need(_is_int(self.learning_rate_decay_steps) and self.learning_rate_decay_steps >= 0 and
             (self.learning_rate_final is None or self.learning_rate_decay_steps >= 1),
             "learning_rate_decay_steps", "use a positive number of env steps with learning_rate_final")
        need(0.0 <= self.gamma <= 1.0, "gamma", "the discount must lie in [0, 1] (thesis 0.99)")
        need(0.0 < self.tau <= 1.0, "tau", "the soft-update rate must lie in (0, 1] (thesis 0.125)")
        need(_is_int(self.target_update_every) and self.target_update_every >= 1,
             "target_update_every", "use a positive integer number of episodes or steps")
        need(0.0 <= self.epsilon_floor <= 1.0, "epsilon_floor", "use a probability in [0, 1]")
        need(self.epsilon_floor <= self.epsilon_start <= 1.0, "epsilon_start",
             "use a probability in [epsilon_floor, 1]")
        need(self.epsilon_decay >= 0, "epsilon_decay", "use a non-negative decay per episode")
        need(self.learning_starts is None or (_is_int(self.learning_starts) and
                                              self.batch_size <= self.learning_starts),
             "learning_starts", f"use None or an integer >= batch_size ({self.batch_size})")
        need(self.learning_starts is None or self.learning_starts <= self.memory_size,
             "learning_starts", f"the memory never holds more than memory_size={self.memory_size}")
        need(self.replay_ratio > 0 and math.isfinite(self.replay_ratio), "replay_ratio",
             "use a positive number of gradient steps per environment step (thesis 1)")
        need(self.huber_delta > 0, "huber_delta", "use a positive threshold (Keras default 1)")
        need(self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm",
             "use None (no clipping) or a positive norm")
        need(self.adam_eps > 0, "adam_eps", "use a small positive number")
        need(_is_int(self.n_step) and self.n_step >= 1, "n_step", "use an integer >= 1")
        need(self.per_alpha >= 0, "per_alpha", "use a non-negative exponent")
        need(self.per_beta >= 0, "per_beta", "use a non-negative exponent")
        need(self.per_eps > 0, "per_eps", "use a small positive number")
        need(_is_int(self.conv_padding) and self.conv_padding >= 0, "conv_padding",
             "use a non-negative integer")
        for flag in ("bf16", "fused_update", "target_cache", "dueling", "prioritized", "mask_illegal"):
            need(isinstance(getattr(self, flag), (bool, np.bool_)), flag, "use True or False")
        need(self.torch_threads is None or (_is_int(self.torch_threads) and self.torch_threads >= 1),
             "torch_threads", "use None or a positive integer")
        layer_sizes(self.network_size)  # raises with the list of Table 5.1 sizes
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("device='cuda' but torch sees no CUDA device; use device='cpu' or 'auto'")
        if obs_shape is not None:
            check_network_input(self.network, obs_shape, self.conv_padding)
        if n_actions is not None and n_actions < 1:
            raise ValueError(f"the environment has {n_actions} actions; it needs at least 1")
        return self


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_field_names(values: Mapping[str, Any], where: str) -> None:
    names = {f.name for f in dataclasses.fields(DQNConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown DQNConfig field(s) {unknown}; valid fields are "
                         f"{sorted(names)}")


#: SPEC §4 presets: field values applied on top of the DQNConfig defaults (Table 4.2).
PRESETS: dict[str, dict[str, Any]] = {
    "dqn": dict(target="max", target_update="hard", target_update_every=100,
                target_update_per="episode"),
    "ddqn": dict(target="double", target_update="soft", tau=0.125, target_update_every=1,
                 target_update_per="episode"),
    "tuned": dict(target="double", target_update="soft", tau=0.125, target_update_every=1,
                  target_update_per="episode", batch_size=32, learning_rate=1e-4,
                  epsilon_decay=2e-3),
    # The thesis' appendix code (SPEC §4.1): replay deque(maxlen=10000), discount 0.95,
    # epsilon = max(1 - episode / 1500, 0.1), a gradient step once the memory holds more than a
    # batch, soft update tau = 0.125 after every episode, Adam 1e-3, batch 256.
    "appendix": dict(target="double", target_update="soft", tau=0.125, target_update_every=1,
                     target_update_per="episode", memory_size=10_000, gamma=0.95,
                     epsilon_decay=1 / 1500, epsilon_floor=0.1, learning_starts=257),
    # The same code with Table 5.2's tuned batch and learning rate.
    "appendix-tuned": dict(target="double", target_update="soft", tau=0.125, target_update_every=1,
                           target_update_per="episode", memory_size=10_000, gamma=0.95,
                           epsilon_decay=1 / 1500, epsilon_floor=0.1, learning_starts=33,
                           batch_size=32, learning_rate=1e-4),
    # Beyond the thesis: the agent that learns the patrol (README, "An agent that learns the
    # patrol"). It reads the drone-centred view with the battery left and is paid r_max for every
    # first visit (training.PRESET_RUN), so a truncation ends the return; Double DQN with 3-step
    # returns and a discount of 0.98 (about 50 moves ahead: far enough to cross the Alps'
    # connectors, which 0.95 was not), a memory of 100,000 filled four times a move by the mirror
    # images, target copies every 1,000 env steps, epsilon at its floor after 40% of the episodes,
    # a greedy choice among legal moves only (exploration still tries all), and the weights of
    # the best periodic greedy evaluation. At quick it trains 160 episodes (PRESET_RUN).
    "patrol": dict(target="double", target_update="hard", target_update_per="step",
                   target_update_every=1000, network="conv", network_size=0.5, batch_size=64,
                   learning_rate=5e-4, memory_size=100_000, gamma=0.98, n_step=3,
                   epsilon_decay=0.95 / 600, epsilon_floor=0.05, learning_starts=1000,
                   replay_ratio=1.0, augment="mirrors", bootstrap_truncation=False,
                   mask_illegal=True, keep_best="evaluation", budget_overrides=False),
}


# ---------------------------------------------------------------------------- env plumbing
class _SingleEnvCollector:
    """Steps one ``gymnasium.Env``; resets lazily, at the start of the next episode, so that a
    checkpoint taken between episodes holds the env's RNG *before* that reset."""

    n_envs = 1
    vector = False

    def __init__(self, env: gym.Env, obs_shape: tuple[int, ...]) -> None:
        self.env = env
        self.obs = np.zeros((1, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.needs_reset = True
        self.valid = np.ones(1, dtype=bool)

    def observe(self, seed: int | None) -> np.ndarray:
        if self.needs_reset:
            obs, _ = self.env.reset(seed=seed)
            self.obs[0] = obs
            self.needs_reset = False
        return self.obs

    def step(self, actions: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(int(actions[0]))
        self.next_obs[0] = obs
        done = bool(terminated) or bool(truncated)
        self.needs_reset = done
        result = (self.next_obs, np.array([float(reward)], dtype=np.float32),
                  np.array([bool(terminated)]), np.array([bool(truncated)]), self.valid,
                  {0: info} if done else {})
        self.obs, self.next_obs = self.next_obs, self.obs  # the next obs becomes the current one
        return result

    def rng_generators(self) -> list[np.random.Generator]:
        return [self.env.unwrapped.np_random]


def _training_masks(env: Any, n_envs: int) -> Callable[[], np.ndarray]:
    """The legal moves (n_envs, n_actions) of a training env's current states, every move allowed
    where none is legal (a cell with no flyable neighbour); rows that autoreset are ignored."""
    action_masks = _action_masks_of(env)

    def masks() -> np.ndarray:
        out = np.array(action_masks(), dtype=bool).reshape(n_envs, -1)
        out[~out.any(axis=1)] = True
        return out

    return masks


def _own_mask(policy: Any, env: Any, action_mask: Any) -> Any:
    """The mask a greedy ``act`` uses: the one given, else the env's for a self-masking policy."""
    if action_mask is None and policy.masks_illegal and env is not None:
        return _action_masks_of(env)()
    return action_mask


def _action_masks_of(env: Any) -> Callable[[], np.ndarray]:
    """``env.action_masks`` (or the unwrapped env's), with the fix when it has none."""
    for candidate in (env, getattr(env, "unwrapped", None)):
        method = getattr(candidate, "action_masks", None)
        if callable(method):
            return method
    raise ValueError(f"mask_illegal=True needs an env with action_masks() (every etnapatrol env has it); "
                     f"{type(env).__name__} has none: set mask_illegal=False or add the method")


class _VectorEnvCollector:
    """Steps a ``gymnasium.vector.VectorEnv`` with next-step or same-step autoreset."""

    vector = True

    def __init__(self, env: gym.vector.VectorEnv, obs_shape: tuple[int, ...]) -> None:
        self.env = env
        self.n_envs = int(env.num_envs)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        mode = getattr(mode, "value", mode)
        if mode not in ("NextStep", "SameStep"):
            raise ValueError(f"vector env autoreset_mode {mode!r} is not supported; use "
                             f"AutoresetMode.NEXT_STEP (gymnasium default) or SAME_STEP")
        self.same_step = mode == "SameStep"
        self.obs = np.zeros((self.n_envs, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.store_obs = np.zeros_like(self.obs)
        self.autoreset = np.zeros(self.n_envs, dtype=bool)
        self.needs_reset = True

    def observe(self, seed: int | None) -> np.ndarray:
        if self.needs_reset:
            obs, _ = self.env.reset(seed=seed)
            self.obs[:] = obs
            self.autoreset[:] = False
            self.needs_reset = False
        return self.obs

    def step(self, actions: np.ndarray):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        done = terminated | truncated
        valid = ~self.autoreset  # next-step mode: this step only reset those envs
        self.store_obs[:] = obs
        final_infos: dict[int, dict] = {}
        done_rows = np.flatnonzero(done & valid)
        if self.same_step:
            if len(done_rows):
                final_obs = infos["final_obs"]
                for i in done_rows:
                    self.store_obs[i] = final_obs[i]
                final_infos = {int(i): _row_info(infos.get("final_info", {}), i) for i in done_rows}
        else:
            final_infos = {int(i): _row_info(infos, i) for i in done_rows}
            self.autoreset = done.copy()
        self.next_obs[:] = obs
        self.obs, self.next_obs = self.next_obs, self.obs  # keep the caller's obs intact
        return (self.store_obs, np.asarray(rewards, dtype=np.float32), terminated, truncated,
                valid, final_infos)

    def rng_generators(self) -> list[np.random.Generator]:
        generators = []
        for sub_env in getattr(self.env, "envs", []):  # SyncVectorEnv
            generators.append(sub_env.unwrapped.np_random)
        base = self.env.unwrapped
        # a numpy-batched env with one generator per sub-env (PatrolVectorEnv keeps them in _rngs)
        generators.extend(getattr(base, "rngs", None) or getattr(base, "_rngs", None) or [])
        own = getattr(base, "np_random", None)
        if isinstance(own, np.random.Generator):  # (SyncVectorEnv's is the tuple of its envs')
            generators.append(own)
        return generators


def _row_info(infos: Mapping[str, Any], row: int) -> dict[str, Any]:
    """Info of env ``row`` from a vector env's batched info dict (``_key`` masks honoured)."""
    out = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        if mask is not None and not bool(np.asarray(mask)[row]):
            continue
        try:
            out[key] = value[row]
        except (TypeError, IndexError, KeyError):
            continue
    return out


def _info_floats(info: Mapping[str, Any]) -> dict[str, float]:
    """Every real number of an info dict, as float (bools and arrays left out)."""
    out = {}
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            continue
        if isinstance(value, (int, float, np.integer, np.floating)):
            out[key] = float(value)
        elif isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
            out[key] = float(value)
    return out


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _make_optimizer(params, config: DQNConfig, device: torch.device) -> torch.optim.Adam:
    kwargs = dict(lr=config.learning_rate, eps=config.adam_eps)
    if config.adam_fused is False:
        return torch.optim.Adam(params, **kwargs)
    try:
        return torch.optim.Adam(params, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):
        if config.adam_fused:
            raise
        return torch.optim.Adam(params, **kwargs)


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
                next_obs = memory.next_obs[slots]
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


# ---------------------------------------------------------------------------- policies
class QPolicy:
    """Greedy policy of a fixed Q-network: the shared ``PatrolPolicy`` interface
    (``name``, ``reset(env)``, ``act(obs, env, action_mask=None)``), e.g. the best weights."""

    def __init__(self, network: QNetwork, name: str, device: torch.device, bf16: bool = False,
                 action_start: int = 0, masks_illegal: bool = False) -> None:
        self.network = network.eval()
        self.name = name
        self.device = device
        self.bf16 = bf16
        self.action_start = action_start
        #: picks the best legal move by itself (``DQNConfig.mask_illegal``): ``act`` reads the
        #: env's mask when none is passed, and ``evaluate_policy`` always passes one
        self.masks_illegal = bool(masks_illegal)

    def reset(self, env: Any = None) -> None:
        """Nothing to reset: the greedy policy is memoryless."""

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values (B, n_actions) of a batch of observations, as float32 numpy."""
        with torch.inference_mode():
            q = self.network(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        return q.cpu().numpy()

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        """Greedy action(s) for one observation or a batch, SB3 style: ``(action, None)``."""
        obs, single = _as_batch(obs, self.network.obs_shape)
        actions = _masked_argmax(self.q_values(obs), action_mask) + self.action_start
        return (actions[0] if single else actions), None

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        """Greedy action for one observation; with a mask (or ``masks_illegal`` and an env),
        the best legal move."""
        return int(self.predict(obs, True, _own_mask(self, env, action_mask))[0])



def _as_batch(obs: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    """(batch, was_single) of one observation of ``shape`` or a batch (B, *shape)."""
    obs = np.asarray(obs, dtype=np.float32)
    if obs.shape == shape:
        return obs[None], True
    if obs.ndim == len(shape) + 1 and obs.shape[1:] == shape:
        return obs, False
    raise ValueError(f"observation shape {obs.shape} fits neither one observation {shape} "
                     f"nor a batch (B, *{shape}); pass observations of the agent's env")


def _autocast(device: torch.device, enabled: bool):
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _masked_argmax(q: np.ndarray, action_mask: Any) -> np.ndarray:
    if action_mask is None:
        return q.argmax(axis=1)
    mask = np.broadcast_to(np.asarray(action_mask, dtype=bool), q.shape)
    if not mask.any(axis=1).all():
        raise ValueError("action_mask allows no action for some observation; pass a mask with at "
                         "least one True per row")
    return np.where(mask, q, -np.inf).argmax(axis=1)


# ---------------------------------------------------------------------------- the agent
class DQNAgent:
    """DQN / Double-DQN agent on a Gymnasium env (Box obs, Discrete actions) or a VectorEnv.

    >>> agent = DQNAgent(env, DQNConfig.preset("tuned"), seed=0).learn(total_episodes=1500)
    >>> action, _ = agent.predict(obs)            # greedy, SB3 style
    >>> agent.save("agent.pt"); agent = DQNAgent.load("agent.pt", env=env)

    Parameters
    ----------
    env:
        ``gymnasium.Env`` or ``gymnasium.vector.VectorEnv``; may be None when ``observation_space``
        and ``action_space`` are given (a policy loaded for prediction only).
    config:
        :class:`DQNConfig` (default: the ``ddqn`` preset with Table 4.2 values).
    seed:
        Seeds everything: network initialisation, exploration and replay sampling (one
        ``np.random.Generator``), and the env's first ``reset(seed=seed)``.
    """

    def __init__(self, env: gym.Env | gym.vector.VectorEnv | None, config: DQNConfig | None = None,
                 seed: int = 0, *, observation_space: spaces.Space | None = None,
                 action_space: spaces.Space | None = None) -> None:
        config = DQNConfig() if config is None else config
        if not isinstance(config, DQNConfig):
            raise TypeError(f"config must be a DQNConfig, got {type(config).__name__}; build one "
                            f"with DQNConfig.preset(name, **overrides)")
        config.validate()
        if env is not None:
            is_vector = isinstance(env, gym.vector.VectorEnv)
            observation_space = env.single_observation_space if is_vector else env.observation_space
            action_space = env.single_action_space if is_vector else env.action_space
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(f"DQNAgent needs a Box observation space, got {observation_space!r}; "
                             f"wrap the env (e.g. gymnasium.wrappers.FlattenObservation)")
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"DQNAgent needs a Discrete action space, got {action_space!r}")
        self.obs_shape = tuple(int(n) for n in observation_space.shape)
        self.n_actions = int(action_space.n)
        self.action_start = int(action_space.start)
        config.validate(self.obs_shape, self.n_actions)
        self.config = config
        self.seed = int(seed)
        self.observation_space, self.action_space = observation_space, action_space
        self.name = config.algorithm.lower()
        if config.torch_threads is not None:
            torch.set_num_threads(config.torch_threads)
        self.device = _resolve_device(config.device)

        # --- seeding block: one generator for exploration and sampling; torch only at init ---
        self.rng = np.random.default_rng(self.seed)
        self.predict_rng = np.random.default_rng([self.seed, 1])  # predict(deterministic=False)
        with torch.random.fork_rng(devices=[]):  # seeds the initialisation, leaves torch's global RNG alone
            torch.manual_seed(self.seed)
            self.q_net = self._build_network()
            self.target_net = self._build_network()
        self.target_net.load_state_dict(self.q_net.state_dict())
        self.target_net.requires_grad_(False)
        self.optimizer = _make_optimizer(self.q_net.parameters(), config, self.device)
        self._online_params = list(self.q_net.parameters())
        self._fused = (FusedQUpdate(self.q_net, self.optimizer,
                                    torch.bfloat16 if config.bf16 else torch.float32)
                       if config.fused_update and FusedQUpdate.supports(self.q_net) else None)
        self._target_params = list(self.target_net.parameters())
        self._target_bf16: QNetwork | None = None  # bf16 copy of the target network
        self._refresh_target_copy()

        self.n_envs = 1
        self.env = None
        self._collector = None
        self._legal_masks: Callable[[], np.ndarray] | None = None  # mask_illegal: set_env sets it
        self._env_seeded = False
        self.memory: ReplayMemory | None = None
        if env is not None:
            self.set_env(env)
        else:
            self._make_memory(1)

        # --- counters and kept weights ---
        self.episode = 0  #: finished episodes
        self.env_steps = 0  #: transitions collected
        self.gradient_steps = 0
        self.best_reward = -math.inf
        self.best_episode = -1
        self._best_state: dict[str, torch.Tensor] | None = None
        self._update_credit = 0.0  # fractional gradient steps owed (replay_ratio)
        self._wall_time = 0.0
        self._episode_reward = np.zeros(self.n_envs)
        self._episode_steps = np.zeros(self.n_envs, dtype=np.int64)
        self._episode_loss = torch.zeros(self.n_envs, dtype=torch.float64, device=self.device)
        self._episode_updates = np.zeros(self.n_envs, dtype=np.int64)
        self._episode_start = np.zeros(self.n_envs)

    # -------------------------------------------------------------- construction
    def _build_network(self) -> QNetwork:
        cfg = self.config
        return build_q_network(cfg.network, self.obs_shape, self.n_actions, cfg.network_size,
                               cfg.dueling, cfg.conv_padding).to(self.device)

    def _make_memory(self, n_envs: int) -> None:
        cfg = self.config
        # each mirror image of an env's stream is a stream of its own (for n-step returns)
        copies = 1 + (len(MIRRORS) if cfg.augment == "mirrors" else 0)
        self.memory = ReplayMemory(cfg.memory_size, self.obs_shape, self.observation_space.dtype,
                                   n_step=cfg.n_step, gamma=cfg.gamma, n_envs=n_envs * copies,
                                   prioritized=cfg.prioritized, alpha=cfg.per_alpha,
                                   beta=cfg.per_beta, priority_eps=cfg.per_eps)
        # a target network that changes at every step would never serve a cached row
        every_step = cfg.target_update_per == "step" and cfg.target_update_every == 1
        self._target_cache = (None if every_step or not cfg.target_cache
                              else TargetQCache(cfg.memory_size, self.n_actions, self.device))

    def set_env(self, env: gym.Env | gym.vector.VectorEnv) -> None:
        """Attach an environment with the same spaces (needed by :meth:`learn`)."""
        is_vector = isinstance(env, gym.vector.VectorEnv)
        obs_space = env.single_observation_space if is_vector else env.observation_space
        act_space = env.single_action_space if is_vector else env.action_space
        if tuple(obs_space.shape) != self.obs_shape or not isinstance(act_space, spaces.Discrete) \
                or int(act_space.n) != self.n_actions:
            raise ValueError(f"env spaces {obs_space}, {act_space} differ from the agent's "
                             f"(obs {self.obs_shape}, {self.n_actions} actions); use an env like "
                             f"the one the agent was built for")
        collector = (_VectorEnvCollector(env, self.obs_shape) if is_vector
                     else _SingleEnvCollector(env, self.obs_shape))
        # looked up once (failing now, with the fix, for an env without masks), not every step
        self._legal_masks = _training_masks(env, collector.n_envs) if self.config.mask_illegal else None
        if self.memory is None or collector.n_envs != self.n_envs:
            self.n_envs = collector.n_envs
            self._make_memory(self.n_envs)
        self.env, self._collector = env, collector

    # -------------------------------------------------------------- schedules
    @property
    def epsilon(self) -> float:
        """Exploration rate after ``self.episode`` finished episodes (linear decay, floored)."""
        cfg = self.config
        return max(cfg.epsilon_floor, cfg.epsilon_start - cfg.epsilon_decay * self.episode)

    @property
    def learning_starts(self) -> int:
        return self.config.batch_size if self.config.learning_starts is None else self.config.learning_starts

    # -------------------------------------------------------------- acting
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Online-network Q-values (B, n_actions) of a batch of observations (float32)."""
        with torch.inference_mode():
            obs = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            q = self.q_net(obs) if self._fused is None else self._fused.q_values(obs)
        return q.cpu().numpy()

    def _explore_actions(self, obs: np.ndarray, epsilon: float, masks: np.ndarray | None = None) -> np.ndarray:
        # Two draws per env and step, always: the RNG stream does not depend on the Q-values.
        explore = self.rng.random(len(obs)) < epsilon
        actions = self.rng.integers(0, self.n_actions, size=len(obs))
        if not explore.all():
            greedy = _masked_argmax(self.q_values(obs), masks)
            actions = np.where(explore, actions, greedy)
        return actions

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        """Action(s) for one observation or a batch, SB3 style: returns ``(action, None)``.

        ``deterministic=False`` acts epsilon-greedily with the current epsilon (its own RNG, so
        that predictions never disturb the training stream). ``action_mask`` (bool, (n_actions,)
        or (B, n_actions)) restricts the choice to legal actions.
        """
        obs, single = _as_batch(obs, self.obs_shape)
        actions = _masked_argmax(self.q_values(obs), action_mask)
        if not deterministic:
            explore = self.predict_rng.random(len(obs)) < self.epsilon
            mask = (np.ones((len(obs), self.n_actions), dtype=bool) if action_mask is None
                    else np.broadcast_to(np.asarray(action_mask, dtype=bool), (len(obs), self.n_actions)))
            random_actions = np.array([self.predict_rng.choice(np.flatnonzero(row)) for row in mask])
            actions = np.where(explore, random_actions, actions)
        actions = actions + self.action_start
        return (actions[0] if single else actions), None

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        """Greedy action of the online network (the shared ``PatrolPolicy`` interface); the best
        legal one with a mask, or with ``mask_illegal`` and an env."""
        return int(self.predict(obs, True, _own_mask(self, env, action_mask))[0])

    @property
    def masks_illegal(self) -> bool:
        """Whether the greedy policy picks among legal moves by itself (``mask_illegal``)."""
        return bool(self.config.mask_illegal)

    def reset(self, env: Any = None) -> None:
        """``PatrolPolicy`` interface: nothing to reset."""

    def policy(self, weights: Literal["best", "last"] = "best") -> QPolicy:
        """A frozen greedy policy of the best-episode weights (thesis) or of the last weights."""
        if weights not in ("best", "last"):
            raise ValueError(f"weights={weights!r} is unknown; use 'best' or 'last'")
        network = copy.deepcopy(self.q_net)
        if weights == "best" and self._best_state is not None:
            network.load_state_dict(self._best_state)
        return QPolicy(network, f"{self.name}[{weights}]", self.device, self.config.bf16,
                       self.action_start, masks_illegal=self.config.mask_illegal)

    # -------------------------------------------------------------- learning
    def learn(self, total_episodes: int, callback: Callable[["DQNAgent", dict], bool | None] | None = None
              ) -> "DQNAgent":
        """Train for ``total_episodes`` more finished episodes; returns ``self``.

        ``callback(agent, record)`` runs at every episode end, after the best-weights and target
        updates; ``record`` holds episode, reward, steps, loss (mean TD loss of the episode's
        gradient steps, nan before learning starts), epsilon (used in the episode),
        env_steps_total, gradient_steps_total, wall_time, sps and every number of the episode's
        final ``info``. Returning ``False`` stops learning.
        """
        if self._collector is None:
            raise ValueError("this agent has no environment; pass env= to DQNAgent(...) or "
                             "DQNAgent.load(path, env=...), or call agent.set_env(env)")
        if not _is_int(total_episodes) or total_episodes < 0:
            raise ValueError(f"total_episodes={total_episodes!r} must be a non-negative integer")
        cfg = self.config
        collector, memory = self._collector, self.memory
        end_episode = self.episode + int(total_episodes)
        learn_start = time.perf_counter()
        wall_offset = self._wall_time
        self._episode_start[:] = learn_start
        stop, stopped = self.episode >= end_episode, False
        while not stop:
            obs = collector.observe(None if self._env_seeded else self.seed)
            self._env_seeded = True
            epsilon = self.epsilon
            if collector.vector and collector.autoreset.all():
                # a step that only resets every env (next-step autoreset) ignores the actions:
                # draw nothing, so that a run resumed with a fresh reset replays the same stream
                actions = np.zeros(collector.n_envs, dtype=np.int64)
            else:
                masks = None if self._legal_masks is None else self._legal_masks()
                actions = self._explore_actions(obs, epsilon, masks)
            next_obs, rewards, terminated, truncated, valid, final_infos = collector.step(
                actions + self.action_start)
            n_valid = int(valid.sum())
            if n_valid:
                self._remember(obs, actions, rewards, next_obs, terminated, truncated, valid)
            self._episode_reward += np.where(valid, rewards, 0.0)
            self._episode_steps += valid
            steps_before = self.env_steps
            self.env_steps += n_valid

            if len(memory) >= self.learning_starts:
                self._update_credit += cfg.replay_ratio * n_valid
                while self._update_credit >= 1.0:
                    self._update_credit -= 1.0
                    loss = self._gradient_step()
                    self._episode_loss += loss
                    self._episode_updates += 1
            if cfg.target_update_per == "step" and \
                    self.env_steps // cfg.target_update_every > steps_before // cfg.target_update_every:
                self._update_target()

            # (with a vector env, every episode that ended in this step is booked, even past
            # end_episode, so that no episode's reward leaks into the next)
            for row, info in final_infos.items():
                self.episode += 1
                now = time.perf_counter()
                self._wall_time = wall_offset + now - learn_start
                record = self._end_episode(row, info, epsilon, now)
                if callback is not None and not stopped and callback(self, record) is False:
                    stopped = True
            stop = stopped or self.episode >= end_episode
        self._wall_time = wall_offset + time.perf_counter() - learn_start
        return self

    def _remember(self, obs, actions, rewards, next_obs, terminated, truncated, valid) -> None:
        """Store the valid rows of a step (and their mirror images with ``augment="mirrors"``)."""
        memory = self.memory
        if not self.config.bootstrap_truncation:
            terminated = terminated | truncated
        if valid.all() and self.config.augment == "none":
            memory.add(obs, actions, rewards, next_obs, terminated, truncated)
            return
        rows = np.flatnonzero(valid)
        obs, next_obs, actions = obs[rows], next_obs[rows], actions[rows]
        rewards, terminated, truncated = rewards[rows], terminated[rows], truncated[rows]
        memory.add(obs, actions, rewards, next_obs, terminated, truncated, env_indices=rows)
        if self.config.augment == "mirrors":
            for k, (axes, permutation) in enumerate(MIRRORS, start=1):
                memory.add(np.flip(obs, axes), permutation[actions], rewards, np.flip(next_obs, axes),
                           terminated, truncated, env_indices=rows + k * self.n_envs)

    def _end_episode(self, row: int, info: Mapping[str, Any], epsilon: float, now: float) -> dict:
        cfg = self.config
        reward = float(self._episode_reward[row])
        steps = int(self._episode_steps[row])
        updates = int(self._episode_updates[row])
        loss = float(self._episode_loss[row].item()) / updates if updates else math.nan
        if cfg.keep_best == "reward" and reward > self.best_reward:
            self._keep_as_best(reward)
        if cfg.target_update_per == "episode" and self.episode % cfg.target_update_every == 0:
            self._update_target()
        duration = max(now - self._episode_start[row], 1e-9)
        record = {"episode": self.episode, "reward": reward, "loss": loss, "epsilon": epsilon,
                  "steps": steps, "env_steps_total": self.env_steps,
                  "gradient_steps_total": self.gradient_steps, "wall_time": self._wall_time,
                  "sps": float(steps / duration)}
        for key, value in _info_floats(info).items():
            record[key if key not in record else f"info_{key}"] = value
        self._episode_reward[row] = 0.0
        self._episode_steps[row] = 0
        self._episode_loss[row] = 0.0
        self._episode_updates[row] = 0
        self._episode_start[row] = now
        return record

    def _keep_as_best(self, score: float) -> None:
        self.best_reward, self.best_episode = float(score), self.episode
        self._best_state = {k: v.detach().clone() for k, v in self.q_net.state_dict().items()}

    def offer_best(self, score: float) -> bool:
        """Keep the current weights as "best" if ``score`` (higher is better) beats the kept
        one; returns whether it did. With ``keep_best="evaluation"`` the training loop calls it
        with its periodic greedy evaluation; ``best_reward`` then holds that score."""
        if score > self.best_reward:
            self._keep_as_best(score)
            return True
        return False

    @torch.no_grad()
    def _target_q(self, next_obs: torch.Tensor) -> torch.Tensor:
        """Q(s', . ; theta^-) in float32 (through the bfloat16 copy in bf16 mode)."""
        if self._target_bf16 is not None:
            return self._target_bf16(next_obs.to(torch.bfloat16)).float()
        return self.target_net(next_obs).float()

    def _td_target(self, rewards, next_obs, discounts, q_next_target=None) -> torch.Tensor:
        """y = r + gamma^k Q_target(s', a*) with a* from eq. 3.13 (max) or eq. 3.17 (double).

        ``discounts`` is 0 for terminated transitions (no bootstrap) and gamma^k otherwise
        (bootstrap through truncation). ``q_next_target``: Q(s', . ; theta^-) when already known
        (from the :class:`TargetQCache`), else computed here."""
        with torch.no_grad():
            if q_next_target is None:
                q_next_target = self._target_q(next_obs)
            online = self.q_net(next_obs) if self.config.target == "double" else None
            return td_target(rewards, discounts, q_next_target, online)

    def _gradient_step(self) -> torch.Tensor:
        """One Adam step on the Huber loss of a sampled batch; returns the loss (detached)."""
        batch = self.memory.sample(self.config.batch_size, self.rng)
        q_next_target = None
        if self._target_cache is not None:
            q_next_target = self._target_cache.lookup(self.memory, batch, self._evaluate_target)
        return self._train_on_batch(batch, q_next_target)

    def _evaluate_target(self, next_obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Q(s', . ; theta^-) of a batch (numpy or tensor), under autocast in bf16 mode."""
        with _autocast(self.device, self.config.bf16):
            return self._target_q(torch.as_tensor(next_obs, dtype=torch.float32, device=self.device))

    def _train_on_batch(self, batch: ReplaySample, q_next_target: torch.Tensor | None = None
                        ) -> torch.Tensor:
        """Huber loss (eq. 3.16) of Q(s, a) against the TD target, one Adam step."""
        cfg = self.config
        dev = self.device
        if cfg.learning_rate_final is not None:
            fraction = min(1.0, self.env_steps / cfg.learning_rate_decay_steps)
            learning_rate = cfg.learning_rate + fraction * (cfg.learning_rate_final - cfg.learning_rate)
            for group in self.optimizer.param_groups:
                group["lr"] = learning_rate
        obs = torch.from_numpy(batch.obs).to(dev, torch.float32)
        next_obs = torch.from_numpy(batch.next_obs).to(dev, torch.float32)
        actions = torch.from_numpy(batch.actions).to(dev)
        rewards = torch.from_numpy(batch.rewards).to(dev)
        discounts = torch.from_numpy(batch.discounts).to(dev)
        if self._fused is not None:
            if q_next_target is None:
                q_next_target = self._evaluate_target(next_obs)
            loss, error = self._fused.step(
                obs, actions, rewards, discounts, next_obs, q_next_target,
                double=cfg.target == "double", huber_delta=cfg.huber_delta,
                weights=torch.from_numpy(batch.weights).to(dev) if cfg.prioritized else None,
                max_grad_norm=cfg.max_grad_norm)
            if cfg.prioritized:
                self.memory.update_priorities(batch.indices, error.cpu().numpy())
            self.gradient_steps += 1
            return loss
        with _autocast(dev, cfg.bf16):
            target = self._td_target(rewards, next_obs, discounts, q_next_target)
            q = self.q_net(obs).float().gather(1, actions.unsqueeze(1)).squeeze(1)
        if cfg.prioritized:
            weights = torch.from_numpy(batch.weights).to(dev)
            elementwise = F.huber_loss(q, target, reduction="none", delta=cfg.huber_delta)
            loss = (weights * elementwise).mean()
            self.memory.update_priorities(batch.indices, (q - target).detach().cpu().numpy())
        else:
            loss = F.huber_loss(q, target, delta=cfg.huber_delta)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self._online_params, cfg.max_grad_norm)
        self.optimizer.step()
        self.gradient_steps += 1
        return loss.detach()

    @torch.no_grad()
    def _update_target(self) -> None:
        """Hard copy theta^- <- theta, or soft theta^- <- tau theta + (1 - tau) theta^-."""
        if self.config.target_update == "hard":
            torch._foreach_copy_(self._target_params, self._online_params)
        else:  # lerp(target, online, tau) = target + tau (online - target)
            torch._foreach_lerp_(self._target_params, self._online_params, self.config.tau)
        self._refresh_target_copy()
        if self._target_cache is not None:
            self._target_cache.clear()

    @torch.no_grad()
    def _refresh_target_copy(self) -> None:
        """With bf16, keep a bfloat16 copy of theta^- so that no step casts the target weights."""
        if not self.config.bf16:
            return
        if self._target_bf16 is None:
            self._target_bf16 = copy.deepcopy(self.target_net).to(torch.bfloat16)
        for low, full in zip(self._target_bf16.parameters(), self.target_net.parameters()):
            low.copy_(full)

    # -------------------------------------------------------------- persistence
    def _state_dicts(self) -> dict[str, dict[str, torch.Tensor]]:
        cpu = lambda sd: {k: v.detach().cpu().clone() for k, v in sd.items()}  # noqa: E731
        best = self._best_state if self._best_state is not None else self.q_net.state_dict()
        return {"online": cpu(self.q_net.state_dict()), "target": cpu(self.target_net.state_dict()),
                "best": cpu(best)}

    def _header(self) -> dict[str, Any]:
        return {"format": AGENT_FILE_FORMAT, "config": self.config.to_dict(), "seed": self.seed,
                "obs_shape": list(self.obs_shape), "obs_dtype": str(self.observation_space.dtype),
                "obs_low": torch.from_numpy(np.asarray(self.observation_space.low, dtype=np.float32)),
                "obs_high": torch.from_numpy(np.asarray(self.observation_space.high, dtype=np.float32)),
                "n_actions": self.n_actions, "action_start": self.action_start,
                "episode": self.episode, "env_steps": self.env_steps,
                "gradient_steps": self.gradient_steps, "best_reward": self.best_reward,
                "best_episode": self.best_episode, "torch_version": str(torch.__version__)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write a plain dict {format, config, state_dicts (online, target, best), episode, ...}
        that ``torch.load(path, weights_only=True)`` reads. Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({**self._header(), "state_dicts": self._state_dicts()}, path)
        return path

    @classmethod
    def _read(cls, path: str | os.PathLike) -> dict:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"agent file {str(path)!r} does not exist; pass the path of a "
                                    f"file written by DQNAgent.save or a run's checkpoint")
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises several types for truncated/foreign files
            raise ValueError(f"agent file {str(path)!r} is corrupt or not an etnapatrol agent file "
                             f"({type(error).__name__}: {error}); re-save it with DQNAgent.save") from None
        if not isinstance(data, dict) or data.get("format") != AGENT_FILE_FORMAT:
            raise ValueError(f"agent file {str(path)!r} is not an etnapatrol agent file (format "
                             f"{data.get('format') if isinstance(data, dict) else type(data).__name__!r}, "
                             f"expected {AGENT_FILE_FORMAT!r})")
        return data

    @classmethod
    def _from_header(cls, data: dict, env: Any, config_overrides: Mapping[str, Any] | None) -> "DQNAgent":
        config = DQNConfig.from_dict({**data["config"], **dict(config_overrides or {})})
        obs_space = spaces.Box(data["obs_low"].numpy(), data["obs_high"].numpy(),
                               dtype=np.dtype(data["obs_dtype"]))
        act_space = spaces.Discrete(int(data["n_actions"]), start=int(data.get("action_start", 0)))
        agent = cls(None, config, seed=int(data["seed"]), observation_space=obs_space,
                    action_space=act_space)
        if env is not None:
            agent.set_env(env)
        return agent

    @classmethod
    def load(cls, path: str | os.PathLike, env: Any = None, *, weights: Literal["last", "best"] = "last",
             **config_overrides: Any) -> "DQNAgent":
        """Agent from :meth:`save` (or from a :meth:`checkpoint_state` file).

        ``weights="last"`` (SB3's behaviour) puts the last weights in the online network,
        ``"best"`` the best-episode weights. ``config_overrides`` change compute fields such as
        ``device`` or ``bf16``.
        """
        data = cls._read(path)
        agent = cls._from_header(data, env, config_overrides)
        if "agent" in data:  # a checkpoint_state file: restore everything
            agent.restore_checkpoint(data)
        else:
            sds = data["state_dicts"]
            agent.q_net.load_state_dict(sds["online"])
            agent.target_net.load_state_dict(sds["target"])
            agent._refresh_target_copy()
            agent._best_state = {k: v.to(agent.device) for k, v in sds["best"].items()}
            agent.episode, agent.env_steps = int(data["episode"]), int(data["env_steps"])
            agent.gradient_steps = int(data["gradient_steps"])
            agent.best_reward, agent.best_episode = float(data["best_reward"]), int(data["best_episode"])
        if weights not in ("last", "best"):
            raise ValueError(f"weights={weights!r} is unknown; use 'last' or 'best'")
        if weights == "best" and agent._best_state is not None:
            agent.q_net.load_state_dict(agent._best_state)
        return agent

    def checkpoint_state(self) -> dict[str, Any]:
        """Everything needed to resume exactly: weights, target, best, optimizer, replay memory,
        every RNG state (agent, predict, env(s) np_random), counters. Tensors and Python values
        only (``torch.save`` it; ``torch.load(weights_only=True)`` reads it back).

        Resuming from a state taken between episodes (in the learn callback or after ``learn``)
        gives results bit-identical to an uninterrupted run: on a single env always, on a vector
        env when the state is taken at a step where every sub-env ended its episode (the env is
        reset on restore; sub-episodes in flight are not part of the state).
        """
        env_rngs = [g.bit_generator.state for g in self._collector.rng_generators()] \
            if self._collector is not None else []
        return {
            **self._header(), "state_dicts": self._state_dicts(),
            "agent": {
                "optimizer": self.optimizer.state_dict(),
                "memory": self.memory.state_dict(),
                "rng": self.rng.bit_generator.state,
                "predict_rng": self.predict_rng.bit_generator.state,
                "env_rngs": env_rngs, "env_seeded": self._env_seeded,
                "env_needs_reset": True if self._collector is None else bool(self._collector.needs_reset),
                "update_credit": self._update_credit, "wall_time": self._wall_time,
                "has_best": self._best_state is not None,
                "target_cache": None if self._target_cache is None else self._target_cache.state_dict(),
            },
        }

    def restore_checkpoint(self, state: Mapping[str, Any]) -> "DQNAgent":
        """Restore a :meth:`checkpoint_state` (of an agent with the same config and spaces)."""
        if state.get("format") != AGENT_FILE_FORMAT or "agent" not in state:
            raise ValueError("not a DQNAgent checkpoint state; pass the dict of checkpoint_state()")
        if tuple(state["obs_shape"]) != self.obs_shape or int(state["n_actions"]) != self.n_actions:
            raise ValueError(f"checkpoint is for obs {tuple(state['obs_shape'])} and "
                             f"{state['n_actions']} actions, this agent has {self.obs_shape} and "
                             f"{self.n_actions}")
        extra = state["agent"]
        sds = state["state_dicts"]
        self.q_net.load_state_dict(sds["online"])
        self.target_net.load_state_dict(sds["target"])
        self._refresh_target_copy()
        self._best_state = ({k: v.to(self.device).clone() for k, v in sds["best"].items()}
                            if extra["has_best"] else None)
        self.optimizer.load_state_dict(extra["optimizer"])
        self.memory.load_state_dict(extra["memory"])
        if self._target_cache is not None:
            self._target_cache.load_state_dict(extra.get("target_cache"))
        self.rng.bit_generator.state = extra["rng"]
        self.predict_rng.bit_generator.state = extra["predict_rng"]
        self.episode, self.env_steps = int(state["episode"]), int(state["env_steps"])
        self.gradient_steps = int(state["gradient_steps"])
        self.best_reward, self.best_episode = float(state["best_reward"]), int(state["best_episode"])
        self._update_credit = float(extra["update_credit"])
        self._wall_time = float(extra["wall_time"])
        self._env_seeded = bool(extra["env_seeded"])
        if self._collector is not None:
            generators = self._collector.rng_generators()
            for generator, rng_state in zip(generators, extra["env_rngs"]):
                generator.bit_generator.state = rng_state
            self._collector.needs_reset = True  # episodes restart from the restored RNG
        return self

    def __repr__(self) -> str:
        return (f"DQNAgent({self.config.algorithm}, obs={self.obs_shape}, actions={self.n_actions}, "
                f"episode={self.episode}, env_steps={self.env_steps})")
