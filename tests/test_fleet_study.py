"""scripts/fleet_study.py (issue 20, goal 4): a finished fleet run is recorded with its test, a
recorded run is not trained again, and the goal table reads the records."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("fleet_study", ROOT / "scripts" / "fleet_study.py")
fleet_study = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(fleet_study)


@pytest.mark.slow
def test_a_run_is_recorded_once_and_the_table_reads_it(tmp_path, monkeypatch):
    runs, records = tmp_path / "runs", tmp_path / "records"
    fleet_study.train(["etna"], [2], [0], runs, records, episodes=8)
    record = records / fleet_study.run_name("etna", 2, 0)
    done = json.loads((record / "done.json").read_text())
    test = json.loads((record / "evaluation.json").read_text())
    assert {p.name for p in record.iterdir()} >= {"config.json", "episodes.csv", "done.json", "evaluation.json"}
    assert done["episodes"] >= 8 and done["train_wall_time_s"] > 0
    assert test["episodes"] == 20 and test["moves"] == 300 and len(test["per_episode"]["kappa"]) == 20
    assert test["summary"]["kappa"]["mean"] == pytest.approx(np.mean(test["per_episode"]["kappa"]))
    from etnapatrol.learning.agent import DQNAgent  # the record's best.pt: the run's best weights alone

    kept = DQNAgent.load(record / "best.pt").q_net.state_dict()
    best = DQNAgent.load(runs / "fleet" / record.name / "agent.pt", weights="best").q_net.state_dict()
    assert kept.keys() == best.keys() and all(torch.equal(kept[k], best[k]) for k in kept)

    def no_training(*args, **kwargs):
        raise AssertionError("a recorded run was trained again")

    monkeypatch.setattr("etnapatrol.fleet.learning.train_fleet", no_training)
    fleet_study.train(["etna"], [2], [0], runs, records, episodes=8)

    text = fleet_study.report(records)
    row = next(line for line in text.splitlines() if line.startswith("| etna | 2 |"))
    kappa = test["summary"]["kappa"]["mean"]
    assert f"{kappa:.3f} ({kappa:.3f})" in row and "pending (1 of 5 seeds)" in row
    assert "| alps | 4 | - | - | not trained |" in text
    hours = done["train_wall_time_s"] * 29 / 3600  # the 29 runs left, at the one record's time
    assert f"Recorded: 1 of the goal's 30 runs; 29 remain, about {hours:.1f} h one at a time" in text


def test_the_verdict_says_by_how_much_the_goal_is_missed():
    five = np.array([0.90, 0.92, 0.94, 0.91, 0.93])
    assert fleet_study._verdict(5, five, 90.0, "cyclic", 77.4) == (
        "not met: kappa 0.030 short of 0.95; weighted idleness 16% above cyclic's 77.4 (the interval's upper end)")
    assert fleet_study._verdict(5, five + 0.06, 70.0, "cyclic", 77.4) == "met"
    assert fleet_study._verdict(3, five, 70.0, "cyclic", 77.4) == "pending (3 of 5 seeds)"


def test_the_committed_reports_are_the_records():
    """results/fleet/README.md and the README's learned-fleet table are what the records give."""
    text = fleet_study.report()
    assert (fleet_study.OUT / "README.md").read_text() == text, "run python scripts/fleet_study.py --report"
    readme = (fleet_study.ROOT / "README.md").read_text()
    block = readme.split(fleet_study.README_BEGIN, 1)[1].split(fleet_study.README_END, 1)[0]
    assert block == "\n" + fleet_study.readme_table(text), "run python scripts/fleet_study.py --report"
    lines = 2 + len(fleet_study.MAPS) * len(fleet_study.DRONES) + 2 + 2 * (fleet_study.PROBE_LINE + " (" in text)
    assert fleet_study.readme_table(text).count("\n") == lines


