"""Stable-Baselines3's DQN (MultiInputPolicy: NatureCNN on the camera crop, an MLP on pose and
wrench) on tenon/PegInHole-v0 with random starts, then a greedy evaluation on seeds apart
from training's. Prints a Markdown row.

    python python/examples/sb3_dqn.py [train_steps] [eval_episodes]
"""

import sys
import time

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN

import tenon

SETTINGS = {"start_mode": "random", "max_steps": 300}


def train(steps: int, seed: int = 0) -> DQN:
    env = gym.make(tenon.ENV_ID, **SETTINGS)
    model = DQN(
        "MultiInputPolicy",
        env,
        buffer_size=min(steps, 50_000),
        learning_starts=min(1000, steps // 4),
        batch_size=32,
        train_freq=4,
        target_update_interval=1000,
        exploration_fraction=0.3,
        exploration_final_eps=0.05,
        learning_rate=1e-4,
        gamma=0.95,
        seed=seed,
        verbose=0,
    )
    model.learn(total_timesteps=steps)
    return model


def evaluate(model: DQN, episodes: int, first_seed: int = 100_000) -> dict:
    env = gym.make(tenon.ENV_ID, **SETTINGS)
    successes, lengths = 0, []
    for k in range(episodes):
        obs, _ = env.reset(seed=first_seed + k)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(int(action))
            if term or trunc:
                break
        if info["success"]:
            successes += 1
            lengths.append(info["steps"])
    return {"successes": successes, "episodes": episodes, "steps": lengths}


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 50_000
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    t = time.perf_counter()
    model = train(steps)
    train_s = time.perf_counter() - t
    r = evaluate(model, episodes)
    mean = f"{np.mean(r['steps']):.1f}" if r["steps"] else "-"
    print("| train steps | train s | RT successes (greedy) | mean steps of successes |")
    print("|---:|---:|---:|---:|")
    print(f"| {steps} | {train_s:.0f} | {r['successes']}/{r['episodes']} | {mean} |")


if __name__ == "__main__":
    main()
