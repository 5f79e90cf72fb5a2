"""DQNAgent: config, targets and updates by hand, peer bugs, the learning loop's bookkeeping,
vector envs, determinism, save/load, exact resume and two known-answer learning tasks."""

import dataclasses
import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from etnapatrol.learning.agent import DQNAgent
from etnapatrol.learning.config import DQNConfig

torch.set_num_threads(1)


# ---------------------------------------------------------------------------- toy envs
class ChainEnv(gym.Env):
    """States 0..5 in a row, one-hot obs. Right: s + 1; reaching 5 pays 1 and terminates.
    Left: s - 1; at s = 0 the agent stays and earns 0.07. Random start in 0..4 (seeded through
    np_random), truncated after 20 moves. With gamma = 0.9 staying at 0 forever (0.07 / 0.1 =
    0.7) beats walking right from 0 (0.9^4 = 0.656), everywhere else right is optimal."""

    n_states, stay_reward, max_steps = 6, 0.07, 20

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 1.0, (self.n_states,), np.float32)
        self.action_space = spaces.Discrete(2)

    def _obs(self):
        obs = np.zeros(self.n_states, np.float32)
        obs[self.s] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = int(self.np_random.integers(0, self.n_states - 1)), 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        reward, terminated = 0.0, False
        if action == 1:
            self.s += 1
            if self.s == self.n_states - 1:
                reward, terminated = 1.0, True
        elif self.s == 0:
            reward = self.stay_reward
        else:
            self.s -= 1
        return self._obs(), reward, terminated, self.t >= self.max_steps, {"position": float(self.s)}


def chain_value_iteration(gamma, sweeps=500):
    """Q*(s, a) of ChainEnv for the non-terminal states 0..4 (infinite horizon: the truncation
    at 20 moves is a time limit, so the agent must bootstrap through it)."""
    n = ChainEnv.n_states
    q = np.zeros((n - 1, 2))
    for _ in range(sweeps):
        v = np.append(q.max(axis=1), 0.0)  # state 5 is terminal
        for s in range(n - 1):
            q[s, 0] = (ChainEnv.stay_reward + gamma * v[0]) if s == 0 else gamma * v[s - 1]
            q[s, 1] = 1.0 if s + 1 == n - 1 else gamma * v[s + 1]
    return q


class CounterEnv(gym.Env):
    """obs = (episode id, time step); episodes last 3..6 steps (drawn from np_random) and end
    terminated when the id is even, truncated when odd. info has a float, an int, a bool and a
    string: only the numbers must reach the callback record."""

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 1e6, (2,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.episode_id = -1

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode_id += 1
        self.t, self.length = 0, int(self.np_random.integers(3, 7))
        return np.array([self.episode_id, 0], np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t >= self.length
        info = {"kappa": self.t / 10, "illegal_moves": 2, "flag": True, "name": "x"}
        return (np.array([self.episode_id, self.t], np.float32), float(action) - 1.0,
                end and self.episode_id % 2 == 0, end and self.episode_id % 2 == 1, info)


class RingEnv(gym.Env):
    """A walk on a ring of 5 cells, one-hot obs, random start from np_random, reward 1 for
    stepping clockwise from cell 0, always 6 moves: the env's only state between episodes is its
    RNG, and sub-envs of a vector env all end together."""

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 1.0, (5,), np.float32)
        self.action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = int(self.np_random.integers(5)), 0
        return np.eye(5, dtype=np.float32)[self.s], {}

    def step(self, action):
        reward = float(action == 1 and self.s == 0)
        self.s, self.t = (self.s + (1 if action == 1 else -1)) % 5, self.t + 1
        return np.eye(5, dtype=np.float32)[self.s], reward, False, self.t >= 6, {}


def small(**overrides):
    values = dict(network_size=0.1, batch_size=8, memory_size=200, epsilon_decay=0.1)
    values.update(overrides)
    return DQNConfig.preset("ddqn", **values)


def weights(net):
    return [p.detach().clone() for p in net.state_dict().values()]


def same(a, b):
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


# ---------------------------------------------------------------------------- config
def test_defaults_follow_table_4_2_and_ddqn_preset():
    cfg = DQNConfig()
    assert (cfg.memory_size, cfg.batch_size, cfg.learning_rate, cfg.epsilon_decay, cfg.gamma) == \
        (1000, 256, 1e-3, 7e-4, 0.99)
    assert (cfg.epsilon_start, cfg.epsilon_floor, cfg.replay_ratio, cfg.learning_starts) == (1.0, 0.01, 1.0, None)
    assert cfg == DQNConfig.preset("ddqn")


def test_every_config_field_has_a_docstring():
    import ast
    import inspect

    body = ast.parse(inspect.getsource(DQNConfig)).body[0].body
    documented = {node.target.id for node, after in zip(body, body[1:])
                  if isinstance(node, ast.AnnAssign) and isinstance(after, ast.Expr)
                  and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)}
    assert documented == {f.name for f in dataclasses.fields(DQNConfig)}


