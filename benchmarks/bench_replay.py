"""Replay sampling throughput: etnapatrol.learning.replay.ReplayMemory beside a Python-list memory,
and its palette storage of image observations beside the float32 storage it replaced.

    python benchmarks/bench_replay.py [--seconds 1.0] [--capacity 1000]

Observations are real ones, from random walks on Etna (a palette's size depends on the values
seen, so random floats would misstate it): the rgb view (3, 16, 15) and the patrol preset's ego
view (5, 31, 29). For batch sizes 32 and 256, prints sampled batches per second and transitions
per second of: the thesis-style memory (a ``deque`` of tuples sampled with ``np.random.randint``
and stacked with ``np.array`` per field), uniform sampling from float32 storage (the memory
before issue 21), and from the palette codes (today's), n-step (n = 3) and prioritized (with
its priority update) memories; then the bytes a transition takes in each storage and the rate
of adding one. Ratios are measured within one run; the machine may be shared, so compare
ratios, not absolute numbers.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from unittest import mock

import numpy as np

from etnapatrol.learning import replay
from etnapatrol.learning.replay import RawCodec, ReplayMemory
from etnapatrol.problem.env import PatrolVectorEnv


def walk(obs: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """n + 1 consecutive observations of 8 random walks on Etna, (n + 1, *shape) float32."""
    env = PatrolVectorEnv(8, map="etna", obs=obs)
    first, _ = env.reset(seed=0)
    frames = [first]
    while len(frames) * 8 <= n:
        frames.append(env.step(rng.integers(0, 8, 8))[0])
    return np.concatenate(frames)[:n + 1]


def fill(memory: ReplayMemory, frames: np.ndarray, rng: np.random.Generator, start: int = 0,
         n: int | None = None) -> None:
    n = len(frames) - 1 - start if n is None else n
    obs, next_obs = frames[start:start + n], frames[start + 1:start + 1 + n]
    done = rng.random(n) < 1 / 300
    memory.add(obs, rng.integers(0, 8, n), rng.random(n) - 0.5, next_obs, np.zeros(n, bool), done)


def float32_storage():
    """While active, memories keep observations as float32, as before the palette codec."""
    return mock.patch.object(replay, "observation_codec", lambda s, d: RawCodec(tuple(s), np.float32))


def float32_memory(capacity: int, shape: tuple[int, ...]) -> ReplayMemory:
    with float32_storage():
        return ReplayMemory(capacity, shape)


def rate(fn, seconds: float) -> float:
    fn()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(20):
            fn()
        count += 20
    return count / (time.perf_counter() - start)


def naive_memory(frames: np.ndarray, rng: np.random.Generator, capacity: int):
    memory = collections.deque(maxlen=capacity)
    for t in range(capacity):
        memory.append((frames[t], int(rng.integers(8)), float(rng.random()), frames[t + 1], False))

    def sample(batch_size: int):
        indices = np.random.randint(len(memory), size=batch_size)
        batch = [memory[i] for i in indices]
        return [np.array([experience[field] for experience in batch]) for field in range(5)]

    return sample


def bench(obs: str, args, rng: np.random.Generator) -> None:
    frames = walk(obs, args.capacity + 200, rng)
    shape = frames.shape[1:]
    before = float32_memory(args.capacity, shape)
    fill(before, frames, rng, n=args.capacity)
    uniform = ReplayMemory(args.capacity, shape)
    fill(uniform, frames, rng, n=args.capacity)
    nstep = ReplayMemory(args.capacity, shape, n_step=3)
    for t in range(args.capacity):
        fill(nstep, frames, rng, t, 1)
    prioritized = ReplayMemory(args.capacity, shape, prioritized=True)
    fill(prioritized, frames, rng, n=args.capacity)
    naive = naive_memory(frames, rng, args.capacity)

    def per(batch_size):
        batch = prioritized.sample(batch_size, rng)
        prioritized.update_priorities(batch.indices, rng.random(batch_size))

    print(f"\nreplay sampling, Etna {obs} obs {shape} float32, capacity {args.capacity}")
    print(f"{'memory':<30} | {'batch':>5} | {'batches/s':>10} | {'transitions/s':>13} | {'vs list':>7} | "
          f"{'vs float32':>10}")
    for batch_size in (32, 256):
        rows = [("python list (thesis style)", rate(lambda: naive(batch_size), args.seconds)),
                ("uniform, float32 (before)", rate(lambda: before.sample(batch_size, rng), args.seconds)),
                ("uniform, palette codes", rate(lambda: uniform.sample(batch_size, rng), args.seconds)),
                ("n-step (n=3), palette", rate(lambda: nstep.sample(batch_size, rng), args.seconds)),
                ("prioritized, palette", rate(lambda: per(batch_size), args.seconds))]
        base, float32 = rows[0][1], rows[1][1]
        for name, value in rows:
            print(f"{name:<30} | {batch_size:>5} | {value:>10.0f} | {value * batch_size:>13.0f} | "
                  f"{value / base:>6.1f}x | {value / float32:>9.2f}x")
    per_row = lambda m: (m.obs.nbytes + m.next_obs.nbytes) / m.capacity  # noqa: E731
    print(f"bytes a transition's two observations take: float32 {per_row(before):.0f}, palette "
          f"{per_row(uniform):.0f} ({per_row(before) / per_row(uniform):.1f}x less; palette of "
          f"{len(uniform.codec)} vectors, {uniform.codec.state_dict()['palette'].numel() * 4 / 1e6:.2f} MB)")
    step = frames[:9]
    for name, memory in (("float32", before), ("palette", uniform)):
        added = rate(lambda: memory.add(step[:8], np.zeros(8, int), np.zeros(8), step[1:], np.zeros(8, bool),
                                        np.zeros(8, bool)), args.seconds)
        print(f"add a step of 8 envs, {name}: {added:.0f} /s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--capacity", type=int, default=1000)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    for obs in ("rgb", "ego"):
        bench(obs, args, rng)
    print("command: python benchmarks/bench_replay.py " + " ".join(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    main()
