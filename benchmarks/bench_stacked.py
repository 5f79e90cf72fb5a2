"""Five seeds in the time of one? One seed of the patrol preset alone, then K seeds stacked.

    python benchmarks/bench_stacked.py [--seeds 5] [--episodes 16] [--max-steps 300] [--threads 2] [--map etna]

In one process, both at ``--threads`` torch threads (2: both cores of this machine), each into
a fresh temporary run folder, at a custom budget of ``--episodes`` episodes of ``--max-steps``
moves (the patrol preset's epsilon schedule scaled to it, as any budget):

- solo: seed 0 of ``RunConfig.create(map, preset="patrol")`` (the ego view, 8 vector envs, the
  conv x0.5 network, batch 64, a gradient step a move, keep-best by periodic evaluation) with
  ``etnapatrol.runs.training.train``;
- stacked: seeds 0 .. K-1 of the same config with ``etnapatrol.runs.stacking.train_stacked``:
  their K x 8 envs one vector env, their K networks one batched gradient step.

A warm-up run (one episode of 5 moves, solo and stacked) comes first, so that neither side pays
for the first calls of numba and torch. Prints the seconds, the moves per second (env steps of
every run, per second of wall time), the gradient steps per second, the ratio of the stacked time
to the solo time (the issue's goal: at most 2 for K = 5) and whether stacked seed 0 ended
exactly as the solo seed 0 (episodes, evaluations and weights); then the gradient step alone
(K solo steps against one stacked step of K), the compute side without the env,
the evaluations and the files. The machine may be shared: quote the ratio of one run, and say
what ran beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from etnapatrol.runs.budgets import Budget
from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.stacking import train_stacked
from etnapatrol.runs.store import TIMING_COLUMNS
from etnapatrol.runs.training import train


def configs(map_name: str, seeds: int, episodes: int, max_steps: int) -> list[RunConfig]:
    budget = Budget("bench", episodes=episodes, max_steps=max_steps)
    return [RunConfig.create(map=map_name, preset="patrol", budget=budget, seed=s) for s in range(seeds)]


def totals(run_dir: Path) -> tuple[int, int]:
    """(env steps, gradient steps) of a finished run."""
    agent = torch.load(run_dir / "agent.pt", weights_only=True)
    return int(agent["env_steps"]), int(agent["gradient_steps"])


def same_run(a: Path, b: Path) -> bool:
    """Episodes (timing columns aside), evaluations and weights equal."""
    def rows(path: Path) -> list[list[str]]:
        lines = path.read_text().splitlines()
        keep = [j for j, name in enumerate(lines[0].split(",")) if name not in TIMING_COLUMNS]
        return [[line.split(",")[j] for j in keep] for line in lines]

    if rows(a / "episodes.csv") != rows(b / "episodes.csv"):
        return False
    evaluations = [p / "evaluations.csv" for p in (a, b)]
    if any(p.exists() for p in evaluations) and evaluations[0].read_text() != evaluations[1].read_text():
        return False
    wa, wb = (torch.load(p / "agent.pt", weights_only=True)["state_dicts"] for p in (a, b))
    return all(torch.equal(wa[w][k], wb[w][k]) for w in wb for k in wb[w])


def step_flops(obs_shape: tuple[int, ...]) -> float:
    """Floating-point operations of one solo gradient step (FusedQUpdate, Double DQN, the patrol
    network, batch 64), counted by ``torch.utils.flop_counter`` (matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    from etnapatrol.learning.config import DQNConfig
    from etnapatrol.learning.fused import FusedQUpdate
    from etnapatrol.learning.networks import build_q_network

    cfg = DQNConfig.preset("patrol")
    net = build_q_network("conv", obs_shape, 8, cfg.network_size)
    update = FusedQUpdate(net, torch.optim.Adam(net.parameters()))
    b = cfg.batch_size
    with FlopCounterMode(display=False) as counter:
        update.step(torch.rand(b, *obs_shape), torch.randint(0, 8, (b,)), torch.randn(b), torch.full((b,), cfg.gamma),
                    torch.rand(b, *obs_shape), torch.randn(b, 8), double=True, huber_delta=cfg.huber_delta)
    return float(counter.get_total_flops())


def gradient_step_ms(k: int, obs_shape: tuple[int, ...], rounds: int = 20) -> tuple[float, float]:
    """Milliseconds of K solo gradient steps (FusedQUpdate + Adam, one network after the other)
    and of one stacked step of K (StackedQUpdate + the K Adams), on the patrol network, batch 64:
    the compute side alone. Wall time, the best of 3 repeats of ``rounds`` steps (process time
    is no measure with 2 threads: a waiting OpenMP thread spins)."""
    from etnapatrol.learning.config import DQNConfig
    from etnapatrol.learning.fused import FusedQUpdate
    from etnapatrol.learning.networks import build_q_network
    from etnapatrol.learning.stacked import StackedQUpdate

    cfg = DQNConfig.preset("patrol")
    torch.manual_seed(0)
    build = lambda: build_q_network("conv", obs_shape, 8, cfg.network_size)  # noqa: E731
    solo = [FusedQUpdate(net, torch.optim.Adam(net.parameters(), fused=True)) for net in (build() for _ in range(k))]
    nets = [build() for _ in range(k)]
    stacked, adams = StackedQUpdate(nets), [torch.optim.Adam(net.parameters(), fused=True) for net in nets]
    b = cfg.batch_size
    obs, next_obs = torch.rand(k, b, *obs_shape), torch.rand(k, b, *obs_shape)
    actions, rewards = torch.randint(0, 8, (k, b)), torch.randn(k, b)
    discounts, q_next = torch.full((k, b), cfg.gamma), torch.randn(k, b, 8)

    def solo_steps() -> None:
        for i, update in enumerate(solo):
            update.step(obs[i], actions[i], rewards[i], discounts[i], next_obs[i], q_next[i],
                        double=True, huber_delta=cfg.huber_delta)

    def stacked_step() -> None:
        stacked.step(obs, actions, rewards, discounts, next_obs, q_next, double=True, huber_delta=cfg.huber_delta)
        for adam in adams:
            adam.step()

    best = [math.inf, math.inf]
    for _ in range(3):  # interleaved, so that other load hits both alike
        for j, step in enumerate((solo_steps, stacked_step)):
            step()
            start = time.perf_counter()
            for _ in range(rounds):
                step()
            best[j] = min(best[j], (time.perf_counter() - start) / rounds * 1000)
    return best[0], best[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="K: seeds trained stacked")
    parser.add_argument("--episodes", type=int, default=16, help="episodes of each run (8 envs: 2 rounds)")
    parser.add_argument("--max-steps", type=int, default=300, help="moves an episode")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (2: both cores)")
    parser.add_argument("--map", default="etna")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="bench_stacked_") as tmp:
        tmp = Path(tmp)
        warm = configs(args.map, 2, 8, 5)
        train(warm[0], tmp / "warm-solo", progress=False)
        train_stacked(warm, tmp / "warm-stacked")

        plan = configs(args.map, args.seeds, args.episodes, args.max_steps)
        start = time.perf_counter()
        solo = train(plan[0], tmp / "solo", progress=False)
        solo_s = time.perf_counter() - start
        start = time.perf_counter()
        stacked = train_stacked(plan, tmp / "stacked")
        stacked_s = time.perf_counter() - start

        solo_moves, solo_steps = totals(solo.path)
        stacked_totals = [totals(run.path) for run in stacked]
        moves, steps = sum(m for m, _ in stacked_totals), sum(g for _, g in stacked_totals)
        identical = same_run(stacked[0].path, solo.path)
        done = json.loads((stacked[0].path / "done.json").read_text())
        obs_shape = tuple(plan[0].make_env().observation_space.shape)
    solo_ms, stacked_ms = gradient_step_ms(args.seeds, obs_shape)

    print(f"patrol preset on {args.map}: {args.episodes} episodes x {args.max_steps} moves, 8 envs a run, "
          f"torch threads {args.threads}; {platform.processor() or platform.machine()}, torch {torch.__version__}")
    print(f"{'training':<18} | {'runs':>4} | {'seconds':>8} | {'moves/s':>8} | {'gradient steps/s':>16}")
    print(f"{'solo (seed 0)':<18} | {1:>4} | {solo_s:>8.1f} | {solo_moves / solo_s:>8.0f} | {solo_steps / solo_s:>16.0f}")
    print(f"{'stacked':<18} | {args.seeds:>4} | {stacked_s:>8.1f} | {moves / stacked_s:>8.0f} | {steps / stacked_s:>16.0f}")
    ratio = stacked_s / solo_s
    print(f"\nstacked / solo time: {ratio:.2f} for {args.seeds} seeds "
          f"({args.seeds / ratio:.2f} seeds in the time of one; the goal, 5 seeds in at most 2x: "
          f"{'met' if args.seeds >= 5 and ratio <= 2 else 'not met' if args.seeds >= 5 else 'n/a, K < 5'})")
    print(f"gradient step alone, {args.seeds} networks: {solo_ms:.1f} ms one after the other, "
          f"{stacked_ms:.1f} ms stacked ({solo_ms / stacked_ms:.2f}x)")
    flops = step_flops(obs_shape)
    solo_rate, stacked_rate = solo_steps * flops / solo_s, steps * flops / stacked_s
    floor = steps * flops / max(solo_rate, stacked_rate) / solo_s
    print(f"compute: {flops / 1e6:.0f} MFLOP a gradient step (torch.utils.flop_counter); the gradient steps ran "
          f"{solo_rate / 1e9:.1f} GFLOP/s solo, {stacked_rate / 1e9:.1f} GFLOP/s stacked. At the faster of the "
          f"two, the {args.seeds} seeds' gradient steps alone take {floor:.2f}x the solo run's time: "
          f"{'below' if floor <= 2 else 'above'} the goal's 2x")
    print(f"stacked seed 0 identical to the solo seed 0: {'yes' if identical else 'NO'} "
          f"(done.json stacked_with: {len(done.get('stacked_with', []))} runs)")
    print("command: python benchmarks/bench_stacked.py " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
