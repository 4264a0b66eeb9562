"""The Gymnasium environment: one simulated peg-in-hole cell."""

from __future__ import annotations

import json
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import tenon._tenon as _tenon


def settings_json(settings: dict[str, Any]) -> str:
    """The settings of a simulated task as the extension reads them.

    ``settings`` holds the training configuration's task keys (``start_mode``,
    ``max_steps``, ``hole_estimate_error_mm``, ``randomization`` ...) and ``peg`` (a
    name, ``"round"`` or ``"rectangular"``, or a dict such as ``{"shape": "round",
    "diameter_mm": 16}``), ``sim`` (``geometry``, ``compliance``, ``contact``,
    ``grasp``), ``sensor`` and ``camera`` (a dict, or ``False`` for no camera). ``shape``
    with an optional ``size_mm`` (a diameter, or two sides) is a shorthand for ``peg``.
    ``None`` values are left out (the default stays).
    """
    s = {k: v for k, v in settings.items() if v is not None}
    for k, v in s.items():
        _check_value(k, v)
    shape = s.pop("shape", None)
    size = s.pop("size_mm", None)
    if shape is not None or size is not None:
        if "peg" in s:
            raise ValueError("give either peg or shape/size_mm, not both")
        shape = shape or "round"
        if not isinstance(shape, str):
            raise ValueError(f"shape {shape!r}: give 'round' or 'rectangular'")
        if size is None:
            s["peg"] = shape
        elif shape == "round":
            if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, float, np.number)):
                raise ValueError(f"a round peg's size_mm is one diameter, not {size!r}")
            s["peg"] = {"shape": "round", "diameter_mm": float(size)}
        elif shape == "rectangular":
            sides = list(np.atleast_1d(size)) if not isinstance(size, str) else [size]
            if len(sides) != 2 or not all(
                isinstance(v, (int, float, np.number)) and not isinstance(v, (bool, np.bool_))
                for v in sides
            ):
                raise ValueError(f"a rectangular peg's size_mm is two sides, not {size!r}")
            s["peg"] = {"shape": "rectangular", "sides_mm": [float(v) for v in sides]}
        else:
            raise ValueError(f"shape {shape!r}: give 'round' or 'rectangular'")
    try:
        return json.dumps(s, default=_plain)
    except (TypeError, ValueError) as e:
        raise ValueError(f"tenon settings: {e}") from e


#: The largest seed: seeds are unsigned 64-bit integers.
MAX_SEED = 2**64 - 1
#: Bound on the nesting of a settings value (a table of tables of lists ...).
MAX_DEPTH = 8
#: Bound on a settings list's length (tenon's own lists are shorter still).
MAX_LIST = 4096


def _check_value(key: str, value: Any, depth: int = 0) -> None:
    """Refuses a settings value that tenon's reader could not report by key: a non-finite
    number, something that is not a number, string, boolean, list or dict, or a structure too
    deep or too long. The error names the key (``sim.contact.friction``)."""
    if depth > MAX_DEPTH:
        raise ValueError(f"tenon setting {key}: nested deeper than {MAX_DEPTH}")
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or isinstance(value, str):
        return
    if isinstance(value, int):
        if not -(2**63) <= value <= MAX_SEED:
            raise ValueError(f"tenon setting {key} = {value}: too large for a setting")
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"tenon setting {key} = {value}: give a finite number")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"tenon setting {key}: key {k!r} is not a string")
            _check_value(f"{key}.{k}", v, depth + 1)
        return
    if isinstance(value, (list, tuple)):
        if len(value) > MAX_LIST:
            raise ValueError(f"tenon setting {key}: a list of {len(value)}, at most {MAX_LIST}")
        for i, v in enumerate(value):
            _check_value(f"{key}[{i}]", v, depth + 1)
        return
    raise ValueError(
        f"tenon setting {key} = {value!r}: give a number, string, boolean, list or dict"
    )


def flag(name: str, value: Any) -> bool:
    """A boolean argument: ``True`` or ``False`` (a numpy bool too), nothing else."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ValueError(f"{name} = {value!r}: give True or False")


def count(name: str, value: Any, lo: int, hi: int) -> int:
    """An integer argument in ``[lo, hi]`` (not a bool, not a float)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} = {value!r}: give an integer from {lo} to {hi}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} = {value}: give an integer from {lo} to {hi}")
    return int(value)


