"""CPU time of the patrol agent's gradient step (sample + update) from palette codes and from the
float32 replay of before, interleaved in one process.

    python benchmarks/bench_replay_step.py

Both agents fill their memory with 8 patrol episodes on Etna (9,600 transitions with the mirror
images, no update), then alternate 6 x 50 gradient steps each; ``time.process_time`` counts this
process's CPU only, so other work on the cores inflates it less than wall time.
"""

from __future__ import annotations

import time

import numpy as np
from bench_replay import float32_storage

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.problem.env import PatrolVectorEnv
from etnapatrol.runs.config import preset_env


def agent() -> DQNAgent:
    env = PatrolVectorEnv(8, map="etna", **preset_env("patrol"))
    cfg = DQNConfig.preset("patrol", learning_starts=20_000, replay_ratio=1e-3)
    return DQNAgent(env, cfg, seed=0).learn(8)   # 2400 moves x 4 mirrors = 9600 transitions, no update


def main() -> None:
    palette = agent()
    with float32_storage():
        raw = agent()
    print(type(palette.memory.codec).__name__, type(raw.memory.codec).__name__, len(palette.memory), len(raw.memory))
    cpu = {"palette": [], "float32": []}
    sample = {"palette": [], "float32": []}
    for _ in range(6):
        for name, a in (("palette", palette), ("float32", raw)):
            t = time.process_time()
            for _ in range(50):
                a._gradient_step()
            cpu[name].append((time.process_time() - t) / 50)
            t = time.process_time()
            for _ in range(50):
                a.memory.sample(64, a.rng)
            sample[name].append((time.process_time() - t) / 50)
    for name in cpu:
        print(f"{name}: gradient step {np.median(cpu[name]) * 1e3:.2f} ms CPU (median of 6 x 50)"
              f"; sampling a batch of 64 alone {np.median(sample[name]) * 1e3:.2f} ms")
    print(f"ratio palette / float32, gradient step: {np.median(cpu['palette']) / np.median(cpu['float32']):.3f}")


if __name__ == "__main__":
    main()