def test_presets():
    dqn = DQNConfig.preset("dqn")
    assert (dqn.target, dqn.target_update, dqn.target_update_every, dqn.target_update_per) == \
        ("max", "hard", 100, "episode")
    ddqn = DQNConfig.preset("ddqn")
    assert (ddqn.target, ddqn.target_update, ddqn.tau, ddqn.target_update_every) == ("double", "soft", 0.125, 1)
    tuned = DQNConfig.preset("tuned")
    assert (tuned.batch_size, tuned.learning_rate, tuned.epsilon_decay, tuned.memory_size) == (32, 1e-4, 2e-3, 1000)
    assert tuned.target == "double" and tuned.target_update == "soft"
    assert DQNConfig.preset("dqn", batch_size=32).batch_size == 32
    assert DQNConfig.from_dict(tuned.to_dict()) == tuned


def test_unknown_preset_or_field():
    with pytest.raises(ValueError, match="unknown preset 'ddpg'"):
        DQNConfig.preset("ddpg")
    with pytest.raises(ValueError, match="learnig_rate"):
        DQNConfig.preset("dqn", learnig_rate=1e-3)


@pytest.mark.parametrize("overrides, words", [
    (dict(learning_rate=-1e-3), "learning_rate"),
    (dict(batch_size=2000), "batch_size=2000 is impossible: a batch cannot be larger than the replay memory"),
    (dict(tau=0.0), "tau"),
    (dict(gamma=1.5), "gamma"),
    (dict(target="triple"), "target='triple' is unknown"),
    (dict(network_size=3.0), "Table 5.1"),
    (dict(learning_starts=10), "learning_starts"),
    (dict(replay_ratio=0), "replay_ratio"),
    (dict(n_step=0), "n_step"),
    (dict(learning_rate_final=-1.0, learning_rate_decay_steps=10), "learning_rate_final"),
    (dict(learning_rate_final=0.0), "learning_rate_decay_steps"),
])
def test_impossible_values_raise_naming_the_field(overrides, words):
    with pytest.raises(ValueError, match=words):
        DQNConfig.preset("ddqn", **overrides).validate()


def test_validation_happens_before_any_training():
    env = ChainEnv()
    with pytest.raises(ValueError, match="network='conv' takes image"):
        DQNAgent(env, small(network="conv"))
    with pytest.raises(ValueError, match="learning_rate"):
        DQNAgent(env, small(learning_rate=-1.0))
    assert not hasattr(env, "s")  # never reset, never stepped


def test_epsilon_decays_linearly_per_episode_to_the_floor():
    agent = DQNAgent(ChainEnv(), DQNConfig(network_size=0.1))
    for episode, expected in [(0, 1.0), (1, 1 - 7e-4), (1000, 0.3), (1414, 0.0102), (1415, 0.01), (5000, 0.01)]:
        agent.episode = episode
        assert agent.epsilon == pytest.approx(expected)


# ---------------------------------------------------------------------------- targets
class TableQ(nn.Module):
    """Q(s) = one_hot(s) @ table: a hand-set Q-function."""

    def __init__(self, table):
        super().__init__()
        self.table = nn.Parameter(torch.tensor(table, dtype=torch.float32))

    def forward(self, obs):
        return obs @ self.table


def _agent_with_tables(target, online_table, target_table):
    space = spaces.Box(0, 1, (3,), np.float32)
    agent = DQNAgent(None, small(target=target), observation_space=space,
                     action_space=spaces.Discrete(2))
    agent.q_net, agent.target_net = TableQ(online_table), TableQ(target_table)
    return agent


