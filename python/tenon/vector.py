"""``tenon.VectorEnv``: environments stepped together on Rust threads, the GIL released."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv as _GymVectorEnv
from gymnasium.vector.utils import batch_space

import tenon._tenon as _tenon
from tenon.env import count, flag, observation_space, seed_value, settings_json, unpack

#: The most environments a vector holds, and the most threads it steps them on (tenon's own
#: bounds).
MAX_ENVS = 4096
MAX_THREADS = 256


class VectorEnv(_GymVectorEnv):
    """``num_envs`` peg-in-hole environments of one setting, stepped on Rust threads.

    Same-step autoreset (``metadata["autoreset_mode"]``): an environment whose episode ends
    is reset within the step; its observation is then the next episode's first, and
    ``infos["final_obs"]`` / ``infos["final_info"]`` hold the last. Episode seeds derive
    from ``seed``, the environment's index and its episode count, so results are the same
    bits for any ``threads``. Keyword arguments are the task's settings, as for
    :class:`tenon.PegInHoleEnv`.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        seed: int = 0,
        threads: int | None = None,
        wrench_mz: bool = False,
        **settings: Any,
    ) -> None:
        self.num_envs = count("num_envs", num_envs, 1, MAX_ENVS)
        if threads is None:
            threads = max(1, min(self.num_envs, os.cpu_count() or 1, MAX_THREADS))
        threads = count("threads", threads, 1, MAX_THREADS)
        seed = seed_value("seed", seed)
        wrench_mz = flag("wrench_mz", wrench_mz)
        self._env = _tenon.VecEnv(
            self.num_envs, settings_json(settings), seed, threads, wrench_mz
        )
        self.single_observation_space = observation_space(wrench_mz)
        self.single_action_space = spaces.Discrete(_tenon.NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seed = seed_value("seed", seed)
        if options:
            raise ValueError(f"reset options {options!r}: this vector takes none")
        self._started = True
        obs = unpack(*self._env.reset(None if seed is None else int(seed)), n=self.num_envs)
        return obs, {}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        acts = np.asarray(actions).reshape(-1)
        if acts.shape[0] != self.num_envs:
            raise ValueError(f"{acts.shape[0]} actions for {self.num_envs} environments")
        if not np.issubdtype(acts.dtype, np.integer) or acts.dtype == np.bool_:
            raise ValueError(f"actions {actions!r}: give integer indices")
        if np.any(acts < 0) or np.any(acts >= _tenon.NUM_ACTIONS):
            raise ValueError(f"actions {actions!r}: each an index 0..{_tenon.NUM_ACTIONS - 1}")
        packed, rewards, terminated, truncated, infos, finals = self._env.step(
            [int(a) for a in acts]
        )
        obs = unpack(*packed, n=self.num_envs)
        vinfo: dict[str, Any] = {}
        for i, (info, final) in enumerate(zip(infos, finals)):
            if final is not None:
                vinfo = self._add_info(
                    vinfo, {"final_obs": unpack(*final), "final_info": dict(info)}, i
                )
            vinfo = self._add_info(vinfo, info, i)
        return (
            obs,
            np.asarray(rewards, dtype=np.float64),
            np.asarray(terminated, dtype=np.bool_),
            np.asarray(truncated, dtype=np.bool_),
            vinfo,
        )
