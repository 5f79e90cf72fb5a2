"""Replay memory: ring buffer, exact storage, seeded sampling, n-step returns, priorities,
state round trip. Expected values are computed by hand."""

import io

import numpy as np
import pytest
import torch

from etnapatrol.learning.replay import ReplayMemory


def _add(memory, values, rewards=None, terminated=None, truncated=None, env_indices=None):
    """Add transitions whose obs is [v] and next obs [v + 0.5], action v % 4."""
    values = np.asarray(values, dtype=np.float32)
    n = len(values)
    rewards = np.zeros(n) if rewards is None else np.asarray(rewards)
    terminated = np.zeros(n, bool) if terminated is None else np.asarray(terminated)
    truncated = np.zeros(n, bool) if truncated is None else np.asarray(truncated)
    memory.add(values[:, None], values.astype(int) % 4, rewards, values[:, None] + 0.5,
               terminated, truncated, env_indices=env_indices)


def test_ring_buffer_keeps_the_newest_transitions():
    memory = ReplayMemory(3, (1,))
    _add(memory, [0, 1])
    assert len(memory) == 2 and memory.pos == 2
    _add(memory, [2, 3, 4])  # wraps around
    assert len(memory) == 3 and memory.pos == 2
    assert sorted(memory.obs[:, 0]) == [2, 3, 4]
    assert sorted(memory.next_obs[:, 0]) == [2.5, 3.5, 4.5]


def test_rewards_stay_float32():
    # peer bug: rewards cast to int turn the patrol reward -0.5 into 0
    memory = ReplayMemory(4, (1,))
    _add(memory, [0, 1, 2], rewards=[-0.5, 0.25, 1.0])
    assert memory.rewards.dtype == np.float32
    batch = memory.sample(64, np.random.default_rng(0))
    assert set(batch.rewards.tolist()) == {-0.5, 0.25, 1.0}
    assert batch.rewards.dtype == np.float32


def test_observation_storage_dtype():
    assert ReplayMemory(2, (3, 4, 4), np.uint8).obs.dtype == np.uint8
    assert ReplayMemory(2, (3,), np.float64).obs.dtype == np.float32


def test_one_step_discounts_stop_at_termination_only():
    memory = ReplayMemory(4, (1,), gamma=0.9)
    _add(memory, [0, 1, 2], terminated=[False, True, False], truncated=[False, False, True])
    # truncation (battery limit) still bootstraps; termination does not
    assert memory.discounts[:3].tolist() == pytest.approx([0.9, 0.0, 0.9])
    assert memory.terminated[:3].tolist() == [0.0, 1.0, 0.0]


def test_sampling_is_seeded_and_only_from_filled_slots():
    memory = ReplayMemory(100, (1,))
    _add(memory, range(10))
    a = memory.sample(500, np.random.default_rng(7)).obs.copy()
    b = memory.sample(500, np.random.default_rng(7)).obs.copy()
    assert np.array_equal(a, b)
    assert set(a[:, 0].tolist()) == set(range(10))  # every filled slot, nothing else


def test_batch_fields_are_consistent():
    memory = ReplayMemory(10, (1,))
    _add(memory, range(10), rewards=np.arange(10) / 10)
    batch = memory.sample(32, np.random.default_rng(1))
    assert np.allclose(batch.next_obs[:, 0], batch.obs[:, 0] + 0.5)
    assert np.array_equal(batch.actions, batch.obs[:, 0].astype(int) % 4)
    assert np.allclose(batch.rewards, batch.obs[:, 0] / 10)
    assert np.array_equal(memory.obs[batch.indices], batch.obs)


def test_n_step_returns_by_hand():
    gamma = 0.5
    memory = ReplayMemory(10, (1,), n_step=3, gamma=gamma)
    # one episode of 4 steps, rewards 1, 2, 3, 4, terminated at the end
    _add(memory, [0, 1], rewards=[1, 2])
    assert len(memory) == 0  # nothing complete yet
    _add(memory, [2], rewards=[3])
    assert len(memory) == 1
    _add(memory, [3], rewards=[4], terminated=[True])
    assert len(memory) == 4
    order = np.argsort(memory.obs[:4, 0])
    returns = memory.rewards[order]
    assert returns.tolist() == pytest.approx([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3 + 0.25 * 4,
                                              3 + 0.5 * 4, 4])
    # bootstrap from the obs 3 steps later (or the final one), no bootstrap after termination
    assert memory.next_obs[order, 0].tolist() == [2.5, 3.5, 3.5, 3.5]
    assert memory.discounts[order].tolist() == pytest.approx([gamma ** 3, 0.0, 0.0, 0.0])


