"""Classical baselines and the shared evaluation."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.classical import BASELINES, make_baseline
from etnapatrol.classical.baselines import GreedyPolicy, LawnmowerPolicy, PatrolPolicy, TourPolicy
from etnapatrol.classical.routing import routing
from etnapatrol.measures.evaluation import confidence_interval, evaluate_policy
from etnapatrol.problem.dynamics import ACTION_DELTAS


@pytest.fixture(scope="module")
def etna_env():
    return PatrolEnv(map="etna", obs="position")


@pytest.mark.parametrize("name", list(BASELINES))
def test_baselines_share_the_policy_interface_and_fly_legally(etna_env, name):
    policy = make_baseline(name)
    assert isinstance(policy, PatrolPolicy)
    res = evaluate_policy(policy, etna_env, n_episodes=3, seed=0)
    assert (res.metrics["illegal_moves"] == 0).all()
    assert res.visit_counts.shape == (3, 16, 15)
    assert (res.visit_counts[:, ~etna_env.patrol_map.grid] == 0).all()


@pytest.mark.parametrize("policy", [LawnmowerPolicy(), TourPolicy()])
def test_sweeps_cover_every_cell(etna_env, policy):
    res = evaluate_policy(policy, etna_env, n_episodes=2, seed=5)
    assert (res.metrics["coverage"] == 1.0).all()
    assert (res.metrics["full_coverage_step"] <= 300).all()


def test_tour_is_a_permutation_of_the_cells(etna_env):
    policy = TourPolicy()
    etna_env.reset(seed=0)
    policy.reset(etna_env)
    assert sorted(policy._route) == sorted(np.flatnonzero(etna_env.dynamics.metric_mask))
    distance, _ = routing(etna_env.patrol_map.grid)
    route = policy._route
    tour_length = distance[route, np.roll(route, -1)].sum()
    assert tour_length < 1.25 * len(route)  # a short tour: near one move per cell


def test_routing_first_moves_follow_shortest_paths():
    grid = np.array([[1, 1, 1], [0, 0, 1], [1, 1, 1]], bool)
    distance, first = routing(grid)
    assert distance[0, 6] == 4 and distance[0, 8] == 3 and distance[0, 3] == -1
    cell, steps = 0, 0
    while cell != 6:
        dr, dc = ACTION_DELTAS[first[cell, 6]]
        cell = (cell // 3 + dr) * 3 + cell % 3 + dc
        assert grid.reshape(-1)[cell]
        steps += 1
    assert steps == 4


def test_greedy_takes_the_best_immediate_reward(etna_env):
    policy = GreedyPolicy()
    etna_env.reset(seed=3)
    policy.reset(etna_env)
    for _ in range(50):
        preview = np.where(etna_env.action_masks(), etna_env.preview_rewards(), -np.inf)
        a = policy.act(None, etna_env)
        _, reward, *_ = etna_env.step(a)
        assert reward == pytest.approx(preview.max())


def test_random_walk_is_reproducible_and_seeded(etna_env):
    a = evaluate_policy(make_baseline("random"), etna_env, n_episodes=3, seed=7)
    b = evaluate_policy(make_baseline("random"), etna_env, n_episodes=3, seed=7)
    c = evaluate_policy(make_baseline("random"), etna_env, n_episodes=3, seed=8)
    np.testing.assert_array_equal(a.paths, b.paths)
    assert not np.array_equal(a.paths, c.paths)


class TowardsCentre:
    """A deterministic, stateless policy with a batched predict, like the agents."""

    name = "centre"

    def predict(self, obs, deterministic=True, action_mask=None):
        obs = np.atleast_2d(obs)
        scores = -np.abs((obs[:, None, :] + ACTION_DELTAS[None] * 0.07) - 0.5).sum(-1)
        if action_mask is not None:
            scores = np.where(action_mask, scores, -np.inf)
        return scores.argmax(axis=1), None

    def reset(self, env):
        pass

    def act(self, obs, env, action_mask=None):
        mask = None if action_mask is None else action_mask[None]
        return int(self.predict(obs, action_mask=mask)[0][0])


@pytest.mark.parametrize("masked", [False, True])
def test_batched_evaluation_equals_sequential(masked):
    env = PatrolEnv(map="alps", obs="position", max_steps=60)
    batched = evaluate_policy(TowardsCentre(), env, n_episodes=4, seed=2, masked=masked, batched=True)
    sequential = evaluate_policy(TowardsCentre(), env, n_episodes=4, seed=2, masked=masked, batched=False)
    np.testing.assert_array_equal(batched.paths, sequential.paths)
    for key, values in sequential.metrics.items():
        np.testing.assert_allclose(batched.metrics[key], values, err_msg=key)
    np.testing.assert_allclose(batched.final_interest, sequential.final_interest)
    if masked:
        assert (batched.metrics["illegal_moves"] == 0).all()


def test_summary_interval_contains_the_mean():
    values = np.random.default_rng(0).normal(10, 2, size=40)
    low, high = confidence_interval(values)
    assert low < values.mean() < high and high - low < 2.0
    assert confidence_interval(np.full(5, 3.0)) == (3.0, 3.0)


def test_result_serialises(tmp_path, etna_env):
    res = evaluate_policy(make_baseline("tour"), etna_env, n_episodes=2, seed=0)
    path = res.save(tmp_path / "tour.json")
    assert path.exists() and path.with_suffix(".npz").exists()
    assert res.to_dict()["summary"]["kappa"]["mean"] == 1.0
    assert res.best_episode("t_eff") in (0, 1)


def test_unknown_baseline_and_bad_episode_count(etna_env):
    with pytest.raises(ValueError, match="unknown baseline 'astar'"):
        make_baseline("astar")
    with pytest.raises(ValueError, match="at least one episode"):
        evaluate_policy(make_baseline("random"), etna_env, n_episodes=0)
