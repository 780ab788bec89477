"""sgmm: the sg-mm mobile-manipulation simulator as gymnasium environments.

A Husky base carries a UR5 arm; in the end-effector-centric setting of
N^2M^2 a motion generator moves the gripper through the task's 6D goals
and the action (normalised linear and angular velocity) drives the base
only, so that the arm's IK stays solvable and the base does not collide.
The simulation is the Rust crate ``mm-env``; this package is a thin layer.

    import gymnasium as gym
    import sgmm  # registers the ids

    env = gym.make("sgmm/CrossRoom-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    vec = sgmm.MobileManipulationVectorEnv("cross-room", num_envs=8)
    policy = sgmm.SacPolicy("runs/cross-room/n2m2/seed-0/sac.safetensors")
    action = policy(obs)
"""

from __future__ import annotations

import gymnasium as gym

from . import _sgmm
from .env import ACTION_SPACE, SCENE_IDS, MobileManipulationEnv, observation_space
from .policy import SacPolicy
from .vector import MobileManipulationVectorEnv

#: The state vector's parts: ``(name, start, end)`` index ranges.
STATE_LAYOUT = [tuple(x) for x in _sgmm.state_layout()]

#: The scene names (``configs/scenes/``).
SCENES = list(_sgmm.scenes())

__all__ = [
    "ACTION_SPACE",
    "SCENES",
    "SCENE_IDS",
    "STATE_LAYOUT",
    "MobileManipulationEnv",
    "MobileManipulationVectorEnv",
    "SacPolicy",
    "observation_space",
]


def _register() -> None:
    for env_id, scene in SCENE_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="sgmm.env:MobileManipulationEnv",
                kwargs={"scene": scene},
                vector_entry_point="sgmm.vector:MobileManipulationVectorEnv",
            )


_register()
