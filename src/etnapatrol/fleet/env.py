"""The fleet environments (issue 20): N drones patrol one map together.

* :class:`FleetEnv` is a PettingZoo ``ParallelEnv`` (the multi-agent counterpart of Gymnasium's
  API, as DSSE's drone-swarm search): agents ``drone_0 .. drone_{N-1}``, ``reset(seed, options)
  -> (observations, infos)`` and ``step(actions) -> (observations, rewards, terminations,
  truncations, infos)``, every value a dict by agent. It passes PettingZoo's own
  ``parallel_api_test`` (tests/test_fleet_env.py).
* :class:`FleetVectorEnv` is the same fleet, ``num_envs`` episodes at once, as a Gymnasium
  ``VectorEnv`` with one row per (episode, drone): the shape a shared-parameter learner wants
  (every drone's transition enters one replay memory, every drone acts on its own view), so
  that :class:`etnapatrol.learning.agent.DQNAgent` trains a fleet unchanged.

Both wrap :class:`etnapatrol.fleet.dynamics.FleetDynamics`: the single env's dynamics with
several drones sharing one S and one R_abs. Each drone observes the single env's ``ego`` view
((5, 2H-1, 2W-1): flyable, visited, R/255, R_abs/255 centred on the drone, and the battery
left) plus a sixth channel with the other drones' cells in the same frame.

Starts: ``start="random"`` draws N distinct metric cells (drone 0 where a single ``PatrolEnv``
seeded alike starts, the others uniformly among the remaining cells, one after the other);
``start="takeoff"`` puts drone 0 on the map's take-off cell and the others on the cells nearest
to it (shortest 8-connected paths, ties to the lowest cell index), as a team launches its drones
from one place; ``starts=[(row, col), ...]`` names every drone's cell.
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from pettingzoo import ParallelEnv

from ..problem.dynamics import ACTION_NAMES, N_ACTIONS, RUNNING_METRICS, PatrolDynamics
from ..problem.env import RELEVANCES, _check_choice, make_params
from ..field.export import _check_start
from ..problem.maps import MapError, PatrolMap, load_map
from .dynamics import FleetDynamics, SAME_CELL_RULES, SameCellRule

__all__ = ["FleetEnv", "FleetVectorEnv", "agent_names", "check_starts"]


def agent_names(n_drones: int) -> list[str]:
    """The agents of a fleet: ``drone_0`` .. ``drone_{N-1}``."""
    return [f"drone_{k}" for k in range(n_drones)]


def check_starts(patrol_map: PatrolMap, starts: Sequence[Sequence[int]], n_drones: int) -> np.ndarray:
    """Flat cells (D,) of the start cells ``[(row, col), ...]``: one a drone, distinct, each a
    flyable cell of the map's main area (the single export's check); MapError naming the cell and
    the fix otherwise."""
    try:
        pairs = list(starts)
    except TypeError:
        raise MapError(f"--start {starts!r}: give each drone's cell as ROW,COL (two integers)") from None
    if len(pairs) != n_drones:
        raise MapError(f"--start names {len(pairs)} cell(s) for {n_drones} drone(s); give one ROW,COL per drone")
    cells = [row * patrol_map.shape[1] + col for row, col in (_check_start(patrol_map, p) for p in pairs)]
    if len(set(cells)) != len(cells):
        raise MapError(f"--start names one cell twice ({[tuple(p) for p in pairs]}); give every drone a cell "
                       f"of its own")
    return np.array(cells, dtype=np.int64)


class _FleetCommon:
    """What the parallel and the vector fleet env share: map, parameters, dynamics, starts."""

    def _setup(self, map, n_drones, relevance, preset, num_envs, params, same_cell, collision_penalty,
               starts, connectors) -> None:
        self.patrol_map: PatrolMap = map if isinstance(map, PatrolMap) else load_map(map, connectors=connectors)
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)) or n_drones < 1:
            raise ValueError(f"--drones {n_drones!r}: a fleet needs at least one drone; use --drones 1 or more")
        self.relevance = _check_choice("relevance", relevance, RELEVANCES)
        self.same_cell = _check_choice("same_cell rule", same_cell, SAME_CELL_RULES)
        params = dict(params)
        if params.pop("obs", "ego") != "ego":
            raise ValueError("a fleet observes the drone-centred view only: use obs='ego'")
        self.params = make_params(preset, **params)
        if self.params.terminate_on_illegal:
            raise ValueError("terminate_on_illegal=True: a fleet flies its whole battery (no drone leaves "
                             "the episode early); set terminate_on_illegal=False")
        self.dynamics = FleetDynamics(self.patrol_map, self.params, int(n_drones), num_envs, relevance,
                                      same_cell, collision_penalty)
        d = self.dynamics
        if n_drones > len(d.start_cells):
            raise ValueError(f"--drones {n_drones}: map {self.patrol_map.name!r} has only {len(d.start_cells)} "
                             f"cells to start from; use at most {len(d.start_cells)} drones")
        self.n_drones = int(n_drones)
        self._fixed_starts = None if starts is None else check_starts(self.patrol_map, starts, self.n_drones)
        if self._fixed_starts is None and self.params.start == "takeoff":
            self._fixed_starts = d.draw_starts(np.random.default_rng(0), self.n_drones)  # no draw
        shape = d.observation_shape("ego")
        self._single_obs_space = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        self._obs = np.zeros((num_envs, self.n_drones, *shape), dtype=np.float32)
        self.init_kwargs = dict(map=self.patrol_map, n_drones=self.n_drones, relevance=relevance, preset=preset,
                                same_cell=same_cell, collision_penalty=collision_penalty,
                                starts=None if starts is None else [tuple(s) for s in starts], **params)

    def _draw_starts(self, rng: np.random.Generator) -> np.ndarray:
        """Distinct start cells (D,): drone 0 as a single PatrolEnv draws it, the others among the rest."""
        if self._fixed_starts is not None:
            return self._fixed_starts
        return self.dynamics.draw_starts(rng, self.n_drones)

    def _render_rgb(self, b: int, cell_px: int = 24) -> np.ndarray:
        """Thesis 5.1.1's image of env b with every drone red, upscaled to uint8 (H * px, W * px, 3)."""
        d = self.dynamics
        image = PatrolDynamics.observe(d, "rgb", np.empty((d.num_envs, 3, d.height, d.width), dtype=np.float32))[b]
        rows, cols = np.divmod(d.positions[b], d.width)
        image[:, rows, cols] = np.array([1.0, 0.0, 0.0], dtype=np.float32)[:, None]
        frame = (np.transpose(image, (1, 2, 0)) * 255).round().astype(np.uint8)
        return np.repeat(np.repeat(frame, cell_px, axis=0), cell_px, axis=1)

    def _shared_info(self, b: int) -> dict[str, float]:
        kappa, t_mean, t_eff, coverage, illegal = self.dynamics.running_metrics()[b]
        return {"kappa": float(kappa), "t_mean": float(t_mean), "t_eff": float(t_eff),
                "coverage": float(coverage), "illegal_moves": int(illegal)}

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.int64)
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(f"invalid actions {actions.tolist()!r}: use integers in 0..7 ({', '.join(ACTION_NAMES)})")
        return actions


