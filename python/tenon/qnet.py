"""tenon's Q network in PyTorch, from ``tenon export`` 's safetensors file.

    from tenon.qnet import QNet
    net = QNet.from_safetensors("agent.safetensors")
    q = net.q_values(obs)                  # obs as tenon/PegInHole-v0 gives it (a batch too)
    action = int(q.argmax(-1))

The file's metadata carries the architecture and the input scaling, so the module is built
from it; the weights are tenon's, in PyTorch's layouts (see ``tenon_agent::export``). An agent
that takes ``Mz`` needs observations with it: make the environment with ``wrench_mz=True``.
Needs ``torch`` and ``safetensors`` (``pip install ./python[torch]``).
"""

from __future__ import annotations

import json
import math
import os
import struct
from typing import Any, Mapping

import numpy as np
import torch
from safetensors.torch import load
from torch import nn

from ._files import open_input

FORMAT = "tenon-qnet-1"
NUM_ACTIONS = 33
#: Bound on an export's size: the paper's network in f32 is about 7 MB.
MAX_EXPORT_BYTES = 1 << 30
#: Bound on the header's JSON.
MAX_HEADER_BYTES = 1 << 20
#: Bounds on the architecture the metadata may describe (tenon's own limits are within them).
MAX_LAYERS = 16
MAX_WIDTH = 1 << 16
MAX_PARAMS = 1 << 28
#: The observation's vector: pose (6) and wrench (6).
VECTOR_LEN = 12


