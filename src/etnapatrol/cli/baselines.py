"""``etnapatrol baselines``: the classical patrol policies measured with the thesis' metrics."""

from __future__ import annotations

import json
import time

from ..baselines import BASELINES, make_baseline
from ..env import PatrolEnv
from ..evaluation import evaluate_policy

COLUMNS = ("kappa", "t_mean", "t_eff", "coverage", "illegal_moves")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "baselines", help="evaluate the classical patrol policies (random walk, greedy, lawnmower, tour)",
        description="Evaluate classical patrol policies over seeded episodes and print kappa (eq. 4.5), "
                    "T_mean and T_eff (eq. 4.7) with mean, std and a 95%% bootstrap interval.")
    p.add_argument("--map", default="etna", help="map name under maps/ or a map folder (default: etna)")
    p.add_argument("--relevance", default="interest", choices=("interest", "homogeneous"))
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy (default: 20)")
    p.add_argument("--max-steps", type=int, default=300, help="moves per episode (default: 300)")
    p.add_argument("--seed", type=int, default=0, help="episode i starts from reset(seed=SEED+i)")
    p.add_argument("--policies", default=",".join(BASELINES),
                   help=f"comma-separated, from {', '.join(BASELINES)} (default: all)")
    p.add_argument("--json", metavar="FILE", help="also write the full results as JSON")
    p.set_defaults(handler=run)


DECIMALS = {"kappa": 3, "coverage": 3, "t_mean": 1, "t_eff": 1, "illegal_moves": 1}
WIDTH = 31


def format_cell(summary: dict, decimals: int = 3) -> str:
    d = decimals
    return f"{summary['mean']:.{d}f} ± {summary['std']:.{d}f} [{summary['ci_low']:.{d}f}, {summary['ci_high']:.{d}f}]"


def run(args) -> int:
    if args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes}: evaluate at least one episode")
    names = [n.strip() for n in args.policies.split(",") if n.strip()]
    policies = [make_baseline(n) for n in names]  # unknown names fail here, before any work
    env = PatrolEnv(map=args.map, relevance=args.relevance, obs="position", max_steps=args.max_steps)
    print(f"map {env.patrol_map.name} ({env.patrol_map.shape[0]}x{env.patrol_map.shape[1]}, "
          f"{env.dynamics.n_metric} cells), relevance {args.relevance}, {args.episodes} episodes x "
          f"{args.max_steps} moves, seeds {args.seed}..{args.seed + args.episodes - 1}")
    print("mean ± std [95% bootstrap interval]")
    header = f"{'policy':<10}" + "".join(f"{c:>{WIDTH}}" for c in COLUMNS)
    print(header)
    print("-" * len(header))
    results = {}
    for policy in policies:
        start = time.perf_counter()
        res = evaluate_policy(policy, env, n_episodes=args.episodes, seed=args.seed)
        summary = res.summary()
        print(f"{policy.name:<10}" + "".join(f"{format_cell(summary[c], DECIMALS[c]):>{WIDTH}}" for c in COLUMNS))
        results[policy.name] = {**res.to_dict(), "wall_time_s": time.perf_counter() - start}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2, default=float)
    return 0
