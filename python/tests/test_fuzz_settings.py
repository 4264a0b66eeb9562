"""Careless settings through ``gym.make``, fuzzed: every one is either refused with a
``ValueError`` or makes an environment that runs an episode, and none panics in the
extension (issue 27 item 8). CI tries 300; ``TENON_FUZZ_INPUTS=N`` tries N."""

import math
import os
import random

import gymnasium as gym
import pytest

import tenon

VALID = [
    {"start_mode": "random", "max_steps": 300, "hole_estimate_error_mm": [3.0, 4.0]},
    {"peg": {"shape": "rectangular", "sides_mm": [16.0, 10.0]}, "yaw_error_deg": 2.0},
    {"shape": "round", "size_mm": 16, "sim": {"contact": {"friction": 0.4}}},
    {"randomization": {"grasp_offset_mm": 0.2, "stiffness_scale": [0.5, 2.0]}},
    {"camera": {"noise": 0.02, "exposure_gain": 1.2}, "sensor": {"noise_force_n": 0.1}},
    {"camera": False, "aasm": False, "fixed_offset_mm": [3.0, 0.0]},
    {"wrench_mz": True, "cell_seed": 7},
]

EXTREMES = [0, -1, 1e300, -1e300, 1e-300, math.nan, math.inf, -math.inf, 2**64, -(2**63),
            0.5, 10**6, "x", True, None, [], {}, [0.0] * 10_000, 1.5]


def mutate(rng, value):
    """``value`` with one leaf replaced by an extreme, a key dropped or a key invented."""
    if isinstance(value, dict) and value:
        out = dict(value)
        key = rng.choice(sorted(out))
        roll = rng.random()
        if roll < 0.15:
            del out[key]
        elif roll < 0.25:
            out[key + rng.choice(["x", "_mm", "2"])] = rng.choice(EXTREMES)
        else:
            out[key] = mutate(rng, out[key])
        return out
    if isinstance(value, list) and value and rng.random() < 0.7:
        out = list(value)
        i = rng.randrange(len(out))
        out[i] = mutate(rng, out[i])
        return out
    return rng.choice(EXTREMES)


def test_fuzzed_settings_are_refused_or_run_and_never_panic():
    n = int(os.environ.get("TENON_FUZZ_INPUTS", "300"))
    rng = random.Random(29)
    refused = ran = 0
    for i in range(n):
        kw = VALID[i] if i < len(VALID) else mutate(rng, rng.choice(VALID))
        try:
            env = gym.make(tenon.ENV_ID, **kw)
        except ValueError:
            refused += 1
            continue
        except BaseException as e:  # a pyo3 PanicException is a BaseException
            pytest.fail(f"gym.make(**{kw!r}) raised {type(e).__name__}: {e}")
        try:
            env.reset(seed=i)
            for a in (12, 0, 5):
                *_, term, trunc, _ = env.step(a)
                if term or trunc:
                    break
        except (RuntimeError, ValueError):
            pass  # the task reported a fault of the episode (a protective stop...)
        except BaseException as e:
            pytest.fail(f"an episode of {kw!r} raised {type(e).__name__}: {e}")
        ran += 1
    print(f"settings fuzz: {n} inputs, {refused} refused, {ran} ran an episode, 0 panics")
    assert ran >= len(VALID) and refused > 0