ONLINE = [[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]  # online argmax per next state: 0, 1, 0
TARGET = [[2.0, 5.0], [7.0, 3.0], [4.0, 4.0]]
NEXT = torch.eye(3)
REWARDS = torch.tensor([1.0, 0.0, -1.0])
DISCOUNTS = torch.tensor([0.9, 0.9, 0.0])  # the last transition terminated


def test_max_target_by_hand():
    agent = _agent_with_tables("max", ONLINE, TARGET)
    y = agent._td_target(REWARDS, NEXT, DISCOUNTS)
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 5, 0 + 0.9 * 7, -1.0]))  # eq. 3.13


def test_double_target_by_hand_uses_each_samples_own_argmax():
    agent = _agent_with_tables("double", ONLINE, TARGET)
    y = agent._td_target(REWARDS, NEXT, DISCOUNTS)
    # eq. 3.17: a* = argmax_a Q_online(s', a) per sample = (0, 1, 0), evaluated by the target
    assert torch.allclose(y, torch.tensor([1 + 0.9 * 2, 0 + 0.9 * 3, -1.0]))
    # peer bug: the first sample's argmax (0) for the whole batch would give 0 + 0.9 * 7
    assert not torch.isclose(y[1], torch.tensor(0.9 * 7))


# ---------------------------------------------------------------------------- target updates
def test_soft_update_moves_target_towards_online():
    agent = DQNAgent(ChainEnv(), small(tau=0.25))
    with torch.no_grad():
        for p in agent.q_net.parameters():
            p.fill_(2.0)
        for p in agent.target_net.parameters():
            p.fill_(-2.0)
    agent._update_target()
    # peer bug: zipping the target with itself leaves it unchanged (a no-op)
    for p, q in zip(agent.target_net.parameters(), agent.q_net.parameters()):
        assert torch.allclose(p, torch.full_like(p, 0.25 * 2.0 + 0.75 * -2.0))
        assert torch.all(q == 2.0)


def test_hard_copy_every_c_episodes():
    agent = DQNAgent(CounterEnv(), small(target="max", target_update="hard", target_update_every=3,
                                         batch_size=2))
    initial = weights(agent.target_net)
    seen = {}

    def callback(agent, record):
        seen[record["episode"]] = (same(weights(agent.target_net), initial),
                                   same(weights(agent.target_net), weights(agent.q_net)))

    agent.learn(7, callback=callback)
    assert agent.gradient_steps > 0
    assert seen[1] == (True, False) and seen[2] == (True, False)  # not copied before episode 3
    assert seen[3] == (False, True) and seen[6] == (False, True)  # copied at 3 and 6
    assert seen[4][1] is False and seen[7][1] is False


def test_soft_update_per_step_runs_every_n_env_steps():
    agent = DQNAgent(CounterEnv(), small(target_update="soft", target_update_per="step",
                                         target_update_every=4, tau=1.0))
    calls = []
    agent._update_target = lambda: calls.append(agent.env_steps)
    agent.learn(5)
    assert calls == list(range(4, agent.env_steps + 1, 4))


def test_linear_learning_rate_decay_by_env_steps():
    agent = DQNAgent(CounterEnv(), small(learning_rate=1e-3, learning_rate_final=2e-4,
                                         learning_rate_decay_steps=10))
    agent.learn(2)
    batch = agent.memory.sample(8, agent.rng)
    for env_steps, expected in [(0, 1e-3), (5, 6e-4), (10, 2e-4), (50, 2e-4)]:
        agent.env_steps = env_steps
        agent._train_on_batch(batch)
        assert agent.optimizer.param_groups[0]["lr"] == pytest.approx(expected)
    assert DQNAgent(CounterEnv(), small()).optimizer.param_groups[0]["lr"] == 1e-3  # constant


# ---------------------------------------------------------------------------- the loop
@pytest.mark.parametrize("ratio", [1.0, 2.0, 0.5])
def test_gradient_steps_once_memory_holds_a_batch(ratio):
    agent = DQNAgent(CounterEnv(), small(batch_size=8, replay_ratio=ratio)).learn(6)
    first = 8  # the memory holds a batch after the 8th transition
    assert agent.gradient_steps == int(ratio * (agent.env_steps - first + 1))


