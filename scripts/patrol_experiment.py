"""One patrol-agent experiment, as the README's "How the preset was chosen" ran them: train a
DQNAgent (the ddqn preset with the given DQNConfig fields) on a PatrolVectorEnv for 80 episodes,
then fly 20 greedy episodes with the last and the best weights, with and without the mask.

    python scripts/patrol_experiment.py tag=F network=conv network_size=0.5 batch_size=64 \
        learning_rate=5e-4 memory_size=100000 gamma=0.95 n_step=3 target_update=hard \
        target_update_per=step target_update_every=1000 epsilon_decay=0.025 epsilon_floor=0.05 \
        learning_starts=1000 augment=mirrors 'env={"obs": "ego", "reward": "relevance", "r_min": -0.5}'

Options besides the DQNConfig fields: map=etna|alps, episodes=80, num_envs=8, seed=0, env=JSON.
One torch thread; one line every 16 episodes and a JSON line of results at the end.
"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(1)
from etnapatrol import PatrolEnv, PatrolVectorEnv
from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig
from etnapatrol.measures.evaluation import evaluate_policy

args = dict(a.split("=", 1) for a in sys.argv[1:])
tag = args.pop("tag")
m = args.pop("map", "etna")
episodes = int(args.pop("episodes", 80))
num_envs = int(args.pop("num_envs", 8))
seed = int(args.pop("seed", 0))
env_kw = json.loads(args.pop("env", '{"obs": "ego", "reward": "relevance", "r_min": 0.0}'))
cfg = {}
for k, v in args.items():
    cfg[k] = json.loads(v) if v[0] in "0123456789-[{tfn" else v
config = DQNConfig.preset("ddqn", **cfg)
venv = PatrolVectorEnv(num_envs, map=m, **env_kw)
agent = DQNAgent(venv, config, seed=seed)
t0 = time.time()
log = []
def cb(agent, rec):
    log.append(rec)
    if rec["episode"] % 16 == 0:
        print(f"{tag} ep {rec['episode']} eps {rec['epsilon']:.2f} R {rec['reward']:.1f} kappa {rec['kappa']:.2f} loss {rec['loss']:.4f} grad {rec['gradient_steps_total']} t {time.time()-t0:.0f}s", flush=True)
agent.learn(episodes, callback=cb)
train_time = time.time() - t0
env = PatrolEnv(map=m, **env_kw)
out = {}
for which in ("last", "best"):
    pol = agent.policy(which)
    for masked in (False, True):
        r = evaluate_policy(pol, env, 20, seed=0, masked=masked).summary()
        out[f"{which}{'-masked' if masked else ''}"] = {k: round(r[k]["mean"], 3) for k in ("kappa", "t_eff", "weighted_idleness", "return", "illegal_moves", "reversal_share", "longest_loop")}
print(tag, f"train {train_time:.0f}s grad {agent.gradient_steps}", json.dumps(out), flush=True)
