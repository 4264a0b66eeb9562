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
from typing import Any, Mapping

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file
from torch import nn

FORMAT = "tenon-qnet-1"
NUM_ACTIONS = 33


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
        """The network of a ``tenon export`` file; an error if it is not one."""
        with safe_open(path, framework="pt") as f:
            meta = f.metadata() or {}
        if "tenon" not in meta:
            raise ValueError(f"{path}: not a tenon export (no 'tenon' metadata)")
        info = json.loads(meta["tenon"])
        if info.get("format") != FORMAT:
            raise ValueError(f"{path}: format {info.get('format')!r}, this reads {FORMAT!r}")
        net = cls(info["network"], [(int(i), float(s)) for i, s in info["inputs"]])
        net.source = info.get("source", {})
        net.load_state_dict(load_file(path), strict=True)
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
