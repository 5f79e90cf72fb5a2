"""Test protocols (issue 18): the strict greedy test and the thesis' epsilon-greedy one."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv
from etnapatrol.problem.dynamics import ACTION_DELTAS
from etnapatrol.measures.evaluation import PROTOCOLS, TestProtocol, evaluate_policy, get_protocol


class _FirstLegal:
    """A deterministic policy with both interfaces (``act`` and a batched ``predict``): the
    first legal move in the action order, so its greedy flight is known and loops."""

    name = "first-legal"

    def __init__(self, training_epsilon=None):
        if training_epsilon is not None:
            self.training_epsilon = training_epsilon

    def reset(self, env=None):
        pass

    def act(self, obs, env, action_mask=None):
        return int(np.argmax(env.action_masks()))

    def predict(self, obs, deterministic=True, action_mask=None):
        # obs is the position observation (row, col); legal = the next cell is flyable
        obs = np.atleast_2d(np.asarray(obs))
        grid = self.grid
        rows, cols = np.rint(obs[:, 0] * (grid.shape[0] - 1)).astype(int), np.rint(obs[:, 1] * (grid.shape[1] - 1)).astype(int)
        out = np.zeros(len(obs), dtype=np.int64)
        for k, (r, c) in enumerate(zip(rows, cols)):
            for a, (dr, dc) in enumerate(ACTION_DELTAS):
                rr, cc = r + dr, c + dc
                if 0 <= rr < grid.shape[0] and 0 <= cc < grid.shape[1] and grid[rr, cc]:
                    out[k] = a
                    break
        return out, None


@pytest.fixture(scope="module")
def env():
    return PatrolEnv(map="etna", obs="position", max_steps=40)


def _sequential_only(policy):
    class Seq:
        name = policy.name
        reset = policy.reset
        act = policy.act
    seq = Seq()
    if hasattr(policy, "training_epsilon"):
        seq.training_epsilon = policy.training_epsilon
    return seq


def test_the_named_protocols():
    assert PROTOCOLS["greedy"].epsilon == 0.0
    assert PROTOCOLS["thesis"].epsilon is None  # the policy's own final training epsilon
    assert get_protocol("thesis", epsilon=0.1).epsilon == 0.1
    assert get_protocol("thesis", epsilon=0.1).name == "thesis@eps0.1"
    assert get_protocol("greedy", start="takeoff").start == "takeoff"
    with pytest.raises(ValueError, match="unknown test protocol 'strict'"):
        get_protocol("strict")
    with pytest.raises(ValueError, match=r"epsilon=1.5: use a probability"):
        TestProtocol("x", epsilon=1.5)
    with pytest.raises(ValueError, match="start='home'"):
        get_protocol("greedy", start="home")


def test_greedy_protocol_is_the_plain_evaluation(env):
    from etnapatrol.classical import make_baseline

    plain = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=4)
    named = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=4, protocol="greedy")
    zero = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=4, epsilon=0.0)
    for k in plain.metrics:
        np.testing.assert_array_equal(plain.metrics[k], named.metrics[k])
        np.testing.assert_array_equal(plain.metrics[k], zero.metrics[k])
    assert named.extra == {"protocol": "greedy", "epsilon": 0.0, "start": "random"}


def test_epsilon_moves_are_the_same_batched_and_one_by_one(env):
    policy = _FirstLegal()
    policy.grid = env.patrol_map.grid
    batched = evaluate_policy(policy, env, n_episodes=4, seed=2, epsilon=0.3, batched=True)
    sequential = evaluate_policy(_sequential_only(policy), env, n_episodes=4, seed=2, epsilon=0.3, batched=False)
    np.testing.assert_array_equal(batched.paths, sequential.paths)
    for k in batched.metrics:
        np.testing.assert_array_equal(batched.metrics[k], sequential.metrics[k])
    greedy = evaluate_policy(policy, env, n_episodes=4, seed=2)
    assert not np.array_equal(batched.paths, greedy.paths)  # the coins changed the flight


def test_epsilon_one_is_the_same_random_walk_for_any_policy(env):
    from etnapatrol.classical import make_baseline

    a = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=1, epsilon=1.0)
    b = evaluate_policy(make_baseline("lawnmower"), env, n_episodes=3, seed=1, epsilon=1.0)
    np.testing.assert_array_equal(a.paths, b.paths)
    # every move uniform over the 8, legal or not (the thesis' take_action): some are illegal
    assert a.metrics["illegal_moves"].sum() > 0
    rate = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=1, epsilon=0.25)
    assert 0 < rate.metrics["illegal_moves"].sum() < a.metrics["illegal_moves"].sum()


def test_thesis_protocol_tests_at_the_policys_training_epsilon(env):
    trained = _FirstLegal(training_epsilon=0.2)
    trained.grid = env.patrol_map.grid
    thesis = evaluate_policy(trained, env, n_episodes=3, seed=0, protocol="thesis")
    explicit = evaluate_policy(trained, env, n_episodes=3, seed=0, epsilon=0.2)
    np.testing.assert_array_equal(thesis.paths, explicit.paths)
    assert thesis.extra["protocol"] == "thesis" and thesis.extra["epsilon"] == 0.2
    untrained = _FirstLegal()
    with pytest.raises(ValueError, match=r"final training epsilon.*--epsilon E"):
        evaluate_policy(untrained, env, n_episodes=1, protocol="thesis")


def test_takeoff_start_reading(env):
    from etnapatrol.classical import make_baseline

    res = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=0, start="takeoff")
    takeoff = tuple(env.patrol_map.takeoff)
    assert all(tuple(p) == takeoff for p in res.paths[:, 0])
    assert res.extra["start"] == "takeoff"
    random = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=0)
    assert len({tuple(p) for p in random.paths[:, 0]}) > 1


# ------------------------------------------------------------------ intervals over seeds, trends


def test_seed_interval_stays_within_the_metrics_range():
    from etnapatrol.measures.evaluation import seed_interval

    kappas = np.array([0.0, 0.01, 0.02, 0.15, 0.2])  # a t interval of these goes below 0
    low, high = seed_interval(kappas)
    assert kappas.min() <= low < kappas.mean() < high <= kappas.max()
    assert seed_interval([0.3]) == (0.3, 0.3)
    assert seed_interval([0.4, 0.4, 0.4]) == (0.4, 0.4)


def test_difference_interval_and_verdicts():
    from etnapatrol.measures.evaluation import difference_interval, trend_verdict

    ddqn, dqn = [0.60, 0.65, 0.62, 0.70, 0.66], [0.40, 0.42, 0.45, 0.38, 0.41]
    diff, low, high = difference_interval(ddqn, dqn)
    assert diff == pytest.approx(np.mean(ddqn) - np.mean(dqn))
    assert 0 < low < diff < high
    assert trend_verdict(low, high, +1) == "reproduced"
    assert trend_verdict(low, high, -1) == "contradicted"
    diff, low, high = difference_interval([0.5, 0.6, 0.4], [0.45, 0.55, 0.5])
    assert low < 0 < high
    assert trend_verdict(low, high, +1) == "not distinguishable"
    # the interval is over the arms' seeds resampled independently: unequal seed counts work
    diff, low, high = difference_interval([1.0, 2.0, 3.0], [0.0, 0.0, 1.0, 1.0, 0.5])
    assert low <= diff <= high
    assert trend_verdict(-0.1, 0.2, 0) == "reproduced"  # a claim of no difference
    assert trend_verdict(0.1, 0.2, 0) == "contradicted"
    with pytest.raises(ValueError, match="expected_sign"):
        trend_verdict(0.1, 0.2, 2)


def test_paired_difference_takes_the_starts_spread_out():
    from etnapatrol.measures.evaluation import confidence_interval, paired_difference

    rng = np.random.default_rng(0)
    starts = rng.normal(125.0, 5.0, size=20)  # the start cells' spread: far larger than the change
    control = starts
    runs = [starts - 0.5 + rng.normal(0, 0.1, size=20) for _ in range(5)]  # 0.5 lower from every start
    diff, low, high = paired_difference(runs, control)
    assert diff == pytest.approx(np.mean([r.mean() for r in runs]) - control.mean())
    assert low <= diff <= high < 0  # paired: the change reads as one
    run_low, run_high = confidence_interval(runs[0])
    control_low, control_high = confidence_interval(control)
    assert run_low < control_high and control_low < run_high  # unpaired, the starts' spread hides it
    one, low1, high1 = paired_difference(runs[:1], control)  # one seed: over its episodes
    assert low1 <= one <= high1 < 0
    assert paired_difference([control], control) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="20 episodes"):
        paired_difference([control[:10]], control)
    with pytest.raises(ValueError, match="one or more runs"):
        paired_difference([], control)


def _result(kappas, t_effs):
    from etnapatrol.measures.evaluation import EvaluationResult

    n = len(kappas)
    return EvaluationResult(policy="x", seed=0, masked=False,
                            metrics={"kappa": np.asarray(kappas, float), "t_eff": np.asarray(t_effs, float)},
                            visit_counts=np.zeros((n, 1, 1)), final_interest=np.zeros((n, 1, 1)),
                            paths=np.zeros((n, 2, 2)))


def test_claim_rows_read_the_seeds_as_the_thesis_read_its_tests():
    from etnapatrol.study.experiments import EXPERIMENTS
    from etnapatrol.study.trends import THESIS_CLAIMS, TRENDS, claim_rows, trend_rows

    for c in THESIS_CLAIMS:
        assert c.experiment in EXPERIMENTS and (c.ratio_to is None or c.ratio_to in EXPERIMENTS)
    for t in TRENDS:
        assert t.first in EXPERIMENTS and t.second in EXPERIMENTS, t
    # three seeds of the tuned arm: the best test (max kappa) and its T_eff, per seed
    tuned = [_result([0.5, 0.9, 0.7], [60, 80, 70]), _result([0.85, 0.6], [90, 50]), _result([0.95, 0.2], [85, 10])]
    rows = {r["quantity"]: r for r in claim_rows({"tuned_etna": tuned})}
    best = rows["tuned DDQN: best test kappa"]
    assert best["seed_values"] == [0.9, 0.85, 0.95] and best["n_seeds"] == 3
    assert best["mean"] == pytest.approx(0.9) and best["verdict"] == "reproduced"  # thesis 0.90 inside
    assert rows["tuned DDQN: best test T_eff"]["seed_values"] == [80, 90, 85]
    mean = rows["tuned DDQN, Etna: kappa (mean)"]
    assert mean["seed_values"] == [pytest.approx(0.7), pytest.approx(0.725), pytest.approx(0.575)]
    assert mean["verdict"] == "ours lower"  # 0.82 above the interval
    assert rows["tuned DDQN, Alps: kappa (mean)"]["verdict"] == "not measured"
    assert rows["tuned DDQN: Alps / Etna T_eff (mean)"]["verdict"] == "not measured"
    # an upper bound: position below 40%
    position = [_result([0.1, 0.2], [100, 100]), _result([0.15, 0.1], [100, 100])]
    rows = {r["quantity"]: r for r in claim_rows({"dqn_position": position})}
    assert rows["position: kappa (mean)"]["verdict"] == "reproduced"
    trends = {r["trend"]: r for r in trend_rows({"dqn_rgb": tuned, "dqn_position": position})}
    rgb = trends["RGB covers more than position"]
    assert rgb["difference"] > 0 and rgb["verdict"] == "reproduced"
    assert trends["DDQN covers more than DQN"]["verdict"] == "not measured"


def test_a_trained_agents_policy_carries_its_final_epsilon(tmp_path):
    from etnapatrol.runs.config import RunConfig
    from etnapatrol.runs.training import train

    config = RunConfig.create(map="etna", preset="ddqn", obs="position", budget="smoke", seed=0)
    run = train(config, tmp_path / "runs", progress=False)
    agent = run.load_agent("best")
    assert agent.policy("best").training_epsilon == pytest.approx(config.final_epsilon())
    assert config.final_epsilon() == pytest.approx(max(0.01, 1.0 - config.agent_config().epsilon_decay * 4))
    thesis = evaluate_policy(agent.policy("best"), run.make_env(), n_episodes=2, protocol="thesis")
    assert thesis.extra["epsilon"] == pytest.approx(config.final_epsilon())


def test_one_seed_gives_no_interval_and_no_verdict():
    from etnapatrol.measures.evaluation import difference_interval
    from etnapatrol.study.trends import claim_rows, trend_rows

    diff, low, high = difference_interval([0.5], [0.3, 0.4])
    assert diff == pytest.approx(0.15) and np.isnan(low) and np.isnan(high)
    one = [_result([0.5, 0.6], [60, 70])]
    (row,) = [r for r in trend_rows({"dqn_rgb": one, "dqn_position": one + one})
              if r["trend"] == "RGB covers more than position"]
    assert row["verdict"] == "not distinguishable (one seed: no interval)"
    rows = {r["quantity"]: r for r in claim_rows({"tuned_etna": one})}
    assert rows["tuned DDQN, Etna: kappa (mean)"]["verdict"] == "ours lower, one seed: no interval"
    assert np.isnan(rows["tuned DDQN, Etna: kappa (mean)"]["ci_low"])  # printed without a [v, v] interval


def test_classical_references_fly_each_claims_own_environment():
    from etnapatrol.classical import make_baseline
    from etnapatrol.study.experiments import EXPERIMENTS
    from etnapatrol.study.trends import THESIS_CLAIMS, claim_rows, classical_references

    claims = [c for c in THESIS_CLAIMS if c.experiment in ("dqn_position", "tuned_alps") and not c.ratio_to]
    refs = classical_references(claims, ("random", "greedy"), n_groups=2, n_episodes=3, budget="smoke")
    assert set(refs) == {"random", "greedy"} and set(refs["greedy"]) == {"dqn_position", "tuned_alps"}
    # a group is what the same baseline gives on the experiment's env with that evaluation seed
    env = EXPERIMENTS["tuned_alps"].run_config("smoke", 0).make_env(obs="position")
    assert env.patrol_map.name == "alps" and env._max_steps == 30
    again = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=1)
    np.testing.assert_array_equal(refs["greedy"]["tuned_alps"][1].metrics["kappa"], again.metrics["kappa"])
    # position's homogeneous law and the Alps' interest law are different tests of greedy
    assert not np.array_equal(refs["greedy"]["dqn_position"][0].metrics["kappa"],
                              refs["greedy"]["tuned_alps"][0].metrics["kappa"])
    # a claim reads the groups as it reads seeds: the mean of each group's statistic
    rows = {r["quantity"]: r for r in claim_rows(refs["random"], claims)}
    best = rows["tuned DDQN, Alps: best test kappa"]
    expected = np.mean([np.max(g.metrics["kappa"]) for g in refs["random"]["tuned_alps"]])
    assert best["n_seeds"] == 2 and best["mean"] == pytest.approx(expected)


def test_a_paired_difference_reads_by_where_its_interval_lies():
    from etnapatrol.measures.evaluation import difference_reading

    assert difference_reading(-0.9, -0.1) == "lower"
    assert difference_reading(0.1, 0.9) == "higher"
    assert difference_reading(-0.2, 0.3) == "no difference distinguishable"
    assert difference_reading(0.0, 0.0) == "no difference distinguishable"  # the same flights
