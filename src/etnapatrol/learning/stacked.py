"""K agents of one shape trained together, in one process and in lockstep (issue 21, item 4).

:class:`StackedLearner` drives K :class:`~etnapatrol.learning.agent.DQNAgent` (the seeds of a
run, or the arms of a sweep that differ only in scalar hyperparameters: learning rate, gamma,
epsilon schedule, target update, ...) through the steps of :meth:`DQNAgent.learn` at once:

- **One vector env.** The K x num_envs environments are one
  :class:`~etnapatrol.problem.env.PatrolVectorEnv`, stepped by one numba call a step; agent k
  sees rows ``k * num_envs ...`` through a :class:`BlockVectorEnv`, seeded like its own solo env
  (``seed_k + i`` for sub-env i) and checkpointed through its own generators.
- **One gradient step for K networks.** :class:`StackedQUpdate` is
  :class:`~etnapatrol.learning.fused.FusedQUpdate` with a leading K axis: the parameters of the
  K online networks live in stacked tensors (each network's parameters are views of its slice,
  so its state dict, target update, keep-best, save and checkpoint are those of a solo agent),
  the linear layers' products are batched (``torch.baddbmm`` / ``torch.bmm``), the 5x5
  convolution runs once per network (a grouped convolution is not the same sum to the last bit
  on this CPU). Acting uses the same stacked forward.
- **Everything else stays each run's own**: RNG, replay memory, target network and its cache,
  Adam (one optimizer per agent, stepped on its slice), epsilon, counters, evaluation and
  keep-best (in the training callback), checkpoints.

**What is identical.** Each agent's result is its solo run's *bit for bit*, not only in
distribution: float32 ``bmm`` over K equals K ``mm`` here (the same kernel per slice), the
convolution is the solo one, every elementwise step and reduction is taken over the same
values, and each agent draws from its own generators in the order of a solo run.
``tests/test_stacked.py`` checks it on the patrol preset's network (episodes, losses, weights,
optimizer and replay state against solo runs), and the training test checks the run folders.
Should a BLAS ever split a batched product differently, that test fails; the per-step losses
would then differ by float32 rounding only (the test reports the largest difference).

**What it saves.** The calls: one stacked product instead of K, one env step, one loop. The
arithmetic stays: a batched product does each network's sums, and on this CPU the patrol
preset's gradient step is compute-bound, so K stacked networks cost nearly K times one
(benchmarks/bench_stacked.py measures both, and docs/benchmarks.md says what it found).

Limits: float32 only (``bf16=False``), the conv and mlp networks of ``build_q_network`` without
a dueling head, agents with the same observation shape, number of envs, episode length, batch
size, replay ratio and learning start (:func:`etnapatrol.runs.stacking.stack_key` groups runs that way).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium.vector.utils import batch_space
from torch import nn

from .fused import _elu, _elu_grad_, _layers, td_target
from .replay import ReplaySample

__all__ = ["BlockVectorEnv", "PER_AGENT_FIELDS", "SharedVectorEnv", "StackedLearner", "StackedQUpdate",
           "move_env", "slice_infos", "stack_problem"]


def slice_infos(infos: Any, rows: slice, total: int) -> Any:
    """The rows ``rows`` of a vector env's info dict: every array of ``total`` rows sliced
    (``_key`` masks and nested dicts such as ``final_info`` too), the rest as it is."""
    if isinstance(infos, dict):
        return {key: slice_infos(value, rows, total) for key, value in infos.items()}
    if isinstance(infos, np.ndarray) and infos.ndim >= 1 and len(infos) == total:
        return infos[rows]
    return infos


class SharedVectorEnv:
    """One vector env of ``n_blocks`` x ``n`` sub-envs, seen by each agent as a block of ``n``.

    The driver (:class:`StackedLearner`) resets and steps the whole env once; each block's
    ``reset``/``step`` then hands back its rows of that result.
    """

    def __init__(self, env: gym.vector.VectorEnv, n_blocks: int) -> None:
        if env.num_envs % n_blocks:
            raise ValueError(f"{env.num_envs} envs do not split into {n_blocks} blocks")
        self.env, self.n_blocks = env, int(n_blocks)
        self.n = env.num_envs // self.n_blocks
        self.blocks = [BlockVectorEnv(self, slice(k * self.n, (k + 1) * self.n)) for k in range(self.n_blocks)]
        self._result: tuple | None = None
        self._actions: np.ndarray | None = None
        self._masks: np.ndarray | None = None

    def reset(self, seeds: Sequence[int | None]) -> None:
        """Reset every sub-env; block k's sub-env i seeded ``seeds[k] + i`` (None: its own
        generator goes on, as a solo env reset without a seed)."""
        per_env = [None if s is None else int(s) + i for s in seeds for i in range(self.n)]
        obs, infos = self.env.reset(seed=None if all(s is None for s in seeds) else per_env)
        self._result, self._masks = (obs, infos), None

    def step(self, actions: np.ndarray) -> None:
        """Step every sub-env with ``actions`` (n_blocks * n,)."""
        self._actions = np.asarray(actions)
        self._result, self._masks = self.env.step(self._actions), None

    def action_masks(self) -> np.ndarray:
        if self._masks is None:
            self._masks = np.asarray(self.env.action_masks(), dtype=bool)
        return self._masks

    def rows_of(self, rows: slice) -> tuple:
        total = self.env.num_envs
        return tuple(slice_infos(part, rows, total) for part in self._result)

    def close(self) -> None:
        self.env.close()


class BlockVectorEnv(gym.vector.VectorEnv):
    """The rows of one agent in a :class:`SharedVectorEnv`: a VectorEnv whose ``reset`` and
    ``step`` return that agent's part of the shared env's last reset or step."""

    def __init__(self, shared: SharedVectorEnv, rows: slice) -> None:
        self.shared, self.rows = shared, rows
        base = shared.env
        self.num_envs = rows.stop - rows.start
        self.metadata = base.metadata
        self.single_observation_space = base.single_observation_space
        self.single_action_space = base.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    @property
    def _rngs(self) -> list[np.random.Generator]:
        """This block's generators in the shared env (what a checkpoint saves and restores)."""
        return list(self.shared.env.unwrapped._rngs[self.rows])

    def reset(self, *, seed: Any = None, options: Any = None):
        return self.shared.rows_of(self.rows)

    def step(self, actions):
        if not np.array_equal(np.asarray(actions), self.shared._actions[self.rows]):
            raise RuntimeError("a stacked block was stepped with actions the shared env did not get")
        return self.shared.rows_of(self.rows)

    def action_masks(self) -> np.ndarray:
        return self.shared.action_masks()[self.rows]

    def close(self, **kwargs: Any) -> None:
        """The shared env is closed by its owner."""