def _int_in(v: Any, lo: int, hi: int, what: str, path: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ValueError(f"{path}: metadata {what} = {v!r} is not an integer in [{lo}, {hi}]")
    return v


def _read_header(data: bytes, path: str):
    """The network, inputs, source and tensor shapes of a safetensors file's header, every
    value checked."""
    if len(data) > MAX_EXPORT_BYTES:
        raise ValueError(f"{path}: more than {MAX_EXPORT_BYTES} bytes")
    if len(data) < 8:
        raise ValueError(f"{path}: not a safetensors file ({len(data)} bytes)")
    (n,) = struct.unpack_from("<Q", data, 0)
    if n > MAX_HEADER_BYTES or 8 + n > len(data):
        raise ValueError(f"{path}: not a safetensors file (a header of {n} bytes)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a safetensors file (its header is not JSON: {e})") from e
    if not isinstance(header, dict):
        raise ValueError(f"{path}: not a safetensors file (its header is not a JSON object)")
    meta = header.pop("__metadata__", None) or {}
    if not isinstance(meta, dict) or "tenon" not in meta:
        raise ValueError(f"{path}: not a tenon export (no 'tenon' metadata)")
    try:
        info = json.loads(meta["tenon"])
    except (TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: the 'tenon' metadata is not JSON ({e})") from e
    if not isinstance(info, dict):
        raise ValueError(f"{path}: the 'tenon' metadata is not a JSON object")
    if info.get("format") != FORMAT:
        raise ValueError(f"{path}: format {info.get('format')!r}, this reads {FORMAT!r}")
    net = info.get("network")
    if not isinstance(net, dict):
        raise ValueError(f"{path}: metadata 'network' is missing or not an object")
    conv = net.get("conv")
    if not isinstance(conv, list) or not 1 <= len(conv) <= MAX_LAYERS:
        raise ValueError(f"{path}: metadata network.conv must be a list of 1 to {MAX_LAYERS} layers")
    network: dict[str, Any] = {"conv": []}
    side = 100
    for i, c in enumerate(conv):
        if not isinstance(c, dict):
            raise ValueError(f"{path}: metadata network.conv[{i}] is not an object")
        ch = _int_in(c.get("channels"), 1, MAX_WIDTH, f"network.conv[{i}].channels", path)
        k = _int_in(c.get("kernel"), 1, side, f"network.conv[{i}].kernel", path)
        st = _int_in(c.get("stride"), 1, 100, f"network.conv[{i}].stride", path)
        side = (side - k) // st + 1
        network["conv"].append({"channels": ch, "kernel": k, "stride": st})
    network["image_features"] = _int_in(
        net.get("image_features"), 1, MAX_WIDTH, "network.image_features", path
    )
    hidden = net.get("hidden")
    if not isinstance(hidden, list) or len(hidden) > MAX_LAYERS:
        raise ValueError(f"{path}: metadata network.hidden must be a list of at most {MAX_LAYERS}")
    network["hidden"] = [
        _int_in(h, 1, MAX_WIDTH, f"network.hidden[{i}]", path) for i, h in enumerate(hidden)
    ]
    raw_inputs = info.get("inputs")
    if not isinstance(raw_inputs, list) or not 1 <= len(raw_inputs) <= VECTOR_LEN:
        raise ValueError(f"{path}: metadata 'inputs' must be a list of 1 to {VECTOR_LEN} pairs")
    inputs = []
    for i, pair in enumerate(raw_inputs):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError(f"{path}: metadata inputs[{i}] is not an [index, scale] pair")
        idx = _int_in(pair[0], 0, VECTOR_LEN - 1, f"inputs[{i}] index", path)
        scale = pair[1]
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(
            scale
        ):
            raise ValueError(f"{path}: metadata inputs[{i}] scale = {scale!r} is not a finite number")
        inputs.append((idx, float(scale)))
    source = info.get("source", {})
    shapes = {}
    for name, t in header.items():
        shape = t.get("shape") if isinstance(t, dict) else None
        if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
        ):
            raise ValueError(f"{path}: tensor {name!r} has no valid shape")
        shapes[name] = tuple(shape)
    params = sum(math.prod(s) for s in _expected_shapes(network, len(inputs)).values())
    if params > MAX_PARAMS:
        raise ValueError(f"{path}: the metadata's network has {params} parameters, over {MAX_PARAMS}")
    return network, inputs, source, shapes


def _expected_shapes(network: Mapping[str, Any], n_inputs: int) -> dict[str, tuple[int, ...]]:
    """The tensors a network of this architecture has, by name, with their shapes."""
    out: dict[str, tuple[int, ...]] = {}
    channels, side = 1, 100
    for i, c in enumerate(network["conv"]):
        out[f"conv.{i}.weight"] = (c["channels"], channels, c["kernel"], c["kernel"])
        out[f"conv.{i}.bias"] = (c["channels"],)
        channels = c["channels"]
        side = (side - c["kernel"]) // c["stride"] + 1
    feat = network["image_features"]
    out["image_fc.weight"] = (feat, channels * side * side)
    out["image_fc.bias"] = (feat,)
    width = feat + n_inputs
    for i, h in enumerate(network["hidden"]):
        out[f"hidden.{i}.weight"] = (h, width)
        out[f"hidden.{i}.bias"] = (h,)
        width = h
    out["value.weight"] = (1, width)
    out["value.bias"] = (1,)
    out["advantage.weight"] = (NUM_ACTIONS, width)
    out["advantage.bias"] = (NUM_ACTIONS,)
    return out


class QNet(nn.Module):
    """The MS-Dueling-DQN: conv layers on ``1 - I/256``, an FC, the scaled pose and wrench
    concatenated, an MLP, and the dueling heads, ``Q = V + A - mean(A)``."""

    def __init__(self, network: Mapping[str, Any], inputs: list[tuple[int, float]]) -> None:
        super().__init__()
        self.network = dict(network)
        convs = []
        channels = 1
        side = 100
        for c in network["conv"]:
            convs.append(nn.Conv2d(channels, c["channels"], c["kernel"], stride=c["stride"]))
            channels = c["channels"]
            side = (side - c["kernel"]) // c["stride"] + 1
        self.conv = nn.ModuleList(convs)
        self.image_fc = nn.Linear(channels * side * side, network["image_features"])
        width = network["image_features"] + len(inputs)
        hidden = []
        for h in network["hidden"]:
            hidden.append(nn.Linear(width, h))
            width = h
        self.hidden = nn.ModuleList(hidden)
        self.value = nn.Linear(width, 1)
        self.advantage = nn.Linear(width, NUM_ACTIONS)
        index = torch.tensor([i for i, _ in inputs], dtype=torch.long)
        scale = torch.tensor(np.array([s for _, s in inputs], dtype=np.float32))
        self.register_buffer("input_index", index, persistent=False)
        self.register_buffer("input_scale", scale, persistent=False)

    @classmethod
    def from_safetensors(cls, path: str) -> "QNet":
        """The network of a ``tenon export`` file. A file that is not one, or whose metadata
        does not describe its tensors, is a ``ValueError`` naming the file, raised before any
        layer is built."""
        path = os.fspath(path)
        with open_input(path, "safetensors file", MAX_EXPORT_BYTES) as f:
            data = f.read(MAX_EXPORT_BYTES + 1)
        network, inputs, source, shapes = _read_header(data, path)
        expected = _expected_shapes(network, len(inputs))
        if shapes != expected:
            missing = sorted(set(expected) - set(shapes))
            extra = sorted(set(shapes) - set(expected))
            wrong = sorted(k for k in expected if k in shapes and shapes[k] != expected[k])
            raise ValueError(
                f"{path}: the tensors do not match the metadata's network (missing {missing}, "
                f"unexpected {extra}, other shapes {wrong})"
            )
        net = cls(network, inputs)
        net.source = source
        try:
            tensors = load(data)
        except Exception as e:  # safetensors raises its own SafetensorError
            raise ValueError(f"{path}: not a readable safetensors file ({e})") from e
        net.load_state_dict(tensors, strict=True)
        return net.eval()

    @property
    def takes_mz(self) -> bool:
        """Whether the network takes ``Mz`` (the observation's sixth wrench value)."""
        return bool((self.input_index == 11).any())

    def forward(self, image: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
        """Q values ``[n, 33]`` of images ``[n, 1, 100, 100]`` already ``1 - I/256`` and the
        scaled vector inputs ``[n, k]``."""
        x = image
        for c in self.conv:
            x = torch.relu(c(x))
        x = torch.relu(self.image_fc(torch.flatten(x, 1)))
        x = torch.cat([x, vector], dim=1)
        for h in self.hidden:
            x = torch.relu(h(x))
        a = self.advantage(x)
        return self.value(x) + a - a.mean(dim=1, keepdim=True)

    def preprocess(self, obs: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """An observation (or a batch) of ``tenon/PegInHole-v0`` as the network's inputs, the
        way tenon makes them: ``1 - I/256``, and the pose and wrench values it takes, each
        times its factor, in float32."""
        image = torch.as_tensor(np.asarray(obs["image"]))
        pose = torch.as_tensor(np.asarray(obs["pose"], dtype=np.float32))
        wrench = torch.as_tensor(np.asarray(obs["wrench"], dtype=np.float32))
        if image.dim() == 3:
            image, pose, wrench = image[None], pose[None], wrench[None]
        if wrench.shape[-1] == 5:
            if self.takes_mz:
                raise ValueError(
                    "this network takes Mz: make the environment with wrench_mz=True"
                )
            wrench = torch.cat([wrench, torch.zeros_like(wrench[:, :1])], dim=1)
        stored = torch.cat([pose, wrench], dim=1)
        vector = stored[:, self.input_index] * self.input_scale
        img = 1.0 - image.to(torch.float32) / 256.0
        return img, vector

    @torch.no_grad()
    def q_values(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """Q values of the 33 actions, ``[n, 33]`` (``[1, 33]`` for one observation)."""
        return self(*self.preprocess(obs))
