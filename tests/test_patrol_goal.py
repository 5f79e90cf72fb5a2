"""The README's goal table of issue 21 (scripts/patrol_goal.py) is what the records give, and its
verdicts say which figure misses and by how much."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("patrol_goal", ROOT / "scripts" / "patrol_goal.py")
patrol_goal = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(patrol_goal)


def _s(kappa, t_eff, wi):
    return {"kappa": {"mean": kappa}, "t_eff": {"mean": t_eff}, "weighted_idleness": {"mean": wi}}


CLASSICAL = {"tour": _s(1.0, 58.0, 141.0), "planner": _s(1.0, 34.0, 157.0), "greedy": _s(0.8, 20.0, 150.0)}


def test_the_committed_table_is_the_records():
    readme = (ROOT / "README.md").read_text()
    block = readme.split(patrol_goal.START, 1)[1].split(patrol_goal.END, 1)[0]
    assert block == "\n" + patrol_goal.render(), "run python scripts/patrol_goal.py --write"


def test_a_row_below_every_classical_figure_meets_the_goal():
    values = {"kappa": (0.99, 0.98, 1.0), "t_eff": (30.0, 29.0, 33.0), "weighted_idleness": (130.0, 128.0, 135.0)}
    assert patrol_goal._verdict(values, CLASSICAL) == "**met**"


def test_the_verdict_names_each_miss_against_the_right_policy():
    values = {"kappa": (0.9, 0.88, 0.92), "t_eff": (40.0, 39.0, 41.0), "weighted_idleness": (141.0, 139.0, 143.0)}
    verdict = patrol_goal._verdict(values, CLASSICAL)
    assert verdict.startswith("not met: kappa 0.050 short")
    assert "WI 0.0% against tour's 141.0" in verdict  # its interval reaches the tour's mean
    # greedy's T_eff 20 does not count: greedy does not reach kappa 0.95
    assert "T_eff +18% against planner's 34.0" in verdict


def test_the_general_verdict_holds_it_to_the_per_map_agent():
    per_map = {"kappa": (0.98, 0.97, 0.99), "t_eff": (50.0, 48.0, 52.0), "weighted_idleness": (120.0, 118.0, 122.0)}
    close = {"kappa": (0.97, 0.96, 0.98), "t_eff": (55.0, 53.0, 57.0), "weighted_idleness": (128.0, 126.0, 131.0)}
    assert patrol_goal._general_verdict(close, per_map) == "item 6 **met** (WI +7% against the per-map agent)"
    far = {"kappa": (0.90, 0.88, 0.92), "t_eff": (55.0, 53.0, 57.0), "weighted_idleness": (130.0, 126.0, 133.0)}
    verdict = patrol_goal._general_verdict(far, per_map)  # its interval reaches 1.1 x 120 = 132
    assert verdict.startswith("item 6 not met: kappa 0.050 short")
    assert "WI +8% against the per-map agent's 120.0 (goal: within 10%)" in verdict
    assert "not measured" in patrol_goal._general_verdict(close, None)


def test_the_unseen_rows_come_from_the_general_records(tmp_path, monkeypatch):
    import json

    def record(kappa, t_eff, wi):
        return {"summary": {m: {"mean": v, "ci_low": v - 1e-3, "ci_high": v + 1e-3}
                            for m, v in (("kappa", kappa), ("t_eff", t_eff), ("weighted_idleness", wi))}}

    monkeypatch.setattr(patrol_goal, "GENERAL", tmp_path)
    monkeypatch.setattr(patrol_goal, "SCORER", tmp_path / "scorer")  # no learned planner yet
    monkeypatch.setattr(patrol_goal, "ROLLOUT", tmp_path / "rollout")  # nor the rollout over three hand bases
    assert "not measured" in patrol_goal._unseen_rows()[0]
    (tmp_path / "general_seed0.json").write_text(json.dumps(record(0.96, 60.0, 125.0)))
    (tmp_path / "per_map_seed0.json").write_text(json.dumps(record(0.99, 50.0, 120.0)))
    (tmp_path / "baselines_unseen.json").write_text(json.dumps({"tour": record(1.0, 58.0, 110.0), "lower_bounds": {}}))
    rows = patrol_goal._unseen_rows()
    assert len(rows) == 3 and "`general` agent, never trained on this map (1 seed)" in rows[0]
    assert "item 6 **met** (WI +4% against the per-map agent)" in rows[0] and "WI +14% against tour's 110.0" in rows[0]
    assert "`patrol` agent trained on this map (1 seed)" in rows[1] and "| tour |" in rows[2]
    # a lookahead over the general agent's Q (scripts/general_goal.py lookahead) is a row of its own,
    # held to both goals
    (tmp_path / "general_lookahead2_seed0.json").write_text(json.dumps(record(0.97, 55.0, 135.0)))
    rows = patrol_goal._unseen_rows()
    assert len(rows) == 4 and "`general` agent + lookahead 2, never trained on this map (1 seed)" in rows[1]
    assert "item 6 not met: WI +12% against the per-map agent's 120.0" in rows[1]
    # with the per-map agent searched as deep, the general agent is held to that one, listed after it
    (tmp_path / "per_map_lookahead2_seed0.json").write_text(json.dumps(record(0.99, 50.0, 126.0)))
    rows = patrol_goal._unseen_rows()
    assert len(rows) == 5 and "`patrol` agent trained on this map + lookahead 2 (1 seed)" in rows[3]
    assert "item 6 **met** (WI +7% against the per-map agent + lookahead 2)" in rows[1]
    # the learned planner searched on other maps (scripts/scorer_table.py) is held to both goals too,
    # over its seeds, after the general agent's rows
    (tmp_path / "scorer").mkdir()
    for seed, wi in enumerate((100.0, 104.0)):
        (tmp_path / "scorer" / f"unseen_pooled_seed{seed}.json").write_text(json.dumps(record(0.99, 55.0, wi)))
    rows = patrol_goal._unseen_rows()
    assert len(rows) == 6 and "`planner-learned`, searched on Etna and the Alps, never on this map (2 seeds)" in rows[2]
    assert "| **met**; item 6 **met** (WI -15% against the per-map agent) |" in rows[2]
    # the rollout over three hand bases, where measured, is a classical row and a bar of its own
    (tmp_path / "rollout").mkdir()
    (tmp_path / "rollout" / "unseen_multi-hand.json").write_text(json.dumps(record(0.99, 57.0, 101.0)))
    rows = patrol_goal._unseen_rows()
    assert len(rows) == 7 and f"| {patrol_goal.MULTI_HAND} |" in rows[-1]
    assert f"not met: WI +1.0% against {patrol_goal.MULTI_HAND}'s 101.0" in rows[2]


def _rows():
    """(map, policy, (WI mean, low, high), verdict) of each rendered row of the goal table."""
    import re

    rows = []
    for line in patrol_goal.render().splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        wi = tuple(float(x) for x in re.findall(r"[\d.]+", cells[4]))
        rows.append((cells[0], cells[1], wi, cells[5]))
    return rows


def test_the_readmes_reading_of_the_learned_planner_is_the_records():
    # The README, under the goal table: planner-learned "beats every classical policy but the
    # rollouts on each map"; "as the rollout's base it beats the rollout over the hand planner on
    # the Alps and the unseen map, not on Etna"; "a rollout over three hand bases does as well on
    # every map" (its mean within or below the learned row's interval); "over the learned and the
    # hand planner together the rollout ties the best classical policy on every map" (its interval
    # reaches the best classical mean); "on the unseen map the plain rollout at horizon 300 flies
    # as low" (the best classical there); "over five searched planners and the hand one, it
    # flies below every classical policy on Etna, the Alps and the unseen map" (the only rows whose
    # verdict meets WI), 100 moves ahead on Etna and the Alps (by under 1%), 300 on the unseen map
    # (by under 2%), "at 100 moves it ties the rollout at 300" there (its interval over the sets
    # reaches the best classical mean, its mean below); "no row meets T_eff".
    rows = _rows()
    classical = {(m, p): wi for m, p, wi, verdict in rows if not verdict}
    hand = patrol_goal.MULTI_HAND
    for map_name in ("Etna", "Alps", "unseen"):
        learned = [wi for m, p, wi, _ in rows if m == map_name and p.startswith("`planner-learned`")]
        assert len(learned) == 1, (map_name, learned)
        others = [wi[0] for (m, p), wi in classical.items()
                  if m == map_name and not p.startswith(("hand ", "rollout"))]
        assert learned[0][0] < min(others), (map_name, learned, others)
        over = [wi for m, p, wi, _ in rows if m == map_name and p.startswith("rollout over")
                and "`planner-idleness`" not in p]
        assert len(over) == 1, (map_name, over)
        below = over[0][2] < classical[(map_name, "rollout")][0]  # its interval below the rollout's mean
        assert below == (map_name != "Etna"), (map_name, over, classical[(map_name, "rollout")])
        assert classical[(map_name, hand)][0] <= over[0][2], (map_name, over, classical[(map_name, hand)])
    below = [(m, p) for m, p, wi, verdict in rows if verdict and "WI" not in verdict.split("; item 6")[0]]
    assert [m for m, _ in below] == ["Etna", "Alps", "unseen"] and all("one policy a set of 5 searches (5 sets" in p
                                                                     for _, p in below), below
    assert [p.endswith("horizon 300") for _, p in below] == [False, False, True], below
    for map_name, policy in below:  # "by under 1%" (horizon 100), "by under 2%" (300)
        best = min(wi[0] for (m, _), wi in classical.items() if m == map_name)
        wi = next(wi for m, p, wi, _ in rows if (m, p) == (map_name, policy))
        assert 0 < 1 - wi[0] / best < (0.02 if policy.endswith("horizon 300") else 0.01), (map_name, wi, best)
    for map_name in ("Etna", "Alps", "unseen"):
        best = min(wi[0] for (m, _), wi in classical.items() if m == map_name)
        both = [wi for m, p, wi, _ in rows if m == map_name and p.startswith("rollout over")
                and "`planner-idleness`" in p and "one policy" not in p]
        assert len(both) == 1, (map_name, both)
        if map_name != "unseen":
            assert both[0][1] <= best <= both[0][2], (map_name, both, best)  # a tie
        else:  # "on the unseen map it ties the rollout at 300 moves and stays above six hand bases at 300"
            assert both[0][1] <= classical[("unseen", "rollout, horizon 300")][0] <= both[0][2] and best < both[0][1]
    ensemble = next(wi for m, p, wi, _ in rows if m == "unseen" and "one policy a set" in p
                    and not p.endswith("horizon 300"))
    at_300 = classical[("unseen", "rollout, horizon 300")][0]
    assert ensemble[1] <= ensemble[0] < at_300 <= ensemble[2], (ensemble, at_300)  # a tie, its mean below
    unseen = {p: wi[0] for (m, p), wi in classical.items() if m == "unseen"}
    assert min(unseen, key=unseen.get) == f"{patrol_goal.MULTI_HAND6}, horizon 300", unseen
    assert unseen["rollout, horizon 300"] == min(v for p, v in unseen.items() if "hand" not in p), unseen
    assert all("T_eff" in verdict for _, _, _, verdict in rows if verdict)