def test_bootstrap_through_truncation_not_termination():
    agent = DQNAgent(CounterEnv(), small(gamma=0.9)).learn(6)
    m = agent.memory
    episode, t_next, discounts = m.obs[:m.size, 0], m.next_obs[:m.size, 1], m.discounts[:m.size]
    last = np.array([t_next[i] == t_next[episode == episode[i]].max() for i in range(m.size)])
    even = episode % 2 == 0  # CounterEnv: even episodes terminate, odd ones are truncated
    assert last.sum() == 6 and (last & even).any() and (last & ~even).any()
    assert np.all(discounts[last & even] == 0.0)  # terminated: no bootstrap
    assert np.allclose(discounts[last & ~even], 0.9)  # truncated: bootstrap
    assert np.allclose(discounts[~last], 0.9)


def test_truncation_ends_the_return_when_asked():
    """bootstrap_truncation=False (an observation that carries the time left): no bootstrap at
    the battery limit either."""
    agent = DQNAgent(CounterEnv(), small(gamma=0.9, bootstrap_truncation=False)).learn(6)
    m = agent.memory
    episode, t_next, discounts = m.obs[:m.size, 0], m.next_obs[:m.size, 1], m.discounts[:m.size]
    last = np.array([t_next[i] == t_next[episode == episode[i]].max() for i in range(m.size)])
    assert np.all(discounts[last] == 0.0) and np.allclose(discounts[~last], 0.9)


def test_mirrors_store_each_transition_with_its_mirror_images():
    from etnapatrol import PatrolEnv, PatrolMap
    from etnapatrol.problem.dynamics import MIRRORS

    grid = np.ones((3, 4), bool)
    env = PatrolEnv(map=PatrolMap.from_arrays(grid, np.arange(12).reshape(3, 4) * 20.0), obs="ego", max_steps=5)
    agent = DQNAgent(env, small(augment="mirrors", network="conv", conv_padding=2), seed=0).learn(1)
    m = agent.memory
    assert m.size == 4 * agent.env_steps == 20
    # rows come in groups of four: as flown, then each mirror image with its move mirrored
    for k, (axes, permutation) in enumerate(MIRRORS, start=1):
        np.testing.assert_array_equal(m.obs[k], np.flip(m.obs[0], axes))
        np.testing.assert_array_equal(m.next_obs[k], np.flip(m.next_obs[0], axes))
        assert m.actions[k] == permutation[m.actions[0]] and m.rewards[k] == m.rewards[0]
    with pytest.raises(ValueError, match="augment"):
        DQNAgent(CounterEnv(), small(augment="mirrors"))


@pytest.mark.parametrize("vector", [False, True])
def test_mask_illegal_picks_only_legal_greedy_moves_in_training_and_evaluation(vector):
    """mask_illegal: the greedy choice is the best legal move, in training (epsilon 0 here) and
    in every evaluation; the same untrained network without it asks for illegal moves."""
    from etnapatrol import PatrolEnv, PatrolMap, PatrolVectorEnv
    from etnapatrol.measures.evaluation import evaluate_policy

    grid = np.ones((4, 5), bool)
    grid[1, 1:4] = False  # a wall in the middle: many moves off the area
    patrol_map = PatrolMap.from_arrays(grid, np.where(grid, 200.0, 0.0))

    def make():
        kwargs = dict(map=patrol_map, obs="ego", max_steps=12)
        return PatrolVectorEnv(2, **kwargs) if vector else PatrolEnv(**kwargs)

    def illegal_in_training(mask):
        cfg = small(network="conv", mask_illegal=mask, epsilon_start=0.0, epsilon_floor=0.0,
                    learning_starts=200)  # no gradient step: the untrained network throughout
        agent = DQNAgent(make(), cfg, seed=3)
        records = []
        agent.learn(6, callback=lambda a, record: records.append(record))
        return agent, sum(r["illegal_moves"] for r in records)

    masked_agent, masked_illegal = illegal_in_training(True)
    _, plain_illegal = illegal_in_training(False)
    assert masked_illegal == 0 and plain_illegal > 0
    env = PatrolEnv(map=patrol_map, obs="ego", max_steps=12)
    for policy in (masked_agent, masked_agent.policy("last")):
        assert policy.masks_illegal
        result = evaluate_policy(policy, env, n_episodes=4, seed=0)
        assert result.masked and result.metrics["illegal_moves"].sum() == 0
        obs, _ = env.reset(seed=1)
        for _ in range(12):  # act() reads the env's mask when none is given
            assert env.action_masks()[policy.act(obs, env)]
            obs, *_ = env.step(policy.act(obs, env))
    with pytest.raises(ValueError, match="action_masks"):
        DQNAgent(CounterEnv(), small(mask_illegal=True))


