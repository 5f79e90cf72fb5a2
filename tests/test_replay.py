"""Replay memory: ring buffer, exact storage, seeded sampling, n-step returns, priorities,
state round trip. Expected values are computed by hand."""

import io

import numpy as np
import pytest
import torch

from etnapatrol.learning.replay import PaletteCodec, RawCodec, ReplayMemory, observation_codec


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


def test_observation_storage_is_chosen_from_the_space():
    assert isinstance(observation_codec((3, 4, 4), np.uint8), RawCodec)
    assert ReplayMemory(2, (3, 4, 4), np.uint8).obs.dtype == np.uint8
    assert ReplayMemory(2, (3,), np.float64).obs.dtype == np.float32
    images = ReplayMemory(2, (5, 7, 9), np.float32)  # the ego view: one code a cell
    assert isinstance(images.codec, PaletteCodec)
    assert images.obs.shape == (2, 7, 9) and images.obs.dtype == np.int32


def _awkward_images(rng, n, shape=(5, 7, 9)):
    """Float32 images of few levels a channel, plus values a lossy codec would lose: NaN, -0.0,
    a subnormal, a value float16 cannot hold."""
    images = (rng.integers(0, 21, (n, *shape)) / 20 * rng.integers(0, 6, (n, 1, *shape[1:])) / 5)
    images = images.astype(np.float32)
    images[0, 0, 0, :4] = [np.nan, -0.0, 1e-40, 1 / 3]
    return images


def test_palette_codec_gives_back_the_very_bits():
    rng = np.random.default_rng(0)
    images = _awkward_images(rng, 40)
    memory = ReplayMemory(64, images.shape[1:], np.float32, n_step=2, n_envs=2)
    for t in range(0, 38, 2):  # two envs, one row each, next obs = the env's following image
        memory.add(images[t:t + 2], [0, 1], [0.0, 1.0], images[t + 2:t + 4], [False, t == 20], [False, False])
    slots = np.arange(len(memory))
    stored = memory.observations(slots)
    # every stored image is one of the inputs, bit for bit (NaN and -0.0 included)
    inputs = {image.tobytes() for image in images}
    assert all(image.tobytes() in inputs for image in stored)
    assert all(image.tobytes() in inputs for image in memory.next_observations(slots))
    batch = memory.sample(32, np.random.default_rng(1))
    assert batch.obs.dtype == np.float32
    assert np.array_equal(batch.obs.view(np.uint32), stored[batch.indices].view(np.uint32))
    # the codes are fewer bytes than the float32 images
    assert memory.obs.nbytes * images.shape[1] == np.zeros((64, *images.shape[1:]), np.float32).nbytes


def test_palette_memory_samples_what_a_float32_memory_samples(monkeypatch):
    """The same adds into a palette memory and a float32 one: identical batches, bit for bit."""
    rng = np.random.default_rng(2)
    images = _awkward_images(rng, 30)
    palette = ReplayMemory(16, images.shape[1:], np.float32, n_step=3, prioritized=True)
    import etnapatrol.learning.replay as replay
    monkeypatch.setattr(replay, "observation_codec", lambda shape, dtype: RawCodec(tuple(shape), np.float32))
    raw = ReplayMemory(16, images.shape[1:], np.float32, n_step=3, prioritized=True)
    assert isinstance(palette.codec, PaletteCodec) and isinstance(raw.codec, RawCodec)
    for t in range(29):  # wraps the ring, with an episode end
        for m in (palette, raw):
            m.add(images[t:t + 1], [t % 8], [t / 7], images[t + 1:t + 2], [t == 12], [False])
    a, b = palette.sample(64, np.random.default_rng(4)), raw.sample(64, np.random.default_rng(4))
    assert np.array_equal(a.indices, b.indices)
    assert np.array_equal(a.obs.view(np.uint32), b.obs.view(np.uint32))
    assert np.array_equal(a.next_obs.view(np.uint32), b.next_obs.view(np.uint32))


def test_palette_grows_past_its_first_table_and_reloads():
    rng = np.random.default_rng(3)
    images = rng.random((3, 2, 30, 30), dtype=np.float32)  # 2,700 distinct cells: the table grows
    codec = observation_codec(images.shape[1:])
    codes = codec.encode(images)
    assert len(codec) == 2700
    copy = observation_codec(images.shape[1:])
    copy.load_state_dict(_roundtrip(codec.state_dict()))
    out = np.empty_like(images)
    copy.gather(codes, np.arange(3), out)
    assert np.array_equal(out, images)
    assert np.array_equal(copy.encode(images[1:]), codes[1:])  # known vectors keep their codes
    assert len(copy) == 2700


def test_a_float32_replay_state_from_before_the_codec_loads_exactly():
    """An older checkpoint stored image observations as float32, with no codec entry."""
    rng = np.random.default_rng(5)
    images = _awkward_images(rng, 12)
    memory = ReplayMemory(8, images.shape[1:], np.float32, n_step=2)
    for t in range(11):
        memory.add(images[t:t + 1], [1], [0.5], images[t + 1:t + 2], [False], [False])
    state = memory.state_dict()
    slots = np.arange(len(memory))
    old = dict(state, obs=torch.from_numpy(memory.observations(slots)),
               next_obs=torch.from_numpy(memory.next_observations(slots)),
               pending=[[(_decoded(memory, o), a, r, _decoded(memory, no), t) for (o, a, r, no, t) in env]
                        for env in memory._pending])
    del old["codec"]
    copy = ReplayMemory(8, images.shape[1:], np.float32, n_step=2)
    copy.load_state_dict(_roundtrip(old))
    for m in (memory, copy):
        m.add(images[11:12], [2], [1.0], images[:1], [True], [False])
    assert np.array_equal(memory.observations(slots).view(np.uint32), copy.observations(slots).view(np.uint32))
    assert np.array_equal(memory.next_observations(slots).view(np.uint32),
                          copy.next_observations(slots).view(np.uint32))
    other = dict(state, codec={"kind": "zip"})
    with pytest.raises(ValueError, match="stores observations as 'zip'"):
        copy.load_state_dict(other)


def _decoded(memory, codes):
    out = np.empty((1, *memory.obs_shape), np.float32)
    memory.codec.gather(codes[None], np.zeros(1, np.int64), out)
    return torch.from_numpy(out[0])


def _roundtrip(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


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
