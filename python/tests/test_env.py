"""The Gymnasium environment and the vector of them, on the installed package."""

import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tenon


def make(**kw):
    return gym.make(tenon.ENV_ID, **kw)


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) and a.dtype == object:
        return a.shape == b.shape and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_import_registers_the_environment():
    assert tenon.ENV_ID in gym.registry
    env = make()
    assert isinstance(env.unwrapped, tenon.PegInHoleEnv)
    assert env.action_space == gym.spaces.Discrete(33)
    space = env.observation_space
    assert space["image"].shape == (1, 100, 100) and space["image"].dtype == np.uint8
    assert space["pose"].shape == (6,) and space["pose"].dtype == np.float32
    assert space["wrench"].shape == (5,) and space["wrench"].dtype == np.float32


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"start_mode": "random"},
        {"shape": "rectangular", "start_mode": "random"},
        {"peg": {"shape": "round", "diameter_mm": 16}, "wrench_mz": True},
    ],
)
def test_gymnasium_env_checker_passes(kw):
    env = make(**kw)
    check_env(env.unwrapped, skip_render_check=True)


def test_a_seed_gives_the_same_episode_every_time():
    rng = np.random.default_rng(4)
    actions = rng.integers(0, 33, 120).tolist()
    env = make(start_mode="random")
    a = rollout(env, 11, actions)
    b = rollout(make(start_mode="random"), 11, actions)
    c = rollout(env, 11, actions)
    assert same(a, b) and same(a, c)
    d = rollout(env, 12, actions)
    assert not same(a[0], d[0])


def test_observations_are_what_the_task_reports():
    env = make(start_mode="fixed")
    obs, info = env.reset(seed=0)
    # A fixed start: the peg 1 mm above the plate, 3 mm from the hole (the estimate is off by
    # 3-4 mm, so the pose relative to it is not 3 mm), the tool pointing down.
    assert abs(obs["pose"][2] - 0.041) < 1e-6
    assert obs["image"].max() > obs["image"].min()
    obs, r, term, trunc, info = env.step(12)  # -z, small
    assert set(info) >= {"tcs_level", "success", "aborted", "offset_mm", "retreats"}
    assert info["tcs_level"] in ("safe", "warning", "dangerous")
    assert isinstance(r, float) and not term and not trunc
    assert 0.0 <= info["offset_mm"] < 10.0


def test_a_rectangular_peg_of_another_size_and_a_cell_without_camera():
    env = make(shape="rectangular", size_mm=[16, 10], start_mode="random", camera=False)
    obs, _ = env.reset(seed=2)
    assert not obs["image"].any()
    obs, *_ = env.step(0)
    assert obs in env.observation_space


def test_the_camera_appearance_is_a_keyword_too():
    looks = {
        "appearance": {
            "texture": 0.5,
            "texture_seed": 3,
            "vignetting": 0.3,
            "lights": [{"position_mm": [100.0, 50.0, 400.0], "intensity": 0.6}],
        }
    }
    plain, _ = make().reset(seed=4)
    metal, _ = make(camera=looks).reset(seed=4)
    again, _ = make(camera=looks).reset(seed=4)
    assert np.array_equal(metal["image"], again["image"])
    changed = np.abs(metal["image"].astype(int) - plain["image"].astype(int)) > 2
    assert changed.sum() > 1000
    with pytest.raises(ValueError, match="appearance.texture"):
        make(camera={"appearance": {"texture": 3.0}})


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"max_stepz": 3}, "max_stepz"),
        ({"start_mode": "sideways"}, "sideways"),
        ({"shape": "hexagonal"}, "hexagonal"),
        ({"peg": "round", "shape": "round"}, "either"),
        ({"sim": {"contact": {"friction": "high"}}}, "friction"),
        ({"randomization": {"grasp_offset_mm": -1.0}}, "grasp_offset_mm"),
        ({"camera": 3}, "camera"),
        ({"shape": "rectangular", "size_mm": 16}, "two sides"),
    ],
)
def test_bad_settings_are_a_value_error_naming_them(kw, needle):
    with pytest.raises(ValueError, match=needle):
        make(**kw)


def test_bad_actions_and_steps_before_reset_are_refused():
    env = tenon.PegInHoleEnv()
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)
    env.reset(seed=0)
    for bad in (33, -1, 3.7, 3.0, "3", True, None):
        with pytest.raises(ValueError):
            env.step(bad)
    env.step(np.int64(3))
    env.step(np.array(4))
    for bad_seed in (-5, 1.5, "7"):
        with pytest.raises(ValueError):
            env.reset(seed=bad_seed)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"start": 3})
    env.reset(seed=0, options={})


