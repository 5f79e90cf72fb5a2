"""The fleet environment (issue 20): PettingZoo's conformance test, the N = 1 identity with
PatrolEnv, the shared S and R_abs, the same-cell rules on hand-computed cases, bad inputs."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from etnapatrol.problem.env import PatrolEnv
from etnapatrol.fleet import FleetEnv, FleetVectorEnv
from etnapatrol.problem.maps import MapError, PatrolMap

# One row of three cells of interest 255, 100, 255: drones at both ends can meet in the middle.
ROW = PatrolMap.from_arrays(np.ones((1, 3), dtype=bool), np.array([[255.0, 100.0, 255.0]]), name="row",
                            takeoff=(0, 0))
E, W = 2, 6  # the moves east and west


@pytest.mark.parametrize("same_cell", ["penalized", "allowed", "illegal"])
def test_parallel_api_test(same_cell):
    env = FleetEnv("etna", n_drones=3, max_steps=40, same_cell=same_cell)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=60)


@pytest.mark.parametrize("map_name,kwargs", [("etna", {}), ("alps", {"reward": "relevance", "first_visit_reward": "max"}),
                                             ("etna", {"preset": "ancestor"})])
def test_one_drone_is_patrol_env_bit_for_bit(map_name, kwargs):
    fleet = FleetEnv(map_name, n_drones=1, **kwargs)
    single = PatrolEnv(map_name, obs="ego", **kwargs)
    rng = np.random.default_rng(7)
    for seed in (0, 11):
        obs_f, info_f = fleet.reset(seed=seed)
        obs_s, info_s = single.reset(seed=seed)
        assert np.array_equal(obs_f["drone_0"][:5], obs_s) and not obs_f["drone_0"][5].any()
        for t in range(single.params.max_steps):
            action = int(rng.integers(8))
            obs_f, rew_f, term_f, trunc_f, info_f = fleet.step({"drone_0": action})
            obs_s, rew_s, term_s, trunc_s, info_s = single.step(action)
            assert rew_f["drone_0"] == rew_s  # bit for bit: same float, no tolerance
            assert np.array_equal(obs_f["drone_0"][:5], obs_s)
            assert trunc_f["drone_0"] == trunc_s and term_f["drone_0"] == term_s
            assert all(info_f["drone_0"][k] == info_s[k] for k in info_s)
        assert fleet.agents == []
        log_f, log_s = fleet.dynamics.visit_log(), single.dynamics.visit_log()
        assert all(np.array_equal(log_f[k], log_s[k]) for k in log_s)
        assert np.array_equal(fleet.relative_interest(), single.relative_interest())
        assert np.array_equal(fleet.dynamics.interest(), single.dynamics.interest())


def test_one_drone_starts_where_the_single_env_does():
    fleet, single = FleetEnv("alps", n_drones=3), PatrolEnv("alps")
    for seed in range(5):
        fleet.reset(seed=seed)
        single.reset(seed=seed)
        assert fleet.drone_cells[0] == single.agent_cell
        assert len(set(fleet.drone_cells)) == 3


def _row_env(same_cell, **kwargs):
    env = FleetEnv(ROW, n_drones=2, starts=[(0, 0), (0, 2)], same_cell=same_cell, max_steps=5, **kwargs)
    env.reset(seed=0)
    return env


def test_a_visit_by_any_drone_recovers_the_cell_for_all():
    env = _row_env("allowed")
    # both starts are visits at t = 0: S = 0 there, R_abs decayed by a fifth
    assert np.allclose(env.dynamics.interest()[0], [204.0, 100.0, 204.0])
    assert env.dynamics.visit_counts()[0].tolist() == [[1, 0, 1]]
    env.step({"drone_0": E, "drone_1": W})  # both enter the middle cell at once
    # one visit of the fleet: counted once, decayed once (100 - 20), S = 0 under both
    assert env.dynamics.visit_counts()[0].tolist() == [[1, 1, 1]]
    assert np.allclose(env.dynamics.interest()[0], [204.0, 80.0, 204.0])
    assert env.relative_interest()[0, 1] == 0.0
    # the cells left recovered by delta = 0.05 a move: R = 0.05 * 204
    assert np.allclose(env.relative_interest()[0, [0, 2]], 0.05 * 204.0)


def test_same_cell_rules_by_hand():
    # Entering the middle cell: R = S * R_abs = 1 * 100 before the move, R of the own cell 0,
    # so the gradient reward is r_min + (r_max - r_min) * 100 / 255 = -0.5 + 1.5 * 100 / 255.
    gain = -0.5 + 1.5 * 100 / 255
    both = {"drone_0": E, "drone_1": W}
    _obs, rewards, *_rest, infos = _row_env("allowed").step(both)
    assert rewards == {"drone_0": pytest.approx(gain), "drone_1": pytest.approx(gain)}
    env = _row_env("penalized")
    _obs, rewards, *_rest, infos = env.step(both)
    assert rewards == {"drone_0": -5.0, "drone_1": -5.0}  # -C_illegal for each drone in the shared cell
    assert infos["drone_0"]["shared_steps"] == 1 and infos["drone_1"]["shared_steps"] == 1
    assert env.drone_cells == [(0, 1), (0, 1)]
    _obs, rewards, *_rest, infos = _row_env("penalized", collision_penalty=2.0).step(both)
    assert rewards["drone_1"] == -2.0
    env = _row_env("illegal")
    _obs, rewards, *_rest, infos = env.step(both)
    # drone 0 moves first; drone 1 may not enter the cell drone 0 now holds: an illegal move
    assert rewards == {"drone_0": pytest.approx(gain), "drone_1": -5.0}
    assert env.drone_cells == [(0, 1), (0, 2)]
    assert infos["drone_1"]["drone_illegal_moves"] == 1 and infos["drone_0"]["illegal_moves"] == 1
    # and the mask says so: drone 1 may not move west into drone 0's cell
    assert not env.action_masks()[1, W] and env.action_masks()[0, W]


def test_illegal_rule_lets_a_drone_follow_into_a_cell_left_earlier_in_the_order():
    env = FleetEnv(ROW, n_drones=2, starts=[(0, 1), (0, 0)], same_cell="illegal", max_steps=5)
    env.reset(seed=0)
    _obs, rewards, *_ = env.step({"drone_0": E, "drone_1": E})  # drone 0 leaves (0, 1) first
    assert env.drone_cells == [(0, 2), (0, 1)] and rewards["drone_1"] > -5
    env = FleetEnv(ROW, n_drones=2, starts=[(0, 0), (0, 1)], same_cell="illegal", max_steps=5)
    env.reset(seed=0)
    _obs, rewards, *_ = env.step({"drone_0": E, "drone_1": E})  # drone 1 has not left yet
    assert env.drone_cells == [(0, 0), (0, 2)] and rewards["drone_0"] == -5.0


def test_the_other_drones_channel():
    env = FleetEnv("etna", n_drones=3, starts=[(5, 5), (5, 7), (8, 5)])
    obs, _ = env.reset(seed=0)
    h, w = env.patrol_map.shape
    others = obs["drone_0"][5]
    # drone 0 sits at the centre (H-1, W-1); drone 1 is two columns east, drone 2 three rows south
    assert others.sum() == 2
    assert others[h - 1, w - 1 + 2] == 1 and others[h - 1 + 3, w - 1] == 1
    assert obs["drone_1"][5][h - 1, w - 1 - 2] == 1


def test_takeoff_starts_are_the_takeoff_cell_and_its_nearest_cells():
    env = FleetEnv("etna", n_drones=4, start="takeoff")
    env.reset(seed=0)
    cells = env.drone_cells
    assert cells[0] == env.patrol_map.takeoff and len(set(cells)) == 4
    assert all(max(abs(r - cells[0][0]), abs(c - cells[0][1])) == 1 for r, c in cells[1:])


def test_vector_env_rows_are_the_parallel_envs_drones():
    vec = FleetVectorEnv(2, "etna", n_drones=3, max_steps=6)
    obs, _ = vec.reset(seed=4)
    singles = [FleetEnv("etna", n_drones=3, max_steps=6) for _ in range(2)]
    par = [env.reset(seed=4 + b)[0] for b, env in enumerate(singles)]
    rng = np.random.default_rng(0)
    for t in range(6):
        assert np.array_equal(obs, np.stack([o[a] for o in par for a in singles[0].possible_agents]))
        actions = rng.integers(8, size=6)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        steps = [env.step({a: int(actions[3 * b + k]) for k, a in enumerate(env.possible_agents)})
                 for b, env in enumerate(singles)]
        par = [s[0] for s in steps]
        assert rewards.tolist() == [s[1][a] for s in steps for a in singles[0].possible_agents]
        assert truncated.tolist() == [t == 5] * 6 and not terminated.any()
        assert infos["kappa"].tolist() == [s[4][a]["kappa"] for s in steps for a in singles[0].possible_agents]
    obs, rewards, *_ = vec.step(np.zeros(6, dtype=np.int64))  # next-step autoreset: every drone at once
    assert not rewards.any() and vec.dynamics.elapsed.tolist() == [0, 0]


@pytest.mark.parametrize("kwargs,message", [
    (dict(n_drones=0), "--drones 0: a fleet needs at least one drone"),
    (dict(n_drones=500), "--drones 500: map 'etna' has only"),
    (dict(n_drones=2, starts=[(0, 0), (5, 5)]), "start cell (0, 0) is not a flyable cell"),
    (dict(n_drones=2, starts=[(5, 5)]), "--start names 1 cell(s) for 2 drone(s)"),
    (dict(n_drones=2, starts=[(5, 5), (5, 5)]), "--start names one cell twice"),
    (dict(n_drones=2, same_cell="bounce"), "unknown same_cell rule 'bounce'"),
    (dict(n_drones=2, obs="rgb"), "a fleet observes the drone-centred view only"),
    (dict(n_drones=2, terminate_on_illegal=True), "terminate_on_illegal=True: a fleet flies its whole battery"),
])
def test_bad_input_names_the_problem(kwargs, message):
    with pytest.raises((ValueError, MapError)) as info:
        FleetEnv("etna", **kwargs)
    assert message in str(info.value)
