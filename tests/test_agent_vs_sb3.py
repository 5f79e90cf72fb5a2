"""One gradient step of our max-target (DQN, eq. 3.13) update equals Stable-Baselines3's
``DQN.train(gradient_steps=1)`` on the same weights and batch: same Huber loss, Adam, target.

Both of our steps are checked: the written-out one (``fused_update=True``, the default) and the
autograd one. SB3 clips the gradient norm (default 10): set it out of reach, as the thesis does
not clip.
SB3 has no double target; that one is checked against hand-computed values in test_agent.py.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.learning.replay import ReplaySample

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.logger import Logger  # noqa: E402
from stable_baselines3.common.type_aliases import ReplayBufferSamples  # noqa: E402

torch.set_num_threads(1)

BATCH, GAMMA, LR, ADAM_EPS = 32, 0.99, 1e-3, 1e-7


def _batch(rng):
    obs = rng.normal(size=(BATCH, 4)).astype(np.float32)
    next_obs = rng.normal(size=(BATCH, 4)).astype(np.float32)
    actions = rng.integers(0, 2, BATCH)
    # rewards large enough that part of the batch lies on the linear branch of the Huber loss
    rewards = (rng.normal(size=BATCH) * 3).astype(np.float32)
    dones = (rng.random(BATCH) < 0.3).astype(np.float32)
    return obs, actions, rewards, next_obs, dones


def _models(fused_update=True):
    env = gym.make("CartPole-v1")
    theirs = sb3.DQN("MlpPolicy", env, learning_rate=LR, gamma=GAMMA, batch_size=BATCH,
                     learning_starts=0, max_grad_norm=1e12, seed=0, device="cpu",
                     policy_kwargs=dict(net_arch=[128, 128], activation_fn=nn.ELU,
                                        optimizer_kwargs=dict(eps=ADAM_EPS)))
    theirs.set_logger(Logger(folder=None, output_formats=[]))
    cfg = DQNConfig.preset("dqn", network="mlp", network_size=0.1, learning_rate=LR, gamma=GAMMA,
                           batch_size=BATCH, adam_eps=ADAM_EPS, max_grad_norm=None,
                           fused_update=fused_update)
    ours = DQNAgent(env, cfg, seed=0)
    # a target network different from the online one, so that a mix-up would show
    with torch.no_grad():
        for p in theirs.q_net_target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    for src, dst in ((theirs.q_net.q_net, ours.q_net), (theirs.q_net_target.q_net, ours.target_net)):
        src_params, dst_params = list(src.parameters()), list(dst.parameters())
        assert [p.shape for p in src_params] == [p.shape for p in dst_params]
        with torch.no_grad():
            for s, d in zip(src_params, dst_params):
                d.copy_(s)
    return theirs, ours


@pytest.mark.parametrize("fused_update", [True, False])
def test_max_target_update_equals_sb3_dqn_train(fused_update):
    theirs, ours = _models(fused_update)
    assert (ours._fused is not None) == fused_update
    rng = np.random.default_rng(0)
    for _ in range(3):  # three consecutive steps: Adam moments and bias correction too
        obs, actions, rewards, next_obs, dones = _batch(rng)
        samples = ReplayBufferSamples(torch.from_numpy(obs), torch.from_numpy(actions[:, None]),
                                      torch.from_numpy(next_obs), torch.from_numpy(dones[:, None]),
                                      torch.from_numpy(rewards[:, None]))
        theirs.replay_buffer.sample = lambda batch_size, env=None, s=samples: s
        theirs.train(gradient_steps=1, batch_size=BATCH)
        sb3_loss = theirs.logger.name_to_value["train/loss"]
        discounts = (GAMMA * (1.0 - dones)).astype(np.float32)
        batch = ReplaySample(obs, actions, rewards, next_obs, dones, discounts,
                             np.arange(BATCH), np.ones(BATCH, np.float32))
        our_loss = ours._train_on_batch(batch).item()
        assert our_loss == pytest.approx(sb3_loss, rel=1e-6)
        for a, b in zip(theirs.q_net.q_net.parameters(), ours.q_net.parameters()):
            torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-6)
    # the step really moved the weights (the comparison is not between two untouched copies)
    moved = any(not torch.equal(a, b) for a, b in zip(theirs.q_net.q_net.parameters(),
                                                      theirs.q_net_target.q_net.parameters()))
    assert moved
