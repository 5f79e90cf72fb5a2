"""CartPole-v1: our Double DQN beside Stable-Baselines3's DQN with the RL Zoo configuration.

    python benchmarks/cartpole.py [--seeds 0 1 2] [--steps 50000] [--eval-episodes 20] [--skip-sb3]
                                  [--jobs 1]

Both train for ``--steps`` environment steps per seed (RL Zoo: 5e4) with one torch thread each
(``--jobs`` runs that many trainings side by side in processes: wall times then include the
contention), then play ``--eval-episodes`` greedy episodes on an env seeded apart from training. Printed:
mean greedy return per seed and overall, wall time per run. Target (issue 3): our mean greedy
return >= 475.

RL Zoo ``hyperparams/dqn.yml`` CartPole-v1: lr 2.3e-3, batch 64, buffer 1e5, learning_starts
1000, gamma 0.99, target_update_interval 10, train_freq 256 with gradient_steps 128,
exploration_fraction 0.16 to final_eps 0.04, net_arch [256, 256].

Ours shares what the agents share: Table 5.1's mlp at size x0.25 (256/256, ELU), batch 64,
learning_starts 1000, gamma 0.99, Adam epsilon 1e-8, gradient-norm clipping at 10 (SB3's
default). Ours differs by choice, and these choices are what made it reach 500 reliably here
(tried on seed 0 with 50k steps on the loaded 2-core machine, greedy return of the last weights
after 50k steps): the Double-DQN target (eq. 3.17), 3-step returns, a soft target update
tau = 0.005 after every env step, one gradient step per env step (the thesis' replay ratio),
learning rate 1e-3 falling linearly to 0 at the last step (``learning_rate_final``; without it
the last weights of seed 0 scored 378), memory 5e4, epsilon decayed per episode (thesis) from 1
to 0.02 in about 150 episodes. Rejected on the way: the zoo's own numbers with a hard copy every 10 or 256 env steps
and replay ratio 0.5 (greedy 37 and 148 after 50k steps: reached 500 at 40k, then collapsed),
soft tau 0.01 per step with the zoo's numbers (34), lr 5e-4 with batch 128 (115 at 50k after 500
from 30k to 40k).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import platform
import statistics
import sys
import time

import gymnasium as gym
import numpy as np
import torch

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig

RL_ZOO_CARTPOLE = dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                       learning_starts=1000, gamma=0.99, target_update_interval=10,
                       train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                       exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]))
EPSILON_EPISODES = 150

OUR_CONFIG = DQNConfig.preset(
    "ddqn", network="mlp", network_size=0.25, learning_rate=1e-3, batch_size=64,
    memory_size=50_000, learning_starts=1000, gamma=0.99, n_step=3, target_update="soft",
    tau=0.005, target_update_per="step", target_update_every=1, replay_ratio=1.0,
    epsilon_decay=(1.0 - 0.02) / EPSILON_EPISODES, epsilon_floor=0.02, adam_eps=1e-8,
    max_grad_norm=10.0, learning_rate_final=0.0)


def greedy_return(act, seed: int, episodes: int) -> float:
    env = gym.make("CartPole-v1")
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=10_000 + 100 * seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run_ours(seed: int, steps: int, episodes: int, threads: int = 1) -> tuple[float, float, float]:
    torch.set_num_threads(threads)
    start = time.perf_counter()
    config = dataclasses.replace(OUR_CONFIG, learning_rate_decay_steps=steps)
    agent = DQNAgent(gym.make("CartPole-v1"), config, seed=seed)
    agent.learn(10**9, callback=lambda a, record: a.env_steps < steps)
    wall = time.perf_counter() - start
    last = greedy_return(lambda o: agent.act(o, None), seed, episodes)
    best_policy = agent.policy("best")
    best = greedy_return(lambda o: best_policy.act(o, None), seed, episodes)
    return last, best, wall


def run_sb3(seed: int, steps: int, episodes: int, threads: int = 1) -> tuple[float, float]:
    from stable_baselines3 import DQN

    torch.set_num_threads(threads)
    start = time.perf_counter()
    model = DQN("MlpPolicy", gym.make("CartPole-v1"), seed=seed, device="cpu", verbose=0,
                **RL_ZOO_CARTPOLE)
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - start
    score = greedy_return(lambda o: int(model.predict(o, deterministic=True)[0]), seed, episodes)
    return score, wall


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--jobs", type=int, default=1, help="trainings run side by side")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    tasks = [(run_ours, seed) for seed in args.seeds]
    if not args.skip_sb3:
        tasks += [(run_sb3, seed) for seed in args.seeds]
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {(fn.__name__, seed): pool.submit(fn, seed, args.steps, args.eval_episodes, args.threads)
                   for fn, seed in tasks}
        results = {key: future.result() for key, future in futures.items()}
    rows = []
    for seed in args.seeds:
        last, best, wall = results[("run_ours", seed)]
        sb3_score, sb3_wall = results.get(("run_sb3", seed), (math_nan(), math_nan()))
        rows.append((seed, last, best, wall, sb3_score, sb3_wall))

    print()
    print(f"CartPole-v1, {args.steps} env steps per run, greedy return over {args.eval_episodes} "
          f"episodes, {args.threads} torch thread(s) per run, {args.jobs} run(s) at a time, "
          f"{platform.processor() or platform.machine()}")
    print(f"{'seed':>6} | {'ours DDQN (last)':>16} | {'ours (best ep.)':>15} | {'ours s':>7} | "
          f"{'SB3 DQN (zoo)':>13} | {'SB3 s':>6}")
    for seed, last, best, wall, sb3_score, sb3_wall in rows:
        print(f"{seed:>6} | {last:>16.1f} | {best:>15.1f} | {wall:>7.1f} | {sb3_score:>13.1f} | {sb3_wall:>6.1f}")
    mean = lambda k: statistics.fmean(r[k] for r in rows)  # noqa: E731
    print(f"{'mean':>6} | {mean(1):>16.1f} | {mean(2):>15.1f} | {mean(3):>7.1f} | {mean(4):>13.1f} | {mean(5):>6.1f}")
    verdict = "meets" if mean(1) >= 475 else "MISSES"
    print(f"\nours (last weights) {verdict} the target mean greedy return >= 475")
    print("command: python benchmarks/cartpole.py " + " ".join(sys.argv[1:] if argv is None else argv))


def math_nan() -> float:
    return float("nan")


if __name__ == "__main__":
    main()
