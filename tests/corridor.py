"""Shared by the planner tests: a five-cell corridor whose flights can be worked out by hand, and
a helper that flies a policy on it (tests/test_planners.py, tests/test_rollout.py)."""

import numpy as np

from etnapatrol import PatrolMap

# A corridor of five cells, R_abs0 = 10, 200, 50, 255, 100, flown from its west end.
CORRIDOR = PatrolMap.from_arrays(np.ones((1, 5), bool), np.array([[10.0, 200, 50, 255, 100]]),
                                 name="corridor", takeoff=(0, 0))


def fly(policy, env, moves, seed=0):
    """The cells (column indices on the corridor) of ``moves`` moves from the env's reset."""
    env.reset(seed=seed)
    policy.reset(env)
    cells = [env.agent_cell[1]]
    for _ in range(moves):
        env.step(policy.act(None, env))
        cells.append(env.agent_cell[1])
    return cells