def _param_list(network: nn.Module) -> list[nn.Parameter]:
    layers = _layers(network)
    if layers is None:
        raise ValueError("stacked training supports the conv and mlp networks of build_q_network "
                         "without a dueling head")
    return [p for layer in layers for p in (layer.module.weight, layer.module.bias)]


class StackedQUpdate:
    """Loss, gradients and Adam steps of K plain Q-networks of one shape, as one batched pass.

    After construction each network's parameters are views of slice k of :attr:`params` and
    their ``.grad`` views of slice k of :attr:`grads`: a module call, ``state_dict``,
    ``load_state_dict``, the agent's optimizer and its target update all read and write the
    stacked storage.
    """

    def __init__(self, networks: Sequence[nn.Module]) -> None:
        per_net = [_param_list(net) for net in networks]
        self.layers = _layers(networks[0])
        shapes = [tuple(p.shape) for p in per_net[0]]
        for k, params in enumerate(per_net):
            if [tuple(p.shape) for p in params] != shapes or any(p.dtype != torch.float32 for p in params):
                raise ValueError(f"network {k} differs in shape or dtype from network 0; stack "
                                 f"float32 networks of one shape only")
        self.k = len(networks)
        self.params = [torch.stack([params[j].detach() for params in per_net]) for j in range(len(shapes))]
        self.grads = [torch.zeros_like(p) for p in self.params]
        for k, params in enumerate(per_net):
            for j, param in enumerate(params):
                param.data = self.params[j][k]
                param.grad = self.grads[j][k]
        self.network_params = per_net

    def _forward(self, x: torch.Tensor, keep: int) -> tuple[torch.Tensor, list, list]:
        """Q-values (K, N, A) of ``x`` (K, N, *obs); each layer's inputs and outputs for the
        first ``keep`` rows of every network."""
        inputs, outputs = [], []
        h = x
        for i, layer in enumerate(self.layers):
            weight, bias = self.params[2 * i], self.params[2 * i + 1]
            inputs.append(h[:, :keep])
            if isinstance(layer.module, nn.Conv2d):
                m = layer.module
                z = torch.stack([F.conv2d(h[k], weight[k], bias[k], m.stride, m.padding)
                                 for k in range(self.k)])
            else:
                z = torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2))
            if layer.elu:
                z = _elu(z)
            outputs.append(z[:, :keep])
            h = z.flatten(2) if layer.flatten else z
        return h, inputs, outputs

    def _backward(self, grad: torch.Tensor, inputs: list, outputs: list) -> None:
        for i in range(len(self.layers) - 1, -1, -1):
            layer = self.layers[i]
            weight, grad_w, grad_b = self.params[2 * i], self.grads[2 * i], self.grads[2 * i + 1]
            if layer.flatten:
                grad = grad.reshape(outputs[i].shape)
            if layer.elu:
                grad = _elu_grad_(grad, outputs[i])
            if isinstance(layer.module, nn.Conv2d):
                m = layer.module
                for k in range(self.k):
                    _, gw, gb = torch.ops.aten.convolution_backward(
                        grad[k], inputs[i][k], weight[k], [weight.shape[1]], list(m.stride),
                        list(m.padding), [1, 1], False, [0, 0], 1, [False, True, True])
                    grad_w[k].copy_(gw)
                    grad_b[k].copy_(gb)
                continue  # the first layer: no gradient for the observations
            torch.bmm(grad.transpose(1, 2), inputs[i], out=grad_w)
            torch.sum(grad, 1, out=grad_b)
            if i > 0:
                grad = torch.bmm(grad, weight)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values (K, N, A) of a float32 batch (K, N, *obs) (acting)."""
        with torch.no_grad():
            return self._forward(obs, 0)[0]

    def step(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
             discounts: torch.Tensor, next_obs: torch.Tensor, q_next_target: torch.Tensor, *,
             double: bool, huber_delta: float, weights: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """The gradients of every network's Huber loss (eq. 3.16) into :attr:`grads`, as
        :meth:`FusedQUpdate.step` computes them; returns (losses (K,), TD errors (K, B)).
        The caller steps each agent's optimizer."""
        k, batch = actions.shape
        with torch.no_grad():
            x = torch.cat([obs, next_obs], 1) if double else obs
            q_all, inputs, outputs = self._forward(x, batch)
            q_all = q_all.float()
            n_actions = q_all.shape[2]
            online = q_all[:, batch:].reshape(k * batch, n_actions) if double else None
            target = td_target(rewards.reshape(-1), discounts.reshape(-1),
                               q_next_target.reshape(k * batch, n_actions), online).view(k, batch)
            index = actions.unsqueeze(2)
            q = q_all[:, :batch].gather(2, index).squeeze(2)
            error = q - target
            elementwise = F.huber_loss(q, target, reduction="none", delta=huber_delta)
            slope = error.clamp(-huber_delta, huber_delta)  # dHuber/dq
            if weights is not None:
                elementwise = weights * elementwise
                slope = slope * weights
            loss = torch.stack([row.mean() for row in elementwise])  # a solo run's mean, row by row
            grad_q = torch.zeros_like(q_all[:, :batch]).scatter_(2, index, slope.div_(batch).unsqueeze(2))
            self._backward(grad_q, inputs, outputs)
        return loss, error


