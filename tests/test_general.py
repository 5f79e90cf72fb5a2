"""The general patrol (issue 21, item 6): a fixed-size drone-centred window, the map generator,
the map-pool environment, the ``general`` preset and ``etnapatrol export --policy general``."""

import json
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from etnapatrol.classical import make_baseline
from etnapatrol.cli import main
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.problem.env import PatrolEnv, PatrolVectorEnv
from etnapatrol.problem.mapgen import INTEREST_LEVELS, SYMMETRIES, map_pool, random_map, symmetries, symmetry
from etnapatrol.problem.maps import MapError, load_map
from etnapatrol.runs.config import GENERAL_WINDOW, RunConfig

WINDOW = (20, 20)
POOL = {"shipped": ["etna"], "symmetric": True, "generated": 3, "seed": 5, "sides": [8, 12]}


def _random_moves(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return [int(a) for a in rng.integers(0, 8, n)]


# -- the fixed window -----------------------------------------------------------------------

@pytest.mark.parametrize("patrol_map", ["etna", "alps", random_map(1, (9, 13))], ids=["etna", "alps", "random"])
def test_the_window_has_one_shape_on_every_map_and_the_drone_at_its_centre(patrol_map):
    env = PatrolEnv(map=patrol_map, obs="ego", window=WINDOW)
    obs, _ = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape == (5, 2 * WINDOW[0] - 1, 2 * WINDOW[1] - 1)
    centre = (WINDOW[0] - 1, WINDOW[1] - 1)
    for action in _random_moves(env, 40):
        obs, *_ = env.step(action)
        # the drone's cell: flyable, visited, its relevance just reset (s_reset = 0)
        assert obs[0][centre] == 1 and obs[1][centre] == 1 and obs[2][centre] == 0
        assert env.observation_space.contains(obs)


def test_a_larger_window_is_todays_ego_view_with_blocked_cells_around_it():
    etna = load_map("etna")
    height, width = etna.shape
    plain, wide = PatrolEnv(map=etna, obs="ego"), PatrolEnv(map=etna, obs="ego", window=WINDOW)
    own = PatrolEnv(map=etna, obs="ego", window=etna.shape)  # a map of the window's size
    rows = slice(WINDOW[0] - height, WINDOW[0] + height - 1)
    cols = slice(WINDOW[1] - width, WINDOW[1] + width - 1)
    observations = [env.reset(seed=7)[0] for env in (plain, wide, own)]
    for action in _random_moves(plain, 60, seed=1):
        a, b, c = observations
        np.testing.assert_array_equal(c, a)
        np.testing.assert_array_equal(b[:, rows, cols], a)
        outside = np.ones(b.shape[1:], dtype=bool)
        outside[rows, cols] = False
        assert not b[:4, outside].any()          # beyond the map: impassable, unvisited, no relevance
        assert np.all(b[4] == b[4, 0, 0])        # the battery is the same everywhere
        observations = [env.step(action)[0] for env in (plain, wide, own)]


def test_a_map_larger_than_the_window_is_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"more than the observation window of 12 x 12"):
        PatrolEnv(map="etna", obs="ego", window=(12, 12))
    with pytest.raises(ValueError, match=r'use obs="ego"'):
        PatrolEnv(map="etna", obs="rgb", window=WINDOW)