def test_evaluation_selected_weights_are_the_best_evaluation(tmp_path):
    """keep_best="evaluation": the kept weights are those of the best periodic greedy evaluation
    on held-out starts (evaluations.csv), not those of the best training episode."""
    import csv

    from etnapatrol import PatrolMap
    from etnapatrol.measures.evaluation import evaluate_policy
    from etnapatrol.runs.budgets import Budget
    from etnapatrol.runs.config import RunConfig
    from etnapatrol.runs.training import EVAL_SEED, train

    grid = np.ones((4, 4), bool)
    m = PatrolMap.from_arrays(grid, np.arange(16).reshape(4, 4) * 15.0 + 15, name="square")
    config = RunConfig(env={"map": m, "obs": "position"}, budget=Budget("custom", 6, 20),
                       agent=DQNConfig(**{**dataclasses.asdict(small(network="mlp")), "keep_best": "evaluation",
                                          "eval_every": 2, "eval_episodes": 3, "eval_metric": "kappa"}))
    run = train(config, tmp_path, progress=False)
    rows = list(csv.DictReader(open(run.path / "evaluations.csv")))
    assert [int(r["episode"]) for r in rows] == [2, 4, 6]
    assert {r["metric"] for r in rows} == {"kappa"}
    scores = [float(r["value"]) for r in rows]
    kept = [int(r["kept"]) for r in rows]
    assert kept[0] == 1 and all(k == (s > max(scores[:i], default=-1)) for i, (s, k) in enumerate(zip(scores, kept)))
    agent = run.load_agent("best", env=run.make_env())
    assert agent.best_reward == pytest.approx(max(scores), abs=1e-8)
    again = evaluate_policy(agent.policy("best"), run.make_env(), n_episodes=3, seed=EVAL_SEED)
    assert again.metrics["kappa"].mean() == pytest.approx(max(scores), abs=1e-6)


def test_learn_returns_self_and_records_every_episode():
    records = []
    agent = DQNAgent(CounterEnv(), small())
    assert agent.learn(4, callback=lambda a, r: records.append(r)) is agent
    assert [r["episode"] for r in records] == [1, 2, 3, 4] and agent.episode == 4
    for key in ("episode", "reward", "loss", "epsilon", "steps", "env_steps_total", "wall_time",
                "sps", "kappa", "illegal_moves"):
        assert key in records[-1]
    assert "flag" not in records[-1] and "name" not in records[-1]
    assert records[0]["epsilon"] == 1.0 and records[1]["epsilon"] == pytest.approx(0.9)
    assert sum(r["steps"] for r in records) == agent.env_steps == records[-1]["env_steps_total"]
    assert records[-1]["kappa"] == pytest.approx(records[-1]["steps"] / 10)
    assert np.isnan(records[0]["loss"]) or records[0]["loss"] >= 0
    assert records[-1]["loss"] >= 0


def test_callback_returning_false_stops():
    agent = DQNAgent(CounterEnv(), small()).learn(10, callback=lambda a, r: r["episode"] < 2)
    assert agent.episode == 2


def test_best_episode_weights_are_kept():
    snapshots = {}

    def callback(agent, record):
        snapshots[record["episode"]] = (record["reward"], weights(agent.q_net))

    agent = DQNAgent(CounterEnv(), small()).learn(8, callback=callback)
    best = max(snapshots, key=lambda k: (snapshots[k][0], -k))  # first episode with the max reward
    assert agent.best_reward == snapshots[best][0] and agent.best_episode == best
    assert same(weights(agent.policy("best").network), snapshots[best][1])
    assert same(weights(agent.policy("last").network), weights(agent.q_net))


@pytest.mark.parametrize("mode", [gym.vector.AutoresetMode.NEXT_STEP, gym.vector.AutoresetMode.SAME_STEP])
def test_vector_env_never_stores_autoreset_transitions(mode):
    envs = gym.vector.SyncVectorEnv([CounterEnv for _ in range(3)], autoreset_mode=mode)
    records = []
    agent = DQNAgent(envs, small()).learn(9, callback=lambda a, r: records.append(r))
    m = agent.memory
    # every stored transition stays in its episode and advances time by one step
    assert np.array_equal(m.next_obs[:m.size, 0], m.obs[:m.size, 0])
    assert np.array_equal(m.next_obs[:m.size, 1], m.obs[:m.size, 1] + 1)
    assert agent.episode >= 9 and len(records) == agent.episode  # episodes ending together all count
    assert agent.env_steps == m.size  # no transition left out but the auto-reset ones
    assert all(3 <= r["steps"] <= 6 for r in records)


