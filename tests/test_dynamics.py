"""The patrol dynamics (SPEC §2): hand-computed episodes, and the batched kernels held to a plain
per-cell reference model over random maps, actions and parameters."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap, PatrolParams
from etnapatrol.problem.dynamics import neighbour_table
from etnapatrol.problem.metrics import metrics_from_visit_times
from reference_model import ReferencePatrol

N, NE, E, SE, S, SW, W, NW = range(8)


def corridor(n=4, interest=None, **kwargs):
    grid = np.ones((1, n), bool)
    m = PatrolMap.from_arrays(grid, interest=interest, name="corridor", takeoff=(0, 0))
    return PatrolEnv(map=m, obs="channels", start="takeoff", **kwargs)


def test_corridor_by_hand():
    env = corridor(max_steps=6)
    env.reset(seed=0)
    # Reset: the start is a visit at t=0: S=0 there, R_abs loses 20% of 255.
    np.testing.assert_allclose(env.absolute_interest(), [[204, 255, 255, 255]])
    np.testing.assert_allclose(env.relative_interest(), [[0, 255, 255, 255]])
    # E into an unvisited cell of interest 255 from R=0: gradient 255 -> r_max.
    _, r, *_ = env.step(E)
    assert r == pytest.approx(1.0)
    np.testing.assert_allclose(env.relative_interest(), [[0.05 * 204, 0, 255, 255]])
    # W back to the cell just left: r_min (Table 4.1).
    _, r, *_ = env.step(W)
    assert r == pytest.approx(-0.5)
    np.testing.assert_allclose(env.absolute_interest(), [[153, 204, 255, 255]])
    # N is off the grid: -C_illegal, the agent stays, S still recovers and resets under it.
    _, r, _, _, info = env.step(N)
    assert r == pytest.approx(-5.0) and env.agent_cell == (0, 0) and info["illegal_moves"] == 1
    np.testing.assert_allclose(env.relative_interest(), [[0, 0.1 * 204, 255, 255]])
    # E again: back to the cell left two moves ago, which is still "the cell just left".
    _, r, *_ = env.step(E)
    assert r == pytest.approx(-0.5)
    # E into cell 2: gradient 255 - 0 -> r_max.
    _, r, *_ = env.step(E)
    assert r == pytest.approx(1.0)
    # E into cell 3, the last one.
    _, r, terminated, truncated, info = env.step(E)
    assert r == pytest.approx(1.0)
    assert truncated and not terminated
    # Visits: cell 0 at t=0, 2; cell 1 at 1, 4; cell 2 at 5; cell 3 at 6. kappa = 1.
    assert info["kappa"] == pytest.approx(1.0) and info["coverage"] == pytest.approx(1.0)
    mu = [(0 + 2) / 2, (1 + 3) / 2, 5 / 1, 6 / 1]  # mean waits, from t = 0 (eq. 4.6)
    assert info["t_mean"] == pytest.approx(sum(mu) / 4)
    assert info["t_eff"] == pytest.approx(sum(mu) / 4)
    np.testing.assert_array_equal(env.visit_counts(), [[2, 2, 1, 1]])
    metrics = env.episode_metrics()
    assert metrics.full_coverage_step == 6 and metrics.illegal_moves == 1
    # longest wait: cell 3, unvisited from t=0 to t=6
    assert metrics.worst_idleness == 6


def test_backtrack_and_first_visit_options():
    env = corridor(backtrack_reward="gradient")
    env.reset(seed=0)
    env.step(E)
    _, r, *_ = env.step(W)  # R(0) = 0.05 * 204 = 10.2, R(1) = 0
    assert r == pytest.approx(-0.5 + 1.5 * 10.2 / 255)

    interest = np.array([[255, 51, 255, 255]])
    env = corridor(interest=interest)
    env.reset(seed=0)
    _, r, *_ = env.step(E)  # gradient 51 - 0: not a full reward under the gradient rule
    assert r == pytest.approx(-0.5 + 1.5 * 51 / 255)
    env = corridor(interest=interest, first_visit_reward="max")
    env.reset(seed=0)
    _, r, *_ = env.step(E)
    assert r == pytest.approx(1.0)


def test_five_visits_empty_a_cell_and_floor():
    env = corridor(n=2, recovery_rate=1.0)  # S recovers at once, so only R_abs matters
    env.reset(seed=0)
    for _ in range(6):
        env.step(E)
        env.step(W)
    np.testing.assert_allclose(env.absolute_interest(), [[0, 0]])
    env = corridor(n=2, preset="ancestor", recovery_rate=1.0)
    env.reset(seed=0)
    for _ in range(6):
        env.step(E)
        env.step(W)
    assert env.absolute_interest().min() < 0  # the ancestor does not floor R_abs


def test_ancestor_reward_law_by_hand():
    """SPEC §2: r = (5.505 / 255) (dR - 255) + 5, clipped to [-6, 5]."""
    interest = np.array([[255, 128, 255, 255]])
    env = corridor(interest=interest, preset="ancestor")
    env.reset(seed=0)
    _, r, *_ = env.step(E)  # R(1) = 128; R(0) = S * R_abs = 0.1 * (255 - 0.2 * 255) after the reset's visit
    assert r == pytest.approx(5.505 / 255 * (128 - 0.1 * 204 - 255) + 5)
    env.reset(seed=0)
    _, r, *_ = env.step(N)
    assert r == -10.0


def test_relevance_reward_by_hand():
    """reward="relevance": the line read at R(p'), not at the gradient."""
    interest = np.array([[255, 102, 255, 255]])
    env = corridor(interest=interest, reward="relevance", r_min=0.0)
    env.reset(seed=0)
    _, r, *_ = env.step(E)  # R(1) = 102: 0 + 1 * 102 / 255, whatever R(0) is
    assert r == pytest.approx(0.4)
    _, r, *_ = env.step(E)
    assert r == pytest.approx(1.0)
    _, r, *_ = env.step(W)  # the cell just left: r_min
    assert r == pytest.approx(0.0)


@pytest.mark.parametrize("horizon", [4.0, None])  # None: the map's metric cells, 4 here
def test_idleness_reward_by_hand(horizon):
    """reward="idleness": -0.5 + 1.5 * w(p') * min(I(p') / horizon, 1), I the moves since the last
    visit (the horizon before the first), w = R_abs0 / max R_abs0; previews say the same."""
    interest = np.array([[255, 102, 255, 51]])  # weights 1, 0.4, 1, 0.2
    env = corridor(interest=interest, reward="idleness", idleness_horizon=horizon,
                   backtrack_reward="gradient", max_steps=20)
    env.reset(seed=0)  # cell 0 visited at t = 0
    expected = [
        (E, 0.1),    # t=1, cell 1 never visited: 0.4 * 1
        (E, 1.0),    # t=2, cell 2 never visited: 1 * 1
        (W, -0.2),   # t=3, cell 1 last visited at 1: 0.4 * 2/4
        (W, 1.0),    # t=4, cell 0 last visited at 0: 1 * 4/4
        (N, -5.0),   # t=5, illegal: no visit
        (E, -0.05),  # t=6, cell 1 last visited at 3: 0.4 * 3/4
        (E, 1.0),    # t=7, cell 2 last visited at 2: 1 * min(5/4, 1)
        (E, -0.2),   # t=8, cell 3 never visited: 0.2 * 1
    ]
    for t, (action, reward) in enumerate(expected, start=1):
        preview = env.preview_rewards()[action]
        _, r, *_ = env.step(action)
        assert r == pytest.approx(reward, abs=1e-12), f"move {t}"
        assert preview == r, f"move {t}"


def test_idleness_reward_keeps_the_backtrack_and_first_visit_rules():
    interest = np.array([[255, 102, 255, 51]])
    env = corridor(interest=interest, reward="idleness", idleness_horizon=4.0, first_visit_reward="max")
    env.reset(seed=0)
    assert [env.step(a)[1] for a in (E, W, E, E, E)] == pytest.approx([1.0, -0.5, -0.5, 1.0, 1.0])


@pytest.mark.parametrize("s_reset, same", [(0.0, True), (0.1, False)])
def test_the_gradient_law_is_the_relevance_law_when_s_resets_to_zero(s_reset, same):
    """Finding: with s_reset = 0 the drone's own cell has R = 0 at every move (it was reset when
    the drone arrived), so the thesis' gradient R(p') - R(p) is the relevance R(p') collected."""
    rng = np.random.default_rng(0)
    grid = rng.random((5, 6)) < 0.8
    grid[2, 2] = True
    interest = np.where(grid, rng.choice([64, 128, 191, 255], size=grid.shape), 0)
    m = PatrolMap.from_arrays(grid, interest, takeoff=(2, 2))
    envs = [PatrolEnv(map=m, obs="position", start="takeoff", reward=law, s_reset=s_reset)
            for law in ("gradient", "relevance")]
    for env in envs:
        env.reset(seed=0)
    rewards = np.array([[env.step(a)[1] for env in envs] for a in rng.integers(8, size=300)])
    assert np.array_equal(rewards[:, 0], rewards[:, 1]) == same


def test_ego_observation_by_hand():
    grid = np.array([[1, 1, 0], [1, 1, 1]], bool)
    interest = np.array([[255, 128, 0], [64, 191, 255]])
    m = PatrolMap.from_arrays(grid, interest=interest, takeoff=(0, 0))
    env = PatrolEnv(map=m, obs="ego", start="takeoff", max_steps=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape == (5, 3, 5)
    assert (obs[4] == 1).all()  # the battery is full
    # The drone at (0, 0) sits at the centre (1, 2): the map fills rows 1..2, columns 2..4.
    np.testing.assert_array_equal(obs[0], [[0, 0, 0, 0, 0], [0, 0, 1, 1, 0], [0, 0, 1, 1, 1]])
    np.testing.assert_array_equal(obs[1], [[0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 0]])
    np.testing.assert_allclose(obs[3, 1:, 2:], [[204 / 255, 128 / 255, 0], [64 / 255, 191 / 255, 1]], atol=1e-6)
    obs, *_ = env.step(SE)  # now at (1, 1): the map shifts up-left by one row and one column
    np.testing.assert_allclose(obs[4], 0.75)  # one move of four flown
    np.testing.assert_array_equal(obs[0], [[0, 1, 1, 0, 0], [0, 1, 1, 1, 0], [0, 0, 0, 0, 0]])
    np.testing.assert_array_equal(obs[1, 0:2, 1:4], [[1, 0, 0], [0, 1, 0]])
    # R/255 beside the channels observation's, shifted
    channels = PatrolEnv(map=m, obs="channels", start="takeoff")
    channels.reset(seed=0)
    ch, *_ = channels.step(SE)
    np.testing.assert_allclose(obs[2, 0:2, 1:4], ch[3], atol=1e-6)
    np.testing.assert_allclose(obs[3, 0:2, 1:4], ch[4], atol=1e-6)


def test_terminate_on_illegal():
    env = corridor(terminate_on_illegal=True)
    env.reset(seed=0)
    _, r, terminated, truncated, _ = env.step(N)
    assert terminated and not truncated and r == -5.0


def test_neighbour_table_respects_mask_and_edges():
    grid = np.array([[1, 1, 0], [1, 1, 1]], bool)
    table = neighbour_table(grid)
    assert table[0, N] == -1 and table[0, E] == 1 and table[0, SE] == 4 and table[0, S] == 3
    assert table[1, E] == -1  # (0, 2) is not flyable
    assert table[4, NE] == -1 and table[4, E] == 5 and table[5, NW] == 1


@pytest.mark.parametrize("params", [
    {},
    {"preset": "ancestor"},
    {"first_visit_reward": "max", "backtrack_reward": "gradient", "recovery_rate": 0.13, "s_reset": 0.3},
    {"visit_decay": 0.5, "r_max": 2.0, "r_min": -1.0, "illegal_penalty": 3.0},
    {"reward": "relevance", "r_min": 0.0},
    {"reward": "relevance", "zero_reward": -0.2, "backtrack_reward": "gradient"},
    {"reward": "idleness", "backtrack_reward": "gradient"},
    {"reward": "idleness", "idleness_horizon": 7.0, "first_visit_reward": "max", "zero_reward": 0.0},
])
def test_kernels_match_the_reference_model(params):
    rng = np.random.default_rng(len(params))
    for trial in range(3):
        grid = rng.random((5, 6)) < 0.75
        grid[2, 2] = True
        interest = np.where(grid, rng.choice([64, 128, 191, 255], size=grid.shape), 0)
        m = PatrolMap.from_arrays(grid, interest=interest, takeoff=(2, 2))
        env = PatrolEnv(map=m, obs="channels", start="takeoff", max_steps=200, **params)
        env.reset(seed=trial)
        ref_kwargs = {k: v for k, v in env.params.__dict__.items()
                      if k not in ("max_steps", "start", "terminate_on_illegal")}
        ref = ReferencePatrol(grid, interest, (2, 2), **ref_kwargs)
        for t in range(200):
            a = int(rng.integers(8))
            obs, reward, _, _, info = env.step(a)
            ref_reward, ref_illegal = ref.step(a)
            assert reward == pytest.approx(ref_reward, abs=1e-9), f"step {t}"
            assert env.agent_cell == ref.pos
            np.testing.assert_allclose(env.relative_interest(), ref.R, atol=1e-9)
            np.testing.assert_allclose(env.absolute_interest(), ref.R_abs, atol=1e-9)
            # channels observation: R / 255 and R_abs / 255
            np.testing.assert_allclose(obs[3], ref.R / 255, atol=1e-6)
            np.testing.assert_allclose(obs[4], ref.R_abs / 255, atol=1e-6)
        expected = metrics_from_visit_times(ref.visit_times, interest, grid, 200, ref.illegal)
        got = env.episode_metrics()
        for name in ("kappa", "t_mean", "t_eff", "coverage", "avg_idleness", "worst_idleness",
                     "illegal_moves", "full_coverage_step"):
            assert getattr(got, name) == pytest.approx(getattr(expected, name), rel=1e-9), name
        assert info["kappa"] == pytest.approx(expected.kappa)
        assert info["t_mean"] == pytest.approx(expected.t_mean)


def test_rgb_observation_colours():
    grid = np.array([[1, 1, 0], [1, 1, 1]], bool)
    m = PatrolMap.from_arrays(grid, takeoff=(0, 0))
    env = PatrolEnv(map=m, obs="rgb", start="takeoff")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 2, 3) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, 0, 0], [1, 0, 0])  # agent red
    np.testing.assert_array_equal(obs[:, 0, 2], [0, 1, 0])  # impassable green
    np.testing.assert_array_equal(obs[:, 1, 1], [0, 0, 0])  # unvisited black
    obs, *_ = env.step(E)
    # the start cell, just left: R = 0.05 * 204, grey level 1 - R / 255
    np.testing.assert_allclose(obs[:, 0, 0], 1 - 0.05 * 204 / 255, rtol=1e-6)
    np.testing.assert_array_equal(obs[:, 0, 1], [1, 0, 0])


