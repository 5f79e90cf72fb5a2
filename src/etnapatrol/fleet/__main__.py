"""``python -m etnapatrol.fleet``: the classical fleet table until ``etnapatrol baselines --drones N``
takes it over (issue 20, after the package's layout move).

    python -m etnapatrol.fleet --map etna --drones 1,2,3,4 [--strategies cyclic,partition,planner]
        [--episodes 20] [--max-steps 300] [--seed 0] [--json FILE]

Bad input gets one line naming the flag and the fix, and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time

from ..maps import MapError
from .evaluation import fleet_table, format_fleet_table, rows_to_json
from .strategies import FLEET_STRATEGIES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m etnapatrol.fleet", description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--drones", default="1,2,3,4", help="comma-separated fleet sizes (default: 1,2,3,4)")
    parser.add_argument("--strategies", default="cyclic,partition,planner,greedy",
                        help=f"comma-separated, from {', '.join(FLEET_STRATEGIES)}")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    try:
        try:
            drones = [int(v) for v in args.drones.split(",")]
        except ValueError:
            raise ValueError(f"--drones {args.drones!r}: give whole numbers >= 1, e.g. --drones 1,2,3,4") from None
        strategies = [s.strip() for s in args.strategies.split(",") if s.strip()]
        unknown = [s for s in strategies if s not in FLEET_STRATEGIES]
        if unknown:
            raise ValueError(f"--strategies {','.join(unknown)}: choose from {', '.join(FLEET_STRATEGIES)}")
        if args.episodes < 1:
            raise ValueError(f"--episodes {args.episodes}: evaluate at least one episode")
        start = time.perf_counter()
        rows = fleet_table(args.map, drones, strategies, n_episodes=args.episodes, seed=args.seed,
                           max_steps=args.max_steps)
    except (ValueError, MapError) as exc:
        print(f"python -m etnapatrol.fleet: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"map {args.map}: {args.episodes} episodes x {args.max_steps} moves, seeds {args.seed}.."
          f"{args.seed + args.episodes - 1}, same-cell rule penalized; mean [95% bootstrap interval over "
          f"episodes]; ideal share = I(1) / (N I(N)) of the weighted idleness ({time.perf_counter() - start:.0f} s)")
    print(format_fleet_table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(rows_to_json(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