# ---------------------------------------------------------------------------- acting
def test_predict_single_batch_and_mask():
    agent = DQNAgent(ChainEnv(), small())
    obs = np.eye(6, dtype=np.float32)
    action, state = agent.predict(obs[0])
    assert state is None and np.ndim(action) == 0
    actions, _ = agent.predict(obs)
    assert actions.shape == (6,)
    assert np.array_equal(actions, agent.q_values(obs).argmax(axis=1))
    forced, _ = agent.predict(obs, action_mask=np.array([False, True]))
    assert np.all(forced == 1)
    assert agent.act(obs[0], None, action_mask=np.array([True, False])) == 0
    assert agent.name == "ddqn" and DQNAgent(ChainEnv(), small(target="max")).name == "dqn"
    with pytest.raises(ValueError, match="no action"):
        agent.predict(obs[0], action_mask=np.array([False, False]))
    with pytest.raises(ValueError, match="observation shape"):
        agent.predict(np.zeros(5))


def test_stochastic_predict_explores_within_the_mask_without_touching_training_rng():
    agent = DQNAgent(CounterEnv(), small())  # episode 0: epsilon = 1, every action random
    before = agent.rng.bit_generator.state
    obs = np.zeros((300, 2), np.float32)
    actions, _ = agent.predict(obs, deterministic=False)
    assert set(actions.tolist()) == {0, 1, 2}
    masked, _ = agent.predict(obs, deterministic=False, action_mask=np.array([True, False, True]))
    assert set(masked.tolist()) == {0, 2}
    assert agent.rng.bit_generator.state == before


# ---------------------------------------------------------------------------- reproducibility
def test_same_seed_same_weights_other_seed_other_weights():
    a = DQNAgent(ChainEnv(), small(), seed=4).learn(5)
    b = DQNAgent(ChainEnv(), small(), seed=4).learn(5)
    c = DQNAgent(ChainEnv(), small(), seed=5).learn(5)
    assert same(weights(a.q_net), weights(b.q_net))
    assert not same(weights(a.q_net), weights(c.q_net))