def test_n_step_truncation_bootstraps_with_shorter_horizon():
    memory = ReplayMemory(10, (1,), n_step=3, gamma=0.5)
    _add(memory, [0, 1], rewards=[1, 1], truncated=[False, True])
    order = np.argsort(memory.obs[:2, 0])
    assert memory.rewards[order].tolist() == pytest.approx([1.5, 1.0])
    assert memory.discounts[order].tolist() == pytest.approx([0.25, 0.5])
    assert memory.terminated[:2].tolist() == [0.0, 0.0]


def test_n_step_keeps_environments_apart():
    memory = ReplayMemory(10, (1,), n_step=2, gamma=1.0, n_envs=2)
    # env 0 sees obs 0, 1; env 1 sees obs 10, 11, interleaved as a vector env delivers them
    _add(memory, [0, 10], rewards=[1, 100], env_indices=[0, 1])
    _add(memory, [1, 11], rewards=[2, 200], env_indices=[0, 1])
    assert sorted(memory.rewards[:len(memory)].tolist()) == [3, 300]


def test_prioritized_sampling_is_proportional_with_importance_weights():
    memory = ReplayMemory(4, (1,), prioritized=True, alpha=1.0, beta=1.0, priority_eps=0.0)
    _add(memory, [0, 1, 2])
    memory.update_priorities(np.array([0, 1, 2]), np.array([1.0, 0.0, -3.0]))
    assert memory.priorities[:3].tolist() == [1.0, 0.0, 3.0]
    batch = memory.sample(4000, np.random.default_rng(0))
    counts = np.bincount(batch.indices, minlength=3) / 4000
    assert counts == pytest.approx([0.25, 0.0, 0.75], abs=0.02)
    # w_i = (N P(i))^-beta / max: P = 1/4 -> 4/3, P = 3/4 -> 4/9; normalised by 4/3
    weights = dict(zip(batch.indices.tolist(), batch.weights.tolist()))
    assert weights[0] == pytest.approx(1.0) and weights[2] == pytest.approx(1 / 3)


def test_prioritized_new_transitions_get_the_max_priority():
    memory = ReplayMemory(8, (1,), prioritized=True, alpha=1.0, priority_eps=0.0)
    _add(memory, [0])
    memory.update_priorities(np.array([0]), np.array([5.0]))
    _add(memory, [1])
    assert memory.priorities[1] == pytest.approx(5.0)


def test_state_dict_round_trip_continues_identically():
    memory = ReplayMemory(5, (2,), n_step=2, prioritized=True)
    for v in range(7):
        memory.add(np.full((1, 2), v), [v % 3], [v / 2], np.full((1, 2), v + 1), [v == 3], [False])
    buffer = io.BytesIO()
    torch.save(memory.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    copy = ReplayMemory(5, (2,), n_step=2, prioritized=True)
    copy.load_state_dict(state)
    for m in (memory, copy):
        m.add(np.full((1, 2), 9), [1], [1.0], np.full((1, 2), 10), [False], [False])
    a = memory.sample(16, np.random.default_rng(3))
    a_obs, a_w = a.obs.copy(), a.weights.copy()
    b = copy.sample(16, np.random.default_rng(3))
    assert np.array_equal(a_obs, b.obs) and np.array_equal(a_w, b.weights)
    assert np.array_equal(memory.priorities, copy.priorities)


def test_invalid_arguments():
    with pytest.raises(ValueError, match="capacity"):
        ReplayMemory(0, (1,))
    with pytest.raises(ValueError, match="n_step"):
        ReplayMemory(4, (1,), n_step=0)
    with pytest.raises(ValueError, match="empty"):
        ReplayMemory(4, (1,)).sample(2, np.random.default_rng(0))