def test_render_gives_the_camera_crop_as_rgb():
    env = make(render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (100, 100, 3) and frame.dtype == np.uint8
    assert np.array_equal(frame[:, :, 1], obs["image"][0])


def vector_run(num_envs, threads, steps=60, seed=7):
    v = tenon.VectorEnv(num_envs, seed=seed, threads=threads, start_mode="random", max_steps=25)
    obs, _ = v.reset(seed=seed)
    rng = np.random.default_rng(1)
    out = [obs]
    for _ in range(steps):
        out.append(v.step(rng.integers(0, 33, num_envs)))
    return out


def test_the_vector_gives_the_same_bits_on_any_number_of_threads():
    one = vector_run(3, 1)
    assert same(one, vector_run(3, 2))
    assert same(one, vector_run(3, 3))


def test_the_vector_resets_in_the_same_step_and_keeps_the_last_observation():
    v = tenon.VectorEnv(2, seed=3, threads=2, start_mode="random", max_steps=5)
    assert v.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = v.reset(seed=3)
    assert obs in v.observation_space
    ended = False
    for _ in range(6):
        obs, r, term, trunc, info = v.step(np.array([12, 12]))
        assert obs in v.observation_space and r.shape == (2,)
        if (term | trunc).any():
            ended = True
            i = int(np.flatnonzero(term | trunc)[0])
            assert info["_final_obs"][i]
            final = info["final_obs"][i]
            assert final["pose"].shape == (6,)
            # The observation is the next episode's first: back at the start height.
            assert abs(obs["pose"][i][2] - 0.041) < 1e-6
    assert ended


def test_the_vector_refuses_bad_input():
    with pytest.raises(ValueError):
        tenon.VectorEnv(0)
    v = tenon.VectorEnv(2)
    with pytest.raises(RuntimeError):
        v.step([0, 0])
    v.reset(seed=0)
    with pytest.raises(ValueError):
        v.step([0])
    with pytest.raises(ValueError):
        v.step([0, 40])
    with pytest.raises(ValueError):
        v.step([0.0, 1.5])
    with pytest.raises(ValueError):
        v.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="options"):
        v.reset(options={"x": 1})


def test_stepping_releases_the_gil():
    # While one environment steps in a thread, the main thread keeps counting.
    env = tenon.PegInHoleEnv(start_mode="random")
    env.reset(seed=0)
    done = threading.Event()

    def work():
        for _ in range(200):
            env.step(12)
        done.set()

    t = threading.Thread(target=work)
    ticks = 0
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0)
    t.join()
    assert ticks > 200


@pytest.mark.parametrize(
    "kw, needle",
    [
        # Issue 27 item 6: the same checks as the CLI's, each naming its key.
        ({"peg": {"shape": "round", "diameter_mm": 0.001}}, r"peg\.diameter_mm = 0\.001"),
        ({"shape": "rectangular", "size_mm": [20, 1e9]}, r"peg\.sides_mm\[1\] = 1e9"),
        ({"max_steps": float("nan")}, "max_steps = nan"),
        ({"sim": {"contact": {"friction": float("inf")}}}, r"sim\.contact\.friction = inf"),
        ({"hole_estimate_error_mm": [1.0, float("-inf")]}, r"hole_estimate_error_mm\[1\]"),
        ({"aasm_angles_deg": list(range(10_000))}, r"aasm_angles_deg: a list of 10000"),
        ({"aasm_angles_deg": [0.0] * 17}, r"len\(env\.aasm_angles_deg\) = 17"),
        ({"sim": {"contact": {"frictionx": 0.3}}}, r"in \[sim\.contact\]: unknown field"),
        ({"randomization": {"stiffness_scale": [0.0, 1.0]}}, "stiffness_scale"),
        ({"start_mode": object()}, "start_mode"),
        ({"wrench_mz": "no"}, "wrench_mz = 'no'"),
        ({"wrench_mz": 1}, "wrench_mz = 1"),
        ({"cell_seed": -1}, "cell_seed = -1"),
        ({"cell_seed": 2**64}, "cell_seed = 18446744073709551616"),
    ],
)
def test_careless_settings_are_a_value_error_naming_the_key(kw, needle):
    with pytest.raises(ValueError, match=needle):
        make(**kw)


def test_seeds_and_counts_are_checked_before_they_reach_rust():
    env = tenon.PegInHoleEnv()
    for bad in (-1, 2**64, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)
    env.reset(seed=2**64 - 1)
    for bad in (1.5, 0, 4097, "2", True):
        with pytest.raises(ValueError, match="num_envs"):
            tenon.VectorEnv(bad)
    for bad in (0, 257, 2.0):
        with pytest.raises(ValueError, match="threads"):
            tenon.VectorEnv(1, threads=bad)
    with pytest.raises(ValueError, match="seed"):
        tenon.VectorEnv(1, seed=-3)
    with pytest.raises(ValueError, match="wrench_mz"):
        tenon.VectorEnv(1, wrench_mz="yes")
    v = tenon.VectorEnv(1)
    with pytest.raises(ValueError, match="seed"):
        v.reset(seed=2**64)
