"""``etnapatrol play``: manual mode in the terminal (thesis 4.2.1)."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("play", help="fly the drone by hand and watch rewards, R and the metrics",
                              description="Manual mode (thesis 4.2.1): one move per key, the reward of "
                                          "each move, the R heat map and kappa / T_eff after each.")
    p.add_argument("--map", default="etna", help="map name under maps/ or a map folder")
    p.add_argument("--relevance", default="interest", choices=("interest", "homogeneous"))
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--start", default="takeoff", choices=("takeoff", "random"))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=run)


def run(args) -> int:
    from ..field.manual import ManualSession, play_terminal

    session = ManualSession(map=args.map, relevance=args.relevance, max_steps=args.max_steps,
                            start=args.start, seed=args.seed)
    play_terminal(session)
    return 0
