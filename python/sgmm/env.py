"""The simulator of one scene as a ``gymnasium.Env``."""

from __future__ import annotations

from typing import Any, Mapping, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _sgmm

#: gymnasium ids and the scene each one runs.
SCENE_IDS = {
    "sgmm/CrossRoom-v0": "cross-room",
    "sgmm/Warehouse-v0": "warehouse",
    "sgmm/HomeScene-v0": "home-scene",
    "sgmm/DynamicScene-v0": "dynamic-scene",
}


def observation_space(map_side: int, state_dim: int) -> spaces.Dict:
    """The observation space: the robot-centric occupancy map (0 free, 1
    occupied) and the state vector (``STATE_LAYOUT`` names its parts)."""
    return spaces.Dict(
        {
            "map": spaces.Box(0, 1, (map_side, map_side), np.uint8),
            "state": spaces.Box(-np.inf, np.inf, (state_dim,), np.float32),
        }
    )


#: The action space: normalised linear and angular velocity of the base.
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)


def as_action(action: Any, shape: tuple) -> np.ndarray:
    """``action`` as a C-contiguous ``float32`` array of ``shape``, or a
    ``ValueError`` / ``TypeError`` naming what is wrong (the simulator then
    rejects values that are not finite or not in [-1, 1])."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise TypeError(
            f"an action is a real-valued array, got dtype {a.dtype} "
            f"(the action space is {ACTION_SPACE})"
        )
    if a.shape != shape:
        raise ValueError(
            f"an action has shape {shape} (linear and angular velocity in [-1, 1]), "
            f"got {a.shape}"
        )
    return np.ascontiguousarray(a, dtype=np.float32)


class MobileManipulationEnv(gym.Env):
    """A Husky base with a UR5 arm in one of the paper's four scenes, in the
    end-effector-centric setting of N^2M^2: a motion generator moves the
    gripper through the task's goals and the action drives the base only.

    ``overrides`` takes the keys ``cargo xtask ... --set`` takes for the
    simulator (``"env.dt"``, ``"env.reward.collision"``,
    ``"scene.obstacles"``, ...). ``failure_threshold`` ends an episode once IK
    failures or collisions exceed it (the paper's 20); ``training=True``
    gives training episodes (``env.train_task``).

    ``info`` holds the step's flags (``ik_failure``, ``collision``,
    ``subgoal``, ``success``, ``joint_speed_violation``) and, on the last
    step of an episode, ``episode``: its terms of the paper's metrics
    (``ik_failures`` for AIKF, ``base_collisions`` for ABC,
    ``task_completed`` for TCR, ``perfect`` for PSR, and more).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scene: str = "cross-room",
        render_mode: Optional[str] = None,
        overrides: Optional[Mapping[str, Any]] = None,
        failure_threshold: int = 20,
        training: bool = False,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported: one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.scene = scene
        self.render_mode = render_mode
        self._sim = _sgmm.Simulator(
            scene, dict(overrides or {}), int(failure_threshold), bool(training)
        )
        self._sim.record_trace(render_mode == "rgb_array")
        self.observation_space = observation_space(self._sim.map_side, self._sim.state_dim)
        self.action_space = ACTION_SPACE
        self.goal_names = list(self._sim.goal_names)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """``options={"episode_seed": k}`` starts the simulator's episode
        ``k`` itself (the seeds ``cargo xtask`` evaluates on) instead of
        the next episode of ``seed``'s sequence."""
        super().reset(seed=seed)
        options = dict(options or {})
        episode_seed = options.pop("episode_seed", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: only 'episode_seed'")
        if seed is None and not getattr(self, "_seeded", False):
            seed = int(self.np_random.integers(0, 2**63))
        if seed is not None:
            self._seeded = True
        m, s = self._sim.reset(
            None if seed is None else int(seed),
            None if episode_seed is None else int(episode_seed),
        )
        return {"map": m, "state": s}, {}

    def step(self, action):
        a = as_action(action, (2,))
        m, s, reward, terminated, truncated, info = self._sim.step(a)
        return {"map": m, "state": s}, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render_rgb()
        return None

    def oracle_action(self) -> np.ndarray:
        """The scripted oracle's action for the current state: the
        reference controller (TCR >= 80% on every scene), for
        demonstrations."""
        return self._sim.oracle_action()

    def episode_metrics(self) -> dict:
        """The current episode's counts so far."""
        return self._sim.episode_metrics()
