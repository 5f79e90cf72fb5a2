"""The exact optimum on small maps, the ratio of each policy to it, and the lower bounds."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.classical import make_baseline
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.measures.optimum import (
    ActionSequences, Optimum, _env, flight_metrics, higher_is_better, idleness_lower_bound, legal_walks,
    lower_bounds, optimum, ratio, ratio_to_optimum, small_map, t_eff_lower_bound,
    worst_idleness_lower_bound,
)

CORRIDOR = PatrolMap.from_arrays(np.ones((1, 3), bool), np.array([[100.0, 255.0, 50.0]]), name="corridor3")
E, W = 2, 6  # the actions east and west
METRICS = set(flight_metrics(CORRIDOR, 0, np.full((1, 1), E, dtype=np.int8)))  # what the evaluation measures


def test_legal_walks_are_every_legal_flight():
    assert legal_walks(CORRIDOR.grid, 0, 2).tolist() == [[E, E], [E, W]]
    grid = small_map("3x4-ring").grid
    walks = legal_walks(grid, 0, 5)
    assert len({w.tobytes() for w in walks}) == len(walks)
    env = _env(small_map("3x4-ring"), 0, 5, "interest", {})
    for w in walks[:: max(len(walks) // 50, 1)]:
        env.reset(seed=0)
        assert env.agent_cell == (0, 0)
        for a in w:
            assert env.action_masks()[a]
            env.step(a)
    with pytest.raises(ValueError, match="shorter horizon"):
        legal_walks(small_map("3x3").grid, 4, 12)


def test_optimum_of_a_hand_worked_corridor():
    # From the west end in 2 moves there are two flights: E E (0, 1, 2) and E W (0, 1, 0).
    # E E: the waits are 0, 1, 2 (tau_0 from the start), w = R_abs0 / 255, kappa = 1, so
    #   T_eff = (0 * 100/255 + 1 * 1 + 2 * 50/255) / 3; return: the first move climbs to 255 from a cell
    #   whose S is 0 (+1.0), the second to 50 from a cell whose S is 0 (-0.5 + 1.5 * 50/255);
    #   idleness (1 + 2) + (0 + 1) + (1 + 0) = 5 over 2 moves x 3 cells.
    # E W: kappa = 355/405, the second move goes back (r_min = -0.5), idleness 1 + 1 + 3 = 5 as well.
    opt = optimum(CORRIDOR, 0, 2)
    assert opt["kappa"].value == pytest.approx(1.0)
    assert opt["t_eff"].value == pytest.approx((1 + 2 * 50 / 255) / 3)
    assert opt["t_eff"].full_coverage and opt["t_eff"].n_flights == 1 and opt["t_eff"].actions == (E, E)
    assert opt["return"].value == pytest.approx(1.0 - 0.5 + 1.5 * 50 / 255)
    assert opt["return"].worst == pytest.approx(0.5)
    assert opt["avg_idleness"].value == pytest.approx(5 / 6)
    # A flight that cannot cover: T_eff is then the best over every flight.
    assert not optimum(CORRIDOR, 0, 1)["t_eff"].full_coverage


def test_flight_metrics_are_those_of_evaluate_policy():
    patrol_map = small_map("3x3")
    walks = legal_walks(patrol_map.grid, 2, 6)[::997]
    ours = flight_metrics(patrol_map, 2, walks, chunk=7)
    env = _env(patrol_map, 2, 6, "interest", {})
    theirs = evaluate_policy(ActionSequences(walks), env, n_episodes=len(walks), batched=True).metrics
    assert set(ours) == set(theirs)
    for name in theirs:
        np.testing.assert_allclose(ours[name], theirs[name], err_msg=name)


def test_ratio_is_one_at_the_optimum_and_less_elsewhere():
    best = Optimum("return", 2.0, (), 0, 1, 1, worst=-1.0)
    assert ratio(2.0, best, "return") == 1.0 and ratio(0.5, best, "return") == pytest.approx(0.5)
    assert ratio(0.5, 1.0, "kappa") == 0.5 and ratio(4.0, 2.0, "t_eff") == 0.5
    assert higher_is_better("kappa") and not higher_is_better("weighted_idleness")


@pytest.fixture(scope="module", params=[("2x3", 6), ("3x4-ring", 8)])
def table(request):
    name, horizon = request.param
    return ratio_to_optimum(name, horizon, n_episodes=4)


def test_no_policy_beats_the_optimum(table):
    for policy, starts in table.episode_values.items():
        for start, values in starts.items():
            for metric, episodes in values.items():
                best = table.optima[start][metric]
                if metric == "t_eff" and best.full_coverage:
                    episodes = episodes[values["kappa"] >= 1 - 1e-12]
                elif metric == "t_eff":
                    continue
                if higher_is_better(metric):
                    assert (episodes <= best.value + 1e-9).all(), (policy, start, metric)
                else:
                    assert (episodes >= best.value - 1e-9).all(), (policy, start, metric)


def test_the_planner_is_near_the_optimum_and_above_the_random_walk(table):
    # Measured (see the README): on both maps the planner reaches >= 0.95 of the optimal kappa and
    # return share and >= 0.96 of the optimal idleness; its T_eff ratio is lower (0.4 to 0.75): the
    # optimum front-loads the heavy cells in a way no coverage rule does.
    for metric in ("kappa", "return", "avg_idleness"):
        assert table.mean_ratio("planner", metric) >= 0.9, metric
    for metric in table.metrics:
        assert table.mean_ratio("planner", metric) > table.mean_ratio("random", metric), metric
    assert "| planner |" in table.markdown()


def test_lower_bounds_by_hand_and_below_the_exact_optimum():
    # Three cells of equal weight, 2 moves: (sqrt 0 + sqrt 1 + sqrt 2)^2 / (3 * 3).
    assert t_eff_lower_bound(np.full(3, 255.0), 2) == pytest.approx((1 + 2 ** 0.5) ** 2 / 9)
    # 2 moves, 3 cells: 2 * 3 / (2 * 6) - 1/2 = 0; 300 moves, 174 cells: 300 * 174 / 950 - 1/2.
    assert idleness_lower_bound(np.ones(3), 2) == 0.0
    assert idleness_lower_bound(np.ones(174), 300) == pytest.approx(300 * 174 / 950 - 0.5)
    assert worst_idleness_lower_bound(174, 300) == 150.0  # some cell is visited at most once
    for name, horizon in (("2x3", 8), ("3x4-ring", 10)):
        patrol_map = small_map(name)
        homogeneous = PatrolMap.from_arrays(patrol_map.grid, None, name=name)
        for m, relevance in ((patrol_map, "interest"), (homogeneous, "homogeneous")):
            env = PatrolEnv(map=m, relevance=relevance, obs="position", max_steps=horizon)
            bounds = lower_bounds(env)
            measured = ("t_eff", "avg_idleness", "worst_idleness", "weighted_idleness")
            opt = optimum(m, 0, horizon, relevance, metrics=[k for k in measured if k in METRICS])
            assert opt["t_eff"].full_coverage
            for metric in opt:
                assert bounds[metric] <= opt[metric].value + 1e-9, (name, relevance, metric)


def test_planners_on_etna_respect_the_bounds():
    env = PatrolEnv(map="etna", obs="position")
    bounds = lower_bounds(env)
    res = evaluate_policy(make_baseline("planner-revisit"), env, n_episodes=2)
    for metric, bound in bounds.items():
        if metric in res.metrics:  # weighted_idleness once the evaluation measures it
            assert (res.metrics[metric] >= bound).all(), metric


def test_weighted_idleness_bound_by_hand():
    # Four cells of equal weight, 10 moves: first visits no earlier than 0, 1, 2, 3, each cell charged
    # 10 a step before it: (0 + 0 + 1 + 2) * 10 / (10 * 4) = 0.75; the idleness bound is
    # 10 * 16 / (2 * 15 * 4) - 1/2 = 0.83, the larger.
    from etnapatrol.measures.optimum import weighted_idleness_lower_bound

    assert weighted_idleness_lower_bound(np.ones(4), 10) == pytest.approx(10 * 16 / 120 - 0.5)
    # 174 cells of equal weight, 300 moves: sum_k (k - 1)+ / 174 = 172 * 173 / 2 / 174.
    assert weighted_idleness_lower_bound(np.ones(174), 300) == pytest.approx(172 * 173 / 2 / 174)


def test_reference_rows_and_best_known_on_a_large_map():
    from etnapatrol.measures.optimum import best_known, reference_rows

    env = PatrolEnv(map="alps", obs="position", max_steps=60)
    rows = reference_rows(env, n_episodes=2)
    assert [r["policy"] for r in rows] == ["planner", "planner-revisit", "lower bound"]
    assert rows[0]["kappa_ci_low"] <= rows[0]["kappa"] <= rows[0]["kappa_ci_high"]
    assert rows[-1]["t_eff"] == pytest.approx(lower_bounds(env)["t_eff"]) and np.isnan(rows[-1]["kappa"])
    best = best_known(env, policies=("random", "planner"), n_episodes=2)
    assert best["kappa"]["policy"] == "planner" and best["illegal_moves"]["mean"] == 0
    assert "full_coverage_step" not in best
