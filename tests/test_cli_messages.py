"""The command line's promise for every user error (README): one line on stderr that names the
file or the input, the problem and the command-line fix; exit status 2; no traceback."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

from etnapatrol.cli import main

torch.set_num_threads(1)

TINY = ["--map", "etna", "--obs", "position", "--preset", "ddqn", "--budget", "smoke",
        "--episodes", "3", "--max-steps", "15", "--set", "batch_size=8", "--set", "network_size=0.1",
        "--no-progress", "--checkpoint-every", "1"]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"etnapatrol {command}: error: ") and "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished tiny run (3 episodes of 15 moves, a checkpoint after each), trained once."""
    out_dir = tmp_path_factory.mktemp("trained") / "runs"
    assert main(["train", *TINY, "--out", str(out_dir)]) == 0
    (run_dir,) = out_dir.iterdir()
    return run_dir


@pytest.fixture
def run_copy(finished_run, tmp_path):
    out_dir = tmp_path / "runs"
    shutil.copytree(finished_run.parent, out_dir)
    return out_dir, out_dir / finished_run.name


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_a_corrupt_checkpoint_names_the_file_and_restart(capsys, run_copy, damage):
    out_dir, run_dir = run_copy
    (run_dir / "done.json").unlink()   # a partial run: train resumes from checkpoint.pt
    checkpoint = run_dir / "checkpoint.pt"
    data = checkpoint.read_bytes()
    checkpoint.write_bytes(b"not a checkpoint\nat all\n" if damage == "garbage" else data[: len(data) // 2])
    code, out, err = run_cli(capsys, "train", *TINY, "--out", out_dir)
    line = one_line_error(err, "train")
    assert code == 2 and str(checkpoint) in line and "--restart" in line
    code, out, err = run_cli(capsys, "train", *TINY, "--out", out_dir, "--restart")
    assert code == 0 and (run_dir / "done.json").exists()


@pytest.mark.parametrize("name", ["done.json", "config.json"])
def test_a_truncated_done_or_config_json_names_the_file(capsys, run_copy, name):
    """A finished run whose config.json is cut short is refused too, not reported "3/3 finished"."""
    out_dir, run_dir = run_copy
    damaged = run_dir / name
    damaged.write_text(damaged.read_text()[:10])
    code, out, err = run_cli(capsys, "train", *TINY, "--out", out_dir)
    line = one_line_error(err, "train")
    assert code == 2 and str(damaged) in line and "truncated" in line and "--restart" in line
    assert "finished" not in out


def test_a_finished_run_with_a_truncated_agent_file_is_not_returned_as_done(capsys, run_copy):
    out_dir, run_dir = run_copy
    agent = run_dir / "agent.pt"
    agent.write_bytes(agent.read_bytes()[:1000])
    code, out, err = run_cli(capsys, "train", *TINY, "--out", out_dir)
    line = one_line_error(err, "train")
    assert code == 2 and str(agent) in line and "truncated" in line and "--restart" in line


@pytest.mark.parametrize("command", ["evaluate", "export"])
def test_unreadable_weights_name_the_file_and_restart(capsys, run_copy, command, tmp_path):
    out_dir, run_dir = run_copy
    agent = run_dir / "agent.pt"
    agent.write_bytes(b"not weights\nat all")
    extra = ["--episodes", "1"] if command == "evaluate" else ["-o", tmp_path / "x.plan"]
    code, out, err = run_cli(capsys, command, run_dir, *extra)
    line = one_line_error(err, command)
    assert code == 2 and str(agent) in line and "--restart" in line and "DQNAgent.save" not in line.split(";")[-1]


def test_unknown_budget_names_the_cli_fix_not_a_python_call(capsys, tmp_path):
    code, out, err = run_cli(capsys, "train", *TINY, "--budget", "quik", "--out", tmp_path / "runs")
    line = one_line_error(err, "train")
    assert code == 2 and "unknown budget 'quik'" in line and "did you mean --budget quick" in line
    assert "--episodes N --max-steps M" in line and "Budget(" not in line


@pytest.mark.parametrize("argv", [["train", "--episodes", "0"], ["evaluate", "somerun", "--episodes", "0"],
                                  ["baselines", "--nope"]])
def test_a_bad_option_is_one_line_without_the_usage_text(capsys, argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert stop.value.code == 2 and len(lines) == 1 and "usage:" not in err
    assert "--help" in lines[0]


def test_output_onto_an_existing_file_or_folder(capsys, tmp_path):
    image = tmp_path / "area.png"
    img = np.full((40, 40, 3), 255, np.uint8)
    img[5:35, 5:35] = (0, 0, 255)
    cv2.imwrite(str(image), img)
    gridmap = ["gridmap", image, "--cell-size", "10", "--metres-per-pixel", "1", "--median", "1",
               "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--no-preview"]
    a_file = tmp_path / "taken.txt"
    a_file.write_text("mine")
    code, out, err = run_cli(capsys, *gridmap, "-o", a_file)
    assert code == 2 and str(a_file) in one_line_error(err, "gridmap") and a_file.read_text() == "mine"
    code, out, err = run_cli(capsys, "train", *TINY, "--out", a_file)
    assert code == 2 and str(a_file) in one_line_error(err, "train")

    folder = tmp_path / "area"
    assert run_cli(capsys, *gridmap, "-o", folder)[0] == 0
    grid = (folder / "grid.csv").read_text()
    code, out, err = run_cli(capsys, *gridmap, "-o", folder, "--cell-size", "20")
    line = one_line_error(err, "gridmap")
    assert code == 2 and "already exists" in line and "--force" in line
    assert (folder / "grid.csv").read_text() == grid        # untouched
    assert run_cli(capsys, *gridmap, "-o", folder, "--cell-size", "20", "--force")[0] == 0
    assert (folder / "grid.csv").read_text() != grid


@pytest.mark.parametrize("checkpoint_saved", [False, True])
def test_ctrl_c_says_whether_there_is_a_checkpoint_to_resume_from(capsys, tmp_path, monkeypatch,
                                                                   checkpoint_saved):
    import etnapatrol.runs.training as training
    from etnapatrol.runs.store import CHECKPOINT_FILE

    out_dir = tmp_path / "runs"

    def interrupted(run_config, runs_dir, **kwargs):
        run_dir = out_dir / run_config.run_hash()
        run_dir.mkdir(parents=True)
        if checkpoint_saved:
            (run_dir / CHECKPOINT_FILE).write_bytes(b"saved")
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "train", interrupted)
    code, out, err = run_cli(capsys, "train", *TINY, "--out", out_dir)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 130 and len(lines) == 1
    if checkpoint_saved:
        assert "resume from the checkpoint" in lines[0] and "checkpoint.pt" in lines[0]
    else:
        assert "before the first checkpoint" in lines[0] and "resume from" not in lines[0]


def test_evaluate_prints_episodes_moves_and_the_mask_in_its_header(capsys, run_copy):
    out_dir, run_dir = run_copy
    code, out, err = run_cli(capsys, "evaluate", run_dir, "--episodes", "2", "--masked")
    assert code == 0, err
    header = out.splitlines()[1]
    assert "2 episodes x 15 moves, action mask on" in header and "not comparable with 300-move" in header
    code, out, err = run_cli(capsys, "evaluate", run_dir, "--episodes", "2", "--which", "last")
    assert "2 episodes x 15 moves, action mask off" in out.splitlines()[1]


# Issue 19's list of inputs that ended in a traceback, a silent change or a wall of text: each one
# now says what is wrong in one line, with exit status 2, before any work is done.

@pytest.mark.parametrize("argv", [
    ["export", "--policy", "tour", "--map", "etna", "--moves", "5", "-o", "{blocked}/x.plan"],
    ["gridmap", "{image}", "--metres-per-pixel", "1", "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255",
     "-o", "{blocked}/area"],
    ["train", *TINY, "--out", "{blocked}/runs"],
    ["evaluate", "{run}", "--episodes", "1", "--json", "{blocked}/x.json"],
    ["runs", "plot", "{run}", "-o", "{blocked}/x.png"],
    ["baselines", "--episodes", "1", "--json", "{blocked}/x.json"],
    ["maps", "show", "etna", "--png", "{blocked}/x.png"],
])
def test_an_unwritable_output_is_one_line_before_any_work(capsys, tmp_path, finished_run, argv):
    blocked = tmp_path / "a_file"          # a file where a folder should be: unwritable even as root
    blocked.write_text("mine")
    image = tmp_path / "area.png"
    cv2.imwrite(str(image), np.full((20, 20, 3), (0, 0, 255), np.uint8))
    values = {"blocked": blocked, "image": image, "run": finished_run}
    argv = [a.format(**values) for a in argv]
    code, out, err = run_cli(capsys, *argv)
    command = "runs" if argv[0] == "runs" else argv[0]
    line = one_line_error(err, command)
    assert code == 2 and str(blocked) in line and out == ""


def test_a_missing_output_folder_is_not_made(capsys, tmp_path):
    target = tmp_path / "nonexistent" / "dir" / "x.plan"
    code, out, err = run_cli(capsys, "export", "--policy", "tour", "--map", "etna", "-o", target)
    line = one_line_error(err, "export")
    assert code == 2 and "does not exist" in line and "mkdir -p" in line
    assert not (tmp_path / "nonexistent").exists()


@pytest.mark.parametrize("anchor", ["95,8", "-91,8", "37,181", "37,-180.5", "nan,8"])
def test_gridmap_refuses_an_anchor_off_the_earth(capsys, tmp_path, anchor):
    with pytest.raises(SystemExit) as stop:
        main(["gridmap", str(tmp_path / "x.png"), "-o", str(tmp_path / "m"), "--metres-per-pixel", "1",
              "--hsv-lower", "0,0,0", "--hsv-upper", "1,1,1", f"--anchor={anchor}"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1 and "-90..90" in err
    assert not (tmp_path / "m").exists()


def test_gridmap_messages_name_the_flags_not_the_keywords(capsys, tmp_path):
    image = tmp_path / "area.png"
    cv2.imwrite(str(image), np.full((20, 20, 3), (0, 0, 255), np.uint8))
    code, out, err = run_cli(capsys, "gridmap", image, "-o", tmp_path / "m", "--metres-per-pixel", "1",
                             "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--median", "4")
    line = one_line_error(err, "gridmap")
    assert code == 2 and "--median" in line and "median_ksize" not in line
    code, out, err = run_cli(capsys, "gridmap", image, "-o", tmp_path / "m",
                             "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255")
    line = one_line_error(err, "gridmap")
    assert code == 2 and "--width-m" in line and "map_width_m" not in line and line.count("--width-m") == 1


def test_the_set_suggestion_fits_one_screen_line(capsys, tmp_path):
    code, out, err = run_cli(capsys, "train", *TINY, "--set", "lerning_rate=1e-4", "--out", tmp_path)
    line = one_line_error(err, "train")
    assert code == 2 and "did you mean learning_rate" in line and "--set list" in line and len(line) <= 160
    with pytest.raises(SystemExit) as stop:
        main(["train", "--set", "list"])
    listed = capsys.readouterr().out
    assert stop.value.code == 0 and "learning_rate" in listed and "recovery_rate" in listed


def test_a_run_carries_its_map_and_refuses_a_changed_one(capsys, tmp_path, monkeypatch):
    """A run trained on a map given by a relative name is evaluated and exported from another
    folder (config.json keeps the map's absolute folder beside the hashed config); once the map is
    remade with other cells, both refuse in one line unless --map-changed ok."""
    work = tmp_path / "A"
    work.mkdir()
    image = work / "area.png"
    img = np.full((60, 60, 3), 255, np.uint8)
    img[0:60, 0:40] = (0, 0, 255)
    cv2.imwrite(str(image), img)
    gridmap = ["gridmap", "area.png", "--cell-size", "10", "--metres-per-pixel", "1", "--median", "1",
               "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--no-preview", "--anchor", "37.7,15.0"]
    monkeypatch.chdir(work)
    assert run_cli(capsys, *gridmap, "-o", "area")[0] == 0
    tiny = [a if a != "etna" else "area" for a in TINY]
    assert run_cli(capsys, "train", *tiny, "--out", "runs")[0] == 0
    (run_dir,) = (work / "runs").iterdir()
    hashed = json.loads((run_dir / "config.json").read_text())
    assert hashed["run"]["env"]["map"] == "area" and hashed["map_folder"] == str((work / "area").resolve())

    elsewhere = tmp_path / "B"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    code, out, err = run_cli(capsys, "evaluate", "latest", "--dir", work / "runs", "--episodes", "1")
    assert code == 0, err
    assert run_cli(capsys, "export", "latest", "--dir", work / "runs", "--moves", "5", "-o", "x.plan")[0] == 0
    # train names the same run from here: the map by its folder, the run found finished, no new run
    (run_dir / "done.json").rename(run_dir / "done.json.kept")   # as if interrupted: train resumes it
    tiny_here = [a if a != "area" else str(work / "area") for a in tiny]
    code, out, err = run_cli(capsys, "train", *tiny_here, "--out", work / "runs")
    assert code == 0, err
    assert [p.name for p in (work / "runs").iterdir()] == [run_dir.name] and (run_dir / "done.json").is_file()
    assert json.loads((run_dir / "config.json").read_text()) == hashed

    img[0:60, 30:40] = 255  # the area loses a column of cells
    cv2.imwrite(str(image), img)
    monkeypatch.chdir(work)
    assert run_cli(capsys, *gridmap, "-o", "area", "--force")[0] == 0
    monkeypatch.chdir(elsewhere)
    for command, extra in (("evaluate", ["--episodes", "1"]), ("export", ["--moves", "5", "-o", "y.plan"])):
        code, out, err = run_cli(capsys, command, "latest", "--dir", work / "runs", *extra)
        line = one_line_error(err, command)
        assert code == 2 and "has changed" in line and "--map-changed ok" in line
    code, out, err = run_cli(capsys, "evaluate", "latest", "--dir", work / "runs", "--episodes", "1",
                             "--map-changed", "ok")
    assert code == 0 and "has changed" not in err


def test_export_prints_the_missions_length_and_flight_time(capsys, tmp_path):
    code, out, err = run_cli(capsys, "export", "--policy", "tour", "--map", "etna", "--moves", "10",
                             "--speed", "10", "-o", tmp_path / "t.plan")
    assert code == 0, err
    mission = out.splitlines()[-1]
    assert mission.startswith("mission: ") and "km" in mission and "at 10 m/s" in mission and "masked" in mission
    assert json.loads((tmp_path / "t.plan").read_text())["mission"]["cruiseSpeed"] == 10


def test_a_paths_length_is_its_geodesic_length_on_the_earth():
    import pyproj

    from etnapatrol.classical import make_baseline
    from etnapatrol.field.export import patrol_path

    path = patrol_path(make_baseline("tour"), "etna", moves=300)
    lonlat = path.lonlat(path.cells)
    geodesic = pyproj.Geod(ellps="WGS84").line_length(lonlat[:, 0], lonlat[:, 1])
    assert path.length_m == pytest.approx(geodesic, rel=1e-3)


def test_export_warns_when_the_path_is_stuck(capsys, tmp_path, monkeypatch):
    from etnapatrol.classical import baselines

    class BackAndForth(baselines.PatrolPolicy):
        name = "back-and-forth"

        def act(self, obs, env, action_mask=None):
            legal = np.flatnonzero(action_mask)
            self.flip = not getattr(self, "flip", False)
            return int(legal[0] if self.flip else legal[-1])

    monkeypatch.setattr("etnapatrol.classical.make_baseline", lambda name: BackAndForth())
    code, out, err = run_cli(capsys, "export", "--policy", "x", "--map", "etna", "--moves", "40",
                             "-o", tmp_path / "s.plan")
    assert code == 0 and "warning: the path is stuck" in err
    monkeypatch.undo()
    code, out, err = run_cli(capsys, "export", "--policy", "tour", "--map", "etna", "--moves", "40",
                             "-o", tmp_path / "t.plan")
    assert code == 0 and "stuck" not in err


def test_export_warns_when_the_path_goes_round_a_few_cells(capsys, tmp_path, monkeypatch):
    from etnapatrol.classical import baselines
    from etnapatrol.problem.dynamics import ACTION_NAMES
    from etnapatrol.problem.metrics import path_metrics

    class Square(baselines.PatrolPolicy):
        """Three straight moves, then round a 2 x 2 square of cells (E, S, W, N) for good."""
        name = "square"

        def reset(self, env):
            self.t = 0

        def act(self, obs, env, action_mask=None):
            self.t += 1
            return ACTION_NAMES.index("S" if self.t <= 3 else "ESWN"[self.t % 4])

    monkeypatch.setattr("etnapatrol.classical.make_baseline", lambda name: Square())
    code, out, err = run_cli(capsys, "export", "--policy", "x", "--map", "etna", "--start", "4,6",
                             "--moves", "60", "-o", tmp_path / "s.plan")
    # the two-cell measure misses it: the loop spans four cells
    from etnapatrol.field.export import patrol_path
    path = patrol_path(Square(), "etna", moves=60, start=(4, 6))
    assert path.illegal_moves == 0 and len({tuple(c) for c in path.cells[3:]}) == 4
    assert path_metrics(path.cells[None], path.patrol_map.interest, path.patrol_map.metric_mask)["stuck_steps"][0] == 0
    line = one_line_warning(err, "export")
    assert code == 0 and "the path is stuck: 57 of its 60 moves (from step 3) go round the same 4 cells" in line


def one_line_warning(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"etnapatrol {command}: warning: ")
    return lines[0]


def test_export_says_how_often_it_masked_an_agents_move(capsys, run_copy, tmp_path):
    from etnapatrol.cli.train import load_run_agent
    from etnapatrol.runs.store import Run

    out_dir, run_dir = run_copy
    code, out, err = run_cli(capsys, "export", run_dir, "--moves", "40", "-o", tmp_path / "p.plan")
    assert code == 0, err
    mission = out.splitlines()[-1]
    # counted again by hand: the steps where the agent's own greedy move (no mask) is illegal
    run = Run(run_dir)
    env = run.make_env(max_steps=40, start="takeoff")
    agent = load_run_agent(run, "best", env)
    obs, _ = env.reset(seed=0)
    illegal_wanted = 0
    for _ in range(40):
        mask = env.unwrapped.action_masks()
        illegal_wanted += int(not mask[int(agent.predict(obs, True)[0])])
        obs, *_ = env.step(int(agent.predict(obs, True, mask)[0]))
    if illegal_wanted:
        assert f"masked {illegal_wanted} of the agent's 40 moves" in mission
    else:
        assert "the agent never chose a move out of the area" in mission


def test_export_warns_when_the_run_is_not_finished(capsys, run_copy, tmp_path):
    out_dir, run_dir = run_copy
    (run_dir / "done.json").unlink()
    code, out, err = run_cli(capsys, "export", run_dir, "--moves", "5", "-o", tmp_path / "p.plan")
    assert code == 0 and f"warning: run {run_dir.name} is not finished" in err


def test_a_target_that_fails_only_when_written_is_still_one_line(capsys, monkeypatch, tmp_path):
    """A write that no up-front check can foresee (a read-only mount, a full disk): the results
    are printed, then one line names the flag, the path and why, exit 2."""
    import builtins

    target = tmp_path / "x.json"
    real_open = builtins.open

    def refusing_open(path, *args, **kwargs):
        if str(path) == str(target):
            raise OSError(30, "Read-only file system")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing_open)
    code, out, err = run_cli(capsys, "baselines", "--episodes", "1", "--max-steps", "5", "--policies", "greedy",
                             "--json", str(target))
    line = one_line_error(err, "baselines")
    assert code == 2 and f"--json {target}: cannot write it (Read-only file system)" in line
