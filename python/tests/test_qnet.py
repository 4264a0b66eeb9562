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


def _export_with(tmp_path, info, tensors=None):
    """A safetensors file whose 'tenon' metadata is ``info`` (a dict, or raw text)."""
    from safetensors.torch import save_file

    path = tmp_path / "crafted.safetensors"
    text = info if isinstance(info, str) else json.dumps(info)
    save_file(tensors or {"w": torch.zeros(2)}, str(path), metadata={"tenon": text})
    return path


def test_crafted_metadata_is_a_value_error_naming_the_file_before_any_layer_is_built(tmp_path):
    # Issue 27 item 6: not a KeyError, ZeroDivisionError or JSONDecodeError, and no 2 GB of
    # layers built from the metadata before the tensors are compared with it.
    good = {
        "format": "tenon-qnet-1",
        "network": {
            "conv": [{"channels": 4, "kernel": 8, "stride": 4}],
            "image_features": 8,
            "hidden": [8],
        },
        "inputs": [[0, 1.0]],
    }
    cases = [
        ("{not json", "not JSON"),
        ({"format": "tenon-qnet-1"}, "'network'"),
        ({**good, "network": {**good["network"], "conv": [{"channels": 4, "kernel": 8, "stride": 0}]}}, "stride"),
        ({**good, "network": {**good["network"], "conv": [{"channels": 4, "kernel": 200, "stride": 1}]}}, "kernel"),
        ({**good, "network": {**good["network"], "hidden": [20000, 20000]}}, "parameters, over"),
        ({**good, "network": {**good["network"], "hidden": [2**40]}}, "hidden"),
        ({**good, "inputs": [[99, 1.0]]}, "index"),
        ({**good, "inputs": [[0, "x"]]}, "scale"),
        ({**good, "inputs": "all"}, "inputs"),
        (good, "do not match"),
    ]
    for info, needle in cases:
        path = _export_with(tmp_path, info)
        with pytest.raises(ValueError, match=needle) as e:
            QNet.from_safetensors(str(path))
        assert str(path) in str(e.value)


def test_a_device_a_folder_or_a_fifo_is_refused_before_it_is_read(tmp_path):
    import os

    for path, kind in [("/dev/zero", "a device"), (str(tmp_path), "a folder")]:
        with pytest.raises(ValueError, match=f"is {kind}, not a regular file"):
            QNet.from_safetensors(path)
    if hasattr(os, "mkfifo"):
        fifo = tmp_path / "pipe"
        os.mkfifo(fifo)
        with pytest.raises(ValueError, match="is a FIFO"):
            QNet.from_safetensors(str(fifo))
