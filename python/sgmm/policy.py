"""A trained SAC actor as a numpy policy."""

from __future__ import annotations

import os
from typing import Union

import numpy as np

from . import _sgmm


class SacPolicy:
    """The actor of a run's ``sac.safetensors`` (``runs/<scene>/<method>/seed-<n>/``),
    built with the configuration the file records; runs on the CPU in Rust.

    ``policy(obs)`` takes one observation dict (``map`` ``(30, 30)``,
    ``state`` ``(41,)``) and returns one action ``(2,)``; ``policy(maps,
    states)`` takes batches ``(n, 30, 30)`` and ``(n, 41)`` and returns
    ``(n, 2)``. Deterministic (``tanh`` of the mean, as the evaluations act)
    unless ``deterministic=False``.
    """

    def __init__(self, path: Union[str, os.PathLike], seed: int = 0):
        self._policy = _sgmm.SacPolicy(os.fspath(path), int(seed))
        self.map_side = self._policy.map_side
        self.state_dim = self._policy.state_dim

    def __call__(self, obs_or_maps, states=None, deterministic: bool = True) -> np.ndarray:
        if states is None:
            maps = np.asarray(obs_or_maps["map"], np.float32)[None]
            states = np.asarray(obs_or_maps["state"], np.float32)[None]
            return self._act(maps, states, deterministic)[0]
        maps = np.asarray(obs_or_maps, np.float32)
        states = np.asarray(states, np.float32)
        return self._act(maps, states, deterministic)

    def _act(self, maps, states, deterministic):
        return self._policy.act(
            np.ascontiguousarray(maps), np.ascontiguousarray(states), bool(deterministic)
        )
