"""The speed-ups of the gradient step compute the same update as the plain autograd step:

- :class:`etnapatrol.learning.fused.FusedQUpdate` (the step written out layer by layer) against the
  autograd step, for the conv and mlp networks, both targets, prioritized weights, gradient
  clipping, another Huber threshold, and in bf16 against float32;
- :class:`etnapatrol.learning.target_cache.TargetQCache` (target values kept per replay slot) against evaluating
  the target network on every batch, including slots the memory overwrites and target updates.
"""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.learning.fused import FusedQUpdate
from etnapatrol.learning.networks import build_q_network
from etnapatrol.learning.replay import ReplayMemory, ReplaySample
from etnapatrol.learning.target_cache import TargetQCache


class ImageEnv(gym.Env):
    """Random (3, 9, 8) images, 5 actions, episodes of 12 steps."""

    observation_space = spaces.Box(0.0, 1.0, (3, 9, 8), np.float32)
    action_space = spaces.Discrete(5)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.random((3, 9, 8), dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        obs = self.np_random.random((3, 9, 8), dtype=np.float32)
        reward = float(obs[0, 0, int(action)] * 4 - 2)
        return obs, reward, bool(self.np_random.random() < 0.05), self.t >= 12, {}


class VectorObsEnv(ImageEnv):
    observation_space = spaces.Box(-1.0, 1.0, (6,), np.float32)

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed)
        return obs.reshape(-1)[:6] * 2 - 1, info

    def step(self, action):
        obs, *rest = super().step(action)
        return (obs.reshape(-1)[:6] * 2 - 1, *rest)


def _config(**overrides):
    values = dict(network_size=0.1, batch_size=16, memory_size=64, learning_rate=1e-3,
                  epsilon_decay=0.2)
    values.update(overrides)
    return DQNConfig.preset("ddqn", **values)


def _batch(agent, rng, size=16):
    obs_shape = agent.obs_shape
    discounts = np.where(rng.random(size) < 0.2, 0.0, 0.99).astype(np.float32)
    return ReplaySample(rng.random((size, *obs_shape), dtype=np.float32), rng.integers(0, agent.n_actions, size),
                        (rng.normal(size=size) * 3).astype(np.float32),
                        rng.random((size, *obs_shape), dtype=np.float32), (discounts == 0).astype(np.float32),
                        discounts, np.arange(size), rng.uniform(0.2, 1.0, size).astype(np.float32))


def _pair(env_cls, **overrides):
    """Two agents with the same weights, one per step implementation."""
    fused = DQNAgent(env_cls(), _config(fused_update=True, **overrides), seed=1)
    plain = DQNAgent(env_cls(), _config(fused_update=False, **overrides), seed=1)
    assert fused._fused is not None and plain._fused is None
    with torch.no_grad():  # a target network unlike the online one
        for a, b in zip(fused.target_net.parameters(), plain.target_net.parameters()):
            a.add_(0.05 * torch.randn_like(a, generator=torch.Generator().manual_seed(a.numel())))
            b.copy_(a)
    fused._refresh_target_copy()
    plain._refresh_target_copy()
    return fused, plain


CASES = [
    (ImageEnv, {}),
    (ImageEnv, dict(target="max")),
    (ImageEnv, dict(prioritized=True, huber_delta=0.5)),
    (ImageEnv, dict(max_grad_norm=0.1)),
    (ImageEnv, dict(conv_padding=2)),
    (VectorObsEnv, {}),
    (VectorObsEnv, dict(target="max", prioritized=True)),
]


@pytest.mark.parametrize("env_cls, overrides", CASES)
def test_fused_step_equals_autograd_step(env_cls, overrides):
    fused, plain = _pair(env_cls, **overrides)
    rng = np.random.default_rng(0)
    for _ in range(3):  # Adam moments and bias correction too
        batch = _batch(fused, rng)
        loss_f = fused._train_on_batch(copy.deepcopy(batch))
        loss_p = plain._train_on_batch(copy.deepcopy(batch))
        torch.testing.assert_close(loss_f, loss_p, rtol=1e-5, atol=1e-6)
        for a, b in zip(fused.q_net.parameters(), plain.q_net.parameters()):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert not torch.equal(next(fused.q_net.parameters()), next(fused.target_net.parameters()))
    if overrides.get("prioritized"):  # the TD errors that set the priorities agree too
        np.testing.assert_allclose(fused.memory.priorities, plain.memory.priorities, rtol=1e-4)


@pytest.mark.parametrize("env_cls", [ImageEnv, VectorObsEnv])
def test_bf16_fused_gradients_match_float32(env_cls):
    """bf16 products (float32 loss, gradients and Adam): gradients within bfloat16 rounding."""
    fused, plain = _pair(env_cls, bf16=True)
    plain_fp32 = DQNAgent(env_cls(), _config(fused_update=False), seed=1)
    plain_fp32.target_net.load_state_dict(plain.target_net.state_dict())
    batch = _batch(fused, np.random.default_rng(4))
    loss_f = fused._train_on_batch(copy.deepcopy(batch))
    loss_32 = plain_fp32._train_on_batch(copy.deepcopy(batch))
    assert loss_f.dtype == torch.float32
    assert abs(loss_f.item() - loss_32.item()) < 2e-2 * abs(loss_32.item()) + 1e-3
    for grad, param in zip(fused._fused.grads, plain_fp32.q_net.parameters()):
        assert grad.dtype == torch.float32
        error = (grad - param.grad).norm() / param.grad.norm().clamp_min(1e-12)
        assert error < 0.05, error
    assert all(p.dtype == torch.float32 for p in fused.q_net.parameters())