def test_an_earlier_presets_run_is_split_by_whether_its_drones_met(tmp_path, monkeypatch):
    import json

    folder = tmp_path / "fleet-earlier" / "penalized-x"
    folder.mkdir(parents=True)
    data = {"same_cell": "penalized", "moves": 300,
            "per_episode": {"kappa": [0.5, 1.0, 0.9], "weighted_idleness": [200.0, 100.0, 120.0]},
            "drone_per_episode": {"shared_steps": [[250.0, 250.0], [0.0, 0.0], [0.0, 0.0]]}}
    (folder / "evaluation.json").write_text(json.dumps(data))
    lines = fleet_study.earlier_section(tmp_path / "fleet-earlier")
    assert lines[-1] == ("| penalized-x | penalized | 0.800 | 140.0 | 1 of 3 | 250-250 of 300 | 0.500 / 200.0 "
                         "| 0.950 / 110.0 |")
    assert fleet_study.earlier_section(tmp_path / "none") == []
    # the README copies the goal table and the greedy line only
    text = "| a |\n|---|\n| 1 |\n\nAgainst the greedy fleet: x.\n\nRecorded: y.\n\n## more\n\n| b |\n|---|\n"
    assert fleet_study.readme_table(text) == "| a |\n|---|\n| 1 |\n\nAgainst the greedy fleet: x.\n"


def test_the_why_section_reads_its_record(tmp_path):
    rows = [{"map": "etna", "n_drones": 2, "policy": "learned", "seed": s, "weighted_idleness": wi,
             "first_visit": 0.3, "self_revisit": own, "other_revisit": 0.02, "late_revisit": 0.68 - own,
             "median_gap": gap} for s, wi, own, gap in ((0, 100.0, 0.2, 40.0), (1, 98.0, 0.1, 50.0))]
    rows += [{"map": "etna", "n_drones": 2, "policy": name, "seed": None, "weighted_idleness": 77.0,
              "first_visit": 0.3, "self_revisit": 0.001, "other_revisit": 0.0, "late_revisit": 0.699,
              "median_gap": 87.0} for name in ("cyclic", "partition")]
    path = tmp_path / "why.json"
    path.write_text(json.dumps({"commit": "abc", "window": 20, "episodes": 20, "moves": 300, "wall_time_s": 1.0,
                                "rows": rows}))
    text = "\n".join(fleet_study.why_section(path))
    assert "| etna | 2 | learned (2) | 99.0 | 0.300 | 0.150 | 0.020 | 0.530 | 45 |" in text
    assert "spends 15.0% of its moves re-entering" in text and "2.0% on one another drone did" in text
    assert "cyclic and partition spend 0.1% on both together" in text
    assert "median revisit gap is 45 moves, cyclic's and partition's 87." in text
    assert fleet_study.why_section(tmp_path / "none.json") == []


def test_the_greedy_line_places_each_interval_against_greedys_mean():
    from etnapatrol.study.fleet import LearnedFleet

    def fleet(map_name, n, wi):
        wi = np.asarray(wi, dtype=float)
        return LearnedFleet(map_name, n, tuple(range(len(wi))), {"weighted_idleness": wi}, (1.0,) * len(wi))

    learned = {("etna", 2): fleet("etna", 2, [90.0, 91.0, 92.0]),   # all below 100
               ("etna", 3): fleet("etna", 3, [80.0, 81.0, 82.0]),   # all above 70
               ("alps", 2): fleet("alps", 2, [50.0, 70.0, 60.0]),   # around 60
               ("alps", 3): fleet("alps", 3, [10.0])}               # one seed: left out
    classical = {"etna": {2: {"greedy": 100.0}, 3: {"greedy": 70.0}}, "alps": {2: {"greedy": 60.0}, 3: {"greedy": 99.0}}}
    line = fleet_study.greedy_line(learned, classical)
    assert line == ("Against the greedy fleet (each drone its one-step greedy move), the learned fleet's "
                    "weighted-idleness interval lies below greedy's mean at etna N = 2 (91.0 vs 100.0); lies above "
                    "it at etna N = 3 (81.0 vs 70.0); contains it at alps N = 2 (60.0 vs 60.0) "
                    "(learned seed mean vs greedy's mean).")
    assert fleet_study.greedy_line({}, classical) == "Against the greedy fleet: no (map, N) has two seeds yet."