def _roundtrip(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("overrides", [{}, dict(n_step=3, prioritized=True, dueling=True, target="max"),
                                       # checkpointed with target values in the cache
                                       dict(target_update="hard", target_update_every=2)])
def test_resume_from_checkpoint_is_bit_identical(overrides):
    cfg = small(**overrides)
    straight = DQNAgent(ChainEnv(), cfg, seed=3).learn(6)
    first = DQNAgent(ChainEnv(), cfg, seed=3).learn(3)
    state = _roundtrip(first.checkpoint_state())
    resumed = DQNAgent(ChainEnv(), cfg, seed=3).restore_checkpoint(state).learn(3)
    for net in ("q_net", "target_net"):
        assert same(weights(getattr(straight, net)), weights(getattr(resumed, net)))
    assert same(weights(straight.policy("best").network), weights(resumed.policy("best").network))
    assert (straight.episode, straight.env_steps, straight.gradient_steps, straight.best_reward) == \
        (resumed.episode, resumed.env_steps, resumed.gradient_steps, resumed.best_reward)
    assert np.array_equal(straight.memory.obs, resumed.memory.obs)
    assert straight.rng.bit_generator.state == resumed.rng.bit_generator.state
    sa, sb = straight.optimizer.state_dict()["state"], resumed.optimizer.state_dict()["state"]
    assert all(torch.equal(sa[k]["exp_avg_sq"], sb[k]["exp_avg_sq"]) for k in sa)


def test_vector_env_resume_is_bit_identical_when_all_episodes_end_together():
    def envs():
        return gym.vector.SyncVectorEnv([RingEnv for _ in range(3)])

    states = {}

    def keep(agent, record):
        if agent.episode == 6:
            states["6"] = _roundtrip(agent.checkpoint_state())

    straight = DQNAgent(envs(), small(), seed=3).learn(12, callback=keep)
    resumed = DQNAgent(envs(), small(), seed=3).restore_checkpoint(states["6"]).learn(6)
    assert straight.episode == resumed.episode == 12
    assert same(weights(straight.q_net), weights(resumed.q_net))
    assert np.array_equal(straight.memory.obs, resumed.memory.obs)


def _patrol_env_maker(obs, vector):
    from etnapatrol.problem.env import PatrolEnv, PatrolVectorEnv
    from etnapatrol.problem.maps import PatrolMap

    interest = np.arange(42, dtype=float).reshape(6, 7) * 6.0  # many levels of interest
    grid = PatrolMap.from_arrays(np.ones((6, 7), bool), interest, name="open-6x7")

    def make():
        if vector:
            return PatrolVectorEnv(3, map=grid, obs=obs, max_steps=10)
        return PatrolEnv(map=grid, obs=obs, max_steps=10)

    return make


def test_palette_replay_learns_exactly_as_float32_replay(monkeypatch):
    """The ego view's replay in palette codes trains, on a fixed seed, to the weights and losses
    of the same run with the float32 replay of before (the codec is lossless)."""
    import etnapatrol.learning.replay as replay
    from etnapatrol.learning.replay import PaletteCodec, RawCodec

    make = _patrol_env_maker("ego", vector=True)
    cfg = DQNConfig.preset("patrol", network_size=0.1, batch_size=8, memory_size=300, learning_starts=20,
                           target_update_every=20)
    losses = {}

    def run(name):
        records = []
        agent = DQNAgent(make(), cfg, seed=4).learn(12, callback=lambda agent, record: records.append(record))
        losses[name] = [(r["loss"], r["reward"]) for r in records]
        return agent

    palette = run("palette")
    monkeypatch.setattr(replay, "observation_codec", lambda shape, dtype: RawCodec(tuple(shape), np.float32))
    raw = run("float32")
    assert isinstance(palette.memory.codec, PaletteCodec) and isinstance(raw.memory.codec, RawCodec)
    assert palette.gradient_steps == raw.gradient_steps > 100
    assert losses["palette"] == losses["float32"]
    for net in ("q_net", "target_net"):
        assert same(weights(getattr(palette, net)), weights(getattr(raw, net)))
    slots = np.arange(len(raw.memory))
    assert np.array_equal(palette.memory.observations(slots), raw.memory.obs[:len(raw.memory)])
    assert palette.memory.obs.nbytes * 5 == raw.memory.obs.nbytes


@pytest.mark.parametrize("obs", ["rgb", "ego"])
@pytest.mark.parametrize("vector", [False, True])
def test_patrol_env_resume_is_bit_identical(vector, obs):
    make = _patrol_env_maker(obs, vector)
    cfg = DQNConfig.preset("tuned", network_size=0.1, batch_size=8, memory_size=200, epsilon_decay=0.1)
    states = {}

    def keep(agent, record):
        if agent.episode == 6:
            states["6"] = _roundtrip(agent.checkpoint_state())

    straight = DQNAgent(make(), cfg, seed=1).learn(12, callback=keep)
    resumed = DQNAgent(make(), cfg, seed=1).restore_checkpoint(states["6"]).learn(6)
    assert same(weights(straight.q_net), weights(resumed.q_net))
    slots = np.arange(len(straight.memory))
    assert np.array_equal(straight.memory.observations(slots), resumed.memory.observations(slots))


def test_save_load_round_trip(tmp_path):
    agent = DQNAgent(ChainEnv(), small(), seed=1).learn(4)
    path = agent.save(tmp_path / "agent.pt")
    raw = torch.load(path, weights_only=True)
    assert set(raw["state_dicts"]) == {"online", "target", "best"}
    assert raw["config"] == agent.config.to_dict() and raw["episode"] == 4
    loaded = DQNAgent.load(path)
    obs = np.random.default_rng(0).random((16, 6)).astype(np.float32)
    assert np.array_equal(loaded.predict(obs)[0], agent.predict(obs)[0])
    assert np.array_equal(loaded.q_values(obs), agent.q_values(obs))
    assert loaded.config == agent.config and loaded.episode == 4
    best = DQNAgent.load(path, env=ChainEnv(), weights="best")
    assert np.array_equal(best.q_values(obs), agent.policy("best").q_values(obs))
    best.learn(1)  # a loaded agent with an env trains on


def test_save_best_weights_alone(tmp_path):
    agent = DQNAgent(ChainEnv(), small(), seed=1).learn(6)
    full = agent.save(tmp_path / "agent.pt")
    slim = agent.save(tmp_path / "best.pt", weights="best")
    obs = np.random.default_rng(0).random((16, 6)).astype(np.float32)
    for which in ("last", "best"):  # either reading flies the best policy
        loaded = DQNAgent.load(slim, weights=which)
        assert np.array_equal(loaded.q_values(obs), agent.policy("best").q_values(obs))
    assert slim.stat().st_size < 0.5 * full.stat().st_size  # one copy of the weights, not three
    with pytest.raises(ValueError, match="'all' or 'best'"):
        agent.save(tmp_path / "x.pt", weights="last")


def test_load_checkpoint_file_resumes(tmp_path):
    agent = DQNAgent(ChainEnv(), small(), seed=2).learn(3)
    torch.save(agent.checkpoint_state(), tmp_path / "ckpt.pt")
    resumed = DQNAgent.load(tmp_path / "ckpt.pt", env=ChainEnv()).learn(2)
    straight = DQNAgent(ChainEnv(), small(), seed=2).learn(5)
    assert same(weights(resumed.q_net), weights(straight.q_net))


def test_load_missing_or_corrupt_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        DQNAgent.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="corrupt"):
        DQNAgent.load(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="not an etnapatrol agent file"):
        DQNAgent.load(other)


