"""The fleet's side of ``etnapatrol train``, ``evaluate`` and ``export`` (issue 20): the commands
call these when given ``--drones N`` (or ``--preset fleet``), or a fleet run folder.

A fleet run lives in ``<out>/fleet/<map>-n<N>-<budget>-s<seed>/`` (``config.json`` with
``n_drones``, ``agent.pt``, ``checkpoint.pt``, ``episodes.csv``, ``evaluations.csv``), a level
below the single runs so that ``etnapatrol runs list`` does not read it as one of them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from . import UserError


def fleet_run_folder(out: str, map: str, n_drones: int, budget: str, seed: int) -> Path:
    return Path(out) / "fleet" / f"{Path(str(map)).name}-n{n_drones}-{budget}-s{seed}"


def is_fleet_run(path: str | Path) -> bool:
    config = Path(path) / "config.json"
    try:
        return config.is_file() and "n_drones" in json.loads(config.read_text())
    except (OSError, ValueError):
        return False


def train(args: argparse.Namespace) -> int:
    """``etnapatrol train --drones N`` / ``--preset fleet``: one shared-parameter fleet run."""
    from ..fleet.learning import train_fleet

    n = 2 if args.drones is None else args.drones
    if args.preset not in ("fleet", "ddqn"):
        raise UserError(f"--drones {n} --preset {args.preset}: a fleet trains the fleet preset only; "
                        f"drop --preset or use --preset fleet")
    if args.obs not in (None, "ego") or args.set or args.num_envs is not None and args.num_envs < 1:
        raise UserError("--drones: a fleet observes the drone-centred view (ego) and takes no --set; "
                        "drop --obs and --set")
    env = {} if args.max_steps is None else {"max_steps": args.max_steps}
    folder = fleet_run_folder(args.out, args.map, n, args.budget, args.seed)
    if args.restart and folder.exists():
        for name in ("checkpoint.pt", "agent.pt", "episodes.csv", "evaluations.csv", "config.json"):
            (folder / name).unlink(missing_ok=True)
    agent = train_fleet(folder, args.map, n, budget=args.budget, seed=args.seed, episodes=args.episodes,
                        num_envs=args.num_envs, checkpoint_every=args.checkpoint_every,
                        relevance=args.relevance, **env)
    print(f"fleet run {folder}: {n} drones on {args.map}, {agent.episode} drone-episodes "
          f"({args.budget}, seed {args.seed})")
    return 0


def evaluate(args: argparse.Namespace) -> int:
    """``etnapatrol evaluate <fleet run folder>``: the shared policy on the run's fleet env."""
    from ..fleet import FleetEnv, SharedPolicy, evaluate_fleet
    from ..learning.agent import DQNAgent

    folder = Path(args.run)
    config = json.loads((folder / "config.json").read_text())
    if not (folder / "agent.pt").is_file():
        raise FileNotFoundError(f"fleet run {folder} has no agent.pt yet; train it with `etnapatrol train "
                                f"--drones {config['n_drones']} --map {config['map']}`")
    env = FleetEnv(config["map"], **{k: v for k, v in config["env"].items() if k != "starts"})
    agent = DQNAgent.load(folder / "agent.pt", weights=args.which)
    result = evaluate_fleet(SharedPolicy(agent), env, n_episodes=args.episodes, seed=args.seed)
    summary = result.summary()
    print(f"fleet run {folder} ({config['n_drones']} drones on {config['map']}), {args.which} weights")
    print(f"  {args.episodes} episodes x {env.params.max_steps} moves, same-cell rule {env.same_cell}")
    print(f"  {'metric':<20}{'mean':>10}{'std':>10}{'95% CI':>22}")
    for key in ("kappa", "t_eff", "weighted_idleness", "worst_idleness", "coverage", "illegal_moves"):
        if key in summary:
            s = summary[key]
            print(f"  {key:<20}{s['mean']:>10.3f}{s['std']:>10.3f}{'[%.3f, %.3f]' % (s['ci_low'], s['ci_high']):>22}")
    if args.json:
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=2, default=float) + "\n")
    return 0


def export(args: argparse.Namespace, fmt: str) -> int:
    """``etnapatrol export --drones N``: one mission a drone (.plan/.wpl) or one GeoJSON
    FeatureCollection, and a PNG with every path in its own colour beside it."""
    from ..fleet.export import fleet_paths, write_fleet
    from ..learning.agent import DQNAgent
    from ..problem.maps import load_map, map_frame

    if args.run is not None:
        if not is_fleet_run(args.run):
            raise UserError(f"--drones {args.drones} RUN: give a fleet run folder (etnapatrol train --drones N), "
                            f"or a fleet strategy with --policy cyclic|partition|planner|greedy|random")
        config = json.loads((Path(args.run) / "config.json").read_text())
        policy, map_name = DQNAgent.load(Path(args.run) / "agent.pt", weights=args.which), config["map"]
    else:
        policy, map_name = args.policy, "etna"
    patrol_map = load_map(args.map or map_name)
    map_frame(patrol_map)  # a map without an anchor fails before any flying
    paths = fleet_paths(policy, patrol_map, args.drones, moves=args.moves, starts=args.start, seed=args.seed)
    written = write_fleet(paths, args.out, fmt, altitude_m=args.altitude, hold_s=args.hold, speed_m_s=args.speed,
                          end=args.end)
    if fmt != "png":
        written += write_fleet([*paths], Path(args.out).with_suffix(".png"), "png")
    for path in written:
        print(f"wrote {path} ({args.drones} drones, {args.moves} moves, {paths[0].policy.split(', drone')[0]} on "
              f"{patrol_map.name})")
    return 0