def test_the_horizon_probe_changes_one_parameter_and_is_reported_beside_its_goal_run(tmp_path):
    import json

    env = fleet_study.probe_env("etna", 2)
    assert env == {"recovery_rate": 2 / 174}  # Etna counts 174 cells: the law pays up to 87 moves
    records, probes = tmp_path / "fleet", tmp_path / "fleet-probes"
    name = fleet_study.run_name("etna", 2, 0, fleet_study.BUDGET)

    def record(folder, rate, kappa, t_eff, wi):
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps({"map": "etna", "n_drones": 2, "seed": 0,
                                                        "env": {"recovery_rate": rate}}))
        summary = {"kappa": {"mean": kappa}, "t_eff": {"mean": t_eff}, "weighted_idleness": {"mean": wi}}
        (folder / "evaluation.json").write_text(json.dumps({"summary": summary}))
        (folder / "done.json").write_text(json.dumps({"train_wall_time_s": 400.0}))

    assert fleet_study.probe_table(fleet_study.probe_rows(records, probes)) == []
    record(probes / (name + fleet_study.PROBE_SUFFIX), 2 / 174, 0.99, 30.0, 90.0)
    assert fleet_study.probe_table(fleet_study.probe_rows(records, probes))[-1] == (
        "| etna | 2 | 0 | 0.0115 (87 moves) | 400 | 0.990 | 30.0 | 90.0 | not recorded | fewer than 2 seeds | - |")
    record(records / name, 0.05, 0.996, 29.0, 99.1)
    assert fleet_study.probe_table(fleet_study.probe_rows(records, probes))[-1] == (
        "| etna | 2 | 0 | 0.0115 (87 moves) | 400 | 0.990 | 30.0 | 90.0 | 0.996 / 29.0 / 99.1 | fewer than 2 seeds | - |")
    record(records / fleet_study.run_name("etna", 2, 1, fleet_study.BUDGET), 0.05, 0.99, 29.0, 100.9)
    from etnapatrol.measures.evaluation import seed_interval
    low, high = seed_interval(np.array([99.1, 100.9]))
    assert fleet_study.probe_table(fleet_study.probe_rows(records, probes))[-1] == (
        f"| etna | 2 | 0 | 0.0115 (87 moves) | 400 | 0.990 | 30.0 | 90.0 | 0.996 / 29.0 / 99.1 | "
        f"100.0 [{low:.1f}, {high:.1f}] (2 seeds) | below the interval |")
    assert fleet_study.probe_line(fleet_study.probe_rows(records, probes)) == (
        "The horizon probe (the goal's run with the relevance law paying up to cyclic's revisit period instead of "
        "20 moves): of its 1 runs placed against the goal runs' interval over seeds, 0 lie inside it, 1 below it "
        "(better) and 0 above it (results/fleet/README.md).")


def test_the_committed_why_grows_with_the_fleet_as_the_docs_say():
    """docs/fleet.md and the README: the learned fleet's self-revisit share grows and its median gap
    shrinks as N grows, on both maps, while cyclic's self-revisits stay near zero."""
    import json

    rows = json.loads(fleet_study.WHY.read_text())["rows"]
    for map_name in fleet_study.MAPS:
        def mean(policy, key, n):
            values = [r[key] for r in rows if r["map"] == map_name and r["policy"] == policy and r["n_drones"] == n]
            return float(np.mean(values))

        self_share = [mean("learned", "self_revisit", n) for n in fleet_study.DRONES]
        gaps = [mean("learned", "median_gap", n) for n in fleet_study.DRONES]
        assert self_share == sorted(self_share) and gaps == sorted(gaps, reverse=True), (map_name, self_share, gaps)
        assert all(mean("cyclic", "self_revisit", n) < 0.01 < min(self_share) for n in fleet_study.DRONES)
    # "the shortfall grows with N": the interval's upper end over the best classical mean, per map
    learned = fleet_study.learned_fleet(fleet_study.RECORDS, fleet_study.MAPS, fleet_study.DRONES, fleet_study.SEEDS)
    for map_name in fleet_study.MAPS:
        best = fleet_study._classical(map_name)
        ratios = [learned[map_name, n].upper("weighted_idleness") / min(best[n].values()) for n in fleet_study.DRONES]
        assert ratios == sorted(ratios) and ratios[0] > 1, (map_name, ratios)
