"""``etnapatrol baselines``: the classical patrol policies measured with the thesis' metrics.

    etnapatrol baselines --map etna [--relevance homogeneous] [--policies planner,tour]
        [--set recovery_rate=0.1 --set connectors=transit ...] [--metrics kappa,t_eff] [--json FILE]

``--set key=value`` takes the environment parameters of ``etnapatrol train --set`` (the same
parser, :func:`etnapatrol.cli.train.parse_set_options`); an agent field is an error, since a
classical policy has no agent.
"""

from __future__ import annotations

import json
import time

from ..classical import BASELINES, make_baseline
from ..measures.evaluation import evaluate_policy
from ..measures.optimum import lower_bounds
from ..problem.env import PatrolEnv
from . import UserError, output_file
from .train import UsageError, parse_set_options

COLUMNS = ("kappa", "t_mean", "t_eff", "coverage", "illegal_moves")
# Shown by default beside COLUMNS when the evaluation measures them (the stuck-proof figure of merit).
OPTIONAL_COLUMNS = ("weighted_idleness",)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "baselines", help="evaluate the classical patrol policies (random walk, greedy, lawnmower, tour, planners)",
        description="Evaluate classical patrol policies over seeded episodes and print kappa (eq. 4.5), "
                    "T_mean and T_eff (eq. 4.7) with mean, std and a 95% bootstrap interval.")
    p.add_argument("--map", default="etna", help="map name under maps/ or a map folder (default: etna)")
    p.add_argument("--relevance", default="interest", choices=("interest", "homogeneous"))
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy (default: 20)")
    p.add_argument("--max-steps", type=int, default=300, help="moves per episode (default: 300)")
    p.add_argument("--seed", type=int, default=0, help="episode i starts from reset(seed=SEED+i)")
    p.add_argument("--policies", default=None,
                   help=f"comma-separated, from {', '.join(BASELINES)} (default: all); with --drones, the "
                        f"fleet strategies (default: cyclic,partition,planner,greedy)")
    p.add_argument("--drones", default=None, metavar="N[,N...]",
                   help="the classical fleet table for N drones (issue 20), e.g. --drones 2 or --drones 1,2,3,4")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set an environment parameter, as for `etnapatrol train --set` (repeatable), "
                        "e.g. --set recovery_rate=0.1")
    p.add_argument("--metrics", default=None,
                   help=f"comma-separated metrics to print (default: {','.join(COLUMNS + OPTIONAL_COLUMNS)} "
                        "where measured); the JSON holds them all")
    p.add_argument("--json", metavar="FILE", help="also write the full results as JSON")
    p.set_defaults(handler=run)


DECIMALS = {"kappa": 3, "coverage": 3, "t_mean": 1, "t_eff": 1, "illegal_moves": 1}
WIDTH = 31


def format_cell(summary: dict, decimals: int = 3) -> str:
    d = decimals
    return f"{summary['mean']:.{d}f} ± {summary['std']:.{d}f} [{summary['ci_low']:.{d}f}, {summary['ci_high']:.{d}f}]"


def env_parameters(items: list[str]) -> dict:
    """``--set`` items -> environment parameters; UsageError for an agent field."""
    agent, env = parse_set_options(items)
    if agent:
        key = next(iter(agent))
        raise UsageError(f"--set {key}: an agent (DQNConfig) field, but classical policies have no agent; "
                         f"set environment parameters only")
    return env


def columns_of(result, requested: str | None) -> list[str]:
    """The metric columns to print: those asked for, else COLUMNS and the optional ones measured."""
    if requested is None:
        return [c for c in COLUMNS + OPTIONAL_COLUMNS if c in result.metrics]
    names = [n.strip() for n in requested.split(",") if n.strip()]
    unknown = [n for n in names if n not in result.metrics]
    if unknown:
        raise UsageError(f"--metrics {','.join(unknown)}: not measured; choose from {', '.join(result.metrics)}")
    return names


def run(args) -> int:
    if args.json:
        output_file(args.json, "--json")
    if args.drones is not None:
        return run_fleet(args)
    if args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes}: evaluate at least one episode")
    names = [n.strip() for n in (args.policies or ",".join(BASELINES)).split(",") if n.strip()]
    policies = [make_baseline(n) for n in names]  # unknown names fail here, before any work
    params = env_parameters(args.set)
    env = PatrolEnv(map=args.map, relevance=args.relevance, obs="position", max_steps=args.max_steps, **params)
    setting = "".join(f", {k}={v}" for k, v in params.items())
    print(f"map {env.patrol_map.name} ({env.patrol_map.shape[0]}x{env.patrol_map.shape[1]}, "
          f"{env.dynamics.n_metric} cells), relevance {args.relevance}{setting}, {args.episodes} episodes x "
          f"{args.max_steps} moves, seeds {args.seed}..{args.seed + args.episodes - 1}")
    results, columns = {}, None
    for policy in policies:
        start = time.perf_counter()
        res = evaluate_policy(policy, env, n_episodes=args.episodes, seed=args.seed)
        summary = res.summary()
        if columns is None:
            columns = columns_of(res, args.metrics)
            print("mean ± std [95% bootstrap interval]")
            header = f"{'policy':<16}" + "".join(f"{c:>{WIDTH}}" for c in columns)
            print(header)
            print("-" * len(header))
        print(f"{policy.name:<16}" + "".join(f"{format_cell(summary[c], DECIMALS.get(c, 1)):>{WIDTH}}"
                                             for c in columns))
        results[policy.name] = {**res.to_dict(), "wall_time_s": time.perf_counter() - start}
    bounds = lower_bounds(env)
    measured = next(iter(results.values()))["summary"]
    shown = ", ".join(f"{m} {b:.1f}" + (" (among flights with kappa = 1)" if m == "t_eff" else "")
                      for m, b in bounds.items() if m in measured)
    print(f"no flight of {args.max_steps} moves does better than (provable lower bounds, "
          f"etnapatrol.measures.optimum): {shown}")
    if args.json:
        results["lower_bounds"] = bounds
        try:
            with open(args.json, "w") as fh:
                json.dump(results, fh, indent=2, default=float)
        except OSError as exc:  # a target the up-front check could not foresee (a read-only mount, /proc)
            raise UserError(f"--json {args.json}: cannot write it ({exc.strerror}); give another path") from None
    return 0


def run_fleet(args) -> int:
    """``--drones N``: the classical fleet strategies (etnapatrol.fleet) on the interest relevance."""
    from ..fleet.__main__ import DEFAULT_STRATEGIES, parse_drones, parse_strategies, print_fleet_table

    if args.set or args.metrics or args.relevance != "interest":
        raise UsageError("--drones: the fleet table takes --map, --policies, --episodes, --max-steps, --seed "
                         "and --json only (interest relevance)")
    print_fleet_table(args.map, parse_drones(args.drones), parse_strategies(args.policies or DEFAULT_STRATEGIES),
                      episodes=args.episodes, max_steps=args.max_steps, seed=args.seed, json_path=args.json)
    return 0