#: DQNConfig fields that may differ between agents trained stacked (each agent applies its own):
#: the scalar hyperparameters of a sweep. Every other field must be equal.
PER_AGENT_FIELDS = frozenset({
    "learning_rate", "learning_rate_final", "learning_rate_decay_steps", "gamma", "epsilon_start",
    "epsilon_decay", "epsilon_floor", "tau", "target_update", "target_update_every",
    "target_update_per", "adam_eps", "max_grad_norm", "per_alpha", "per_beta", "per_eps",
    "mask_illegal", "keep_best", "eval_every", "eval_episodes", "eval_metric", "bootstrap_truncation",
    "target_cache", "torch_threads",
})


def stack_problem(configs: Sequence[Any]) -> str | None:
    """Why agents of these DQNConfigs cannot train stacked, or None when they can."""
    first = configs[0].to_dict()
    for k, config in enumerate(configs):
        if config.bf16 or not config.fused_update or config.dueling:
            return (f"agent {k}: stacked training needs bf16=False, fused_update=True and no "
                    f"dueling head")
        values = config.to_dict()
        differ = sorted(name for name in first if name not in PER_AGENT_FIELDS and values[name] != first[name])
        if differ:
            return f"agent {k} differs from agent 0 in {', '.join(differ)}"
    return None


