"""The scored planner (etnapatrol.classical.scored) and the policy search for its coefficients
(etnapatrol.runs.policy_search): the hand coefficients are the idleness planner, move for move; a
coefficient flies the way its formula says on the corridor; the batched flight measures what
evaluate_policy measures; the search holds the test's starts out, improves on the hand planner,
repeats itself under a seed; files and bad input fail in one line."""

import json
import re

import numpy as np
import pytest

from etnapatrol import PatrolEnv
from etnapatrol.classical import make_baseline
from etnapatrol.classical.rollout import RolloutPlanner
from etnapatrol.classical.scored import HAND, Coefficients, ScoredPlanner, ScoredRollout
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.runs.policy_search import (HELD_OUT, SearchResult, fly_metrics, fly_weighted_idleness,
                                           held_out_starts, load_planner, search_coefficients, training_starts)

from corridor import CORRIDOR, fly


@pytest.fixture(scope="module")
def etna():
    return PatrolEnv(map="etna", obs="position", relevance="interest", max_steps=300)


def test_the_hand_coefficients_fly_the_idleness_planner_move_for_move(etna):
    ours = evaluate_policy(ScoredPlanner(HAND), etna, n_episodes=4, seed=0, batched=False)
    hand = evaluate_policy(make_baseline("planner-idleness"), etna, n_episodes=4, seed=0, batched=False)
    assert all(np.array_equal(a, b) for a, b in zip(ours.paths, hand.paths))


def test_the_rollout_over_the_hand_coefficients_is_the_rollout():
    env = PatrolEnv(map="alps", obs="position", relevance="interest", max_steps=60)
    ours = evaluate_policy(ScoredRollout(HAND, horizon=20), env, n_episodes=2, seed=0, batched=False)
    theirs = evaluate_policy(RolloutPlanner(horizon=20), env, n_episodes=2, seed=0, batched=False)
    assert all(np.array_equal(a, b) for a, b in zip(ours.paths, theirs.paths))


@pytest.mark.parametrize("map_name, coefficients", [
    ("etna", Coefficients(weight=0.6, arrive=1.9, distance=1.0, left=2.0, near=1.1, log_ell=0.6)),
    ("alps", Coefficients(weight=0.9, arrive=0.3, distance=0.4, left=-1.4, near=-0.6, log_ell=2.3)),
    ("etna", Coefficients(weight=0.8, arrive=0.0, distance=0.5, left=0.0, near=0.0)),
])
def test_the_compiled_scored_rollout_costs_what_the_numpy_loop_costs(map_name, coefficients):
    """The one-call kernel over the scored planner (the idle weight around each cell kept up to date
    move by move) against the batched NumPy loop that sums it again every move, along a flight
    that ends inside the rollouts' horizon: the same costs, bit for bit, so the same moves."""
    env = PatrolEnv(map=map_name, obs="position", relevance="interest", max_steps=80)
    env.reset(seed=4)
    rollout = ScoredRollout(coefficients, horizon=30)
    rollout.reset(env)
    for _ in range(80):
        compiled, loop = rollout.move_costs(env), rollout._move_costs_numpy(env)
        assert (np.isfinite(compiled) == np.isfinite(loop)).all()
        np.testing.assert_array_equal(compiled, loop)
        env.step(rollout.act(None, env))


def test_a_compiled_flight_of_the_rule_is_its_step_loop(etna):
    """``CellScores.fly`` (the policy search's flights, one compiled call) against stepping the
    batch with the rule's moves: the same end state, metrics and summed idleness, bit for bit."""
    from etnapatrol.classical.scored import CellScores
    from etnapatrol.problem.dynamics import PatrolDynamics

    starts = training_starts(etna, 12, np.random.default_rng(3))
    coefficients = Coefficients(weight=0.6, arrive=1.9, distance=1.0, left=2.0, near=1.1, log_ell=0.6)
    flown = []
    for compiled in (True, False):
        base = etna.dynamics
        d = PatrolDynamics(base.map, base.params, len(starts), base.relevance)
        d.reset(np.arange(len(starts)), starts.astype(np.int64))
        rule = CellScores(d, coefficients)
        if compiled:
            total = rule.fly(d, 300)
        else:
            total = np.zeros(len(starts))
            for _ in range(300):
                d.step(rule.moves(d))
                total += rule.cost(d)
        flown.append((total, d.running_metrics().copy(), d.cells_i.copy()))
    for a, b in zip(*flown):
        np.testing.assert_array_equal(a, b)


