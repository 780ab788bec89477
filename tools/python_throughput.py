"""Steps per second of the `sgmm` gymnasium environments from Python, with
uniform random actions on cross-room (docs/PERFORMANCE.md, "From Python").

    bash python/test.sh            # builds the package into target/python-venv
    target/python-venv/bin/python tools/python_throughput.py

Prints the median of --repeats timings of --steps steps each for the single
environment (one `step` call per step, resets included) and the native
vector environment at 8 and 16 environments (one `step` call per vector
step; steps/s counts environment steps), beside the figure to compare with:
`cargo bench -p mm-env --bench step -- vec_step_8_envs`.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import sgmm


def single(steps: int, seed: int) -> float:
    env = sgmm.MobileManipulationEnv("cross-room")
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector(n: int, steps: int, seed: int, threads: int) -> float:
    env = sgmm.MobileManipulationVectorEnv("cross-room", num_envs=n, threads=threads)
    rng = np.random.default_rng(seed)
    rounds = max(1, steps // n)
    actions = rng.uniform(-1, 1, (rounds, n, 2)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return rounds * n / (time.perf_counter() - start)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2, help="Rust threads of the vector env")
    args = p.parse_args()
    rows = [("single env", lambda r: single(args.steps, r))]
    for n in (8, 16):
        rows.append((f"vector env, {n} envs, {args.threads} threads",
                     lambda r, n=n: vector(n, args.steps, r, args.threads)))
    print("| what | steps/s (median) | min - max |")
    print("|---|---|---|")
    for name, run in rows:
        runs = [run(r) for r in range(args.repeats)]
        print(f"| {name} | {statistics.median(runs):,.0f} | {min(runs):,.0f} - {max(runs):,.0f} |")


if __name__ == "__main__":
    main()
