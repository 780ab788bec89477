"""Stable-Baselines3's SAC on an `sgmm` environment: an outside learner on
exactly the simulator's semantics (not in the test path).

    bash python/test.sh                                   # builds sgmm
    target/python-venv/bin/pip install "stable-baselines3>=2.4"  # pulls torch
    target/python-venv/bin/python tools/sb3_sac_example.py --steps 5000

Trains on single-goal training episodes of cross-room (`training=True`,
`env.train_task = "segments"`, as the project's default profile does) and
evaluates on the full chain with the paper's failure threshold, printing
the four metrics' terms over the evaluation episodes. A few thousand steps
show the loop working, not learning: the project's own SAC needs about
250,000 (docs/RESULTS.md). Not run on the project's machine: PyPI's torch
wheel brings the CUDA libraries (about 2.5 GB).
"""

from __future__ import annotations

import argparse

import numpy as np

import sgmm


def main() -> None:
    from stable_baselines3 import SAC  # imported here: an optional dependency

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=5_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    train = sgmm.MobileManipulationEnv(
        "cross-room", training=True, overrides={"env.train_task": "segments"}
    )
    model = SAC("MultiInputPolicy", train, batch_size=128, learning_starts=1_000,
                train_freq=10, gradient_steps=1, seed=args.seed, verbose=1)
    model.learn(total_timesteps=args.steps)

    test = sgmm.MobileManipulationEnv("cross-room", failure_threshold=20)
    ends = []
    for e in range(args.episodes):
        obs, _ = test.reset(seed=10_000 + e)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = test.step(action)
            if terminated or truncated:
                ends.append(info["episode"])
                break
    print("| AIKF | ABC | TCR | PSR |")
    print("|---|---|---|---|")
    print(
        f"| {np.mean([e['ik_failures'] for e in ends]):.1f} "
        f"| {np.mean([e['base_collisions'] for e in ends]):.1f} "
        f"| {100 * np.mean([e['task_completed'] for e in ends]):.0f} "
        f"| {100 * np.mean([e['perfect'] for e in ends]):.0f} |"
    )


if __name__ == "__main__":
    main()
