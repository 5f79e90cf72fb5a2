"""Environment step throughput (issue 2 targets, 2-core machine).

    python benchmarks/bench_env.py [--map etna] [--seconds 2]

Prints single-env steps/s (PatrolEnv.step with rgb, position and the drone-centred ego
observations, random legal and illegal moves alike) and vector-env env-steps/s (PatrolVectorEnv.step) at 1, 64 and 1024 envs,
beside the plain full-matrix reference model of the tests.
Targets: single >= 50,000 (position) and 20,000 (rgb) steps/s; vector at 1024 envs
>= 1,000,000 (position) and 200,000 (rgb) env-steps/s.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from etnapatrol import PatrolEnv, PatrolVectorEnv, load_map  # noqa: E402

TARGETS = {("single", "position"): 50_000, ("single", "rgb"): 20_000,
           ("vector1024", "position"): 1_000_000, ("vector1024", "rgb"): 200_000}


def time_loop(step, actions, seconds):
    step(actions[0])  # warm-up (numba kernels compile or load from cache on the first call)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            step(a)
        n += len(actions)
    return n / (time.perf_counter() - start)


def bench_single(map_name, obs, seconds):
    env = PatrolEnv(map=map_name, obs=obs, max_steps=10**9)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 8, size=4096).tolist()
    return time_loop(env.step, actions, seconds)


def bench_vector(map_name, obs, num_envs, seconds):
    env = PatrolVectorEnv(num_envs, map=map_name, obs=obs, max_steps=300)
    env.reset(seed=0)
    actions = list(np.random.default_rng(0).integers(0, 8, size=(64, num_envs)))
    return time_loop(env.step, actions, seconds) * num_envs


def bench_reference(map_name, seconds):
    """The plain model the tests hold the kernels to (tests/reference_model.py): S as a full matrix
    updated every move with numpy, as the ancestor does, without its per-cell drawing."""
    from reference_model import ReferencePatrol

    m = load_map(map_name)
    start = tuple(np.argwhere(m.grid)[0])
    ref = ReferencePatrol(m.grid, m.interest, start)

    def step(a):
        ref.step(a)
        return ref.R.astype(np.float32)  # an observation, as any env would return

    actions = np.random.default_rng(0).integers(0, 8, size=512).tolist()
    return time_loop(step, actions, seconds)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--map", default="etna")
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args(argv)
    print(f"# bench_env: map {args.map}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"# command: python benchmarks/bench_env.py --map {args.map} --seconds {args.seconds}")
    rows = []
    for obs in ("position", "rgb", "ego"):
        rows.append(("single", obs, 1, bench_single(args.map, obs, args.seconds)))
    for obs in ("position", "rgb", "ego"):
        for n in (1, 64, 1024):
            rows.append((f"vector{n}" if n == 1024 else f"vector{n}", obs, n, bench_vector(args.map, obs, n, args.seconds)))
    rows.append(("reference model (full-matrix numpy)", "R matrix", 1, bench_reference(args.map, args.seconds)))
    print(f"{'env':<36}{'obs':<10}{'envs':>6}{'env-steps/s':>16}{'target':>14}  ok")
    ok = True
    for kind, obs, n, rate in rows:
        target = TARGETS.get((kind, obs))
        mark = "" if target is None else ("yes" if rate >= target else "NO")
        ok &= mark != "NO"
        print(f"{kind:<36}{obs:<10}{n:>6}{rate:>16,.0f}{(f'{target:,}' if target else '-'):>14}  {mark}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