def test_fused_acting_q_values_equal_the_module():
    agent = DQNAgent(ImageEnv(), _config(), seed=0)
    obs = np.random.default_rng(0).random((7, 3, 9, 8), dtype=np.float32)
    with torch.no_grad():
        expected = agent.q_net(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(agent.q_values(obs), expected, rtol=1e-5, atol=1e-6)


def test_supports_only_the_plain_networks():
    assert FusedQUpdate.supports(build_q_network("conv", (3, 9, 8), 5, 0.1))
    assert FusedQUpdate.supports(build_q_network("mlp", (6,), 5, 0.1))
    assert not FusedQUpdate.supports(build_q_network("conv", (3, 9, 8), 5, 0.1, dueling=True))
    assert not FusedQUpdate.supports(torch.nn.Sequential(torch.nn.Linear(6, 5)))
    dueling = DQNAgent(ImageEnv(), _config(dueling=True), seed=0)
    assert dueling._fused is None  # falls back to autograd
    dueling.learn(3)
    with pytest.raises(ValueError, match="dueling"):
        FusedQUpdate(dueling.q_net, dueling.optimizer)


def test_fused_training_run_matches_autograd_run():
    """A few episodes of the loop (sampling, target updates, best weights) with either step."""
    runs = [DQNAgent(ImageEnv(), _config(fused_update=flag), seed=5).learn(6) for flag in (True, False)]
    assert runs[0].gradient_steps == runs[1].gradient_steps > 0
    for a, b in zip(runs[0].q_net.parameters(), runs[1].q_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------------------- target cache
@pytest.mark.parametrize("overrides", [{}, dict(target="max", target_update="hard", target_update_every=2),
                                       dict(bf16=True), dict(n_step=3, prioritized=True)])
def test_target_cache_gives_the_uncached_run(overrides):
    cached = DQNAgent(ImageEnv(), _config(target_cache=True, **overrides), seed=2).learn(8)
    uncached = DQNAgent(ImageEnv(), _config(target_cache=False, **overrides), seed=2).learn(8)
    assert uncached._target_cache is None
    cache = cached._target_cache
    assert cache.hits > cache.evaluated > 0  # it served rows, and it evaluated some
    assert cache.n_valid == int(cache.valid.sum())
    for a, b in zip(cached.q_net.parameters(), uncached.q_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_target_cache_is_off_when_the_target_changes_every_step():
    agent = DQNAgent(ImageEnv(), _config(target_update_per="step", target_update_every=1), seed=0)
    assert agent._target_cache is None
    assert DQNAgent(ImageEnv(), _config(target_update_per="step", target_update_every=4))._target_cache


def _filled_memory(capacity=8, rows=8):
    memory = ReplayMemory(capacity, (2,))
    obs = np.arange(rows * 2, dtype=np.float32).reshape(rows, 2)
    memory.add(obs, np.zeros(rows), np.zeros(rows), obs + 100, np.zeros(rows), np.zeros(rows))
    return memory


def _sample(memory, indices):
    indices = np.asarray(indices)
    return ReplaySample(memory.obs[indices], memory.actions[indices], memory.rewards[indices],
                        memory.next_obs[indices], memory.terminated[indices],
                        memory.discounts[indices], indices, np.ones(len(indices), np.float32))


@pytest.mark.parametrize("eager_rows", [1024, 0])
def test_target_cache_forgets_overwritten_slots_and_target_updates(eager_rows):
    memory = _filled_memory()
    cache = TargetQCache(8, 2, torch.device("cpu"), eager_rows=eager_rows)
    calls = []

    def evaluate(next_obs, scale=1.0):
        calls.append(len(next_obs))
        return torch.from_numpy(next_obs * scale)

    values = cache.lookup(memory, _sample(memory, [1, 3, 3]), evaluate)
    np.testing.assert_array_equal(values.numpy(), memory.next_obs[[1, 3, 3]])
    # eager: the whole memory at once; otherwise the batch's two distinct slots
    assert calls == ([8] if eager_rows else [2])
    cache.lookup(memory, _sample(memory, [3, 1]), evaluate)
    assert len(calls) == 1  # all served from the cache
    # the memory overwrites slot 0 (ring buffer): only that slot is evaluated again
    memory.add(np.full((1, 2), -1.0, np.float32), [0], [0.0], np.full((1, 2), -5.0, np.float32), [0], [0])
    values = cache.lookup(memory, _sample(memory, [0, 1]), evaluate)
    assert values[0].tolist() == [-5.0, -5.0] and calls[-1] == 1
    assert cache.n_valid == int(cache.valid.sum()) == (8 if eager_rows else 3)
    # a target update forgets everything
    cache.clear()
    values = cache.lookup(memory, _sample(memory, [1]), lambda x: evaluate(x, 2.0))
    np.testing.assert_array_equal(values.numpy(), 2 * memory.next_obs[[1]])


def test_target_cache_travels_in_the_checkpoint_and_old_checkpoints_load():
    # (a target update every episode empties the cache at every episode end: update every 3)
    cfg = _config(target_update="hard", target_update_every=3)
    agent = DQNAgent(ImageEnv(), cfg, seed=0).learn(4)
    state = agent.checkpoint_state()
    assert state["agent"]["target_cache"]["valid"].any()
    resumed = DQNAgent(ImageEnv(), cfg, seed=0).restore_checkpoint(state)
    assert np.array_equal(resumed._target_cache.valid, agent._target_cache.valid)
    torch.testing.assert_close(resumed._target_cache.values, agent._target_cache.values)
    del state["agent"]["target_cache"]  # a checkpoint written before the cache existed
    older = DQNAgent(ImageEnv(), cfg, seed=0).restore_checkpoint(state)
    assert not older._target_cache.valid.any()
    older.learn(2)  # and it trains on
