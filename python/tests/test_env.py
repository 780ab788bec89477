"""The gymnasium environments of ``sgmm`` against gymnasium's checks, the
Rust simulator's own numbers and bad input."""

import json
import math
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import sgmm

REFERENCE = json.loads((pathlib.Path(__file__).parent / "data" / "reference.json").read_text())


@pytest.mark.parametrize("scene", sgmm.SCENES)
def test_every_scene_passes_gymnasiums_env_checker(scene):
    env = sgmm.MobileManipulationEnv(scene, render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_the_ids_are_registered_and_the_layout_tiles_the_state():
    for env_id, scene in sgmm.SCENE_IDS.items():
        env = gym.make(env_id)
        assert env.unwrapped.scene == scene
        env.close()
    ends = [end for _, _, end in sgmm.STATE_LAYOUT]
    starts = [start for _, start, _ in sgmm.STATE_LAYOUT]
    assert starts[0] == 0 and starts[1:] == ends[:-1]
    assert ends[-1] == sgmm.MobileManipulationEnv().observation_space["state"].shape[0] == 41


def _fingerprint(seed):
    env = sgmm.MobileManipulationEnv("dynamic-scene")
    obs, _ = env.reset(seed=seed)
    acc = [obs["map"].tobytes().hex()[:64], obs["state"].tolist()]
    for k in range(5):
        obs, r, *_ = env.step(np.array([0.5, 0.3 * (k % 3 - 1)], np.float32))
        acc.append(float(r))
    return json.dumps(acc)


def test_a_seed_gives_the_same_episode_in_another_process():
    here = _fingerprint(11)
    code = (
        "import sys; sys.path.insert(0, %r); import test_env; print(test_env._fingerprint(11))"
        % str(pathlib.Path(__file__).parent)
    )
    there = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout.strip()
    assert here == there
    assert _fingerprint(12) != here


def test_rewards_of_fixed_actions_are_mm_envs():
    env = sgmm.MobileManipulationEnv(
        REFERENCE["scene"], failure_threshold=REFERENCE["failure_threshold"]
    )
    env.reset(seed=REFERENCE["reset_seed"])
    rewards = []
    for a in REFERENCE["actions"]:
        _, r, terminated, truncated, _ = env.step(np.array(a, np.float32))
        rewards.append(np.float32(r))
        if terminated or truncated:
            break
    assert len(rewards) == len(REFERENCE["rewards"])
    np.testing.assert_array_equal(
        np.array(rewards, np.float32), np.array(REFERENCE["rewards"], np.float32)
    )


def test_the_oracle_from_python_completes_what_it_completes_in_rust():
    ref = REFERENCE["oracle"]
    env = sgmm.MobileManipulationEnv("cross-room", failure_threshold=REFERENCE["failure_threshold"])
    completed = []
    for seed in ref["episode_seeds"]:
        env.reset(options={"episode_seed": seed})
        while True:
            _, _, terminated, truncated, info = env.step(env.oracle_action())
            if terminated or truncated:
                completed.append(info["episode"]["task_completed"])
                break
    assert completed == ref["task_completed"]
    tcr = 100.0 * sum(completed) / len(completed)
    assert tcr == ref["tcr"] and tcr >= 80.0


def test_the_vector_env_matches_single_envs_and_gymnasiums_sync_vector_env():
    n, seed = 4, 21
    overrides = {"scene.obstacles": 2}
    native = sgmm.MobileManipulationVectorEnv(
        "cross-room", num_envs=n, overrides=overrides, failure_threshold=3
    )
    reference = SyncVectorEnv(
        [
            lambda: sgmm.MobileManipulationEnv(
                "cross-room", overrides=overrides, failure_threshold=3
            )
        ]
        * n,
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    obs, _ = native.reset(seed=seed)
    ref_obs, _ = reference.reset(seed=seed)
    assert native.observation_space.contains(obs)
    single = sgmm.MobileManipulationEnv("cross-room", overrides=overrides)
    for i in range(n):
        one, _ = single.reset(seed=seed + i)
        np.testing.assert_array_equal(obs["state"][i], one["state"])
        np.testing.assert_array_equal(obs["map"][i], one["map"])
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(120):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rew, term, trunc, info = native.step(actions)
        ref_obs, ref_rew, ref_term, ref_trunc, ref_info = reference.step(actions)
        for key in ("map", "state"):
            np.testing.assert_array_equal(obs[key], ref_obs[key])
        np.testing.assert_array_equal(rew, ref_rew.astype(np.float32))
        np.testing.assert_array_equal(term, ref_term)
        np.testing.assert_array_equal(trunc, ref_trunc)
        np.testing.assert_array_equal(info["_ik_failure"], ref_info["_ik_failure"])
        np.testing.assert_array_equal(info["ik_failure"][info["_ik_failure"]],
                                      ref_info["ik_failure"][ref_info["_ik_failure"]])
        if "episode" in info:
            mask = info["_episode"]
            ended += int(mask.sum())
            np.testing.assert_array_equal(mask, ref_info["_episode"])
            for key in ("ik_failures", "base_collisions", "task_completed", "perfect"):
                np.testing.assert_array_equal(
                    info["episode"][key][mask], ref_info["episode"][key][mask]
                )
        assert obs["map"].dtype == np.uint8 and obs["state"].dtype == np.float32
        assert rew.dtype == np.float32 and term.dtype == np.bool_
    assert ended >= n, "episodes ended and were reset"
    native.close()
    reference.close()


def test_make_vec_uses_the_native_vector_env():
    envs = gym.make_vec("sgmm/Warehouse-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, sgmm.MobileManipulationVectorEnv)
    obs, _ = envs.reset(seed=0)
    assert obs["map"].shape == (3, 30, 30)
    envs.step(envs.action_space.sample())
    envs.close()


@pytest.mark.parametrize(
    "action, error, words",
    [
        (np.zeros(3, np.float32), ValueError, "shape"),
        (np.zeros((1, 2), np.float32), ValueError, "shape"),
        (np.array(["a", "b"]), TypeError, "dtype"),
        (np.array([math.nan, 0.0], np.float32), ValueError, "finite"),
        (np.array([1.5, 0.0], np.float32), ValueError, "[-1, 1]"),
    ],
)
def test_bad_actions_raise_and_leave_the_episode_going(action, error, words):
    env = sgmm.MobileManipulationEnv()
    env.reset(seed=0)
    with pytest.raises(error, match=None) as raised:
        env.step(action)
    assert words in str(raised.value)
    env.step(np.zeros(2, np.float32))


def test_stepping_a_finished_episode_or_before_reset_raises():
    env = sgmm.MobileManipulationEnv(failure_threshold=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    for _ in range(10_000):
        *_, terminated, truncated, info = env.step(np.array([-1.0, 1.0], np.float32))
        if terminated or truncated:
            break
    assert "episode" in info and info["episode"]["ik_failures"] + info["episode"]["base_collisions"] > 0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset()
    env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        ({"scene": "kitchen"}, ValueError, "unknown scene `kitchen`"),
        ({"overrides": {"env.no_such_key": 1}}, ValueError, "no_such_key"),
        ({"overrides": {"robot.dt": 0.1}}, ValueError, "unknown key `robot.dt`"),
        ({"overrides": {"env.dt": 5.0}}, ValueError, "env.dt"),
        ({"overrides": {"env.dt": "fast"}}, ValueError, "[env]"),
        ({"overrides": {"env.dt": object()}}, TypeError, "env.dt"),
        ({"overrides": {"scene.obstacles": -1}}, ValueError, "scene"),
        ({"failure_threshold": 0}, ValueError, "failure_threshold"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
    ],
)
def test_bad_configurations_name_what_is_wrong(kwargs, error, words):
    with pytest.raises(error) as raised:
        sgmm.MobileManipulationEnv(**kwargs)
    assert words in str(raised.value)


def test_overrides_reach_the_simulator():
    slow = sgmm.MobileManipulationEnv(overrides={"env.max_linear_speed": 0.1, "env.reward.action_change": 0.0})
    fast = sgmm.MobileManipulationEnv()
    a, b = slow.reset(seed=5)[0], fast.reset(seed=5)[0]
    np.testing.assert_array_equal(a["state"], b["state"])
    s1 = slow.step(np.array([1.0, 0.0], np.float32))[0]["state"]
    s2 = fast.step(np.array([1.0, 0.0], np.float32))[0]["state"]
    assert not np.array_equal(s1, s2)
    with pytest.raises(ValueError, match="episode_seed"):
        fast.reset(options={"episode": 3})


def test_a_trained_sac_actor_loads_and_acts_as_in_rust():
    data = pathlib.Path(__file__).parent / "data"
    ref = json.loads((data / "sac-tiny.json").read_text())
    policy = sgmm.SacPolicy(data / "sac-tiny.safetensors")
    maps = np.array(ref["maps"], np.float32).reshape(-1, 30, 30)
    states = np.array(ref["states"], np.float32)
    actions = policy(maps, states)
    np.testing.assert_array_equal(actions, np.array(ref["actions"], np.float32))
    one = policy({"map": maps[0].astype(np.uint8), "state": states[0]})
    np.testing.assert_array_equal(one, actions[0])
    env = sgmm.MobileManipulationEnv()
    obs, _ = env.reset(seed=REFERENCE["reset_seed"])
    np.testing.assert_array_equal(policy(obs), actions[0])
    with pytest.raises(ValueError, match="states"):
        policy(maps, states[:, :40])
    with pytest.raises(ValueError, match="reference.json: not a safetensors file"):
        sgmm.SacPolicy(data / "reference.json")
    with pytest.raises(ValueError, match="no-such.safetensors"):
        sgmm.SacPolicy(data / "no-such.safetensors")
