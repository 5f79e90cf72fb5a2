"""What a move costs each planner that searches or scores the map (issue 21).

    python benchmarks/bench_planners.py [--map etna] [--episodes 2] [--horizons 10 100]

Flies whole 300-move episodes (seeds 0..episodes-1) and prints milliseconds a move (act and env
step together) for the relevance-first planners, the idleness planner, the rollout at each
horizon (compiled, and the NumPy loop it replaced at horizon 100: their ratio in one run), the
rollout over the map's learned planner of seed 0 (results/scorer/search/; compiled and NumPy),
the rollout over the five learned planners and the hand one (scripts/scorer_table.py
--ensemble; compiled) and the zero-Q lookahead at depths 2 and 3 (the searches of
docs/planners.md), all on the same episodes, one after the other in one process so that other
load hits them alike. Then the policy search's flight (a batch of 16 whole episodes of the learned
planner, what each candidate of a search flies): one compiled call against the step loop.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np


class _ZeroQ:
    name = "zero Q"
    masks_illegal = True

    def q_values(self, obs):
        return np.zeros((len(obs), 8))


SEARCHES = Path(__file__).resolve().parents[1] / "results" / "scorer" / "search"


class _NumpyLoop:
    """A rollout through its batched NumPy loop (what a base rule without a compiled one flies)."""

    def move_costs(self, env):
        return self._move_costs_numpy(env)


def policies(horizons=(10, 100), map_name: str = "etna"):
    from etnapatrol.classical import make_baseline
    from etnapatrol.classical.rollout import MultiBaseRollout, RolloutPlanner
    from etnapatrol.classical.scored import ScoredRollout
    from etnapatrol.learning.lookahead import LookaheadPolicy
    from etnapatrol.runs.policy_search import SearchResult

    class NumpyLoopRollout(_NumpyLoop, RolloutPlanner):
        pass

    class NumpyLoopScored(_NumpyLoop, ScoredRollout):
        pass

    out = {name: make_baseline(name) for name in ("planner", "planner-revisit", "planner-idleness")}
    out.update({f"rollout, horizon {h}": RolloutPlanner(horizon=h) for h in horizons})
    out[f"rollout, horizon {max(horizons)}, NumPy"] = NumpyLoopRollout(horizon=max(horizons))
    learned = [SEARCHES / f"{map_name}_seed{seed}.json" for seed in range(5)]
    if all(path.is_file() for path in learned):
        coefficients = [SearchResult.load(path).coefficients for path in learned]
        out["rollout, learned planner"] = ScoredRollout(coefficients[0])
        out["rollout, learned, NumPy"] = NumpyLoopScored(coefficients[0])
        out["ensemble, 5 learned + hand"] = MultiBaseRollout([ScoredRollout(c) for c in coefficients]
                                                             + [RolloutPlanner()])
    out.update({f"lookahead {d}, Q = 0": LookaheadPolicy(_ZeroQ(), depth=d) for d in (2, 3)})
    return out


def ms_per_move(policy, env, episodes: int) -> float:
    moves, start = 0, time.perf_counter()
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        policy.reset(env)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(policy.act(obs, env, action_mask=env.action_masks()))
            moves += 1
            done = terminated or truncated
    return 1000.0 * (time.perf_counter() - start) / moves


def search_flight_seconds(env, coefficients, compiled: bool, repeats: int = 10, n: int = 16) -> float:
    """Seconds one policy-search candidate's flight takes: ``n`` whole episodes in one batch."""
    from etnapatrol.classical.scored import CellScores
    from etnapatrol.problem.dynamics import PatrolDynamics

    from etnapatrol.runs.policy_search import training_starts

    starts = training_starts(env, n, np.random.default_rng(0)).astype(np.int64)  # as a search draws them
    best = np.inf
    for _ in range(repeats):
        base = env.dynamics
        d = PatrolDynamics(base.map, base.params, n, base.relevance)
        d.reset(np.arange(n), starts)
        rule = CellScores(d, coefficients)
        start = time.perf_counter()
        if compiled:
            rule.fly(d, base.params.max_steps)
        else:
            for _ in range(base.params.max_steps):
                d.step(rule.moves(d))
                rule.cost(d)
        best = min(best, time.perf_counter() - start)
    return best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--episodes", type=int, default=2, help="300-move episodes a policy (default 2)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 100], help="rollout horizons")
    parser.add_argument("--max-steps", type=int, default=300)
    args = parser.parse_args(argv)
    from etnapatrol.problem.env import PatrolEnv

    env = PatrolEnv(map=args.map, obs="position", relevance="interest", max_steps=args.max_steps)
    print(f"{args.map}, {args.episodes} episodes of {args.max_steps} moves, {platform.node()} "
          f"({platform.machine()}), python {platform.python_version()}")
    print(f"{'policy':28s} {'ms / move':>10s} {'s / episode':>12s}")
    for name, policy in policies(tuple(args.horizons), args.map).items():
        ms_per_move(policy, env, 1)  # warm-up: numba kernels and the routing cache
        ms = ms_per_move(policy, env, args.episodes)
        print(f"{name:28s} {ms:10.3f} {ms * args.max_steps / 1000:12.2f}", flush=True)
    learned = SEARCHES / f"{args.map}_seed0.json"
    if learned.is_file():
        from etnapatrol.runs.policy_search import SearchResult

        coefficients = SearchResult.load(learned).coefficients
        search_flight_seconds(env, coefficients, True, repeats=1)  # warm-up
        compiled, loop = (search_flight_seconds(env, coefficients, c) for c in (True, False))
        print(f"policy search, one candidate's flight (16 episodes, best of 10): compiled {compiled:.3f} s, "
              f"step loop {loop:.3f} s ({loop / compiled:.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
