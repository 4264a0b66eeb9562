"""Steps per second of tenon's Gymnasium environment from Python: one environment, and
``tenon.VectorEnv`` of 1, 2 and 8 environments on 1 and 2 Rust threads (random actions, random
starts, the camera rendering every observation). Prints a Markdown table.

    python python/examples/bench_vector.py [steps]
"""

import sys
import time

import numpy as np

import tenon


def single(steps):
    env = tenon.PegInHoleEnv(start_mode="random", max_steps=2000)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(0, 33)))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def vector(num_envs, threads, steps):
    v = tenon.VectorEnv(num_envs, seed=0, threads=threads, start_mode="random", max_steps=2000)
    rng = np.random.default_rng(0)
    v.reset(seed=0)
    rounds = steps // num_envs
    t = time.perf_counter()
    for _ in range(rounds):
        v.step(rng.integers(0, 33, num_envs))
    return rounds * num_envs / (time.perf_counter() - t)


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    print("| environment | environments | threads | env steps/s |")
    print("|---|---:|---:|---:|")
    print(f"| `tenon.PegInHoleEnv` | 1 | 1 | {single(steps):.0f} |")
    for n, th in [(1, 1), (2, 1), (2, 2), (8, 1), (8, 2)]:
        print(f"| `tenon.VectorEnv` | {n} | {th} | {vector(n, th, steps):.0f} |")


if __name__ == "__main__":
    main()