def test_a_rule_that_changes_the_scores_flies_the_numpy_loop():
    """A subclass of the scored rule that defines its own scores but no compiled rollout of its own
    is flown by the NumPy loop (the compiled kernel would fly the parent's scores)."""
    from etnapatrol.classical.scored import CellScores

    class Nearest(CellScores):
        def scores(self, dynamics):
            return np.where(self.static[dynamics.positions] > 0, 1.0 / self.distance[dynamics.positions], 0.0)

    class NearestRollout(ScoredRollout):
        def _make_rule(self, dynamics):
            return Nearest(dynamics, self.coefficients)

    env = PatrolEnv(map="etna", obs="position", max_steps=40)
    env.reset(seed=1)
    ours, parent = NearestRollout(horizon=10), ScoredRollout(horizon=10)
    ours.reset(env)
    parent.reset(env)
    np.testing.assert_array_equal(ours.move_costs(env), ours._move_costs_numpy(env))
    assert not np.array_equal(ours.move_costs(env), parent.move_costs(env))


def test_the_distance_coefficient_trades_relevance_for_nearness_on_the_corridor():
    # From cell 0 at t=0 every cell is unvisited (I = 300); w = 10, 200, 50, 255, 100 (/255).
    # The hand rule w I / d picks cell 1 (200 / 1 beats 255 / 3). With distance 0 the score is w I
    # alone: cell 3 (255) is the target, and the planner flies straight to it.
    env = PatrolEnv(map=CORRIDOR, obs="position", start="takeoff")
    assert fly(ScoredPlanner(HAND), env, 1) == [0, 1]
    assert fly(ScoredPlanner(Coefficients(distance=0.0)), env, 3) == [0, 1, 2, 3]


def test_the_batched_flight_measures_what_evaluate_policy_measures(etna):
    coefficients = Coefficients(weight=0.7, arrive=0.5, distance=1.2, left=-0.4, near=0.8, log_ell=0.5)
    result = evaluate_policy(ScoredPlanner(coefficients), etna, n_episodes=3, seed=0, batched=False)
    starts = np.array([path[0] for path in result.paths])  # (row, column) of each episode's start
    measured = fly_weighted_idleness(etna, coefficients, starts[:, 0] * etna.dynamics.width + starts[:, 1])
    np.testing.assert_allclose(measured, result.metrics["weighted_idleness"], rtol=1e-12)
    assert result.metrics["illegal_moves"].sum() == 0
    flown = fly_metrics(etna, coefficients, starts[:, 0] * etna.dynamics.width + starts[:, 1])
    for metric in ("weighted_idleness", "kappa", "t_eff"):
        np.testing.assert_allclose(flown[metric], result.metrics[metric], rtol=1e-12, err_msg=metric)


def test_training_starts_hold_the_tests_starts_out(etna):
    held = held_out_starts(etna)
    assert 1 < len(held) <= HELD_OUT
    starts = training_starts(etna, 200, np.random.default_rng(0))
    assert not set(starts.tolist()) & held
    assert set(starts.tolist()) <= set(etna.dynamics.start_cells.tolist())


def test_the_search_improves_on_the_idleness_planner_and_repeats_under_a_seed(etna):
    first = search_coefficients(etna, seed=3, n_starts=3, generations=2)
    assert first.training_wi < first.hand_training_wi  # 2 generations of 24 candidates are enough
    assert first.history == sorted(first.history, reverse=True)  # the best never gets worse
    again = search_coefficients(etna, seed=3, n_starts=3, generations=2)
    assert again.coefficients == first.coefficients and again.training_wi == first.training_wi