class FleetEnv(_FleetCommon, ParallelEnv):
    """N drones patrolling one map, sharing one S and one R_abs (PettingZoo ``ParallelEnv``).

    Args:
        map: a map name (``"etna"``, ``"alps"``), a map folder or a ``PatrolMap``.
        n_drones: the fleet's size N (>= 1, at most the map's start cells).
        relevance: ``"interest"`` (R_abs0 of the map) or ``"homogeneous"``.
        preset: the dynamics' preset (``"thesis"`` or ``"ancestor"``).
        same_cell: ``"penalized"`` (default, the ancestor's collision penalty), ``"allowed"`` or
            ``"illegal"``: see :mod:`etnapatrol.fleet.dynamics`.
        collision_penalty: the penalty of a shared cell under ``"penalized"`` (None = C_illegal).
        starts: every drone's start cell ``[(row, col), ...]``, or None for ``start``'s rule.
        connectors: ``"interest"`` or ``"transit"`` (maps with connector cells, the Alps).
        render_mode: ``"rgb_array"`` or None.
        **params: any field of :class:`etnapatrol.problem.dynamics.PatrolParams` (``max_steps``,
            ``start``, ``reward``, ``first_visit_reward``, ...); ``obs`` may only be ``"ego"``.

    ``infos[agent]`` holds the fleet's running ``kappa``, ``t_mean``, ``t_eff``, ``coverage`` and
    ``illegal_moves`` (joint visits, every drone's illegal moves), the drone's own
    ``drone_illegal_moves`` and ``shared_steps``, and its legal moves as ``action_mask``.
    With ``n_drones=1`` it makes ``PatrolEnv(obs="ego")``'s rewards and metrics bit for bit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8, "name": "etnapatrol_fleet_v0",
                "is_parallelizable": True}

    def __init__(self, map: str | PatrolMap = "etna", n_drones: int = 2, relevance: str = "interest",
                 preset: str = "thesis", same_cell: SameCellRule = "penalized",
                 collision_penalty: float | None = None, starts: Sequence[Sequence[int]] | None = None,
                 connectors: str = "interest", render_mode: str | None = None, **params: Any):
        self._setup(map, n_drones, relevance, preset, 1, params, same_cell, collision_penalty, starts, connectors)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: choose one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.possible_agents = agent_names(self.n_drones)
        self.agents: list[str] = []
        self.observation_spaces = {a: self._single_obs_space for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        self.np_random, _ = seeding.np_random()
        self._env0 = np.zeros(1, dtype=np.int64)
        self._actions = np.zeros((1, self.n_drones), dtype=np.int64)

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        self.dynamics.reset(self._env0, self._draw_starts(self.np_random)[None])
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(self, actions: dict[str, int]):
        if not self.agents:
            raise ValueError("step() after the episode ended: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"step() needs an action for every drone; missing {', '.join(missing)}")
        self._actions[0] = self._check_actions([actions[a] for a in self.possible_agents])
        rewards, _illegal = self.dynamics.step(self._actions)
        truncated = bool(self.dynamics.elapsed[0] >= self.params.max_steps)
        observations, infos = self._observations(), self._infos()
        agents = self.agents
        rewards = {a: float(rewards[0, k]) for k, a in enumerate(agents)}
        terminations = {a: False for a in agents}
        truncations = {a: truncated for a in agents}
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        self.dynamics.observe("ego", self._obs)
        return {a: self._obs[0, k].copy() for k, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, dict[str, Any]]:
        shared = self._shared_info(0)
        d = self.dynamics
        masks = d.legal_moves()[0]
        return {a: {**shared, "drone_illegal_moves": int(d.drone_illegal_moves[0, k]),
                    "shared_steps": int(d.drone_shared_steps[0, k]), "action_mask": masks[k].copy()}
                for k, a in enumerate(self.possible_agents)}

    # -- what users and policies look at ----------------------------------------------------
    def action_masks(self) -> np.ndarray:
        """Legal moves of every drone, bool (N, 8) (rows in agent order)."""
        return self.dynamics.legal_moves()[0]

    def preview_rewards(self) -> np.ndarray:
        """(N, 8): the reward each drone's moves would get now, each drone alone."""
        return self.dynamics.preview_rewards()[0]

    @property
    def drone_cells(self) -> list[tuple[int, int]]:
        """(row, col) of every drone."""
        return [divmod(int(c), self.dynamics.width) for c in self.dynamics.positions[0]]

    def relative_interest(self) -> np.ndarray:
        """R = S * R_abs (eq. 4.3), (H, W)."""
        return self.dynamics.relative_interest()[0]

    def state(self) -> np.ndarray:
        """The global state (PettingZoo's ``state()``): the single env's ``channels`` image
        (flyable, drone 0, visited, R/255, R_abs/255) with every drone in the second channel."""
        d = self.dynamics
        image = PatrolDynamics.observe(d, "channels", np.empty((1, 5, d.height, d.width), dtype=np.float32))[0]
        rows, cols = np.divmod(d.positions[0], d.width)
        image[1, rows, cols] = 1.0
        return image

    def render(self):
        if self.render_mode == "rgb_array":
            return self._render_rgb(0)
        return None

    def close(self) -> None:
        pass


