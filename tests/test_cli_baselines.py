"""``etnapatrol baselines``, through the real command entry point."""

from __future__ import annotations

import json

from etnapatrol.cli import main


def test_baselines_lists_the_planners_with_intervals_and_takes_env_parameters(tmp_path, capsys):
    out = tmp_path / "b.json"
    code = main(["baselines", "--map", "alps", "--episodes", "3", "--max-steps", "40", "--policies",
                 "planner,planner-revisit,tour", "--set", "recovery_rate=0.1", "--set", "connectors=transit",
                 "--json", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "recovery_rate=0.1" in text and "lower bounds" in text
    rows = [line for line in text.splitlines() if line.startswith(("planner", "tour"))]
    assert [r.split()[0] for r in rows] == ["planner", "planner-revisit", "tour"]
    assert all("±" in r and "[" in r for r in rows)
    data = json.loads(out.read_text())
    assert set(data) == {"planner", "planner-revisit", "tour", "lower_bounds"}
    assert data["planner"]["summary"]["illegal_moves"]["mean"] == 0


def test_baselines_refuses_an_agent_field_in_one_line(capsys):
    assert main(["baselines", "--episodes", "1", "--set", "learning_rate=1e-4"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "learning_rate" in err and "environment parameters" in err
    assert main(["baselines", "--episodes", "1", "--set", "recovery_rat=0.1"]) == 2
    assert "did you mean recovery_rate" in capsys.readouterr().err


def test_baselines_metrics_option(capsys):
    assert main(["baselines", "--episodes", "1", "--max-steps", "20", "--policies", "planner",
                 "--metrics", "kappa,avg_idleness"]) == 0
    header = [line for line in capsys.readouterr().out.splitlines() if line.startswith("policy")][0]
    assert header.split() == ["policy", "kappa", "avg_idleness"]
    assert main(["baselines", "--episodes", "1", "--max-steps", "5", "--policies", "planner",
                 "--metrics", "speed"]) == 2
    assert "--metrics speed" in capsys.readouterr().err
