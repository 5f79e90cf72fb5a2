"""Gymnasium environments of the patrol problem (SPEC §2).

``PatrolEnv`` is a ``gymnasium.Env``; ``PatrolVectorEnv`` is a numpy-batched
``gymnasium.vector.VectorEnv`` (the model is Gymnasium's ``CartPoleVectorEnv``). Both are thin
wrappers of :class:`etnapatrol.problem.dynamics.PatrolDynamics`: the single env is a batch of one.

    >>> import gymnasium, etnapatrol
    >>> env = gymnasium.make("etnapatrol/Patrol-v0", map="etna", obs="rgb")
    >>> obs, info = env.reset(seed=0)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .dynamics import ACTION_NAMES, N_ACTIONS, PatrolDynamics, PatrolParams, RUNNING_METRICS
from .maps import PatrolMap, load_map

OBS_KINDS = PatrolDynamics.OBS_KINDS
RELEVANCES = ("interest", "homogeneous")
_PARAM_FIELDS = {f.name for f in dataclasses.fields(PatrolParams)}


def make_params(preset: str = "thesis", **params) -> PatrolParams:
    """PatrolParams from a preset and keyword overrides, with a clear error for an unknown name."""
    unknown = set(params) - _PARAM_FIELDS
    if unknown:
        import difflib

        hints = [f"{u!r} (did you mean {difflib.get_close_matches(u, _PARAM_FIELDS, 1)[0]!r}?)"
                 if difflib.get_close_matches(u, _PARAM_FIELDS, 1) else repr(u) for u in sorted(unknown)]
        raise TypeError(f"unknown environment parameter {', '.join(hints)}; "
                        f"known parameters: {', '.join(sorted(_PARAM_FIELDS))}")
    return PatrolParams.preset(preset, **params)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}: choose one of {', '.join(choices)}")
    return value


class _PatrolCommon:
    """What the single and the vector env share: map, parameters, spaces, observation buffer."""

    def _setup(self, map, relevance, obs, preset, num_envs, params, connectors="interest",
               window=None, pool=None) -> None:
        self.patrol_map: PatrolMap = map if isinstance(map, PatrolMap) else load_map(map, connectors=connectors)
        self.relevance = _check_choice("relevance", relevance, RELEVANCES)
        self.obs_kind = _check_choice("observation", obs, OBS_KINDS)
        self.params = make_params(preset, **params)
        self.window = None if window is None else tuple(int(v) for v in window)
        self.dynamics = PatrolDynamics(self.patrol_map, self.params, num_envs, relevance)
        shape = self.dynamics.observation_shape(obs, window)
        #: the maps a reset draws from (None: always ``map``), one PatrolDynamics each
        self.pool: list[PatrolMap] | None = None
        self._members: list[PatrolDynamics] = []
        if pool is not None:
            from .mapgen import pool_maps

            self.pool = pool_maps(pool)
            self._members = [PatrolDynamics(m, self.params, num_envs, relevance) for m in self.pool]
            for m, member in zip(self.pool, self._members):
                if member.observation_shape(obs, window) != shape:
                    raise ValueError(f"pool map {m.name!r} ({m.shape[0]} x {m.shape[1]} cells) gives observations of "
                                     f"shape {member.observation_shape(obs, window)}, map {self.patrol_map.name!r} "
                                     f"{shape}: use obs=\"ego\" with a window=(rows, columns) that holds every map")
        # Float observations in [0, 1] by design (thesis 5.1.1); SB3 users should pass
        # normalize_images=False with a custom CNN (the grid is far smaller than NatureCNN expects).
        self._single_obs_space = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        self._obs = np.zeros((num_envs, *shape), dtype=np.float32)

    def _draw_start(self, rng: np.random.Generator, b: int = 0) -> int:
        return int(self._dynamics_of(b).draw_starts(rng)[0])

    def _dynamics_of(self, b: int) -> PatrolDynamics:
        """The dynamics env b flies: its pool map's in a pool vector env."""
        d = self.dynamics
        return d.members[d.map_of[b]] if isinstance(d, MapPoolDynamics) else d

    def _render_rgb(self, b: int, cell_px: int = 24) -> np.ndarray:
        """The rgb observation of env b as an upscaled uint8 (H * cell_px, W * cell_px, 3) image."""
        d = self._dynamics_of(b)
        image = d.observe("rgb", np.empty((d.num_envs, 3, d.height, d.width), dtype=np.float32))[b]
        frame = (np.transpose(image, (1, 2, 0)) * 255).round().astype(np.uint8)
        return np.repeat(np.repeat(frame, cell_px, axis=0), cell_px, axis=1)

    def _info(self, b: int) -> dict[str, float]:
        kappa, t_mean, t_eff, coverage, illegal = self.dynamics.running_metrics()[b]
        return {"kappa": float(kappa), "t_mean": float(t_mean), "t_eff": float(t_eff),
                "coverage": float(coverage), "illegal_moves": int(illegal)}


