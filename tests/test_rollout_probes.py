"""The probes of the rollout's plateau (scripts/rollout_probes.py): their base rules fly what they
claim, the two-level rollout reduces to the plain one where it must, and docs/planners.md's probe
table and its reading are what the records give."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from etnapatrol import PatrolEnv
from etnapatrol.classical.rollout import RolloutPlanner
from etnapatrol.classical.routing import routing
from etnapatrol.classical.tours import closed_tour

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("rollout_probes", ROOT / "scripts" / "rollout_probes.py")
probes = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(probes)


@pytest.mark.parametrize("reverse", [False, True])
def test_tour_base_flies_the_tour_round(reverse):
    # From a tour cell, the base rule's moves visit the tour's cells in its order (one way round or
    # the other) and come back after one lap: on Etna the tour is a Hamiltonian cycle of the 174
    # metric cells, so each move reaches the next tour cell.
    env = PatrolEnv(map="etna", obs="position", max_steps=300)
    env.reset(seed=0)
    d = env.dynamics
    cells = np.flatnonzero(d.metric_mask)
    distance, _ = routing(d.map.grid)
    tour = cells[closed_tour(distance[np.ix_(cells, cells)])]
    tour = tour[::-1] if reverse else tour
    rollout = probes.tour_rollout(reverse)
    rollout.reset(env)
    start = int(d.positions[0])
    assert start in tour
    i = int(np.flatnonzero(tour == start)[0])
    visited = []
    for k in range(len(tour)):
        env.step(int(rollout._rule.moves(d)[0]))
        visited.append(int(d.positions[0]))
    assert visited == list(np.roll(tour, -(i + 1)))
    assert visited[-1] == start


def test_nested_rollout_of_one_move_is_the_one_move_rollout():
    # A two-level rollout that flies only its first move never calls its base: its costs are the
    # plain rollout's at horizon 1, from any state (here after 40 random legal moves).
    env = PatrolEnv(map="alps", obs="position", max_steps=300)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))
    nested, plain = probes.NestedRollout(1, 20), RolloutPlanner(horizon=1)
    nested.reset(env)
    plain.reset(env)
    np.testing.assert_array_equal(nested.move_costs(env), plain.move_costs(env))


def test_nested_rollout_costs_replay_its_inner_rollouts_moves():
    # Each first move's cost is the weighted idleness (times sum w) of flying it and then, for the
    # rest of the horizon, the inner rollout's choices: replayed here by hand on a copy of the env.
    env = PatrolEnv(map="etna", obs="position", max_steps=300)
    env.reset(seed=1)
    nested = probes.NestedRollout(4, 3)
    nested.reset(env)
    costs = nested.move_costs(env)
    legal = env.action_masks().astype(bool)
    assert np.isinf(costs[~legal]).all()
    inner = RolloutPlanner(horizon=3)
    for first in np.flatnonzero(legal):
        replay = PatrolEnv(map="etna", obs="position", max_steps=300)
        replay.reset(seed=1)
        inner.reset(replay)
        total, move = 0.0, int(first)
        for k in range(4):
            if k:
                move = inner.act(None, replay)
            replay.step(move)
            total += float(np.cumsum(replay.dynamics.idleness()[0] * replay.dynamics.weight)[-1])
        assert costs[first] == pytest.approx(total, rel=1e-12)


def test_probe_table_is_generated_from_the_records():
    doc = (ROOT / "docs" / "planners.md").read_text()
    block = doc.split(probes.START, 1)[1].split(probes.END, 1)[0]
    assert block == "\n" + probes.render(), "run python scripts/rollout_probes.py --write"


def test_probe_rows_pair_with_the_control_on_the_same_starts():
    # Each record flew the control's test (the same evaluation seed, start rule, map and protocol,
    # so the same seeded start cells, episode by episode) over the control's first starts.
    assert probes.rows(), "no probe recorded: python scripts/rollout_probes.py --measure"
    for path in sorted(probes.RECORDS.glob("*.json")):
        record = json.loads(path.read_text())
        control = json.loads((probes.RECORDS / f"{record['map_key']}_control.json").read_text())
        for field in ("seed", "start", "map", "protocol", "epsilon", "masked"):
            assert record[field] == control[field], (path.name, field)
        assert record["n_episodes"] <= control["n_episodes"]


def test_the_control_replays_from_its_seeds():
    # ... and those seeds give the control's own figures again, to the bit: its first two episodes
    # re-flown by today's code (a change to the rollout that moves a flight fails here first).
    from etnapatrol.classical.rollout import MultiBaseRollout
    from etnapatrol.measures.evaluation import evaluate_policy

    control = json.loads((probes.RECORDS / "alps_control.json").read_text())
    env = PatrolEnv(map="alps", obs="position", relevance="interest", max_steps=300)
    policy = MultiBaseRollout([RolloutPlanner(exponent=e) for e in probes.HAND])
    result = evaluate_policy(policy, env, n_episodes=2, seed=0, batched=False).to_dict()
    assert result["episodes"]["weighted_idleness"] == pytest.approx(control["episodes"]["weighted_idleness"][:2],
                                                                      rel=1e-12)


def test_the_docs_reading_of_the_probes_is_the_records():
    # docs/planners.md: neither probe lowers the figure distinguishably on any map it flew; on Etna
    # the tour's probe flies the control's moves on every start; the two-level rollout costs many
    # times the control's seconds an episode.
    rows = probes.rows()
    assert rows, "no probe recorded: python scripts/rollout_probes.py --measure"
    for row in rows:
        assert probes.verdict(row["paired"]) != "lower", (row["map"], row["label"], row["paired"])
    tour = {r["map"]: r for r in rows if r["label"].startswith("5 bases")}
    assert tour["etna"]["same"], tour["etna"]
    for row in rows:
        if row["label"].startswith("deeper"):
            control = json.loads((probes.RECORDS / f"{row['map']}_control.json").read_text())
            assert row["seconds"] > 5 * control["seconds_per_episode"], row
