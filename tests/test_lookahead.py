"""The lookahead over a learned Q (issue 21): exact on small cases against a brute-force search
written with nothing but ``copy.deepcopy`` and ``env.step``."""

import copy

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.learning.lookahead import LookaheadPolicy
from etnapatrol.measures.evaluation import evaluate_policy


class ZeroQ:
    name = "zero"
    masks_illegal = True

    def q_values(self, obs):
        return np.zeros((len(obs), 8))


class LinearQ:
    """A known Q: a fixed random linear function of the observation."""

    name = "linear"

    def __init__(self, obs_shape, masks_illegal, seed=0):
        self.w = np.random.default_rng(seed).normal(size=(int(np.prod(obs_shape)), 8))
        self.masks_illegal = masks_illegal

    def q_values(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        return obs.reshape(len(obs), -1) @ self.w

    def act(self, obs, env=None, action_mask=None):
        return int(np.argmax(self.q_values(np.asarray(obs)[None])[0]))


def small_map(seed=0):
    rng = np.random.default_rng(seed)
    grid = rng.random((4, 5)) < 0.75
    grid[1, 2] = True
    interest = np.where(grid, rng.choice([64, 128, 191, 255], size=grid.shape), 0)
    return PatrolMap.from_arrays(grid, interest=interest, takeoff=(1, 2))


def brute_force(env, depth, gamma, q, masked):
    """(8,) value of each first move: the discounted return of the best continuation, gamma**depth
    max Q at the leaves; an episode's end stops the return; masked moves are -inf."""
    values = np.full(8, -np.inf)
    legal = env.action_masks()
    for a in range(8):
        if masked and not legal[a]:
            continue
        child = copy.deepcopy(env)
        obs, reward, terminated, truncated, _ = child.step(a)
        if terminated or truncated:
            values[a] = reward
            continue
        if depth == 1:
            leaf = q.q_values(obs[None])[0]
            if masked:
                leaf = np.where(child.action_masks(), leaf, -np.inf)
            values[a] = reward + gamma * leaf.max()
        else:
            values[a] = reward + gamma * brute_force(child, depth - 1, gamma, q, masked).max()
    return values


@pytest.mark.parametrize("reward", ["relevance", "idleness"])
def test_depth_one_with_a_zero_q_is_the_one_step_greedy_policy(reward):
    env = PatrolEnv(map=small_map(1), obs="position", reward=reward, max_steps=80, first_visit_reward="max")
    policy = LookaheadPolicy(ZeroQ(), depth=1, gamma=0.98)
    obs, _ = env.reset(seed=3)
    policy.reset(env)
    for t in range(80):
        preview = np.where(env.action_masks(), env.preview_rewards(), -np.inf)
        action = policy.act(obs, env)
        np.testing.assert_array_equal(policy.action_values(env, env.action_masks()), preview)
        assert action == int(np.argmax(preview)), f"move {t}"  # greedy's choice, lowest move on a tie
        obs, *_ = env.step(action)


@pytest.mark.parametrize("depth, masked, params", [
    (2, True, {}),
    (2, False, {"terminate_on_illegal": True}),
    (3, True, {"reward": "idleness", "first_visit_reward": "max"}),
    (3, False, {"reward": "relevance"}),
])
def test_depth_d_with_a_known_q_matches_brute_force(depth, masked, params):
    # 10 moves an episode: the search crosses the episode's end in the last moves
    env = PatrolEnv(map=small_map(2), obs="channels", max_steps=10, **params)
    q = LinearQ(env.observation_space.shape, masks_illegal=masked, seed=depth)
    policy = LookaheadPolicy(q, depth=depth, gamma=0.9)
    obs, _ = env.reset(seed=5)
    policy.reset(env)
    rng = np.random.default_rng(0)
    for t in range(10):
        expected = brute_force(env, depth, 0.9, q, masked)
        got = policy.action_values(env)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12, err_msg=f"move {t}")
        assert policy.act(obs, env) == int(np.argmax(expected))
        # fly on by a random move (illegal ones too) to meet varied states
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(8)))
        if terminated or truncated:
            break


def test_evaluate_policy_flies_the_lookahead():
    env = PatrolEnv(map=small_map(3), obs="channels", max_steps=20)
    q = LinearQ(env.observation_space.shape, masks_illegal=True)
    result = evaluate_policy(LookaheadPolicy(q, depth=2, name="look"), env, n_episodes=2)
    assert result.policy == "look" and result.masked
    assert result.metrics["illegal_moves"].tolist() == [0.0, 0.0]


def test_bad_depth_or_policy_say_what_to_pass():
    with pytest.raises(ValueError, match="depth=0"):
        LookaheadPolicy(ZeroQ(), depth=0)
    with pytest.raises(TypeError, match="q_values"):
        LookaheadPolicy(object(), depth=2)
