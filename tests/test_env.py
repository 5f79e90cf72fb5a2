"""The Gymnasium environments: API checkers with warnings as errors, registration, the vector env
against Gymnasium's SyncVectorEnv, masks and rendering."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import etnapatrol
from etnapatrol import PatrolEnv, PatrolMap, PatrolVectorEnv
from etnapatrol.problem.env import SB3ImageObservation


@pytest.fixture
def small_map():
    rng = np.random.default_rng(3)
    grid = rng.random((6, 7)) < 0.8
    grid[3, 3] = True
    interest = np.where(grid, rng.choice([64, 128, 255], size=grid.shape), 0)
    return PatrolMap.from_arrays(grid, interest=interest, name="small", takeoff=(3, 3))


@pytest.mark.parametrize("obs, reward", [("rgb", "gradient"), ("position", "gradient"), ("channels", "gradient"),
                                         ("ego", "gradient"), ("ego", "relevance"), ("ego", "idleness")])
def test_gymnasium_check_env_without_warnings(small_map, obs, reward):
    env = gymnasium.make("etnapatrol/Patrol-v0", map=small_map, obs=obs, reward=reward, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_sb3_check_env_without_warnings(small_map):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(PatrolEnv(map=small_map, obs="position"))
        sb3_check_env(SB3ImageObservation(PatrolEnv(map=small_map, obs="rgb")))
        sb3_check_env(SB3ImageObservation(PatrolEnv(map=small_map, obs="channels")))
        sb3_check_env(SB3ImageObservation(PatrolEnv(map=small_map, obs="ego")))


def test_registered_on_import_and_with_module_prefix():
    assert etnapatrol.ENV_ID in gymnasium.registry
    env = gymnasium.make("etnapatrol:etnapatrol/Patrol-v0", map="etna")
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 16, 15)
    assert set(info) >= {"kappa", "t_mean", "t_eff", "coverage", "illegal_moves"}
    venv = gymnasium.make_vec("etnapatrol/Patrol-v0", num_envs=3, vectorization_mode="vector_entry_point", map="etna")
    assert isinstance(venv.unwrapped, PatrolVectorEnv)


def test_step_returns_python_scalars(small_map):
    env = PatrolEnv(map=small_map)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(0)
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert all(isinstance(v, (int, float)) for v in info.values())


def test_seeded_reset_is_reproducible(small_map):
    starts = []
    for _ in range(2):
        env = PatrolEnv(map=small_map)
        starts.append([env.reset(seed=s)[0].tobytes() for s in range(5)])
    assert starts[0] == starts[1]
    assert len(set(starts[0])) > 1  # random starts differ between seeds


@pytest.mark.parametrize("obs", ["rgb", "position", "ego"])
def test_vector_env_matches_sync_vector_env(small_map, obs):
    n, kwargs = 4, dict(map=small_map, obs=obs, max_steps=25)
    ours = PatrolVectorEnv(n, **kwargs)
    ref = gymnasium.vector.SyncVectorEnv([lambda: PatrolEnv(**kwargs) for _ in range(n)])
    o1, i1 = ours.reset(seed=11)
    o2, i2 = ref.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    for t in range(80):  # three episodes with autoresets in between
        actions = rng.integers(0, 8, size=n)
        r1 = ours.step(actions)
        r2 = ref.step(actions)
        for a, b in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(a, b, err_msg=f"step {t}")
        for key in ("kappa", "t_mean", "t_eff", "coverage", "illegal_moves"):
            np.testing.assert_allclose(r1[4][key], r2[4][key], err_msg=f"{key} at step {t}")
    ref.close()


def test_vector_env_autoreset_next_step(small_map):
    venv = PatrolVectorEnv(2, map=small_map, max_steps=3)
    venv.reset(seed=0)
    for _ in range(3):
        _, rewards, terminated, truncated, _ = venv.step(np.zeros(2, dtype=int))
    assert truncated.all()
    obs, rewards, terminated, truncated, info = venv.step(np.zeros(2, dtype=int))
    assert (rewards == 0).all() and not truncated.any()  # the reset step
    assert (venv.dynamics.elapsed == 0).all() and (info["coverage"] > 0).all()


def test_action_masks_match_legality(small_map):
    env = PatrolEnv(map=small_map, obs="position")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(100):
        mask = env.action_masks()
        a = int(rng.integers(8))
        _, reward, *_ = env.step(a)
        assert (reward == -5.0) == (not mask[a])


def test_render_and_ansi(small_map):
    env = PatrolEnv(map=small_map, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (6 * 24, 7 * 24, 3)
    text = PatrolEnv(map=small_map, render_mode="ansi")
    text.reset(seed=0)
    assert "@" in text.render()


def test_bad_arguments(small_map):
    with pytest.raises(ValueError, match="relevance"):
        PatrolEnv(map=small_map, relevance="weighted")
    with pytest.raises(ValueError, match="render_mode"):
        PatrolEnv(map=small_map, render_mode="human")
    env = PatrolEnv(map=small_map)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action"):
        env.step(9)


def test_alps_connectors_as_transit_cells():
    thesis = PatrolEnv(map="alps", obs="position")
    transit = PatrolEnv(map="alps", obs="position", connectors="transit")
    assert transit.patrol_map.transit.sum() == 4 and thesis.patrol_map.transit.sum() == 0
    assert transit.dynamics.n_metric == thesis.dynamics.n_metric - 4
    # transit cells are flyable: the same moves are legal
    np.testing.assert_array_equal(transit.dynamics.neighbours, thesis.dynamics.neighbours)
