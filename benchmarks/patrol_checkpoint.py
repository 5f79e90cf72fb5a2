"""The size of a patrol run's ``checkpoint.pt`` with its replay memory full (issue 21, item 5).

    python benchmarks/patrol_checkpoint.py [--map etna] [--out checkpoint.pt]

Fills the ``patrol`` preset's replay memory (``memory_size`` transitions, mirror images included)
by acting on the preset's 8 envs with almost no gradient step (``learning_starts`` = the memory
and ``replay_ratio`` = 1e-3: the memory fills as in training, only faster), writes the
checkpoint as a run does (``torch.save`` of ``checkpoint_state()``) and prints its size, beside
the size the float32 storage of before gives the same two observation arrays (from their
shapes: holding them would take 3.6 GB of memory, twice while saving).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import numpy as np
import torch

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.problem.dynamics import MIRRORS
from etnapatrol.problem.env import PatrolVectorEnv
from etnapatrol.runs.config import PRESET_RUN, preset_env


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--out", default=None, help="where to write it (default: a temporary file, removed)")
    args = parser.parse_args(argv)
    num_envs = PRESET_RUN["patrol"]["num_envs"]
    env = PatrolVectorEnv(num_envs, map=args.map, **preset_env("patrol"))
    base = DQNConfig.preset("patrol")
    config = DQNConfig.preset("patrol", learning_starts=base.memory_size, replay_ratio=1e-3)
    copies = 1 + len(MIRRORS)
    rounds = math.ceil(base.memory_size / copies / env.params.max_steps / num_envs)
    start = time.perf_counter()
    agent = DQNAgent(env, config, seed=0).learn(rounds * num_envs)
    memory = agent.memory
    assert len(memory) == memory.capacity, (len(memory), memory.capacity)
    path = args.out or os.path.join(tempfile.mkdtemp(), "checkpoint.pt")
    torch.save({"agent": agent.checkpoint_state()}, path)
    size = os.path.getsize(path)
    float32 = 2 * memory.capacity * int(np.prod(memory.obs_shape)) * 4
    stored = memory.obs.nbytes + memory.next_obs.nbytes
    print(f"patrol preset on {args.map}: replay {len(memory)} / {memory.capacity} transitions of obs "
          f"{memory.obs_shape}, {agent.env_steps} env steps, {time.perf_counter() - start:.0f} s")
    print(f"checkpoint.pt: {size / 1e9:.3f} GB ({size / 2**30:.3f} GiB); palette of {len(memory.codec)} vectors")
    print(f"observations in it: {stored / 1e9:.3f} GB as palette codes; as float32 (before, from the "
          f"shapes) {float32 / 1e9:.3f} GB, so the checkpoint would be {(size - stored + float32) / 1e9:.3f} GB")
    if args.out is None:
        os.remove(path)
    print("command: python benchmarks/patrol_checkpoint.py " + " ".join(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    main()