def test_learn_without_env_says_how_to_attach_one(tmp_path):
    path = DQNAgent(ChainEnv(), small()).save(tmp_path / "a.pt")
    with pytest.raises(ValueError, match="no environment"):
        DQNAgent.load(path).learn(1)


# ---------------------------------------------------------------------------- options
@pytest.mark.parametrize("overrides", [dict(bf16=True), dict(n_step=3), dict(prioritized=True),
                                       dict(dueling=True), dict(max_grad_norm=1.0, adam_fused=False)])
def test_options_train(overrides):
    records = []
    DQNAgent(CounterEnv(), small(**overrides)).learn(5, callback=lambda a, r: records.append(r))
    assert np.isfinite(records[-1]["loss"])


def test_bf16_target_copy_follows_every_target_update():
    agent = DQNAgent(CounterEnv(), small(bf16=True, tau=0.5))
    with torch.no_grad():
        for p in agent.q_net.parameters():
            p.add_(1.0)
    agent._update_target()
    for low, full in zip(agent._target_bf16.parameters(), agent.target_net.parameters()):
        assert low.dtype == torch.bfloat16 and torch.equal(low, full.to(torch.bfloat16))


# ---------------------------------------------------------------------------- known answers
def test_learns_chain_q_values_from_value_iteration():
    q_star = chain_value_iteration(0.9)
    cfg = DQNConfig.preset("ddqn", network_size=0.1, batch_size=32, memory_size=2000, gamma=0.9,
                           epsilon_decay=0.01, epsilon_floor=0.2, target_update_per="step", tau=0.05)
    agent = DQNAgent(ChainEnv(), cfg, seed=0).learn(150)
    q = agent.q_values(np.eye(6, dtype=np.float32)[:5])
    assert np.array_equal(q.argmax(axis=1), q_star.argmax(axis=1))  # stay at 0, right elsewhere
    assert np.abs(q - q_star).max() < 0.02


def test_learns_sb3_identity_env():
    from stable_baselines3.common.envs import IdentityEnv

    def make(seed):
        env = IdentityEnv(4, ep_length=100)
        env.action_space.seed(seed)  # IdentityEnv draws its states from its action space
        return gym.wrappers.TransformObservation(env, lambda s: np.eye(4, dtype=np.float32)[s],
                                                 spaces.Box(0, 1, (4,), np.float32))

    cfg = DQNConfig.preset("ddqn", network_size=0.1, batch_size=32, epsilon_decay=0.1, epsilon_floor=0.05)
    agent = DQNAgent(make(0), cfg, seed=0).learn(12)  # 1,200 steps, as SB3's test
    env = make(1)
    obs, _ = env.reset()
    total = 0.0
    for _ in range(100):
        obs, reward, _, _, _ = env.step(agent.act(obs, env))
        total += reward
    assert total >= 90
