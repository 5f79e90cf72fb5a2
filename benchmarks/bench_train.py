"""Milliseconds per environment step, *including* its gradient update, for the thesis network.

    python benchmarks/bench_train.py [--rounds 5] [--threads 2] [--skip-sb3] [--skip-naive] [--skip-autograd]
    python benchmarks/bench_train.py --learning          # also: effect of bf16 on learning
    python benchmarks/bench_train.py --learning --no-timing --workers 2 [--learning-seeds 0 1 2]

The thesis network (conv, size x1, 1,354,344 parameters) on the Etna rgb observation (3, 16, 15)
(``PatrolEnv(map="etna", obs="rgb")``; a random Box env of that shape when the Etna map is not
installed), Table 5.2 hyperparameters (memory 1000, lr 1e-4, gamma 0.99), batch 32 and 256:

- ours: ``DQNAgent`` with the ``tuned`` preset (Double DQN, soft update once per episode),
  fp32 and bf16, as it trains by default: the gradient step written out layer by layer
  (``etnapatrol.learning.fused.FusedQUpdate``) and the target values cached per replay slot between target
  updates (``TargetQCache``);
- ours, autograd: the same agent with ``fused_update=False, target_cache=False``, the step as it
  was before those two (autograd, ``torch.autocast`` in bf16): the before/after ratio in one run;
- SB3: ``stable_baselines3.DQN`` with the same network (a custom features extractor for the
  convolution, ``net_arch=[1024, 1024]``, ELU, no image normalisation), same memory, batch,
  learning rate, Adam epsilon, one gradient step per env step, no gradient clipping in effect
  (its max-target DQN does one forward pass fewer than our Double DQN);
- naive: the thesis' way in PyTorch: one forward per chosen action with autograd on, a ``deque``
  of tuples sampled with ``np.random.randint`` and stacked with ``np.array`` per field, default
  (non-fused) Adam, the soft update as a Python loop over parameters.

Every agent acts greedily with epsilon = 0.01 (a forward per step, the steady state of training)
and learns on every step. The runs are interleaved in rounds of one 300-step episode each and the
median round is reported, so that load from other processes hits all of them alike; the ratios
within one run are the result to quote on a shared machine.
"""

from __future__ import annotations

import argparse
import collections
import copy
import platform
import statistics
import sys
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.learning.networks import build_q_network, count_parameters

OBS_SHAPE = (3, 16, 15)
EPISODE_STEPS = 300
TARGETS_MS = {(32, "fp32"): 4.0, (256, "fp32"): 16.0, (32, "bf16"): 2.0, (256, "bf16"): 6.0}
ADAM_EPS = 1e-7


