"""The classical fleet strategies (issue 20); their OR-Tools routes are tested in test_tours.py."""

import numpy as np
import pytest

from etnapatrol.fleet import FleetEnv, evaluate_fleet, make_fleet_strategy
from etnapatrol.fleet.strategies import CyclicFleet
from etnapatrol.problem.maps import PatrolMap

from test_tours import BLOCK, ROOMS


@pytest.mark.parametrize("name", ["cyclic", "partition", "planner", "greedy", "random"])
def test_every_strategy_flies_legal_moves_only_and_covers(name):
    env = FleetEnv(ROOMS, n_drones=2, max_steps=60)
    result = evaluate_fleet(make_fleet_strategy(name), env, n_episodes=3, seed=0)
    assert result.n_drones == 2 and result.paths.shape == (3, 2, 61, 2)
    assert (result.metrics["illegal_moves"] == 0).all()
    if name != "random":
        assert (result.metrics["kappa"] == 1.0).all()


def test_cyclic_drones_are_evenly_spaced_on_the_tour():
    env = FleetEnv(BLOCK, n_drones=3, max_steps=80, start="random")
    policy = CyclicFleet()
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        policy.reset(env)
        for _ in range(40):  # long enough for every drone to join
            obs, *_ = env.step(dict(zip(env.possible_agents, policy.act(obs, env))))
        cycle = policy._plans[next(iter(policy._plans))]
        index = {int(c): i for i, c in enumerate(cycle)}
        phases = sorted(index[int(c)] for c in env.dynamics.positions[0])
        gaps = np.diff(phases + [phases[0] + len(cycle)])
        assert sorted(gaps.tolist()) == [8, 8, 8]  # 24 / 3 moves apart: each cell waits 8 moves


def test_cyclic_fleet_meets_the_ideal_worst_idleness_on_a_block():
    env = FleetEnv(BLOCK, n_drones=2, max_steps=200, start="takeoff")
    result = evaluate_fleet(make_fleet_strategy("cyclic"), env, n_episodes=1)
    # once spaced, a cell waits L / N = 12 moves; the wait before the second drone joins is longer
    last_visits = result.paths[0, :, -24:]
    assert result.metrics["kappa"][0] == 1.0
    assert len({tuple(c) for c in last_visits.reshape(-1, 2).tolist()}) == 24


def test_partition_drones_keep_to_their_regions():
    env = FleetEnv(BLOCK, n_drones=2, max_steps=100)
    result = evaluate_fleet(make_fleet_strategy("partition"), env, n_episodes=2)
    for episode in result.paths:
        late = [{tuple(c) for c in drone[30:].tolist()} for drone in episode]
        assert not late[0] & late[1] and len(late[0] | late[1]) == 24


def test_reservation_planner_drones_never_chase_one_target():
    env = FleetEnv("etna", n_drones=3, max_steps=120)
    policy = make_fleet_strategy("planner")
    obs, _ = env.reset(seed=2)
    policy.reset(env)
    for _ in range(120):
        obs, *_ = env.step(dict(zip(env.possible_agents, policy.act(obs, env))))
        claimed = policy._targets[policy._targets >= 0]
        assert len(set(claimed.tolist())) == len(claimed)


def test_more_drones_patrol_better():
    idleness = []
    for n in (1, 2, 4):
        env = FleetEnv("etna", n_drones=n, max_steps=200)
        idleness.append(evaluate_fleet(make_fleet_strategy("cyclic"), env, n_episodes=2).metrics["weighted_idleness"].mean())
    assert idleness[0] > idleness[1] > idleness[2]


def test_unknown_strategy():
    with pytest.raises(ValueError, match="unknown fleet strategy 'ring': choose one of cyclic"):
        make_fleet_strategy("ring")


def test_fleet_table_command_and_its_bad_input(capsys):
    from etnapatrol.fleet.__main__ import main

    assert main(["--map", "etna", "--drones", "1,2", "--strategies", "cyclic", "--episodes", "2",
                 "--max-steps", "40"]) == 0
    out = capsys.readouterr().out
    assert "cyclic        2" in out and "ideal share" in out
    for argv, message in ((["--drones", "0"], "--drones 0: a fleet needs at least one drone"),
                          (["--drones", "two"], "--drones 'two': give whole numbers"),
                          (["--drones", "999"], "--drones 999: map 'etna' has only"),
                          (["--strategies", "ring"], "--strategies ring: choose from")):
        assert main(argv + ["--episodes", "1", "--max-steps", "5"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
