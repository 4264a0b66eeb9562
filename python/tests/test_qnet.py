"""PyTorch's Q values of an exported agent against tenon's (the fixture written by
``crates/tenon-cli/tests/export_cli.rs``), on the same observations."""

import json
import pathlib

import numpy as np
import pytest

import tenon

from conftest import need

torch = need("torch")
from tenon.qnet import QNet  # noqa: E402

FIXTURES = pathlib.Path(__file__).parent / "fixtures"


def test_pytorch_gives_tenon_s_q_values_within_1e_4():
    net = QNet.from_safetensors(str(FIXTURES / "main-job-agent.safetensors"))
    assert net.takes_mz and net.source["preset"] == "versatile"
    fixture = json.loads((FIXTURES / "main-job-agent-q.json").read_text())
    env = tenon.PegInHoleEnv(
        wrench_mz=fixture["wrench_mz"], cell_seed=fixture["cell_seed"], **fixture["settings"]
    )
    worst = 0.0
    count = 0
    for ep in fixture["episodes"]:
        obs, _ = env.reset(seed=ep["seed"])
        observations = [obs]
        for a in ep["actions"]:
            obs, *_ = env.step(a)
            observations.append(obs)
        batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
        q = net.q_values(batch).numpy()
        want = np.array(ep["q"], dtype=np.float32)
        assert q.shape == want.shape
        worst = max(worst, float(np.abs(q - want).max()))
        count += len(observations)
        # One observation at a time gives the same.
        assert np.allclose(net.q_values(observations[-1])[0].numpy(), want[-1], atol=1e-4)
    assert count > 20
    assert worst <= 1e-4, worst


def test_a_network_that_takes_mz_refuses_observations_without_it():
    net = QNet.from_safetensors(str(FIXTURES / "main-job-agent.safetensors"))
    obs, _ = tenon.PegInHoleEnv().reset(seed=0)
    with pytest.raises(ValueError, match="wrench_mz"):
        net.q_values(obs)


def test_a_file_that_is_not_a_tenon_export_is_refused(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(2)}, str(path))
    with pytest.raises(ValueError, match="not a tenon export"):
        QNet.from_safetensors(str(path))