class RandomGridEnv(gym.Env):
    """Stand-in with the Etna rgb observation's shape: random observations and rewards."""

    def __init__(self, max_steps: int = EPISODE_STEPS):
        self.observation_space = spaces.Box(0.0, 1.0, OBS_SHAPE, np.float32)
        self.action_space = spaces.Discrete(8)
        self.max_steps = max_steps

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.random(OBS_SHAPE, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        obs = self.np_random.random(OBS_SHAPE, dtype=np.float32)
        return obs, float(self.np_random.random() - 0.5), False, self.t >= self.max_steps, {}


def make_env() -> tuple[gym.Env, str]:
    try:
        from etnapatrol.problem.env import PatrolEnv

        env = PatrolEnv(map="etna", obs="rgb", max_steps=EPISODE_STEPS)
        return env, 'PatrolEnv(map="etna", obs="rgb")'
    except Exception as error:  # no Etna map (or env) installed yet: same shapes, random content
        return RandomGridEnv(), f"RandomGridEnv{OBS_SHAPE} (PatrolEnv etna unavailable: {type(error).__name__})"


# ---------------------------------------------------------------------------- runners
class Ours:
    def __init__(self, batch_size: int, bf16: bool, autograd: bool = False):
        self.name = f"ours DDQN {'bf16' if bf16 else 'fp32'}{' autograd' if autograd else ''}"
        env, _ = make_env()
        cfg = DQNConfig.preset("tuned", batch_size=batch_size, bf16=bf16, epsilon_start=0.01,
                               epsilon_floor=0.01, adam_eps=ADAM_EPS, fused_update=not autograd,
                               target_cache=not autograd)
        self.agent = DQNAgent(env, cfg, seed=0)
        self.agent.learn(1)  # warm-up: fills the memory, learning starts within it

    def episode(self) -> float:
        start = time.perf_counter()
        self.agent.learn(1)
        return time.perf_counter() - start


class SB3:
    def __init__(self, batch_size: int):
        from stable_baselines3 import DQN
        from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

        class ThesisConv(BaseFeaturesExtractor):
            """Conv2d(3 -> 8, 5x5, stride 2) ELU Flatten: the first layer of the thesis network."""

            def __init__(self, observation_space):
                super().__init__(observation_space, features_dim=8 * 6 * 6)
                self.net = nn.Sequential(nn.Conv2d(3, 8, 5, 2), nn.ELU(), nn.Flatten())

            def forward(self, obs):
                return self.net(obs)

        self.name = "SB3 DQN fp32"
        env, _ = make_env()
        self.model = DQN("MlpPolicy", env, learning_rate=1e-4, buffer_size=1000, batch_size=batch_size,
                         learning_starts=batch_size, gamma=0.99, train_freq=1, gradient_steps=1,
                         target_update_interval=EPISODE_STEPS, tau=1.0, exploration_initial_eps=0.01,
                         exploration_final_eps=0.01, max_grad_norm=1e12, device="cpu", seed=0,
                         policy_kwargs=dict(features_extractor_class=ThesisConv, net_arch=[1024, 1024],
                                            activation_fn=nn.ELU, normalize_images=False,
                                            optimizer_kwargs=dict(eps=ADAM_EPS)))
        assert count_parameters(self.model.q_net) == 1_354_344
        self.model.learn(EPISODE_STEPS)

    def episode(self) -> float:
        start = time.perf_counter()
        self.model.learn(EPISODE_STEPS, reset_num_timesteps=False)
        return time.perf_counter() - start


class Naive:
    """The thesis' loop, written the direct way in PyTorch (Double DQN, soft update per episode)."""

    def __init__(self, batch_size: int, lr: float = 1e-4, gamma: float = 0.99, tau: float = 0.125):
        self.name = "naive (thesis way)"
        self.env, _ = make_env()
        self.batch_size, self.gamma, self.tau = batch_size, gamma, tau
        torch.manual_seed(0)
        self.model = build_q_network("conv", OBS_SHAPE, 8)
        self.target = copy.deepcopy(self.model)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=lr, eps=ADAM_EPS)
        self.memory = collections.deque(maxlen=1000)
        self.epsilon = 0.01
        self.state, _ = self.env.reset(seed=0)
        self.episode()  # warm-up

    def take_action(self, state):
        if np.random.rand() <= self.epsilon:
            return np.random.randint(8)
        q_values = self.model(torch.tensor(state[np.newaxis]))  # one forward per action, autograd on
        return int(np.argmax(q_values.detach().numpy()[0]))

    def training_step(self):
        indices = np.random.randint(len(self.memory), size=self.batch_size)
        batch = [self.memory[index] for index in indices]
        states, actions, rewards, next_states, dones = [
            np.array([experience[field] for experience in batch]) for field in range(5)]
        states, next_states = torch.tensor(states), torch.tensor(next_states)
        best = self.model(next_states).argmax(dim=1)
        next_q = self.target(next_states).detach()[torch.arange(self.batch_size), best]
        targets = torch.tensor(rewards, dtype=torch.float32) + \
            self.gamma * torch.tensor(1.0 - dones, dtype=torch.float32) * next_q
        q = self.model(states)[torch.arange(self.batch_size), torch.tensor(actions)]
        loss = F.huber_loss(q, targets.detach())
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()

    def episode(self) -> float:
        start = time.perf_counter()
        state, _ = self.env.reset()
        for _ in range(EPISODE_STEPS):
            action = self.take_action(state)
            next_state, reward, terminated, truncated, _ = self.env.step(action)
            self.memory.append((state, action, reward, next_state, terminated))
            state = next_state
            if len(self.memory) > self.batch_size:
                self.training_step()
            if terminated or truncated:
                break
        with torch.no_grad():
            for p, t in zip(self.model.parameters(), self.target.parameters()):
                t.copy_(self.tau * p + (1 - self.tau) * t)
        return time.perf_counter() - start


