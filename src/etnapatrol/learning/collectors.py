"""How the agent steps its environment: one ``gymnasium.Env`` or a ``VectorEnv`` (next-step or
same-step autoreset), behind the same ``observe``/``step`` interface, with the training masks
of ``mask_illegal`` and the numbers of an episode's final info."""

from __future__ import annotations

from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np

from .policy import action_masks_of

__all__ = ["SingleEnvCollector", "VectorEnvCollector", "info_floats", "row_info", "training_masks"]


class SingleEnvCollector:
    """Steps one ``gymnasium.Env``; resets lazily, at the start of the next episode, so that a
    checkpoint taken between episodes holds the env's RNG *before* that reset."""

    n_envs = 1
    vector = False

    def __init__(self, env: gym.Env, obs_shape: tuple[int, ...]) -> None:
        self.env = env
        self.obs = np.zeros((1, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.needs_reset = True
        self.valid = np.ones(1, dtype=bool)

    def observe(self, seed: int | None) -> np.ndarray:
        if self.needs_reset:
            obs, _ = self.env.reset(seed=seed)
            self.obs[0] = obs
            self.needs_reset = False
        return self.obs

    def step(self, actions: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(int(actions[0]))
        self.next_obs[0] = obs
        done = bool(terminated) or bool(truncated)
        self.needs_reset = done
        result = (self.next_obs, np.array([float(reward)], dtype=np.float32),
                  np.array([bool(terminated)]), np.array([bool(truncated)]), self.valid,
                  {0: info} if done else {})
        self.obs, self.next_obs = self.next_obs, self.obs  # the next obs becomes the current one
        return result

    def rng_generators(self) -> list[np.random.Generator]:
        return [self.env.unwrapped.np_random]


class VectorEnvCollector:
    """Steps a ``gymnasium.vector.VectorEnv`` with next-step or same-step autoreset."""

    vector = True

    def __init__(self, env: gym.vector.VectorEnv, obs_shape: tuple[int, ...]) -> None:
        self.env = env
        self.n_envs = int(env.num_envs)
        mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        mode = getattr(mode, "value", mode)
        if mode not in ("NextStep", "SameStep"):
            raise ValueError(f"vector env autoreset_mode {mode!r} is not supported; use "
                             f"AutoresetMode.NEXT_STEP (gymnasium default) or SAME_STEP")
        self.same_step = mode == "SameStep"
        self.obs = np.zeros((self.n_envs, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.store_obs = np.zeros_like(self.obs)
        self.autoreset = np.zeros(self.n_envs, dtype=bool)
        self.needs_reset = True

    def observe(self, seed: int | None) -> np.ndarray:
        if self.needs_reset:
            obs, _ = self.env.reset(seed=seed)
            self.obs[:] = obs
            self.autoreset[:] = False
            self.needs_reset = False
        return self.obs

    def step(self, actions: np.ndarray):
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        done = terminated | truncated
        valid = ~self.autoreset  # next-step mode: this step only reset those envs
        self.store_obs[:] = obs
        final_infos: dict[int, dict] = {}
        done_rows = np.flatnonzero(done & valid)
        if self.same_step:
            if len(done_rows):
                final_obs = infos["final_obs"]
                for i in done_rows:
                    self.store_obs[i] = final_obs[i]
                final_infos = {int(i): row_info(infos.get("final_info", {}), i) for i in done_rows}
        else:
            final_infos = {int(i): row_info(infos, i) for i in done_rows}
            self.autoreset = done.copy()
        self.next_obs[:] = obs
        self.obs, self.next_obs = self.next_obs, self.obs  # keep the caller's obs intact
        return (self.store_obs, np.asarray(rewards, dtype=np.float32), terminated, truncated,
                valid, final_infos)

    def rng_generators(self) -> list[np.random.Generator]:
        generators = []
        for sub_env in getattr(self.env, "envs", []):  # SyncVectorEnv
            generators.append(sub_env.unwrapped.np_random)
        base = self.env.unwrapped
        # a numpy-batched env with one generator per sub-env (PatrolVectorEnv keeps them in _rngs)
        generators.extend(getattr(base, "rngs", None) or getattr(base, "_rngs", None) or [])
        own = getattr(base, "np_random", None)
        if isinstance(own, np.random.Generator):  # (SyncVectorEnv's is the tuple of its envs')
            generators.append(own)
        return generators


def training_masks(env: Any, n_envs: int) -> Callable[[], np.ndarray]:
    """The legal moves (n_envs, n_actions) of a training env's current states, every move allowed
    where none is legal (a cell with no flyable neighbour); rows that autoreset are ignored."""
    action_masks = action_masks_of(env)

    def masks() -> np.ndarray:
        out = np.array(action_masks(), dtype=bool).reshape(n_envs, -1)
        out[~out.any(axis=1)] = True
        return out

    return masks


def row_info(infos: Mapping[str, Any], row: int) -> dict[str, Any]:
    """Info of env ``row`` from a vector env's batched info dict (``_key`` masks honoured)."""
    out = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        if mask is not None and not bool(np.asarray(mask)[row]):
            continue
        try:
            out[key] = value[row]
        except (TypeError, IndexError, KeyError):
            continue
    return out


def info_floats(info: Mapping[str, Any]) -> dict[str, float]:
    """Every real number of an info dict, as float (bools and arrays left out)."""
    out = {}
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            continue
        if isinstance(value, (int, float, np.integer, np.floating)):
            out[key] = float(value)
        elif isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
            out[key] = float(value)
    return out
