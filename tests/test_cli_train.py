"""``etnapatrol train`` / ``evaluate`` / ``runs list``: impossible inputs fail before any training
(exit 2, one message, no traceback); a tiny run trains, lists and evaluates."""

from __future__ import annotations

import json

import pytest
import torch

from etnapatrol.cli import main
from etnapatrol.cli.train import UsageError, parse_set_options, parse_value

torch.set_num_threads(1)

# Etna, position observation, a small MLP: seconds per run.
TINY = ["--map", "etna", "--obs", "position", "--preset", "ddqn", "--budget", "smoke",
        "--episodes", "3", "--max-steps", "15", "--set", "batch_size=8", "--set", "network_size=0.1",
        "--no-progress"]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--set", "lerning_rate=1e-4"], "unknown parameter; did you mean learning_rate"),
        (["--set", "recovery_rte=0.1"], "did you mean recovery_rate"),
        (["--set", "learning_rate=-0.001"], "learning_rate=-0.001 is impossible"),
        (["--set", "learning_rate=fast"], "expected a number"),
        (["--set", "batch_size=5000"], "larger than the replay memory"),
        (["--set", "target=triple"], "choose one of max, double"),
        (["--set", "network=conv"], "network"),  # a conv net cannot take the position vector
        (["--set", "max_steps=10"], "--max-steps"),
        (["--set", "learning_rate"], "write key=value"),
        (["--map", "nowhere"], "unknown map 'nowhere'"),
        (["--obs", "pixels"], "unknown observation 'pixels'"),
        (["--relevance", "some"], "relevance"),
        (["--preset", "dqn3"], "unknown preset 'dqn3'"),
        (["--budget", "huge"], "unknown budget 'huge'"),
        (["--set", "recovery_rate=2"], "recovery_rate"),
    ],
)
def test_impossible_inputs_fail_before_training(capsys, tmp_path, extra, message):
    out_dir = tmp_path / "runs"
    code, out, err = run_cli(capsys, "train", *TINY, "--out", str(out_dir), *extra)
    assert code == 2
    assert message in err
    assert err.startswith("etnapatrol train: error:") and "Traceback" not in err
    assert not out_dir.exists()  # nothing was trained or written


def test_set_values_are_parsed_to_the_field_types():
    agent, env = parse_set_options(["learning_rate=1e-4", "batch_size=32", "prioritized=true",
                                    "learning_starts=none", "recovery_rate=0.1", "start=takeoff",
                                    "env.illegal_penalty=10"])
    assert agent == {"learning_rate": 1e-4, "batch_size": 32, "prioritized": True, "learning_starts": None}
    assert env == {"recovery_rate": 0.1, "start": "takeoff", "illegal_penalty": 10.0}
    assert type(agent["batch_size"]) is int and type(env["illegal_penalty"]) is float
    with pytest.raises(UsageError, match="whole number"):
        parse_value("batch_size", "3.5", int)
    with pytest.raises(UsageError, match="boolean"):
        parse_value("dueling", "maybe", bool)


def test_train_then_list_then_evaluate(capsys, tmp_path):
    out_dir = tmp_path / "runs"
    code, out, err = run_cli(capsys, "train", *TINY, "--out", str(out_dir))
    assert code == 0, err
    (run_dir,) = out_dir.iterdir()
    assert f"run {run_dir.name}" in out and "episodes              3/3" in out

    # asking again is a cache hit: same folder, no new episodes
    mtime = (run_dir / "episodes.csv").stat().st_mtime_ns
    code, out, err = run_cli(capsys, "train", *TINY, "--out", str(out_dir))
    assert code == 0 and (run_dir / "episodes.csv").stat().st_mtime_ns == mtime

    code, out, err = run_cli(capsys, "runs", "list", "--dir", str(out_dir))
    assert code == 0
    header, row = out.splitlines()
    assert header.split()[:3] == ["hash", "map", "preset"]
    assert row.split()[:9] == [run_dir.name, "etna", "ddqn*", "position", "interest", "custom", "0", "3/3", "done"]

    report = tmp_path / "eval.json"
    code, out, err = run_cli(capsys, "evaluate", run_dir.name[:6], "--dir", str(out_dir), "--episodes", "3",
                             "--masked", "--which", "last", "--json", str(report))
    assert code == 0, err
    for label in ("kappa", "T_mean", "T_eff", "illegal moves", "95% CI"):
        assert label in out
    data = json.loads(report.read_text())
    assert data["run"] == run_dir.name and data["masked"] is True and data["which"] == "last"
    assert len(data["episodes"]["kappa"]) == 3
    assert max(data["episodes"]["illegal_moves"]) == 0  # the mask allows legal moves only

    # the thesis' own test: epsilon-greedy at the run's final training epsilon, from the take-off cell
    from etnapatrol.runs.store import Run

    final = Run(run_dir).config.final_epsilon()
    report = tmp_path / "thesis.json"
    code, out, err = run_cli(capsys, "evaluate", run_dir.name, "--dir", str(out_dir), "--episodes", "3",
                             "--protocol", "thesis", "--start", "takeoff", "--json", str(report))
    assert code == 0, err
    assert f"protocol thesis: epsilon-greedy at epsilon {final:g} (the run's final training epsilon" in out
    assert "starts: the map's take-off cell" in out
    data = json.loads(report.read_text())
    assert data["protocol"] == "thesis" and data["epsilon"] == final and data["start"] == "takeoff"
    code, out, err = run_cli(capsys, "evaluate", run_dir.name, "--dir", str(out_dir), "--episodes", "2",
                             "--epsilon", "0.5")
    assert code == 0 and "protocol greedy@eps0.5: epsilon-greedy at epsilon 0.5" in out
    # the agent searching two moves ahead on the dynamics (issue 21)
    report = tmp_path / "lookahead.json"
    code, out, err = run_cli(capsys, "evaluate", run_dir.name, "--dir", str(out_dir), "--episodes", "2",
                             "--lookahead", "2", "--json", str(report))
    assert code == 0, err
    assert "best weights, lookahead 2" in out
    assert json.loads(report.read_text())["policy"].endswith("+ lookahead 2")
    code, out, err = run_cli(capsys, "evaluate", run_dir.name, "--dir", str(out_dir), "--lookahead", "9")
    assert code == 2 and "depth=9" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exit_:
        run_cli(capsys, "evaluate", run_dir.name, "--dir", str(out_dir), "--epsilon", "2")
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "'2' is not a probability" in err and "Traceback" not in err

    picture = tmp_path / "curves.png"
    code, out, err = run_cli(capsys, "runs", "plot", run_dir.name[:6], "--dir", str(out_dir), "-o", str(picture),
                             "--metrics", "reward", "illegal_moves")
    assert code == 0, err
    assert "3/3 episodes" in out and "illegal_moves" in out and str(picture) in out
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, out, err = run_cli(capsys, "runs", "plot", run_dir.name, "--dir", str(out_dir))
    assert code == 0 and (run_dir / "training.png").is_file()


def test_evaluate_and_list_errors(capsys, tmp_path):
    code, out, err = run_cli(capsys, "evaluate", "abc123", "--dir", str(tmp_path))
    assert code == 2 and "no run 'abc123'" in err and "Traceback" not in err
    code, out, err = run_cli(capsys, "runs", "list", "--dir", str(tmp_path / "none"))
    assert code == 0 and "no runs under" in out
    code, out, err = run_cli(capsys, "runs", "plot", "abc123", "--dir", str(tmp_path))
    assert code == 2 and "no run 'abc123'" in err and "Traceback" not in err