def test_a_t_eff_weight_buys_t_eff_with_weighted_idleness_and_the_kappa_floor_holds(etna):
    # Two searches from the same seed and starts, one on the weighted idleness alone and one on
    # WI + 4 T_eff: the second ends at a lower training T_eff and a higher weighted idleness (the
    # two figures trade), and each reports its own figures; a floor above every candidate's kappa
    # costs the penalty, so the objective's history lies above the floor-free one.
    plain = search_coefficients(etna, seed=1, n_starts=3, generations=2)
    traded = search_coefficients(etna, seed=1, n_starts=3, generations=2, t_eff_weight=4.0)
    assert traded.training_t_eff < plain.training_t_eff and traded.training_wi > plain.training_wi
    assert traded.history[-1] == pytest.approx(traded.training_wi + 4.0 * traded.training_t_eff)
    assert plain.t_eff_weight == 0.0 and traded.t_eff_weight == 4.0
    floored = search_coefficients(etna, seed=1, n_starts=3, generations=2, min_kappa=1.0)
    assert floored.min_kappa == 1.0 and floored.history[-1] >= plain.history[-1]
    for bad, message in ((dict(t_eff_weight=-1.0), "t_eff_weight=-1.0: use a finite number >= 0"),
                         (dict(min_kappa=1.5), "min_kappa=1.5: use a number from 0 to 1")):
        with pytest.raises(ValueError, match=message):
            search_coefficients(etna, **bad)


