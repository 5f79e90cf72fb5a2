"""DQN and Double DQN agents (thesis 3.5-3.6, Algorithms 3.3-3.4, Tables 4.2 and 5.2; SPEC §4).

One agent, two independent switches:

- ``target``: ``"max"`` is the DQN target of eq. 3.13, ``y = r + gamma max_a' Q(s', a'; theta^-)``;
  ``"double"`` is the Double-DQN target of eq. 3.17, ``y = r + gamma Q(s', argmax_a' Q(s', a';
  theta); theta^-)`` (online network selects, target network evaluates, per sample).
- ``target_update``: ``"hard"`` copies theta -> theta^- every ``target_update_every`` episodes
  (or env steps); ``"soft"`` moves theta^- <- tau theta + (1 - tau) theta^- with that period.

The hyperparameters and their presets are :mod:`etnapatrol.learning.config`; the greedy policy of
kept weights is :mod:`etnapatrol.learning.policy`; how the agent steps one env or a vector env is
:mod:`etnapatrol.learning.collectors`.

The loop (:meth:`DQNAgent.learn`), as in Algorithm 3.4: epsilon-greedy acting with epsilon decayed
linearly *per episode* to a floor; every transition into the replay memory; once the memory holds
``learning_starts`` transitions (default: one batch), ``replay_ratio`` gradient steps (Huber loss
eq. 3.16, Adam) per environment step; bootstrap through truncation (the battery limit) but not
through termination; target update per episode (or per step); the weights of the best episode
(by episode reward, as the thesis) and the last weights are kept.

Works with any Gymnasium environment with a ``Box`` observation and ``Discrete`` actions, and
with a Gymnasium ``VectorEnv`` (gymnasium 1.x next-step or same-step autoreset: the transition
that crosses an auto-reset never enters the memory).

Two ways of computing the same update faster, on by default: :class:`~etnapatrol.learning.target_cache.TargetQCache` keeps the
target network's values per replay slot between target updates (``target_cache``), and
:class:`etnapatrol.learning.fused.FusedQUpdate` writes the gradient step out layer by layer for the plain
conv and mlp networks (``fused_update``; a dueling head keeps autograd).
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Literal, Mapping

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from ..problem.dynamics import MIRRORS
from .collectors import SingleEnvCollector, VectorEnvCollector, info_floats, training_masks
from .config import DQNConfig, is_int
from .fused import FusedQUpdate, td_target
from .networks import QNetwork, build_q_network
from .policy import QPolicy, as_batch, masked_argmax, own_mask
from .replay import ReplayMemory, ReplaySample
from .target_cache import TargetQCache

__all__ = ["AGENT_FILE_FORMAT", "DQNAgent"]

AGENT_FILE_FORMAT = "etnapatrol.DQNAgent/1"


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


def _autocast(device: torch.device, enabled: bool):
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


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
        self._allocate_episode_sums()

    def _allocate_episode_sums(self) -> None:
        """The sums of the episodes in flight, one per env."""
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
        collector = (VectorEnvCollector(env, self.obs_shape) if is_vector
                     else SingleEnvCollector(env, self.obs_shape))
        # looked up once (failing now, with the fix, for an env without masks), not every step
        self._legal_masks = training_masks(env, collector.n_envs) if self.config.mask_illegal else None
        if self.memory is None or collector.n_envs != self.n_envs:
            self.n_envs = collector.n_envs
            self._make_memory(self.n_envs)
            if hasattr(self, "_episode_reward"):  # (an agent built without an env, or with another)
                self._allocate_episode_sums()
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
        explore, actions = self._draw_exploration(len(obs), epsilon)
        return self._greedy_where(explore, actions, lambda: self.q_values(obs), masks)

    def _draw_exploration(self, n: int, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
        """Which of ``n`` envs explore, and their random moves. Two draws per env and step,
        always: the RNG stream does not depend on the Q-values."""
        return self.rng.random(n) < epsilon, self.rng.integers(0, self.n_actions, size=n)

    @staticmethod
    def _greedy_where(explore: np.ndarray, actions: np.ndarray, q_values: Callable[[], np.ndarray],
                      masks: np.ndarray | None) -> np.ndarray:
        """The random ``actions`` where ``explore``, the (masked) greedy ones elsewhere;
        ``q_values()`` is called only when some env acts greedily."""
        if explore.all():
            return actions
        return np.where(explore, actions, masked_argmax(q_values(), masks))

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        """Action(s) for one observation or a batch, SB3 style: returns ``(action, None)``.

        ``deterministic=False`` acts epsilon-greedily with the current epsilon (its own RNG, so
        that predictions never disturb the training stream). ``action_mask`` (bool, (n_actions,)
        or (B, n_actions)) restricts the choice to legal actions.
        """
        obs, single = as_batch(obs, self.obs_shape)
        actions = masked_argmax(self.q_values(obs), action_mask)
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
        return int(self.predict(obs, True, own_mask(self, env, action_mask))[0])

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
                       self.action_start, masks_illegal=self.config.mask_illegal, training_epsilon=self.epsilon)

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
        self._check_learn(total_episodes)
        end_episode = self.episode + int(total_episodes)
        clock = self._start_clock()
        stopped = self.episode >= end_episode
        while not stopped:
            obs, epsilon = self._observe()
            if self._only_resets():
                actions = self._reset_actions()
            else:
                masks = None if self._legal_masks is None else self._legal_masks()
                actions = self._explore_actions(obs, epsilon, masks)
            step = self._collector.step(actions + self.action_start)
            steps_before, n_valid = self._store(obs, actions, step)
            for _ in range(self._owed_updates(n_valid)):
                self._count_loss(self._gradient_step())
            stopped = self._end_step(steps_before, step[-1], epsilon, clock, callback, end_episode)
        self._stop_clock(clock)
        return self

    # The pieces of one step of learn(), also driven in lockstep for several agents by
    # etnapatrol.learning.stacked.StackedLearner.
    def _check_learn(self, total_episodes: int) -> None:
        if self._collector is None:
            raise ValueError("this agent has no environment; pass env= to DQNAgent(...) or "
                             "DQNAgent.load(path, env=...), or call agent.set_env(env)")
        if not is_int(total_episodes) or total_episodes < 0:
            raise ValueError(f"total_episodes={total_episodes!r} must be a non-negative integer")

    def _start_clock(self) -> dict[str, Any]:
        start = time.perf_counter()
        self._episode_start[:] = start
        return {"start": start, "offset": self._wall_time, "stopped": False}

    def _stop_clock(self, clock: Mapping[str, Any]) -> None:
        self._wall_time = clock["offset"] + time.perf_counter() - clock["start"]

    def _observe(self) -> tuple[np.ndarray, float]:
        """The current observations (resetting the env when it must) and this step's epsilon."""
        obs = self._collector.observe(None if self._env_seeded else self.seed)
        self._env_seeded = True
        return obs, self.epsilon

    def _only_resets(self) -> bool:
        """Whether this step only resets every env (next-step autoreset): it ignores the actions."""
        return bool(self._collector.vector and self._collector.autoreset.all())

    def _reset_actions(self) -> np.ndarray:
        # draw nothing, so that a run resumed with a fresh reset replays the same stream
        return np.zeros(self._collector.n_envs, dtype=np.int64)

    def _store(self, obs: np.ndarray, actions: np.ndarray, step: tuple) -> tuple[int, int]:
        """Book a collector step: transitions into the memory, episode sums, counters. Returns
        (env steps before it, valid transitions in it)."""
        next_obs, rewards, terminated, truncated, valid, _ = step
        n_valid = int(valid.sum())
        if n_valid:
            self._remember(obs, actions, rewards, next_obs, terminated, truncated, valid)
        self._episode_reward += np.where(valid, rewards, 0.0)
        self._episode_steps += valid
        steps_before = self.env_steps
        self.env_steps += n_valid
        return steps_before, n_valid

    def _owed_updates(self, n_valid: int) -> int:
        """Gradient steps to take after ``n_valid`` new transitions (``replay_ratio`` per one,
        once the memory holds ``learning_starts``)."""
        if len(self.memory) < self.learning_starts:
            return 0
        self._update_credit += self.config.replay_ratio * n_valid
        owed = 0
        while self._update_credit >= 1.0:
            self._update_credit -= 1.0
            owed += 1
        return owed

    def _count_loss(self, loss: torch.Tensor) -> None:
        self._episode_loss += loss
        self._episode_updates += 1

    def _end_step(self, steps_before: int, final_infos: Mapping[int, Any], epsilon: float,
                  clock: dict[str, Any], callback: Any, end_episode: int) -> bool:
        """Per-step target update, then the episodes that ended (records, callback). Returns
        whether learning stops."""
        cfg = self.config
        if cfg.target_update_per == "step" and \
                self.env_steps // cfg.target_update_every > steps_before // cfg.target_update_every:
            self._update_target()
        # (with a vector env, every episode that ended in this step is booked, even past
        # end_episode, so that no episode's reward leaks into the next)
        for row, info in final_infos.items():
            self.episode += 1
            now = time.perf_counter()
            self._wall_time = clock["offset"] + now - clock["start"]
            record = self._end_episode(row, info, epsilon, now)
            if callback is not None and not clock["stopped"] and callback(self, record) is False:
                clock["stopped"] = True
        return clock["stopped"] or self.episode >= end_episode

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
        for key, value in info_floats(info).items():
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
        return self._train_on_batch(*self._sample_batch())

    def _sample_batch(self) -> tuple[ReplaySample, torch.Tensor | None]:
        """A batch of the memory and, with the target cache, its Q(s', . ; theta^-)."""
        batch = self.memory.sample(self.config.batch_size, self.rng)
        q_next_target = None
        if self._target_cache is not None:
            q_next_target = self._target_cache.lookup(self.memory, batch, self._evaluate_target)
        return batch, q_next_target

    def _evaluate_target(self, next_obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Q(s', . ; theta^-) of a batch (numpy or tensor), under autocast in bf16 mode."""
        with _autocast(self.device, self.config.bf16):
            return self._target_q(torch.as_tensor(next_obs, dtype=torch.float32, device=self.device))

    def _train_on_batch(self, batch: ReplaySample, q_next_target: torch.Tensor | None = None
                        ) -> torch.Tensor:
        """Huber loss (eq. 3.16) of Q(s, a) against the TD target, one Adam step."""
        cfg = self.config
        dev = self.device
        self._schedule_learning_rate()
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

    def _schedule_learning_rate(self) -> None:
        """With ``learning_rate_final``: the linearly decayed learning rate of this env step."""
        cfg = self.config
        if cfg.learning_rate_final is not None:
            fraction = min(1.0, self.env_steps / cfg.learning_rate_decay_steps)
            learning_rate = cfg.learning_rate + fraction * (cfg.learning_rate_final - cfg.learning_rate)
            for group in self.optimizer.param_groups:
                group["lr"] = learning_rate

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

    def save(self, path: str | os.PathLike, *, weights: Literal["all", "best"] = "all") -> Path:
        """Write a plain dict {format, config, state_dicts (online, target, best), episode, ...}
        that ``torch.load(path, weights_only=True)`` reads. Returns the path.

        ``weights="best"`` keeps the best-episode weights alone, a third of the file (a record's
        copy of a run's policy): online, target and best are the same tensors, stored once, so
        :meth:`load` reads it with either ``weights`` and flies the best policy; training on from it
        starts with theta^- = theta."""
        if weights not in ("all", "best"):
            raise ValueError(f"weights={weights!r} is unknown; use 'all' or 'best'")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state_dicts = self._state_dicts()
        if weights == "best":
            state_dicts = dict.fromkeys(state_dicts, state_dicts["best"])
        torch.save({**self._header(), "state_dicts": state_dicts}, path)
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
