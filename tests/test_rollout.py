"""The idleness planner and the rollout over it (etnapatrol.classical.rollout): hand-computed
flights, the rollout's cost against a replay by hand, the metric it aims at, and bad arguments."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv
from etnapatrol.classical import make_baseline
from etnapatrol.classical.baselines import RandomLegalWalk
from etnapatrol.classical.rollout import IdlenessPlanner, MultiBaseRollout, RolloutPlanner
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.problem.metrics import path_metrics

# the five-cell corridor (R_abs0 = 10, 200, 50, 255, 100; w = R_abs0 / 255), flown from its west end
from corridor import CORRIDOR, fly


def test_idleness_planner_follows_weighted_idleness_over_distance():
    # Unvisited cells have I = 300 (the episode's length). From 0 at t=0, w I / d: cell 1 235,
    # cell 2 29, cell 3 100, cell 4 29 -> 1. From 1: cell 3 150 beats cell 2 59 -> east. From 2:
    # cell 3 300 -> 3. From 3: cell 4, the last unvisited (118). From 4 at t=4 (I = 1..4 from cell 3
    # down to 0): cell 3 1.0 -> 3. From 3 at t=5: cell 1 (I 4, d 2) 1.57 beats cell 2 (I 3) 0.59
    # -> west. From 2 at t=6: cell 1 (I 5) 3.9 -> 1. From 1 at t=7: cell 3 (I 2, d 2) 1.0 beats
    # cell 4 0.39, cell 0 0.27, cell 2 0.20 -> east.
    env = PatrolEnv(map=CORRIDOR, obs="position", start="takeoff")
    assert fly(IdlenessPlanner(), env, 8) == [0, 1, 2, 3, 4, 3, 2, 1, 2]


def test_idleness_is_the_weighted_idleness_metric_of_the_path():
    # The dynamics' idleness after each move, weighted and averaged, is path_metrics' figure.
    env = PatrolEnv(map="etna", obs="position", max_steps=120)
    env.reset(seed=3)
    walk = RandomLegalWalk()
    walk.reset(env)
    d = env.dynamics
    path, terms = [env.agent_cell], []
    for _ in range(120):
        env.step(walk.act(None, env))
        path.append(env.agent_cell)
        terms.append(d.idleness()[0] @ d.weight)
    measured = path_metrics(np.array([path]), d.interest0.reshape(d.height, d.width),
                            d.metric_mask.reshape(d.height, d.width))["weighted_idleness"][0]
    assert measured == pytest.approx(np.mean(terms) / d.weight.sum(), rel=1e-12)


def test_rollout_costs_are_the_base_planner_flown_by_hand():
    seed, history, horizon = 4, 25, 12
    env = PatrolEnv(map="etna", obs="position")
    env.reset(seed=seed)
    walk = RandomLegalWalk()
    walk.reset(env)
    moves = []
    for _ in range(history):
        moves.append(walk.act(None, env))
        env.step(moves[-1])
    rollout = RolloutPlanner(horizon=horizon)
    rollout.reset(env)
    costs = rollout.move_costs(env)
    legal = env.action_masks()
    assert np.isinf(costs[~legal]).all() and np.isfinite(costs[legal]).all()
    for first in np.flatnonzero(legal):
        replay = PatrolEnv(map="etna", obs="position")
        replay.reset(seed=seed)
        for m in moves:
            replay.step(m)
        base = IdlenessPlanner()
        base.reset(replay)
        d, total = replay.dynamics, 0.0
        for k in range(horizon):
            replay.step(int(first) if k == 0 else base.act(None, replay))
            total += d.idleness()[0] @ d.weight
        assert costs[first] == pytest.approx(total, rel=1e-12)
    assert rollout.act(None, env) == int(np.argmin(costs))
    # the search left the env as it was
    assert env.dynamics.elapsed[0] == history


def test_rollout_of_one_move_visits_the_most_weighted_idle_neighbour():
    env = PatrolEnv(map="etna", obs="position")
    env.reset(seed=1)
    walk = RandomLegalWalk()
    walk.reset(env)
    for _ in range(40):
        env.step(walk.act(None, env))
    d = env.dynamics
    here = int(d.positions[0])
    gain = np.full(8, -np.inf)
    for a in np.flatnonzero(env.action_masks()):
        cell = d.neighbours[here, a]
        gain[a] = d.weight[cell] * (d.idleness()[0, cell] + 1)
    rollout = RolloutPlanner(horizon=1)
    rollout.reset(env)
    assert rollout.act(None, env) == int(np.argmax(gain))


def test_a_rollout_over_several_bases_scores_each_move_by_its_best_base():
    # One base: the rollout itself, move for move. Two bases: each move's cost is the lesser of the
    # two rollouts' (so it is at most either), and it flies the cheapest move.
    env = PatrolEnv(map="alps", obs="position", relevance="interest", max_steps=60)
    one = evaluate_policy(MultiBaseRollout([RolloutPlanner(horizon=15)]), env, n_episodes=2, seed=0, batched=False)
    alone = evaluate_policy(RolloutPlanner(horizon=15), env, n_episodes=2, seed=0, batched=False)
    assert all(np.array_equal(a, b) for a, b in zip(one.paths, alone.paths))
    bases = [RolloutPlanner(horizon=15), RolloutPlanner(horizon=15, exponent=2.0)]
    multi = MultiBaseRollout(bases)
    env.reset(seed=3)
    multi.reset(env)
    differ = 0
    for _ in range(5):
        costs = multi.move_costs(env)
        each = [b.move_costs(env) for b in bases]
        np.testing.assert_array_equal(costs, np.minimum(*each))
        differ += not np.array_equal(*each)
        env.step(multi.act(None, env))
    assert differ  # the two bases disagree somewhere, so the minimum is a choice
    with pytest.raises(ValueError, match="one or more RolloutPlanner"):
        MultiBaseRollout([IdlenessPlanner()])


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "60"])
def test_rollout_horizon_must_be_a_whole_number_of_moves(bad):
    with pytest.raises(ValueError, match=r"rollout horizon=.*whole number of moves >= 1"):
        RolloutPlanner(horizon=bad)


@pytest.mark.parametrize("cls", [IdlenessPlanner, RolloutPlanner])
@pytest.mark.parametrize("bad", [-1, "1", None])
def test_the_distance_exponent_must_be_a_number_at_least_zero(cls, bad):
    with pytest.raises(ValueError, match=r"exponent=.*use a number >= 0"):
        cls(exponent=bad)


def test_both_are_classical_policies_by_name_and_a_flight_is_its_start():
    env = PatrolEnv(map=CORRIDOR, obs="position", max_steps=30)
    for name in ("planner-idleness", "rollout"):
        first = fly(make_baseline(name), env, 30, seed=2)
        assert first == fly(make_baseline(name), env, 30, seed=2)
        assert set(first) == {0, 1, 2, 3, 4}


def test_the_default_horizon_is_the_shortest_measured_that_keeps_kappa_095_on_every_map():
    # results/rollout/ (scripts/rollout_table.py --measure): Etna, the Alps and the unseen map.
    import inspect
    import json
    from pathlib import Path

    records = [json.loads(p.read_text()) for p in (Path(__file__).resolve().parents[1] / "results" / "rollout").glob("*_rollout*.json")]
    kappa = {}
    for r in records:
        kappa.setdefault(r["horizon"], {})[r["map_key"]] = r["summary"]["kappa"]["mean"]
    assert {"etna", "alps", "unseen"} <= set(kappa[100])
    enough = [h for h, by_map in sorted(kappa.items()) if len(by_map) == 3 and min(by_map.values()) >= 0.95]
    default = inspect.signature(RolloutPlanner).parameters["horizon"].default
    assert enough and enough[0] == default


def test_the_readings_of_docs_planners_hold_in_the_records():
    # docs/planners.md, "How to read it" under the rollout table.
    import json
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "results" / "rollout"
    wi = {}
    for p in folder.glob("*.json"):
        r = json.loads(p.read_text())
        wi[(r["map_key"], r["label"])] = (r["summary"]["weighted_idleness"]["mean"], r["summary"]["t_eff"]["mean"],
                                          r["summary"]["kappa"]["mean"])
    for m in ("etna", "alps", "unseen"):
        base = wi[(m, "planner-idleness")][0]
        assert base < wi[(m, "planner-revisit")][0], m
        assert wi[(m, "rollout, horizon 1")][0] > base - 1.0, m     # no better than the base
        at = {h: wi[(m, f"rollout, horizon {h}")][0] for h in (10, 100, 200, 300)}
        assert at[10] < base and at[100] < at[10], m
        if m == "unseen":  # beyond 100 moves: pays on the unseen map only, the lowest of its table
            # but the rollouts over several hand bases (scripts/scorer_table.py's controls)
            assert at[300] < at[100] - 1.0 and at[300] == min(
                v[0] for (k, label), v in wi.items() if k == m and not label.startswith("rollout over")), m
        else:
            assert min(at[200], at[300]) >= at[100], m
        t_eff = wi[(m, "rollout, horizon 100")][1]
        assert t_eff > 1.4 * wi[(m, "planner")][1] and abs(t_eff - wi[(m, "tour")][1]) < 0.1 * wi[(m, "tour")][1], m
    assert wi[("etna", "planner-idleness")][0] < wi[("etna", "tour")][0]
    assert wi[("alps", "planner-idleness")][0] > wi[("alps", "tour")][0]
    assert abs(wi[("unseen", "planner-idleness")][0] - wi[("unseen", "tour")][0]) < 1.0
    for m in ("etna", "unseen"):  # kappa rises from horizon 60 to 100
        assert wi[(m, "rollout, horizon 100")][2] > wi[(m, "rollout, horizon 60")][2] + 0.01, m


@pytest.mark.parametrize("map_name, exponent", [("etna", 1.0), ("alps", 0.5), ("etna", 2.0)])
def test_the_compiled_rollout_costs_what_the_numpy_loop_costs(map_name, exponent):
    """The one-call kernel over the idleness planner against the batched NumPy loop it replaced,
    move by move along a flight: the same costs, bit for bit (both sum the cells in index order),
    so the same moves, the episode's end cutting both rollouts alike."""
    env = PatrolEnv(map=map_name, obs="position", max_steps=90)
    env.reset(seed=2)
    rollout = RolloutPlanner(horizon=40, exponent=exponent)
    rollout.reset(env)
    for _ in range(90):
        compiled, loop = rollout.move_costs(env), rollout._move_costs_numpy(env)
        legal = np.isfinite(loop)
        assert (np.isfinite(compiled) == legal).all()
        np.testing.assert_array_equal(compiled, loop)
        env.step(rollout.act(None, env))


def test_a_rollout_over_another_base_rule_flies_the_numpy_loop():
    from etnapatrol.classical.scored import ScoredRollout

    env = PatrolEnv(map="etna", obs="position", max_steps=30)
    env.reset(seed=1)
    rollout = ScoredRollout(horizon=5)
    rollout.reset(env)
    np.testing.assert_array_equal(rollout.move_costs(env), rollout._move_costs_numpy(env))