class PatrolEnv(_PatrolCommon, gymnasium.Env):
    """One UAV patrolling a grid map (thesis chapter 4; SPEC §2).

    Args:
        map: a map name under ``maps/`` (``"etna"``, ``"alps"``), a map folder, or a ``PatrolMap``.
        relevance: ``"interest"`` (the map's R_abs0) or ``"homogeneous"`` (255 on every cell, thesis 5.1).
        obs: ``"rgb"`` (thesis 5.1.1, (3, H, W)), ``"position"`` ((row, col) / (H-1, W-1)) or
            ``"channels"`` ((5, H, W): flyable, agent, visited, R/255, R_abs/255) or ``"ego"``
            ((5, 2H-1, 2W-1): flyable, visited, R/255, R_abs/255 centred on the drone, beyond the
            map's edge impassable, and the battery left 1 - t / max_steps).
        window: ``obs="ego"`` only: (rows, columns) of the largest map the view holds; the view is
            then (5, 2 rows - 1, 2 columns - 1) on every map that fits, the cells beyond the map
            impassable, so one network flies every such map (default: the map's own size).
        pool: maps to draw from at each reset, so that one agent trains on many maps: a list of
            maps (names, folders, ``PatrolMap``) or a dict of the arguments of
            :func:`etnapatrol.problem.mapgen.map_pool`. ``info`` and the metrics are those of the
            episode's own map (``patrol_map``, ``dynamics``). ``map`` is the map before the first
            reset and the one ``init_kwargs`` rebuilds, so evaluations of a pool env fly ``map``.
        preset: ``"thesis"`` (defaults) or ``"ancestor"`` (the 2020 code the thesis builds on).
        connectors: for a map with connector cells (the Alps): ``"interest"`` (minimal interest,
            the thesis' workaround) or ``"transit"`` (flyable, R_abs0 = 0, counted in no metric).
        render_mode: ``"rgb_array"`` (an upscaled uint8 image) or ``"ansi"`` (text).
        **params: any field of :class:`etnapatrol.problem.dynamics.PatrolParams` (``max_steps``, ``start``,
            ``recovery_rate``, ``s_reset``, ``visit_decay``, ``r_max``, ``r_min``, ``illegal_penalty``,
            ``first_visit_reward``, ``terminate_on_illegal``, ...).

    ``info`` carries the episode's running ``kappa`` (eq. 4.5), ``t_mean``, ``t_eff`` (eq. 4.7),
    ``coverage`` (unweighted) and ``illegal_moves``; :meth:`episode_metrics` gives them all with
    idleness at any time.
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 8}

    def __init__(self, map: str | PatrolMap = "etna", relevance: str = "interest", obs: str = "rgb",
                 preset: str = "thesis", render_mode: str | None = None, connectors: str = "interest",
                 window: tuple[int, int] | None = None, pool: Any = None, **params: Any):
        self._setup(map, relevance, obs, preset, 1, params, connectors, window, pool)
        #: what it takes to build this env again (e.g. as a PatrolVectorEnv for batched evaluation);
        #: without the pool: one map, ``map``
        self.init_kwargs = dict(map=self.patrol_map, relevance=relevance, obs=obs, preset=preset, **params)
        if window is not None:
            self.init_kwargs["window"] = self.window
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: choose one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.observation_space = self._single_obs_space
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._env0 = np.zeros(1, dtype=np.int64)
        self._start = np.zeros(1, dtype=np.int64)
        self._action = np.zeros(1, dtype=np.int64)
        self._max_steps = self.params.max_steps
        self._terminate_on_illegal = self.params.terminate_on_illegal

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.pool is not None:  # the episode's map, then its start
            k = int(self.np_random.integers(len(self.pool)))
            self.patrol_map, self.dynamics = self.pool[k], self._members[k]
        self._start[0] = self._draw_start(self.np_random)
        self.dynamics.reset(self._env0, self._start)
        self.dynamics.observe(self.obs_kind, self._obs)
        return self._obs[0].copy(), self._info(0)

    def step(self, action):
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"invalid action {action!r}: use an integer in 0..7 ({', '.join(ACTION_NAMES)})")
        self._action[0] = action
        rewards, illegal = self.dynamics.step(self._action)
        self.dynamics.observe(self.obs_kind, self._obs)
        terminated = bool(self._terminate_on_illegal and illegal[0])
        truncated = bool(self.dynamics.elapsed[0] >= self._max_steps)
        return self._obs[0].copy(), float(rewards[0]), terminated, truncated, self._info(0)

    # -- what users and policies look at ----------------------------------------------------
    def action_masks(self) -> np.ndarray:
        """Legal moves from the agent cell, bool (8,) (for masked evaluation and MaskablePPO)."""
        return self.dynamics.legal_moves()[0]

    def preview_rewards(self) -> np.ndarray:
        """The reward each of the 8 moves would get now, (8,), without moving."""
        return self.dynamics.preview_rewards()[0]

    @property
    def agent_cell(self) -> tuple[int, int]:
        return divmod(int(self.dynamics.positions[0]), self.dynamics.width)

    @property
    def elapsed_steps(self) -> int:
        return int(self.dynamics.elapsed[0])

    def visit_counts(self) -> np.ndarray:
        return self.dynamics.visit_counts()[0]

    def relative_interest(self) -> np.ndarray:
        """R = S * R_abs (eq. 4.3), (H, W)."""
        return self.dynamics.relative_interest()[0]

    def absolute_interest(self) -> np.ndarray:
        """The current R_abs, (H, W)."""
        return self.dynamics.interest()[0]

    def episode_metrics(self):
        """All metrics of the episode so far (eqs. 4.5 to 4.7 and idleness): an ``EpisodeMetrics``."""
        from .metrics import metrics_from_log

        return metrics_from_log(self.dynamics.visit_log(), self.dynamics.interest0.reshape(self.patrol_map.shape),
                                self.dynamics.metric_mask.reshape(self.patrol_map.shape))[0]

    def render(self):
        if self.render_mode == "rgb_array":
            return self._render_rgb(0)
        if self.render_mode == "ansi":
            return self.ansi()
        return None

    def ansi(self) -> str:
        """The map as text: '#' outside the area, '@' the agent, digits 0-9 the R level, '.' unvisited."""
        R = self.relative_interest()
        visits = self.visit_counts()
        rows = []
        for r in range(self.dynamics.height):
            line = []
            for c in range(self.dynamics.width):
                if (r, c) == self.agent_cell:
                    line.append("@")
                elif not self.patrol_map.grid[r, c]:
                    line.append("#")
                elif visits[r, c] == 0:
                    line.append(".")
                else:
                    line.append(str(min(9, int(R[r, c] / self.params.interest_scale * 10))))
            rows.append(" ".join(line))
        return "\n".join(rows)


class PatrolVectorEnv(_PatrolCommon, VectorEnv):
    """``num_envs`` patrol episodes stepped at once with numpy (Gymnasium's vector API).

    Autoreset follows Gymnasium 1.x's default (``NEXT_STEP``): the step after an episode ends
    resets that env, ignores its action and returns its reset observation with reward 0. Such a
    transition must not enter a replay memory. Sub-env ``i`` draws its start cells from its own
    generator seeded like ``PatrolEnv.reset(seed=seed + i)``, so the trajectories are those of
    ``SyncVectorEnv`` over single ``PatrolEnv`` with the same seeds. With a ``pool``
    (``PatrolEnv``'s), each sub-env draws its episode's map from the same generator first.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 8, map: str | PatrolMap = "etna", relevance: str = "interest",
                 obs: str = "rgb", preset: str = "thesis", render_mode: str | None = None,
                 connectors: str = "interest", window: tuple[int, int] | None = None, pool: Any = None,
                 **params: Any):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs={num_envs!r}: use at least one environment")
        self.num_envs = int(num_envs)
        self._setup(map, relevance, obs, preset, self.num_envs, params, connectors, window, pool)
        if self.pool is not None:  # every sub-env on its own map: the pool's dynamics, routed per env
            self.dynamics = MapPoolDynamics(self._members)
        self.render_mode = render_mode
        self.single_observation_space = self._single_obs_space
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._all_envs = np.arange(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._active = np.ones(self.num_envs, dtype=np.bool_)
        self._max_steps = self.params.max_steps

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if isinstance(seed, int):
            seed = [seed + i for i in range(self.num_envs)]
        if seed is not None:
            if len(seed) != self.num_envs:
                raise ValueError(f"got {len(seed)} seeds for {self.num_envs} environments")
            self._rngs = [seeding.np_random(s)[0] if s is not None else rng for s, rng in zip(seed, self._rngs)]
        self._reset_envs(self._all_envs)
        self._autoreset[:] = False
        self.dynamics.observe(self.obs_kind, self._obs)
        return self._obs.copy(), self._infos()

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if actions.min() < 0 or actions.max() >= N_ACTIONS:
            raise ValueError(f"invalid actions {actions!r}: use integers in 0..7")
        resetting = np.flatnonzero(self._autoreset)
        if resetting.size:
            self._reset_envs(resetting)
        np.logical_not(self._autoreset, out=self._active)
        rewards, illegal = self.dynamics.step(actions, self._active)
        rewards = np.where(self._active, rewards, 0.0)
        terminated = self._active & illegal if self.params.terminate_on_illegal else np.zeros(self.num_envs, bool)
        truncated = self._active & (self.dynamics.elapsed >= self._max_steps)
        self._autoreset = terminated | truncated
        self.dynamics.observe(self.obs_kind, self._obs)
        return self._obs.copy(), rewards, terminated, truncated, self._infos()

    def _reset_envs(self, envs: np.ndarray) -> None:
        """Reset the sub-envs ``envs``, each from its own generator: its map (with a pool), its start."""
        if self.pool is not None:
            self.dynamics.assign(envs, [int(self._rngs[i].integers(len(self.pool))) for i in envs])
        starts = [self._draw_start(self._rngs[i], i) for i in envs]
        self.dynamics.reset(envs, np.array(starts, dtype=np.int64))

    @property
    def episode_maps(self) -> list[PatrolMap]:
        """The map each sub-env's episode flies, (num_envs,)."""
        return [self._dynamics_of(b).map for b in range(self.num_envs)]

    def action_masks(self) -> np.ndarray:
        """Legal moves of every env, bool (num_envs, 8)."""
        return self.dynamics.legal_moves()

    def _infos(self) -> dict[str, np.ndarray]:
        metrics = self.dynamics.running_metrics()
        ones = np.ones(self.num_envs, dtype=np.bool_)
        infos: dict[str, np.ndarray] = {}
        for k, key in enumerate(RUNNING_METRICS):
            infos[key] = metrics[:, k].astype(np.int64) if key == "illegal_moves" else metrics[:, k].copy()
            infos["_" + key] = ones
        return infos

    def render(self):
        if self.render_mode == "rgb_array":
            return [self._render_rgb(b) for b in range(self.num_envs)]
        return None


class MapPoolDynamics:
    """The batch of a pool vector env: sub-env b flies the dynamics of its own map,
    ``members[map_of[b]]``. Each member holds the whole batch, and a sub-env's row is live in its
    map's member only; a step moves each member's live rows (its ``active`` mask), so the
    dynamics stay those of :class:`PatrolDynamics`, written once."""

    def __init__(self, members: list[PatrolDynamics]):
        self.members = members
        self.num_envs = members[0].num_envs
        self.params = members[0].params
        self.map_of = np.zeros(self.num_envs, dtype=np.int64)
        self.rewards = np.zeros(self.num_envs, dtype=np.float64)
        self.illegal = np.zeros(self.num_envs, dtype=np.bool_)
        self._buffers: dict[str, list[np.ndarray]] = {}

    def assign(self, envs: np.ndarray, maps: np.ndarray) -> None:
        """Put the sub-envs ``envs`` on the pool maps ``maps`` (indices), before their reset."""
        self.map_of[envs] = maps

    def _live(self):
        """(member, its rows) for every map some sub-env flies now."""
        for k in np.unique(self.map_of):
            yield self.members[k], self.map_of == k

    def reset(self, envs: np.ndarray, starts: np.ndarray) -> None:
        envs, starts = np.asarray(envs, dtype=np.int64), np.asarray(starts, dtype=np.int64)
        for k in np.unique(self.map_of[envs]):
            on_k = self.map_of[envs] == k
            self.members[k].reset(envs[on_k], starts[on_k])

    def step(self, actions: np.ndarray, active: np.ndarray | None = None):
        active = np.ones(self.num_envs, dtype=np.bool_) if active is None else active
        for member, rows in self._live():
            rewards, illegal = member.step(actions, active & rows)
            self.rewards[rows] = rewards[rows]
            self.illegal[rows] = illegal[rows]
        return self.rewards, self.illegal

    def _gather(self, read) -> np.ndarray:
        out = None
        for member, rows in self._live():
            values = read(member)
            out = np.empty_like(values) if out is None else out
            out[rows] = values[rows]
        return out

    @property
    def elapsed(self) -> np.ndarray:
        return self._gather(lambda m: m.elapsed)

    @property
    def positions(self) -> np.ndarray:
        return self._gather(lambda m: m.positions)

    def observe(self, kind: str, out: np.ndarray) -> np.ndarray:
        buffers = self._buffers.setdefault(kind, [np.empty_like(out) for _ in self.members])
        for k in np.unique(self.map_of):
            rows = self.map_of == k
            out[rows] = self.members[k].observe(kind, buffers[k])[rows]
        return out

    def legal_moves(self) -> np.ndarray:
        return self._gather(lambda m: m.legal_moves())

    def running_metrics(self) -> np.ndarray:
        """(B, 5): each sub-env's running metrics on its own map (``PatrolDynamics.running_metrics``)."""
        return self._gather(lambda m: m.running_metrics().copy())


class SB3ImageObservation(gymnasium.ObservationWrapper):
    """The rgb/channels observation as Stable-Baselines3's CNN policies expect an image: uint8
    in 0..255, channels first, upscaled (nearest neighbour) to at least 36 x 36 cells.

    Our own agents read the thesis' float (3, H, W) image directly; this wrapper exists so that
    SB3's ``CnnPolicy`` (NatureCNN needs 36 x 36) and its ``check_env`` accept the environment.
    """

    def __init__(self, env: gymnasium.Env, min_size: int = 36):
        super().__init__(env)
        channels, height, width = env.observation_space.shape
        self.scale = int(np.ceil(min_size / min(height, width)))
        shape = (channels, height * self.scale, width * self.scale)
        self.observation_space = spaces.Box(0, 255, shape=shape, dtype=np.uint8)

    def observation(self, observation):
        image = (np.asarray(observation) * 255.0).round().astype(np.uint8)
        return np.repeat(np.repeat(image, self.scale, axis=1), self.scale, axis=2)