class FleetVectorEnv(_FleetCommon, VectorEnv):
    """``num_envs`` fleet episodes stepped at once, as a Gymnasium ``VectorEnv`` of
    ``num_envs * n_drones`` rows: row ``b * n_drones + k`` is drone k of episode b.

    A learner with one network sees each drone as an env of its own (decentralized acting,
    centralized replay); the drones of an episode share its S and R_abs and end together. Autoreset
    follows Gymnasium 1.x's default (``NEXT_STEP``), for every drone of an episode at once. Episode
    ``b`` draws its starts from its own generator seeded like ``FleetEnv.reset(seed=seed + b)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, map: str | PatrolMap = "etna", n_drones: int = 2,
                 relevance: str = "interest", preset: str = "thesis", same_cell: SameCellRule = "penalized",
                 collision_penalty: float | None = None, starts: Sequence[Sequence[int]] | None = None,
                 connectors: str = "interest", render_mode: str | None = None, **params: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: use at least one environment")
        self.n_episodes = int(num_envs)
        self._setup(map, n_drones, relevance, preset, self.n_episodes, params, same_cell, collision_penalty,
                    starts, connectors)
        self.num_envs = self.n_episodes * self.n_drones
        self.render_mode = render_mode
        self.single_observation_space = self._single_obs_space
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(self.n_episodes)]
        self._all_episodes = np.arange(self.n_episodes, dtype=np.int64)
        self._autoreset = np.zeros(self.n_episodes, dtype=np.bool_)
        self._active = np.ones(self.n_episodes, dtype=np.bool_)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if isinstance(seed, (int, np.integer)):
            seed = [int(seed) + i for i in range(self.n_episodes)]
        if seed is not None:
            if len(seed) != self.n_episodes:
                raise ValueError(f"got {len(seed)} seeds for {self.n_episodes} fleet episodes")
            self._rngs = [seeding.np_random(s)[0] if s is not None else rng for s, rng in zip(seed, self._rngs)]
        starts = np.stack([self._draw_starts(rng) for rng in self._rngs])
        self.dynamics.reset(self._all_episodes, starts)
        self._autoreset[:] = False
        return self._observations(), self._infos()

    def step(self, actions):
        actions = self._check_actions(np.asarray(actions).reshape(self.n_episodes, self.n_drones))
        resetting = np.flatnonzero(self._autoreset)
        if resetting.size:
            starts = np.stack([self._draw_starts(self._rngs[i]) for i in resetting])
            self.dynamics.reset(resetting, starts)
        np.logical_not(self._autoreset, out=self._active)
        rewards, _illegal = self.dynamics.step(actions, self._active)
        rewards = np.where(self._active[:, None], rewards, 0.0).reshape(self.num_envs)
        truncated = self._active & (self.dynamics.elapsed >= self.params.max_steps)
        self._autoreset = truncated.copy()
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        return (self._observations(), rewards, terminated, np.repeat(truncated, self.n_drones),
                self._infos())

    def _observations(self) -> np.ndarray:
        self.dynamics.observe("ego", self._obs)
        return self._obs.reshape(self.num_envs, *self._single_obs_space.shape).copy()

    def action_masks(self) -> np.ndarray:
        """Legal moves of every row, bool (num_envs * n_drones, 8)."""
        return self.dynamics.legal_moves().reshape(self.num_envs, N_ACTIONS)

    def _infos(self) -> dict[str, np.ndarray]:
        metrics = np.repeat(self.dynamics.running_metrics(), self.n_drones, axis=0)
        ones = np.ones(self.num_envs, dtype=np.bool_)
        infos: dict[str, np.ndarray] = {}
        for k, key in enumerate(RUNNING_METRICS):
            infos[key] = metrics[:, k].astype(np.int64) if key == "illegal_moves" else metrics[:, k].copy()
            infos["_" + key] = ones
        infos["drone_illegal_moves"] = self.dynamics.drone_illegal_moves.reshape(-1).copy()
        infos["shared_steps"] = self.dynamics.drone_shared_steps.reshape(-1).copy()
        infos["_drone_illegal_moves"] = infos["_shared_steps"] = ones
        return infos

    def render(self):
        if self.render_mode == "rgb_array":
            return [self._render_rgb(b) for b in range(self.n_episodes)]
        return None