def test_gymnasium_check_env_passes_on_a_pool_with_a_window():
    env = gymnasium.make("etnapatrol/Patrol-v0", map="etna", obs="ego", window=WINDOW, pool=POOL, max_steps=20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


# -- the map generator ----------------------------------------------------------------------

def test_the_eight_symmetries_carry_grid_interest_and_takeoff_along():
    etna = load_map("etna")
    maps = symmetries(etna)
    assert [m.name for m in maps] == ["etna"] + [f"etna-{n}" for n in list(SYMMETRIES)[1:]]
    assert len({m.grid.tobytes() + bytes(m.shape) for m in maps}) == 8
    for m in maps:
        assert m.grid[m.takeoff] and m.interest[m.takeoff] == etna.interest[etna.takeoff]
        assert m.n_flyable == etna.n_flyable and m.interest.sum() == etna.interest.sum()
    turned = symmetry(etna, "rot90")
    assert turned.shape == (15, 16) and "anchor" not in turned.metadata
    back = symmetry(symmetry(turned, "rot90"), "rot180")
    np.testing.assert_array_equal(back.grid, etna.grid)
    np.testing.assert_array_equal(back.interest, etna.interest)
    assert back.takeoff == etna.takeoff
    with pytest.raises(MapError, match="unknown symmetry 'rot45'"):
        symmetry(etna, "rot45")


def test_a_random_map_is_reproducible_connected_and_has_a_takeoff():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no MapWarning: nothing is unreachable
        maps = [random_map(seed, (14, 11)) for seed in (0, 0, 1)]
    a, again, other = maps
    np.testing.assert_array_equal(a.grid, again.grid)
    np.testing.assert_array_equal(a.interest, again.interest)
    assert not np.array_equal(a.grid, other.grid) or not np.array_equal(a.interest, other.interest)
    for m in maps:
        assert m.shape == (14, 11) and len(m.area_sizes) == 1 and not m.transit.any()
        assert m.grid[m.takeoff]
        assert set(np.unique(m.interest[m.grid])) <= set(INTEREST_LEVELS) and not m.interest[~m.grid].any()


def test_a_generated_map_is_written_as_a_map_folder_and_read_back(tmp_path):
    m = random_map(4, (12, 12), anchor=(46.5, 9.8))
    loaded = load_map(m.save(tmp_path / "unseen"))
    np.testing.assert_array_equal(loaded.grid, m.grid)
    np.testing.assert_array_equal(loaded.interest, m.interest)
    assert loaded.takeoff == m.takeoff and loaded.metadata["anchor"]["lat"] == 46.5


def test_the_pool_holds_the_symmetries_and_the_random_maps_and_fits_its_window():
    pool = map_pool(**POOL)
    assert len(pool) == 8 + 3 and pool[0].name == "etna" and pool[-1].name == "random-7"
    assert all(8 <= side <= 12 for m in pool[8:] for side in m.shape)
    assert [m.name for m in map_pool(**POOL)] == [m.name for m in pool]
    with pytest.raises(MapError, match="more than the window of 15 x 15"):
        map_pool(**POOL, window=(15, 15))


def test_maps_generate_writes_a_folder_that_maps_show_reads(tmp_path, capsys):
    folder = tmp_path / "unseen"
    assert main(["maps", "generate", "-o", str(folder), "--seed", "2", "--shape", "13,11",
                 "--anchor", "46.5,9.8"]) == 0
    assert "13 rows x 11 columns" in capsys.readouterr().out and (folder / "preview.png").is_file()
    assert main(["maps", "show", str(folder)]) == 0
    assert main(["maps", "generate", "-o", str(folder)]) == 2
    assert "already exists" in capsys.readouterr().err
    turned = tmp_path / "etna90"
    assert main(["maps", "generate", "--from", "etna", "--symmetry", "rot90", "-o", str(turned)]) == 0
    assert load_map(turned).shape == (15, 16)


# -- the map-pool environment ---------------------------------------------------------------

def test_each_reset_draws_a_map_and_the_metrics_are_the_episodes_own():
    env = PatrolEnv(map="etna", obs="ego", window=WINDOW, pool=POOL, max_steps=40)
    seen = set()
    for episode in range(12):
        env.reset(seed=episode)
        flown = env.patrol_map
        seen.add(flown.name)
        # the same episode on that map alone: same start (its take-off copy), same moves
        start = env.agent_cell
        alone = PatrolEnv(map=flown, obs="ego", window=WINDOW, max_steps=40)
        alone.reset(seed=0)
        alone.dynamics.reset(np.zeros(1, dtype=np.int64), np.array([start[0] * flown.shape[1] + start[1]]))
        for action in _random_moves(env, 40, seed=episode):
            _, r, _, _, info = env.step(action)
            _, r_alone, _, _, info_alone = alone.step(action)
            assert r == r_alone
        assert info == info_alone
        assert info["kappa"] == pytest.approx(env.episode_metrics().kappa)
    assert len(seen) > 3


def test_a_pool_vector_env_flies_each_sub_env_as_the_single_pool_env():
    n, steps = 4, 25
    venv = PatrolVectorEnv(n, map="etna", obs="ego", window=WINDOW, pool=POOL, max_steps=10)
    singles = [PatrolEnv(map="etna", obs="ego", window=WINDOW, pool=POOL, max_steps=10) for _ in range(n)]
    obs, _ = venv.reset(seed=11)
    single_obs = [env.reset(seed=11 + i)[0] for i, env in enumerate(singles)]
    maps = {m.name for m in venv.episode_maps}
    rng = np.random.default_rng(0)
    for _ in range(steps):
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(obs[i], single_obs[i])
            assert venv.episode_maps[i].name == env.patrol_map.name
        actions = rng.integers(0, 8, n)
        was_done = [env.elapsed_steps >= 10 for env in singles]
        obs, rewards, _, truncated, infos = venv.step(actions)
        maps |= {m.name for m in venv.episode_maps}
        for i, env in enumerate(singles):
            if was_done[i]:  # the vector env's autoreset step
                single_obs[i], _ = env.reset()
                assert rewards[i] == 0
                continue
            single_obs[i], r, _, trunc, info = env.step(int(actions[i]))
            assert rewards[i] == r and truncated[i] == trunc and infos["kappa"][i] == info["kappa"]
    assert len(maps) > 2


def test_a_pool_env_is_evaluated_on_its_own_map():
    env = PatrolEnv(map="alps", obs="ego", window=WINDOW, pool=POOL, max_steps=20)
    env.reset(seed=0)  # its episode flies a pool map; the test flies the Alps
    result = evaluate_policy(make_baseline("greedy"), env, n_episodes=2)
    assert result.map_name == "alps" and result.visit_counts.shape[1:] == (15, 16)


# -- the general preset, train and export ---------------------------------------------------

def test_the_general_preset_trains_on_the_pool_through_the_window():
    config = RunConfig.create(map="etna", preset="general", budget="smoke")
    assert tuple(config.env["window"]) == GENERAL_WINDOW and config.env["obs"] == "ego"
    assert "preset=general" in config.describe()
    assert RunConfig.from_dict(config.to_dict()).run_hash() == config.run_hash()
    env = config.make_training_env()
    assert isinstance(env, PatrolVectorEnv) and len(env.pool) == 2 * 8 + 16
    assert env.single_observation_space.shape == (5, 39, 39)


@pytest.fixture(scope="module")
def general_run(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    assert main(["train", "--preset", "general", "--budget", "smoke", "--no-progress", "--out", str(runs)]) == 0
    (folder,) = [p for p in runs.iterdir() if p.is_dir()]
    return folder


@pytest.fixture(scope="module")
def unseen_map(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps") / "unseen"
    random_map(101, (17, 13), anchor=(46.5, 9.8)).save(folder)
    return folder


@pytest.fixture(scope="module")
def general_kept(general_run, tmp_path_factory):
    """The general run's best weights as a kept policy file (scripts/general_goal.py's record)."""
    from etnapatrol.runs.store import Run
    from etnapatrol.study.context import save_kept_policy

    return save_kept_policy(Run(general_run), tmp_path_factory.mktemp("kept") / "general-smoke-seed0-best.pt", "general")


@pytest.mark.parametrize("how", ["dir", "run", "weights", "kept"])
def test_export_flies_the_general_agent_on_a_map_it_never_saw(general_run, general_kept, unseen_map, tmp_path,
                                                              capsys, how):
    given = {"dir": ["--dir", str(general_run.parent)], "run": ["--weights", str(general_run)],
             "weights": ["--weights", str(general_run / "agent.pt")], "kept": ["--weights", str(general_kept)]}[how]
    out = tmp_path / "unseen.plan"
    assert main(["export", "--policy", "general", "--map", str(unseen_map), *given, "--moves", "60",
                 "-o", str(out)]) == 0
    assert out.stat().st_size > 0 and "on random-101, 60 moves" in capsys.readouterr().out


@pytest.mark.parametrize("how", ["run", "weights", "kept"])
def test_export_flies_the_general_agent_with_a_lookahead(general_run, general_kept, unseen_map, tmp_path, capsys,
                                                         how):
    """--lookahead D searches the general agent's Q on the new map's dynamics (issue 21: the depth
    that met item 6's goal on the unseen map), from a run folder, a bare agent.pt or a kept policy."""
    weights = {"run": general_run, "weights": general_run / "agent.pt", "kept": general_kept}[how]
    out = tmp_path / "unseen-lookahead.plan"
    assert main(["export", "--policy", "general", "--map", str(unseen_map), "--weights", str(weights),
                 "--lookahead", "2", "--moves", "20", "-o", str(out)]) == 0
    assert out.stat().st_size > 0 and "lookahead 2) on random-101, 20 moves" in capsys.readouterr().out


def test_a_kept_general_policy_flies_the_path_of_its_run_best_weights(general_run, general_kept, unseen_map,
                                                                     tmp_path):
    paths = {}
    for name, weights in (("run", general_run / "agent.pt"), ("kept", general_kept)):
        out = tmp_path / f"{name}.geojson"
        assert main(["export", "--policy", "general", "--map", str(unseen_map), "--weights", str(weights),
                     "--moves", "40", "-o", str(out)]) == 0
        paths[name] = [f["geometry"] for f in json.loads(out.read_text())["features"]]
    assert paths["run"] == paths["kept"]


def test_export_general_errors_are_one_line_with_the_fix(general_run, unseen_map, tmp_path, capsys):
    big = random_map(3, (24, 24), anchor=(46.5, 9.8)).save(tmp_path / "big")
    empty = tmp_path / "empty"
    empty.mkdir()
    out = ["-o", str(tmp_path / "x.plan")]
    weights = ["--weights", str(general_run)]
    cases = [
        (["--dir", str(empty), "--map", str(unseen_map)], "no trained general agent under"),
        (["--weights", str(tmp_path / "nope.pt"), "--map", str(unseen_map)], "does not exist"),
        ([*weights, "--map", "atlantis"], "unknown map 'atlantis'"),
        ([*weights, "--map", str(big)], "more than the observation window of 20 x 20"),
        (["--weights", str(general_run / "agent.pt"), "--map", str(big)], "more than the observation window"),
        (["--weights", str(general_run / "config.json"), "--map", str(unseen_map)], "cannot be read"),
    ]
    for argv, message in cases:
        assert main(["export", "--policy", "general", *argv, *out]) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("etnapatrol export: error:") and message in lines[0]
        if "general agent under" in message:
            assert "etnapatrol train --preset general" in lines[0]
    assert main(["export", "--policy", "tour", "--weights", str(general_run), *out]) == 2
    assert "--policy general" in capsys.readouterr().err


def test_evaluate_flies_the_general_agent_on_a_map_it_never_saw(general_run, unseen_map, capsys):
    assert main(["evaluate", str(general_run), "--map", str(unseen_map), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "preset=general" in out and "flown on map 'random-101' (--map)" in out and "kappa" in out


def test_evaluate_on_another_map_names_what_cannot_work(general_run, tmp_path, capsys):
    big = random_map(3, (24, 24), anchor=(46.5, 9.8)).save(tmp_path / "big")
    cases = [([str(general_run), "--map", "atlantis"], "unknown map 'atlantis'"),
             ([str(general_run), "--map", str(big)], "more than the observation window")]
    # a per-map agent's view is its own map's size: the Alps (15 x 16) are not Etna (the smoke run's map)
    per_map = tmp_path / "runs"
    assert main(["train", "--preset", "patrol", "--budget", "smoke", "--no-progress", "--out", str(per_map)]) == 0
    capsys.readouterr()
    (run,) = [p for p in per_map.iterdir() if p.is_dir()]
    cases.append(([str(run), "--map", "alps"], "evaluate it on its own map (leave out --map)"))
    for argv, message in cases:
        assert main(["evaluate", *argv, "--episodes", "1"]) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("etnapatrol evaluate: error:") and message in lines[0], lines
    assert "--preset general" in lines[0]  # the per-map agent's error points at the general agent


def test_runs_list_names_a_general_run_general(general_run, capsys):
    assert main(["runs", "list", "--dir", str(general_run.parent)]) == 0
    out = capsys.readouterr().out
    assert "general" in out and "patrol" not in out