def test_position_observation():
    grid = np.ones((3, 5), bool)
    env = PatrolEnv(map=PatrolMap.from_arrays(grid, takeoff=(2, 1)), obs="position", start="takeoff")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [1.0, 0.25])


def test_params_validation_messages():
    with pytest.raises(ValueError, match="recovery_rate"):
        PatrolParams(recovery_rate=-0.1).validate()
    with pytest.raises(ValueError, match="r_max"):
        PatrolParams(r_max=-1.0).validate()
    with pytest.raises(ValueError, match="unknown dynamics preset"):
        PatrolParams.preset("lake")
    with pytest.raises(TypeError, match="did you mean 'visit_decay'"):
        PatrolEnv(map=PatrolMap.from_arrays(np.ones((2, 2), bool)), visit_decy=0.1)
    with pytest.raises(ValueError, match="observation"):
        PatrolEnv(map=PatrolMap.from_arrays(np.ones((2, 2), bool)), obs="pixels")


@pytest.mark.parametrize("mirror", range(3))
@pytest.mark.parametrize("obs", ["ego", "channels"])
def test_mirrors_map_transitions_onto_the_mirrored_map(mirror, obs):
    """dynamics.MIRRORS: flying perm[a] on the mirrored map is the mirror image of flying a."""
    from etnapatrol.problem.dynamics import MIRRORS

    axes, permutation = MIRRORS[mirror]
    rng = np.random.default_rng(mirror)
    grid = rng.random((5, 6)) < 0.8
    grid[2, 2] = True
    interest = np.where(grid, rng.choice([64, 128, 191, 255], size=grid.shape), 0)
    flip = lambda a: np.flip(a, axes)  # noqa: E731 - negative axes: the same on maps and images
    takeoff_mirrored = (4 - 2 if -2 in axes else 2, 5 - 2 if -1 in axes else 2)
    env = PatrolEnv(map=PatrolMap.from_arrays(grid, interest, takeoff=(2, 2)), obs=obs, start="takeoff")
    mirrored = PatrolEnv(map=PatrolMap.from_arrays(flip(grid), flip(interest), takeoff=takeoff_mirrored),
                         obs=obs, start="takeoff")
    o, _ = env.reset(seed=0)
    om, _ = mirrored.reset(seed=0)
    np.testing.assert_array_equal(np.flip(o, axes), om)
    for _ in range(60):
        a = int(rng.integers(8))
        o, r, *_ = env.step(a)
        om, rm, *_ = mirrored.step(int(permutation[a]))
        assert r == pytest.approx(rm)
        np.testing.assert_allclose(np.flip(o, axes), om, atol=1e-6)
