"""Stable-Baselines3's DQN trains on the environment (a few thousand steps: that it runs and
learns something, not that it masters the task)."""

import gymnasium as gym
import numpy as np
import pytest

import tenon

from conftest import need

sb3 = need("stable_baselines3")


def test_sb3_dqn_trains_with_the_multi_input_policy():
    env = gym.make(tenon.ENV_ID, start_mode="random", max_steps=200)
    model = sb3.DQN(
        "MultiInputPolicy",
        env,
        buffer_size=3000,
        learning_starts=500,
        batch_size=32,
        train_freq=4,
        target_update_interval=500,
        seed=0,
        verbose=0,
    )
    before = [p.detach().clone() for p in model.policy.q_net.parameters()]
    model.learn(total_timesteps=3000)
    assert model.num_timesteps == 3000
    after = list(model.policy.q_net.parameters())
    assert any(not np.allclose(a.detach().numpy(), b.numpy()) for a, b in zip(after, before))
    obs, _ = env.reset(seed=7)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