# ---------------------------------------------------------------------------- bf16 and learning
def learning_comparison(seeds: list[int], runs_dir: str, workers: int, eval_episodes: int = 20) -> None:
    """Effect of bf16 on learning where the study uses it: the ``quick`` budget's tuned DDQN on Etna
    (rgb, interest), as committed (bf16) and the same runs in fp32, over ``seeds``; the best
    weights of each run flown greedily over ``eval_episodes`` seeded episodes.

    The bf16 runs are the study's own ``tuned_etna`` runs (same hash: reused from ``runs_dir`` when
    ``make reproduce`` has trained them); the fp32 ones differ only by ``bf16=False``.
    """
    from etnapatrol import study
    from etnapatrol.runs.budgets import BUDGETS, Budget
    from etnapatrol.runs.config import RunConfig
    from etnapatrol.runs.executors import train_many

    quick = BUDGETS["quick"]
    fp32 = Budget(f"{quick.name}-fp32", quick.episodes, quick.max_steps,
                  agent_overrides={**dict(quick.agent_overrides), "bf16": False})
    print(f"\nbf16 effect on learning: tuned DDQN, Etna, rgb, interest; budget {quick} and the same in fp32; "
          f"seeds {seeds}; best weights, {eval_episodes} greedy episodes each; runs in {runs_dir}")
    print(f"{'precision':>9} | {'train s/run':>11} | {'best reward':>11} | {'final filtered':>14} | "
          f"{'kappa (95% CI over episodes)':>30} | {'T_eff (95% CI)':>22}")
    for label, budget in (("fp32", fp32), ("bf16", quick)):
        configs = [RunConfig.create(map="etna", preset="tuned", obs="rgb", relevance="interest",
                                    budget=budget, seed=s) for s in seeds]
        runs = train_many(configs, runs_dir, workers=workers, progress=False)
        results = study.evaluate_runs(runs, eval_episodes, label=label)
        kappa, t_eff = study.pooled_summary(results, "kappa"), study.pooled_summary(results, "t_eff")
        wall = statistics.fmean(float(r.episodes["wall_time"][-1]) for r in runs)
        best = statistics.fmean(float(np.max(r.episodes["reward"])) for r in runs)
        final = statistics.fmean(float(r.episodes["filtered_reward"][-1]) for r in runs)
        print(f"{label:>9} | {wall:>11.0f} | {best:>11.1f} | {final:>14.1f} | "
              f"{kappa['mean']:>10.3f} [{kappa['ci_low']:.3f}, {kappa['ci_high']:.3f}]     | "
              f"{t_eff['mean']:>7.1f} [{t_eff['ci_low']:.1f}, {t_eff['ci_high']:.1f}]")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved 300-step episodes per agent")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--skip-naive", action="store_true")
    parser.add_argument("--skip-autograd", action="store_true",
                        help="leave out our agent with the autograd step and no target cache")
    parser.add_argument("--learning", action="store_true",
                        help="also compare learning in fp32 and bf16 at the quick budget (trains runs)")
    parser.add_argument("--learning-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--runs-dir", default="runs", help="run cache of the --learning runs")
    parser.add_argument("--workers", type=int, default=1, help="parallel --learning runs")
    parser.add_argument("--no-timing", action="store_true", help="only the --learning comparison")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    _, env_name = make_env()

    if args.no_timing:
        args.batch_sizes = []
    results: dict[tuple[int, str], float] = {}
    for batch_size in args.batch_sizes:
        runners = [Ours(batch_size, False), Ours(batch_size, True)]
        if not args.skip_autograd:
            runners += [Ours(batch_size, False, autograd=True), Ours(batch_size, True, autograd=True)]
        if not args.skip_sb3:
            runners.append(SB3(batch_size))
        if not args.skip_naive:
            runners.append(Naive(batch_size))
        times = {r.name: [] for r in runners}
        for _ in range(args.rounds):
            for runner in runners:
                times[runner.name].append(runner.episode())
        for name, values in times.items():
            results[(batch_size, name)] = 1000 * statistics.median(values) / EPISODE_STEPS

    if args.batch_sizes:
        print_timings(args, env_name, results)
    if args.learning:
        learning_comparison(args.learning_seeds, args.runs_dir, args.workers)
    print("\ncommand: python benchmarks/bench_train.py " + " ".join(sys.argv[1:] if argv is None else argv))


def print_timings(args, env_name: str, results: dict[tuple[int, str], float]) -> None:
    print(f"\nms per environment step including its gradient update; env {env_name}; thesis conv "
          f"network x1 ({count_parameters(build_q_network('conv', OBS_SHAPE, 8)):,} parameters); "
          f"{args.threads} torch thread(s); median of {args.rounds} interleaved rounds of "
          f"{EPISODE_STEPS} steps; torch {torch.__version__}; {platform.processor() or platform.machine()}")
    names = sorted({name for _, name in results}, key=lambda n: (not n.startswith("ours"), n))
    print(f"{'agent':<24} | " + " | ".join(f"{'batch ' + str(b):>10}" for b in args.batch_sizes))
    for name in names:
        print(f"{name:<24} | " + " | ".join(f"{results.get((b, name), float('nan')):>10.2f}"
                                             for b in args.batch_sizes))
    print("\ntargets (issue 3) and ratios in this run:")
    for batch_size in args.batch_sizes:
        sb3 = results.get((batch_size, "SB3 DQN fp32"))
        naive = results.get((batch_size, "naive (thesis way)"))
        for precision in ("fp32", "bf16"):
            ours = results[(batch_size, f"ours DDQN {precision}")]
            before = results.get((batch_size, f"ours DDQN {precision} autograd"))
            target = TARGETS_MS.get((batch_size, precision))
            line = f"  batch {batch_size:>3} {precision}: {ours:6.2f} ms (target <= {target} ms: " \
                   f"{'met' if target and ours <= target else 'NOT met'})"
            if before:
                line += f"; autograd / ours = {before / ours:.2f}x"
            if sb3:
                line += f"; SB3 / ours = {sb3 / ours:.2f}x"
                if precision == "bf16" or batch_size == 32:  # where the issue asks for 1.5x
                    line += f" (>= 1.5x: {'met' if sb3 / ours >= 1.5 else 'NOT met'})"
            if naive:
                line += f"; naive / ours = {naive / ours:.2f}x"
            print(line)


if __name__ == "__main__":
    main()
