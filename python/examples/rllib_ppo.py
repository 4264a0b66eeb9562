"""RLlib's PPO on tenon/PegInHole-v0, its environments on Ray env runners (processes): on a
local Ray by default, or on a Ray cluster when ``RAY_ADDRESS`` names one (``ray start --head``
on one machine, ``ray start --address=...`` on the others, each with ``pip install ./python``).
Prints one Markdown row per training iteration.

    python python/examples/rllib_ppo.py [env_runners] [iterations]
"""

import sys
import time

import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.connectors.env_to_module import FlattenObservations
from ray.tune.registry import register_env

import tenon

SETTINGS = {"start_mode": "random", "max_steps": 200}


def make_env(config):
    # Runs in each env runner's process: importing tenon there registers nothing we need, the
    # class is made directly.
    return tenon.PegInHoleEnv(**config)


def main():
    runners = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    iterations = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
    register_env("tenon-peg-in-hole", make_env)
    config = (
        PPOConfig()
        .environment("tenon-peg-in-hole", env_config=SETTINGS)
        .env_runners(
            num_env_runners=runners,
            num_envs_per_env_runner=1,
            env_to_module_connector=lambda env, spaces=None, device=None: FlattenObservations(),
        )
        .training(train_batch_size_per_learner=1000, minibatch_size=250, num_epochs=2, lr=3e-4)
        .rl_module(model_config={"fcnet_hiddens": [128, 128]})
        .debugging(seed=0)
    )
    algo = config.build_algo()
    print("| iteration | env runners | env steps (total) | env steps/s | episode return (mean) |")
    print("|---:|---:|---:|---:|---:|")
    for i in range(iterations):
        t = time.perf_counter()
        r = algo.train()
        dt = time.perf_counter() - t
        runs = r["env_runners"]
        steps = runs.get("num_env_steps_sampled_lifetime", 0)
        per_iter = runs.get("num_env_steps_sampled", 0)
        ret = runs.get("episode_return_mean", float("nan"))
        print(f"| {i + 1} | {runners} | {steps} | {per_iter / dt:.0f} | {ret:.3f} |", flush=True)
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
