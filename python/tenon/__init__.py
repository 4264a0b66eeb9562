"""tenon's simulated peg-in-hole task for Python.

``import tenon`` registers ``tenon/PegInHole-v0`` with Gymnasium::

    import gymnasium as gym
    import tenon

    env = gym.make("tenon/PegInHole-v0", start_mode="random")
    obs, info = env.reset(seed=0)

:class:`tenon.VectorEnv` steps several environments on Rust threads.
"""

from tenon._tenon import IMAGE_SIDE, NUM_ACTIONS
from tenon.env import PegInHoleEnv, settings_json
from tenon.vector import VectorEnv

ENV_ID = "tenon/PegInHole-v0"

__all__ = [
    "ENV_ID",
    "IMAGE_SIDE",
    "NUM_ACTIONS",
    "PegInHoleEnv",
    "VectorEnv",
    "register_envs",
    "settings_json",
]


def register_envs() -> None:
    """Registers ``tenon/PegInHole-v0`` (once; Gymnasium's plugin entry point calls it too)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="tenon.env:PegInHoleEnv",
            vector_entry_point="tenon.vector:VectorEnv",
            nondeterministic=False,
        )


register_envs()
