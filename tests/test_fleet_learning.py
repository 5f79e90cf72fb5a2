"""The learned fleet (issue 20): one shared-parameter Double DQN, at a smoke scale on a tiny map:
it learns something, saves and loads, and resumes from its checkpoint."""

import numpy as np
import pytest
import torch

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.fleet import FleetEnv, SharedPolicy, evaluate_fleet
from etnapatrol.fleet.learning import fleet_config, fleet_env_kwargs, fleet_num_envs, make_fleet_learner, train_fleet
from etnapatrol.problem.maps import PatrolMap

# 3 x 5 cells, the corners worth 255, the rest 64: two drones should cover it in 20 moves.
TINY = PatrolMap.from_arrays(np.ones((3, 5), dtype=bool),
                             np.array([[255, 64, 64, 64, 255], [64, 64, 64, 64, 64], [255, 64, 64, 64, 255]], float),
                             name="tiny", takeoff=(1, 2))
SMALL = dict(network_size=0.1, learning_starts=64, batch_size=32, memory_size=5000, epsilon_decay=0.02,
             eval_every=5, eval_episodes=4, target_update_every=100)
ENV = dict(reward="relevance", r_min=-0.5, first_visit_reward="max")


def test_the_fleet_preset_is_the_patrol_preset_per_drone():
    config, episodes = fleet_config(2, "quick")
    assert config.target == "double" and config.mask_illegal and config.augment == "mirrors"
    assert episodes == 160  # drone-episodes: the patrol run's transitions and gradient steps
    assert [fleet_num_envs(n) * n for n in (1, 2, 3, 4)] == [8, 8, 6, 8]
    env, agent, _ = make_fleet_learner("etna", 3, budget="smoke", seed=0)
    assert agent.n_envs == env.num_envs == fleet_num_envs(3) * 3
    assert env.single_observation_space.shape == (6, 31, 29)


@pytest.mark.slow
def test_shared_network_learns_the_tiny_fleet_patrol(tmp_path):
    torch.set_num_threads(1)
    env = FleetEnv(TINY, n_drones=2, max_steps=20, **ENV)
    _, untrained, _ = make_fleet_learner(TINY, 2, budget="smoke", seed=0, agent=SMALL, max_steps=20, **ENV)
    before = evaluate_fleet(SharedPolicy(untrained), env, n_episodes=10).metrics["kappa"].mean()
    agent = train_fleet(tmp_path / "run", TINY, 2, budget="smoke", seed=0, episodes=200, agent=SMALL,
                        max_steps=20, **ENV)
    after = evaluate_fleet(SharedPolicy(agent.policy("best")), env, n_episodes=10).metrics["kappa"].mean()
    assert after > before + 0.2 and after >= 0.9
    # saved and loaded, the same greedy fleet
    loaded = DQNAgent.load(tmp_path / "run" / "agent.pt", weights="best")
    again = evaluate_fleet(SharedPolicy(loaded), env, n_episodes=10).metrics["kappa"].mean()
    assert again == after
    assert (tmp_path / "run" / "evaluations.csv").read_text().count("\n") == 200 // (SMALL["eval_every"] * 2)


def test_a_fleet_run_resumes_from_its_checkpoint(tmp_path):
    torch.set_num_threads(1)
    kwargs = dict(budget="smoke", seed=1, agent=SMALL, max_steps=20, checkpoint_every=2, **ENV)
    first = train_fleet(tmp_path / "run", TINY, 2, episodes=16, **kwargs)
    assert first.episode == 16 and (tmp_path / "run" / "checkpoint.pt").exists()
    resumed = train_fleet(tmp_path / "run", TINY, 2, episodes=32, **kwargs)
    assert resumed.episode == 32 and resumed.env_steps == 32 * 20
    assert len(resumed.memory) > len(first.memory)  # the replay memory came back with the checkpoint
    rows = (tmp_path / "run" / "episodes.csv").read_text().splitlines()
    assert len(rows) == 1 + 32 and [int(r.split(",")[0]) for r in rows[1:]] == list(range(1, 33))


def _obs_policy(obs, mask):
    """A deterministic function of one drone's observation, as one shared greedy network is: step
    towards another drone two cells away, else the legal move that a hash of the view picks."""
    from etnapatrol.problem.dynamics import ACTION_DELTAS

    others = np.argwhere(obs[-1] > 0) - (np.array(obs.shape[1:]) - 1) // 2
    near = [d for d in others if np.abs(d).max() == 2]
    if near:
        step = np.sign(near[0])
        wanted = [a for a, delta in enumerate(ACTION_DELTAS) if (delta == step).all() and mask[a]]
        if wanted:
            return wanted[0]
    scores = np.random.default_rng(int(obs[2].sum() * 1e6) % 2**32).random(8)
    return int(np.argmax(np.where(mask, scores, -np.inf)))


@pytest.mark.parametrize("same_cell", ["penalized", "illegal"])
def test_two_drones_in_one_cell_see_the_same_view_so_the_preset_forbids_it(same_cell):
    """Why the fleet preset flies under "illegal": under "penalized" two drones that meet see one
    view, so any shared deterministic policy keeps them together to the end; under "illegal"
    they never meet."""
    env = FleetEnv("etna", n_drones=2, same_cell=same_cell, starts=[(8, 4), (8, 6)], max_steps=100, **ENV)
    obs, infos = env.reset(seed=0)
    together = []
    while env.agents:
        a, b = env.dynamics.positions[0]
        together.append(bool(a == b))
        if a == b:
            np.testing.assert_array_equal(obs["drone_0"], obs["drone_1"])
        actions = {k: _obs_policy(obs[k], infos[k]["action_mask"]) for k in env.agents}
        obs, _, _, _, infos = env.step(actions)
    if same_cell == "penalized":  # they met on the first move and never parted
        assert together[0] is False and all(together[1:])
    else:
        assert not any(together)
    assert fleet_env_kwargs()["same_cell"] == "illegal"


def test_a_folder_of_another_run_is_not_resumed(tmp_path):
    torch.set_num_threads(1)
    kwargs = dict(budget="smoke", seed=1, agent=SMALL, max_steps=20, checkpoint_every=2, **ENV)
    train_fleet(tmp_path / "run", TINY, 2, episodes=4, **kwargs)
    with pytest.raises(ValueError, match=r"holds another run \(env same_cell='illegal' there, 'penalized' now\)"):
        train_fleet(tmp_path / "run", TINY, 2, episodes=8, same_cell="penalized", **kwargs)
    with pytest.raises(ValueError, match="seed: 1 there, 2 now"):
        train_fleet(tmp_path / "run", TINY, 2, episodes=8, **{**kwargs, "seed": 2})