def test_a_search_saves_and_loads_and_bad_files_say_what_is_wrong(tmp_path):
    result = SearchResult(coefficients=Coefficients(near=0.5), maps=["etna"], seed=0, training_wi=1.0,
                          hand_training_wi=2.0, n_starts=1, generations=1, evaluations=1, seconds=0.1)
    path = result.save(tmp_path / "s.json")
    planner = load_planner(path)
    assert planner.name == "planner-learned" and planner.coefficients == Coefficients(near=0.5)
    with pytest.raises(FileNotFoundError, match="scorer_table.py --measure"):
        load_planner(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a readable scored-planner file"):
        load_planner(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not a scored-planner file"):
        load_planner(tmp_path / "other.json")
    damaged = json.loads(path.read_text())
    del damaged["seed"]
    (tmp_path / "damaged.json").write_text(json.dumps(damaged))
    with pytest.raises(ValueError, match="a damaged scored-planner file"):
        load_planner(tmp_path / "damaged.json")


@pytest.mark.parametrize("bad, message", [
    (dict(weight="1"), "weight='1': use a finite number"),
    (dict(distance=float("nan")), "distance=nan"),
    (dict(arrive=-1.0), "arrive=-1.0: use a number >= 0"),
    (dict(left=True), "left=True"),
])
def test_bad_coefficients_say_which_and_why(bad, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("[", r"\[")):
        Coefficients(**bad)


def test_unknown_coefficients_and_search_arguments_are_refused(etna):
    with pytest.raises(ValueError, match=r"unknown coefficients \['speed'\]"):
        Coefficients.from_dict({"speed": 1.0})
    with pytest.raises(ValueError, match="generations=0: use a whole number >= 1"):
        search_coefficients(etna, generations=0)
    with pytest.raises(ValueError, match="name at least one map"):
        search_coefficients([])


def test_docs_reading_of_the_learned_planner_is_the_committed_records():
    # docs/planners.md: the search lowers the hand planner's weighted idleness on every map, most on
    # the Alps; searched on Etna and the Alps together it flies each within 1% of the planner
    # searched on it alone, and the unseen map below the hand planner.
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("scorer_table", root / "scripts" / "scorer_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)

    def wi(map_name, trained, kind=""):
        return table.seed_row(map_name, trained, kind)[1]["weighted_idleness"][0]

    def hand(map_name):
        return json.loads((table.ROLLOUT / f"{map_name}_planner-idleness.json").read_text())["summary"][
            "weighted_idleness"]["mean"]

    gain = {m: 1 - wi(m, m) / hand(m) for m in ("etna", "alps")}
    assert all(g > 0 for g in gain.values()) and gain["alps"] > gain["etna"], gain
    for m in ("etna", "alps"):
        assert abs(wi(m, "pooled") / wi(m, m) - 1) < 0.01, m
    assert wi("unseen", "pooled") < hand("unseen")
    # the control: the rollout over three hand bases flies as low as the rollout over the learned
    # planner on every map (its mean within or below that row's interval), and paired with it
    # start by start the rollout over the learned planner differs on no map; the rollout over the
    # learned and the hand planner flies lower than it on Etna and the unseen map (its interval
    # below the control's figure there, reaching it on the Alps; paired: lower), by under 1%
    for m, trained in (("etna", "etna"), ("alps", "alps"), ("unseen", "pooled")):
        control = json.loads((table.ROLLOUT / f"{m}_multi-hand.json").read_text())["summary"]
        control = control["weighted_idleness"]["mean"]
        assert control <= table.seed_row(m, trained, "_rollout")[1]["weighted_idleness"][2], m
        assert table.paired_reading(m, trained, "_rollout").endswith("no difference distinguishable"), m
        multi = table.seed_row(m, trained, "_multi")[1]["weighted_idleness"]
        paired = table.paired_reading(m, trained, "_multi")
        assert (multi[2] < control) == (m != "alps") == paired.endswith(": lower"), (m, multi, control, paired)
        if m != "alps":
            assert 0 < 1 - multi[0] / control < 0.01, (multi, control)
    # six hand bases fly no differently from three (paired, start by start, on every map); the
    # rollout over five searched planners and the hand one, one policy a set of five searches, five
    # independent sets (seeds 0-24), flies lower than both hand controls on every map (paired over
    # the sets: lower); on Etna and the Alps every set flies below every classical policy of the
    # rollout table, by under 1%, and paired with the best of them it reads lower; on the unseen
    # map it ties the best (the rollout at horizon 300), and the first set was the best of the five
    for m in ("etna", "alps", "unseen"):
        three, six = (np.asarray(json.loads((table.ROLLOUT / f"{m}_{slug}.json").read_text())["episodes"][
            "weighted_idleness"]) for slug in ("multi-hand", "multi-hand6"))
        mean, low, high = table.paired_difference([six], three)
        assert low <= 0 <= high, (m, mean, low, high)
    for m, trained in (("etna", "etna"), ("alps", "alps"), ("unseen", "pooled")):
        sets = [json.loads(f.read_text()) for f in table.ensemble_files(m, trained)]
        assert [r["seeds"] for r in sets] == [list(table.ensemble_seeds(k)) for k in range(5)]
        assert all(r["n_episodes"] == 20 for r in sets)
        reading = table.ensemble_reading(m, trained)
        hands = [part for part in reading.split("; ") if part.startswith(("paired with the three hand bases",
                                                                          "paired with the six hand bases"))]
        assert len(hands) == 2 and all(part.endswith(": lower") and "over its 5 sets" in part for part in hands), reading
        best = json.loads(table.best_classical(m).read_text())
        wi = [r["summary"]["weighted_idleness"]["mean"] for r in sets]
        bar = best["summary"]["weighted_idleness"]["mean"]
        if m != "unseen":
            assert all(0 < 1 - w / bar < 0.01 for w in wi), (m, wi, bar)
            assert reading.endswith(": lower") and "higher" not in reading, (m, reading)
        else:  # the lowest classical policy there: six hand bases at 300 moves, a tie with it
            assert best["kind"] == "multi-hand6-h300" and reading.endswith("no difference distinguishable"), reading
            at_300 = json.loads((table.ROLLOUT / "unseen_rollout300.json").read_text())["summary"]
            at_300 = at_300["weighted_idleness"]["mean"]
            assert np.mean(wi) < at_300 and min(wi) == wi[0] and max(wi) > at_300, (wi, at_300)
        # the first set flew the NumPy loops, the later ones the compiled kernels (same moves)
        assert sets[0]["seconds_per_episode"] > 3 * max(r["seconds_per_episode"] for r in sets[1:]), m
    # at horizon 300 on the unseen map: every set below every classical policy of the rollout
    # table (six hand bases at 300 the lowest), by under 2%, and paired with that control lower
    far = [json.loads(f.read_text()) for f in table.ensemble_files("unseen", "pooled", horizon=300)]
    assert [r["seeds"] for r in far] == [list(table.ensemble_seeds(k)) for k in range(5)]
    assert all(r["horizon"] == 300 for r in far)
    best = json.loads(table.best_classical("unseen").read_text())
    assert best["kind"] == "multi-hand6-h300", best["label"]
    bar = best["summary"]["weighted_idleness"]["mean"]
    assert all(0.01 < 1 - r["summary"]["weighted_idleness"]["mean"] / bar < 0.02 for r in far), bar
    reading = table.ensemble_reading("unseen", "pooled", horizon=300)
    assert "six hand bases at horizon 300" in reading and reading.endswith(": lower"), reading


def test_docs_reading_of_the_t_eff_front_is_the_committed_records():
    # docs/planners.md (T_eff against the weighted idleness): no searched point and no switch
    # enters the goal's corner (T_eff below the best classical one at kappa >= 0.95 and weighted
    # idleness below the best classical one); a weight on T_eff lowers T_eff and raises the
    # weighted idleness; the planner's coverage followed by 50 moves of patrol gives back most of
    # its T_eff advantage.
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("scorer_front", root / "scripts" / "scorer_front.py")
    front = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(front)
    doc = (root / "docs" / "planners.md").read_text()
    assert front.render() in doc, "run python scripts/scorer_front.py --write"
    for map_name in front.MAPS:
        classical = front._classical(map_name)
        _, t_best = front.best_of(classical, "t_eff", front.KAPPA_FLOOR)
        _, w_best = front.best_of(classical, "weighted_idleness")
        searched = {lam: v for lam, _, v in front.points(map_name)}
        switched = {(then, at): v for then in front.THEN for at, v in front.switch_points(map_name, then)}
        assert set(searched) == set(front.LAMBDAS) and len(switched) == sum(map(len, front.THEN.values()))
        for v in [*searched.values(), *switched.values()]:
            assert not (v["t_eff"][0] < t_best and v["weighted_idleness"][0] < w_best), (map_name, v)
        plain, heavy = searched[0.0], searched[max(front.LAMBDAS)]
        assert heavy["t_eff"][0] < plain["t_eff"][0] and heavy["weighted_idleness"][0] > plain["weighted_idleness"][0]
        alone, patrol, late = (switched[("learned", k)]["t_eff"][0] for k in (300, 0, 250))
        assert (late - alone) / (patrol - alone) > 0.5, (map_name, alone, patrol, late)


def test_the_ensembles_records_are_found_by_set_and_horizon(tmp_path):
    # scripts/scorer_table.py --ensemble [--horizon H]: set k's record at the default horizon is
    # <map>_<trained>_ensemble_set<k>.json, at another <map>_<trained>_ensemble_h<H>_set<k>.json;
    # each horizon reads only its own, in set order (set 10 after set 2)
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("scorer_table", root / "scripts" / "scorer_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    for name in ("unseen_pooled_ensemble_set10", "unseen_pooled_ensemble_set2", "unseen_pooled_ensemble_h300_set0"):
        (tmp_path / f"{name}.json").write_text("{}")
    assert [p.stem for p in table.ensemble_files("unseen", "pooled", tmp_path)] == [
        "unseen_pooled_ensemble_set2", "unseen_pooled_ensemble_set10"]
    assert [p.stem for p in table.ensemble_files("unseen", "pooled", tmp_path, horizon=300)] == [
        "unseen_pooled_ensemble_h300_set0"]
    assert table.ensemble_seeds(2) == (10, 11, 12, 13, 14)
