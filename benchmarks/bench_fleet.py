"""Fleet environment step throughput (issue 20).

    python benchmarks/bench_fleet.py [--map etna] [--seconds 2] [--drones 1,2,4]

Prints, for each fleet size N: PettingZoo ``FleetEnv.step`` (one fleet, dicts by agent, each
drone's drone-centred view with the other drones' channel) in joint steps/s and drone-steps/s,
the ``FleetDynamics.step`` kernel alone (no observation), and the learner's ``FleetVectorEnv.step``
at 8 rows (the fleet preset's collection) and 64 fleet episodes; beside them the single
``PatrolEnv(obs="ego")`` and ``PatrolVectorEnv`` at the same rows, for the cost of the fleet layer.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from bench_env import time_loop  # noqa: E402
from etnapatrol import PatrolEnv, PatrolVectorEnv  # noqa: E402
from etnapatrol.fleet import FleetEnv, FleetVectorEnv  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--drones", default="1,2,4")
    args = parser.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, map {args.map}, "
          f"{args.seconds:.0f} s a measurement")
    rng = np.random.default_rng(0)
    single = PatrolEnv(args.map, obs="ego", max_steps=10**9)
    single.reset(seed=0)
    rate = time_loop(single.step, rng.integers(0, 8, size=2048).tolist(), args.seconds)
    print(f"PatrolEnv(obs='ego').step                        {rate:>10,.0f} steps/s")
    for n in (int(v) for v in args.drones.split(",")):
        env = FleetEnv(args.map, n_drones=n, max_steps=10**9)
        env.reset(seed=0)
        actions = [dict(zip(env.possible_agents, a)) for a in rng.integers(0, 8, size=(2048, n)).tolist()]
        rate = time_loop(env.step, actions, args.seconds)
        print(f"FleetEnv(N={n}).step                             {rate:>10,.0f} joint steps/s "
              f"({rate * n:,.0f} drone-steps/s)")
        d = env.dynamics
        kernel_actions = list(rng.integers(0, 8, size=(2048, 1, n)))
        rate = time_loop(d.step, kernel_actions, args.seconds)
        print(f"FleetDynamics(N={n}).step, no observation        {rate:>10,.0f} joint steps/s")
        for episodes in (max(1, 8 // n), 64):
            vec = FleetVectorEnv(episodes, args.map, n_drones=n, max_steps=300)
            vec.reset(seed=0)
            rows = episodes * n
            rate = time_loop(vec.step, list(rng.integers(0, 8, size=(64, rows))), args.seconds) * rows
            ref = PatrolVectorEnv(rows, map=args.map, obs="ego", max_steps=300)
            ref.reset(seed=0)
            ref_rate = time_loop(ref.step, list(rng.integers(0, 8, size=(64, rows))), args.seconds) * rows
            print(f"FleetVectorEnv({episodes} x N={n} = {rows} rows).step   {rate:>10,.0f} drone-steps/s   "
                  f"(PatrolVectorEnv({rows}, ego) {ref_rate:,.0f} env-steps/s)")


if __name__ == "__main__":
    main()
