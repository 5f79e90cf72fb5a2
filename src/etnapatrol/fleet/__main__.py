"""``python -m etnapatrol.fleet``: the classical fleet table, as ``etnapatrol baselines --drones N``
prints it (both call :func:`print_fleet_table`).

    python -m etnapatrol.fleet --map etna --drones 1,2,3,4 [--strategies cyclic,partition,planner]
        [--episodes 20] [--max-steps 300] [--seed 0] [--json FILE]

Bad input gets one line naming the flag and the fix, and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time

from ..problem.maps import MapError
from .evaluation import fleet_table, format_fleet_table, rows_to_json
from .strategies import FLEET_STRATEGIES

DEFAULT_STRATEGIES = "cyclic,partition,planner,greedy"


def parse_drones(text: str) -> list[int]:
    """``"2"`` or ``"1,2,3,4"`` -> fleet sizes; ValueError naming the flag otherwise."""
    try:
        return [int(v) for v in str(text).split(",")]  # FleetEnv names a count below 1 or above the map's
    except ValueError:
        raise ValueError(f"--drones {text!r}: give whole numbers >= 1, e.g. --drones 2 or --drones 1,2,3,4") from None


def parse_strategies(text: str) -> list[str]:
    strategies = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in strategies if s not in FLEET_STRATEGIES]
    if unknown or not strategies:
        raise ValueError(f"--strategies {','.join(unknown) or repr(text)}: choose from {', '.join(FLEET_STRATEGIES)}")
    return strategies


def print_fleet_table(map: str, drones: list[int], strategies: list[str], *, episodes: int = 20,
                      max_steps: int = 300, seed: int = 0, json_path: str | None = None) -> list[dict]:
    """Evaluate and print the classical fleet table (mean [95% bootstrap interval over episodes])."""
    if episodes < 1:
        raise ValueError(f"--episodes {episodes}: evaluate at least one episode")
    start = time.perf_counter()
    rows = fleet_table(map, drones, strategies, n_episodes=episodes, seed=seed, max_steps=max_steps)
    print(f"map {map}: {episodes} episodes x {max_steps} moves, seeds {seed}..{seed + episodes - 1}, "
          f"same-cell rule penalized; mean [95% bootstrap interval over episodes]; ideal share = "
          f"I(1) / (N I(N)) of the weighted idleness ({time.perf_counter() - start:.0f} s)")
    print(format_fleet_table(rows))
    if json_path:
        with open(json_path, "w") as fh:
            fh.write(rows_to_json(rows))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m etnapatrol.fleet", description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--drones", default="1,2,3,4", help="comma-separated fleet sizes (default: 1,2,3,4)")
    parser.add_argument("--strategies", default=DEFAULT_STRATEGIES,
                        help=f"comma-separated, from {', '.join(FLEET_STRATEGIES)}")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    try:
        print_fleet_table(args.map, parse_drones(args.drones), parse_strategies(args.strategies),
                          episodes=args.episodes, max_steps=args.max_steps, seed=args.seed, json_path=args.json)
    except (ValueError, MapError) as exc:
        print(f"python -m etnapatrol.fleet: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
