"""The agent's hyperparameters: :class:`DQNConfig` (Table 4.2) and its named presets (SPEC §4).

Presets (:meth:`DQNConfig.preset`): ``dqn`` = max target + hard copy every 100 episodes;
``ddqn`` = double target + soft update tau = 0.125 once per episode; ``tuned`` = ``ddqn`` with the
hyperparameters of Table 5.2; ``appendix`` and ``appendix-tuned`` = the thesis' appendix code;
``patrol`` = the agent beyond the thesis that learns the patrol. The thesis' code ancestor already
used the double target in its "DQN": there the comparison is ``preset("ddqn",
target_update="hard", target_update_every=100)``.

A config is data: :meth:`DQNConfig.to_dict` is what a run's ``config.json`` stores and hashes
(:mod:`etnapatrol.runs.config`), so a field's name and default are part of every run's name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import numpy as np
import torch

from .networks import check_network_input, layer_sizes

__all__ = ["DQNConfig", "PRESETS", "check_field_names", "is_int"]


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
    """The gradient step written out layer by layer (:class:`etnapatrol.learning.fused.FusedQUpdate`: one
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
    both (images, with the moves mirrored: :data:`etnapatrol.problem.dynamics.MIRRORS`), so that what is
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
    or any metric of :mod:`etnapatrol.problem.metrics`; the stuck-proof weighted idleness by default)."""

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "DQNConfig":
        """Config of a named preset (``dqn``, ``ddqn``, ``tuned``) with field ``overrides``."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; use one of {sorted(PRESETS)}")
        values = dict(PRESETS[name])
        check_field_names(overrides, f"DQNConfig.preset({name!r}, ...)")
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "DQNConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        check_field_names(values, "DQNConfig.from_dict")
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

        need(is_int(self.batch_size) and self.batch_size >= 1, "batch_size", "use a positive integer")
        if obs_shape is not None and self.augment == "mirrors":
            need(len(obs_shape) == 3 and n_actions == 8, "augment",
                 "mirroring needs image observations (C, H, W) and the patrol env's 8 moves")
        need(is_int(self.eval_every) and self.eval_every >= 1, "eval_every", "use a positive number of episodes")
        need(is_int(self.eval_episodes) and self.eval_episodes >= 1, "eval_episodes", "use a positive number of episodes")
        need(is_int(self.memory_size) and self.memory_size >= 1, "memory_size", "use a positive integer")
        need(self.batch_size <= self.memory_size, "batch_size",
             f"a batch cannot be larger than the replay memory (memory_size={self.memory_size}); "
             f"lower batch_size or raise memory_size")
        need(self.learning_rate > 0, "learning_rate", "the learning rate must be positive (thesis 1e-3)")
        need(self.learning_rate_final is None or self.learning_rate_final >= 0, "learning_rate_final",
             "use None (constant) or a non-negative final learning rate")
        need(is_int(self.learning_rate_decay_steps) and self.learning_rate_decay_steps >= 0 and
             (self.learning_rate_final is None or self.learning_rate_decay_steps >= 1),
             "learning_rate_decay_steps", "use a positive number of env steps with learning_rate_final")
        need(0.0 <= self.gamma <= 1.0, "gamma", "the discount must lie in [0, 1] (thesis 0.99)")
        need(0.0 < self.tau <= 1.0, "tau", "the soft-update rate must lie in (0, 1] (thesis 0.125)")
        need(is_int(self.target_update_every) and self.target_update_every >= 1,
             "target_update_every", "use a positive integer number of episodes or steps")
        need(0.0 <= self.epsilon_floor <= 1.0, "epsilon_floor", "use a probability in [0, 1]")
        need(self.epsilon_floor <= self.epsilon_start <= 1.0, "epsilon_start",
             "use a probability in [epsilon_floor, 1]")
        need(self.epsilon_decay >= 0, "epsilon_decay", "use a non-negative decay per episode")
        need(self.learning_starts is None or (is_int(self.learning_starts) and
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
        need(is_int(self.n_step) and self.n_step >= 1, "n_step", "use an integer >= 1")
        need(self.per_alpha >= 0, "per_alpha", "use a non-negative exponent")
        need(self.per_beta >= 0, "per_beta", "use a non-negative exponent")
        need(self.per_eps > 0, "per_eps", "use a small positive number")
        need(is_int(self.conv_padding) and self.conv_padding >= 0, "conv_padding",
             "use a non-negative integer")
        for flag in ("bf16", "fused_update", "target_cache", "dueling", "prioritized", "mask_illegal"):
            need(isinstance(getattr(self, flag), (bool, np.bool_)), flag, "use True or False")
        need(self.torch_threads is None or (is_int(self.torch_threads) and self.torch_threads >= 1),
             "torch_threads", "use None or a positive integer")
        layer_sizes(self.network_size)  # raises with the list of Table 5.1 sizes
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("device='cuda' but torch sees no CUDA device; use device='cpu' or 'auto'")
        if obs_shape is not None:
            check_network_input(self.network, obs_shape, self.conv_padding)
        if n_actions is not None and n_actions < 1:
            raise ValueError(f"the environment has {n_actions} actions; it needs at least 1")
        return self


def is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_field_names(values: Mapping[str, Any], where: str) -> None:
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
# The fleet (issue 20, etnapatrol.fleet.learning): the patrol agent read per drone, one network
# shared by every drone of a FleetVectorEnv (`etnapatrol train --drones N`).
PRESETS["fleet"] = dict(PRESETS["patrol"])
# The general patrol (issue 21, item 6): the patrol agent trained on a pool of maps through a
# fixed window (etnapatrol.runs.config.PRESET_RUN["general"]); the learning is the patrol's.
PRESETS["general"] = dict(PRESETS["patrol"])
