"""Replay sampling throughput: etnapatrol.learning.replay.ReplayMemory beside a Python-list memory.

    python benchmarks/bench_replay.py [--seconds 1.0] [--capacity 1000]

For the Etna rgb observation (3, 16, 15) float32 and batch sizes 32 and 256, prints sampled
batches per second and transitions per second of: uniform sampling, n-step (n = 3) memory,
prioritized sampling (with its priority update), and the thesis-style memory (a ``deque`` of
tuples sampled with ``np.random.randint`` and stacked with ``np.array`` per field). Ratios are
measured within one run; the machine may be shared, so compare ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

import numpy as np

from etnapatrol.learning.replay import ReplayMemory

OBS_SHAPE = (3, 16, 15)


def fill(memory: ReplayMemory, rng: np.random.Generator, n: int) -> None:
    obs = rng.random((n, *OBS_SHAPE), dtype=np.float32)
    done = rng.random(n) < 1 / 300
    memory.add(obs, rng.integers(0, 8, n), rng.random(n) - 0.5, obs, np.zeros(n, bool), done)


def rate(fn, seconds: float) -> float:
    fn()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(20):
            fn()
        count += 20
    return count / (time.perf_counter() - start)


def naive_memory(rng: np.random.Generator, capacity: int):
    memory = collections.deque(maxlen=capacity)
    for _ in range(capacity):
        obs = rng.random(OBS_SHAPE, dtype=np.float32)
        memory.append((obs, int(rng.integers(8)), float(rng.random()), obs, False))

    def sample(batch_size: int):
        indices = np.random.randint(len(memory), size=batch_size)
        batch = [memory[i] for i in indices]
        return [np.array([experience[field] for experience in batch]) for field in range(5)]

    return sample


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--capacity", type=int, default=1000)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)

    uniform = ReplayMemory(args.capacity, OBS_SHAPE)
    fill(uniform, rng, args.capacity)
    nstep = ReplayMemory(args.capacity, OBS_SHAPE, n_step=3)
    for _ in range(args.capacity):
        fill(nstep, rng, 1)
    prioritized = ReplayMemory(args.capacity, OBS_SHAPE, prioritized=True)
    fill(prioritized, rng, args.capacity)
    naive = naive_memory(rng, args.capacity)

    def per(batch_size):
        batch = prioritized.sample(batch_size, rng)
        prioritized.update_priorities(batch.indices, rng.random(batch_size))

    print(f"replay sampling, obs {OBS_SHAPE} float32, capacity {args.capacity}")
    print(f"{'memory':<28} | {'batch':>5} | {'batches/s':>10} | {'transitions/s':>13} | {'vs list':>7}")
    for batch_size in (32, 256):
        rows = [("python list (thesis style)", rate(lambda: naive(batch_size), args.seconds)),
                ("ReplayMemory uniform", rate(lambda: uniform.sample(batch_size, rng), args.seconds)),
                ("ReplayMemory n-step (n=3)", rate(lambda: nstep.sample(batch_size, rng), args.seconds)),
                ("ReplayMemory prioritized", rate(lambda: per(batch_size), args.seconds))]
        base = rows[0][1]
        for name, value in rows:
            print(f"{name:<28} | {batch_size:>5} | {value:>10.0f} | {value * batch_size:>13.0f} | "
                  f"{value / base:>6.1f}x")
    print("\nadd one transition:", f"{rate(lambda: fill(uniform, rng, 1), args.seconds):.0f} /s "
          "(includes drawing a random observation)")
    print("command: python benchmarks/bench_replay.py " + " ".join(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    main()
