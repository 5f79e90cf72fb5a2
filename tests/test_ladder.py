"""A known-answer ladder (issue 9): tiny maps where the best return over a short horizon is known
exactly (every legal flight enumerated through the env's own dynamics, etnapatrol.measures.optimum), and
the agents must reach at least 95% of the way from the worst legal flight to the best.

Each rung trains through the package's own pipeline (training.train, evaluation-selected weights
on the fixed take-off start) and flies one greedy episode from the take-off cell. The last rung
puts the drone-centred agent on a 6 x 6 map, larger than its convolution's 5 x 5 receptive field.
"""

import numpy as np
import pytest
import torch

from etnapatrol import PatrolMap
from etnapatrol.learning.config import DQNConfig
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.measures.optimum import optimum, ratio, small_map
from etnapatrol.runs.budgets import Budget
from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.training import train

REWARD = {"reward": "relevance", "r_min": -0.5}


def _six_by_six() -> PatrolMap:
    grid = np.ones((6, 6), bool)
    grid[2:4, 3] = False  # a wall of two cells
    interest = np.where(grid, np.random.default_rng(0).choice([64, 128, 191, 255], size=grid.shape), 0)
    return PatrolMap.from_arrays(grid, interest, name="six", takeoff=(0, 0))


RUNGS = {
    "corridor, thesis RGB view": (PatrolMap.from_arrays(np.ones((1, 5), bool), np.array([[255, 64, 191, 128, 255]]),
                                                        name="corridor", takeoff=(0, 0)), "rgb", 4, 300),
    "2x3, drone-centred view": (small_map("2x3"), "ego", 6, 500),
    "6x6 with a wall, drone-centred view": (_six_by_six(), "ego", 6, 500),
}


@pytest.mark.slow
@pytest.mark.parametrize("rung", list(RUNGS))
@pytest.mark.parametrize("seed", [0, 1])
def test_the_agent_reaches_95_percent_of_the_exact_optimum(rung, seed, tmp_path):
    patrol_map, obs, horizon, episodes = RUNGS[rung]
    torch.set_num_threads(1)
    start = patrol_map.takeoff[0] * patrol_map.shape[1] + patrol_map.takeoff[1]
    best = optimum(patrol_map, start, horizon, metrics=("return",), **REWARD)["return"]
    agent = DQNConfig.preset(
        "ddqn", network="conv", conv_padding=2, network_size=0.25, batch_size=32, learning_rate=1e-3,
        memory_size=20_000, gamma=1.0, epsilon_decay=0.95 / 1125, epsilon_floor=0.05,
        target_update="hard", target_update_per="step", target_update_every=250, learning_starts=200,
        # the ego view carries the battery: the horizon ends the return; the RGB view does not
        bootstrap_truncation=obs != "ego",
        keep_best="evaluation", eval_every=10, eval_episodes=1, eval_metric="return")
    config = RunConfig(env={"map": patrol_map, "obs": obs, "start": "takeoff", **REWARD}, agent=agent,
                       budget=Budget("ladder", episodes, horizon), seed=seed)
    run = train(config, tmp_path, progress=False)
    env = run.make_env()
    flown = evaluate_policy(run.load_agent("best", env=env).policy("best"), env, n_episodes=1)
    share = ratio(float(flown.metrics["return"][0]), best, "return")
    assert share >= 0.95, f"{rung}: {share:.3f} of the way from the worst flight ({best.worst:.3f}) to the best ({best.value:.3f})"