def seed_value(name: str, value: Any) -> int:
    """A seed: an integer in ``[0, 2**64 - 1]``."""
    return count(name, value, 0, MAX_SEED)


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as plain numbers and lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{value!r} is not a setting value")


def observation_space(with_mz: bool = False) -> spaces.Dict:
    """``image`` (the camera's 1x100x100 crop), ``pose`` (the TCP relative to the estimated
    hole centre, metres, and its rotation vector from straight down, radians, both in the
    estimated hole frame turned by the wrist turn AASM chose) and ``wrench``
    (the F/T reading less its value at the start: Fx Fy Fz in N, Mx My in N m, and Mz with
    ``wrench_mz``)."""
    side = _tenon.IMAGE_SIDE
    return spaces.Dict(
        {
            "image": spaces.Box(0, 255, (1, side, side), np.uint8),
            "pose": spaces.Box(-np.inf, np.inf, (6,), np.float32),
            "wrench": spaces.Box(-np.inf, np.inf, (6 if with_mz else 5,), np.float32),
        }
    )


def unpack(image: bytes, pose: bytes, wrench: bytes, n: int | None = None) -> dict[str, np.ndarray]:
    """Packed bytes from the extension as arrays (a batch of ``n`` when given)."""
    side = _tenon.IMAGE_SIDE
    lead = () if n is None else (n,)
    img = np.frombuffer(image, dtype=np.uint8).reshape(*lead, 1, side, side)
    p = np.frombuffer(pose, dtype="<f4").reshape(*lead, 6)
    w = np.frombuffer(wrench, dtype="<f4").reshape(*lead, -1)
    return {"image": img.copy(), "pose": p.astype(np.float32), "wrench": w.astype(np.float32)}


class PegInHoleEnv(gym.Env):
    """The paper's peg-in-hole task on tenon's contact simulator.

    Actions are ``Discrete(33)`` with tenon's indices (11 directions x 3 sizes in the tool
    frame). Every step is a move guarded by the three-layer cushioning structure; ``info``
    has the TCS level of its last reading (``tcs_level``: safe, warning, dangerous),
    ``success``, ``aborted``, ``offset_mm`` (the peg's bottom centre from the estimated hole
    centre, in the plate's plane), ``retreats``, ``stopped``, ``penalty``, ``steps`` and
    ``polls``. ``reset(seed=s)`` starts the episode of seed ``s``, the same bits every time;
    ``reset()`` draws the next seed from the environment's generator.

    Keyword arguments are the task's settings (see :func:`settings_json`), plus
    ``wrench_mz`` (observe Mz too), ``cell_seed`` and ``render_mode`` (``"rgb_array"``: the
    camera crop as an RGB image).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: str | None = None,
        wrench_mz: bool = False,
        cell_seed: int = 0,
        **settings: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: give None or 'rgb_array'")
        self.render_mode = render_mode
        wrench_mz = flag("wrench_mz", wrench_mz)
        cell_seed = seed_value("cell_seed", cell_seed)
        self._env = _tenon.Env(settings_json(settings), cell_seed, wrench_mz)
        self.observation_space = observation_space(wrench_mz)
        self.action_space = spaces.Discrete(_tenon.NUM_ACTIONS)
        self._last: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seed = seed_value("seed", seed)
        if options:
            raise ValueError(
                f"reset options {options!r}: this environment takes none (its settings are "
                "the keyword arguments of gymnasium.make)"
            )
        super().reset(seed=seed)
        if seed is not None:
            episode = int(seed)
        else:
            episode = int(self.np_random.integers(0, 2**63))
        obs = unpack(*self._env.reset(episode))
        self._last = obs
        return obs, {"episode_seed": episode}

    def step(self, action):
        if self._last is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if not isinstance(action, (int, np.integer)) or isinstance(action, bool):
            raise ValueError(f"action {action!r}: give an integer index 0..{_tenon.NUM_ACTIONS - 1}")
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"action {action!r}: give an index 0..{_tenon.NUM_ACTIONS - 1}")
        packed, reward, terminated, truncated, info = self._env.step(a)
        obs = unpack(*packed)
        self._last = obs
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array" or self._last is None:
            return None
        return np.repeat(self._last["image"][0][:, :, None], 3, axis=2)