def move_env(agent: Any, env: gym.vector.VectorEnv) -> None:
    """Attach ``agent`` to ``env`` (same spaces and number of envs), carrying its env
    generators' states over: a restored checkpoint's streams go on in the new env. Between
    episodes only (the env is reset at the next step, as after a restore)."""
    states = [g.bit_generator.state for g in agent._collector.rng_generators()]
    old = agent.env
    agent.set_env(env)
    generators = agent._collector.rng_generators()
    if len(generators) != len(states):
        raise ValueError(f"the new env has {len(generators)} generators, the old one {len(states)}")
    for generator, state in zip(generators, states):
        generator.bit_generator.state = state
    if old is not None and old is not env:
        old.close()


class StackedLearner:
    """Trains agents of one shape in lockstep (module docstring); each ends as its solo run.

    Parameters
    ----------
    agents:
        :class:`DQNAgent` objects at the same episode, each attached to block k of ``shared``
        (``agent.set_env(shared.blocks[k])``).
    shared:
        The :class:`SharedVectorEnv` they step.
    """

    def __init__(self, agents: Sequence[Any], shared: SharedVectorEnv) -> None:
        problem = stack_problem([a.config for a in agents])
        if problem is None and len({a.episode for a in agents}) != 1:
            problem = "the agents are at different episodes"
        if problem is None and any(a.obs_shape != agents[0].obs_shape or a.n_actions != agents[0].n_actions
                                   for a in agents):
            problem = "the agents have different spaces"
        if problem is not None:
            raise ValueError(f"these agents cannot train stacked: {problem}")
        for k, agent in enumerate(agents):
            if agent.env is not shared.blocks[k]:
                raise ValueError(f"agent {k} is not attached to block {k} of the shared env; "
                                 f"call agent.set_env(shared.blocks[{k}])")
        self.agents, self.shared = list(agents), shared
        self.update = StackedQUpdate([a.q_net for a in agents])
        self.device = agents[0].device
        # every memory samples into its slice of one (K, B, ...) batch: no copy to stack them
        k, batch, memory = len(agents), agents[0].config.batch_size, agents[0].memory
        self.batch = ReplaySample(
            obs=np.zeros((k, batch, *memory.obs_shape), memory.obs_dtype),
            actions=np.zeros((k, batch), np.int64), rewards=np.zeros((k, batch), np.float32),
            next_obs=np.zeros((k, batch, *memory.obs_shape), memory.obs_dtype),
            terminated=np.zeros((k, batch), np.float32), discounts=np.zeros((k, batch), np.float32),
            indices=np.zeros((k, batch), np.int64), weights=np.ones((k, batch), np.float32))
        for i, agent in enumerate(agents):
            agent.memory.use_batch_buffers(ReplaySample(**{
                name: getattr(self.batch, name)[i] for name in ReplaySample.__dataclass_fields__}))

    def _q_values(self, obs: Sequence[np.ndarray]) -> np.ndarray:
        with torch.inference_mode():
            x = torch.as_tensor(np.stack(obs), dtype=torch.float32, device=self.device)
            return self.update.q_values(x).cpu().numpy()

    def _actions(self, obs: list, epsilons: list) -> list[np.ndarray]:
        """Each agent's epsilon-greedy moves, drawn from its own RNG as in a solo step; the
        greedy ones from one stacked forward (made only when some agent needs it)."""
        q_cache: list[np.ndarray] = []

        def q_of(k: int) -> Callable[[], np.ndarray]:
            def q() -> np.ndarray:
                if not q_cache:
                    q_cache.append(self._q_values(obs))
                return q_cache[0][k]
            return q

        actions = []
        for k, agent in enumerate(self.agents):
            if agent._only_resets():
                actions.append(agent._reset_actions())
                continue
            masks = None if agent._legal_masks is None else agent._legal_masks()
            explore, random_actions = agent._draw_exploration(agent._collector.n_envs, epsilons[k])
            actions.append(agent._greedy_where(explore, random_actions, q_of(k), masks))
        return actions

    def _gradient_steps(self, owed: int) -> None:
        """``owed`` gradient steps of every agent: its own batch, one stacked pass, its own Adam."""
        agents, update = self.agents, self.update
        cfg = agents[0].config
        dev = self.device
        for _ in range(owed):
            batches, q_next = [], []
            for agent in agents:
                batch, q = agent._sample_batch()  # into its slice of self.batch
                batches.append(batch)
                q_next.append(agent._evaluate_target(batch.next_obs) if q is None else q)

            def stack(name: str) -> torch.Tensor:
                return torch.from_numpy(getattr(self.batch, name)).to(dev)

            losses, errors = update.step(
                stack("obs").float(), stack("actions"), stack("rewards"), stack("discounts"),
                stack("next_obs").float(), torch.stack([q.float() for q in q_next]),
                double=cfg.target == "double", huber_delta=cfg.huber_delta,
                weights=stack("weights") if cfg.prioritized else None)
            for k, agent in enumerate(agents):
                agent._schedule_learning_rate()
                if agent.config.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(update.network_params[k], agent.config.max_grad_norm)
                agent.optimizer.step()
                if cfg.prioritized:
                    agent.memory.update_priorities(batches[k].indices, errors[k].cpu().numpy())
                agent.gradient_steps += 1
                agent._count_loss(losses[k])

    def learn(self, total_episodes: int, callbacks: Sequence[Any] | None = None) -> list[Any]:
        """Train every agent ``total_episodes`` more episodes, as ``agent.learn(total_episodes,
        callbacks[k])`` would; returns the agents. The agents stop together: a callback that
        returns False stops its agent, and the others must stop at the same step."""
        agents = self.agents
        for agent in agents:
            agent._check_learn(total_episodes)
        callbacks = list(callbacks) if callbacks is not None else [None] * len(agents)
        end_episode = agents[0].episode + int(total_episodes)
        clocks = [agent._start_clock() for agent in agents]
        stopped = agents[0].episode >= end_episode
        while not stopped:
            needs_reset = {agent._collector.needs_reset for agent in agents}
            if needs_reset == {True}:
                self.shared.reset([None if a._env_seeded else a.seed for a in agents])
            elif len(needs_reset) > 1:
                raise RuntimeError("stacked agents left lockstep (one env reset alone)")
            observed = [agent._observe() for agent in agents]
            obs, epsilons = [o for o, _ in observed], [e for _, e in observed]
            actions = self._actions(obs, epsilons)
            self.shared.step(np.concatenate([a + agent.action_start for a, agent in zip(actions, agents)]))
            booked, owed = [], set()
            for agent, o, a in zip(agents, obs, actions):
                step = agent._collector.step(a + agent.action_start)
                steps_before, n_valid = agent._store(o, a, step)
                booked.append((steps_before, step[-1]))
                owed.add(agent._owed_updates(n_valid))
            if len(owed) != 1:
                raise RuntimeError(f"stacked agents left lockstep (owed gradient steps {sorted(owed)})")
            self._gradient_steps(owed.pop())
            ends = {agent._end_step(steps_before, final_infos, epsilon, clock, callback, end_episode)
                    for agent, (steps_before, final_infos), epsilon, clock, callback
                    in zip(agents, booked, epsilons, clocks, callbacks)}
            if len(ends) > 1:
                raise RuntimeError("one stacked agent stopped alone (its callback returned False); "
                                   "stacked agents stop together")
            stopped = ends.pop()
        for agent, clock in zip(agents, clocks):
            agent._stop_clock(clock)
        return agents
