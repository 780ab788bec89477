"""A native vector environment: ``n`` simulators stepped together in Rust."""

from __future__ import annotations

from typing import Any, Mapping, Optional

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _sgmm
from .env import ACTION_SPACE, as_action, observation_space

_STEP_FLAGS = ("ik_failure", "collision", "subgoal", "success", "joint_speed_violation")
_EPISODE_TERMS = {
    "ik_failures": "ep_ik_failures",
    "base_collisions": "ep_base_collisions",
    "completed": "ep_completed",
    "task_completed": "ep_task_completed",
    "perfect": "ep_perfect",
    "steps": "ep_steps",
    "return": "ep_return",
    "goals_reached": "ep_goals_reached",
    "goals": "ep_goals",
}


class MobileManipulationVectorEnv(VectorEnv):
    """``num_envs`` environments of one scene, stepped in one call on a
    Rust thread pool with the interpreter's lock released.

    Autoreset is gymnasium's ``NEXT_STEP``: the step after an episode ends
    resets that environment (its action is ignored; reward 0, neither
    terminated nor truncated). ``reset(seed=s)`` seeds environment ``i``
    with ``s + i``, as a single ``MobileManipulationEnv`` reset with
    ``s + i``. ``infos`` follow gymnasium's vector convention: an array per
    key and a boolean mask ``_key``; the step flags are masked out on
    autoreset steps, ``episode`` (a dict of arrays) is present where an
    episode ended.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        scene: str = "cross-room",
        num_envs: int = 8,
        overrides: Optional[Mapping[str, Any]] = None,
        failure_threshold: int = 20,
        training: bool = False,
        threads: int = 0,
    ):
        self._sim = _sgmm.VectorSimulator(
            scene,
            int(num_envs),
            dict(overrides or {}),
            int(failure_threshold),
            bool(training),
            int(threads),
        )
        self.scene = scene
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(
            self._sim.map_side, self._sim.state_dim
        )
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = False

    def reset(self, *, seed=None, options: Optional[dict] = None):
        if isinstance(seed, (list, tuple)):
            raise ValueError(
                "reset takes one integer seed (environment i gets seed + i), not a list"
            )
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**62))
        if seed is not None:
            self._seeded = True
        maps, states = self._sim.reset(None if seed is None else int(seed))
        return {"map": maps, "state": states}, {}

    def step(self, actions):
        a = as_action(actions, (self.num_envs, 2))
        out = self._sim.step(a)
        live = ~out["reset"]
        infos: dict = {}
        for key in _STEP_FLAGS:
            infos[key] = out[key]
            infos["_" + key] = live
        ended = out["ended"]
        if ended.any():
            infos["episode"] = {name: out[src] for name, src in _EPISODE_TERMS.items()}
            infos["_episode"] = ended
        obs = {"map": out["map"], "state": out["state"]}
        return obs, out["reward"], out["terminated"], out["truncated"], infos

    def oracle_actions(self) -> np.ndarray:
        """The oracle's actions for every environment, ``(num_envs, 2)``."""
        return self._sim.oracle_actions()

    def close_extras(self, **kwargs):
        self._sim = None
