"""The network of every learned policy as ``torch.nn.Sequential`` (a ReLU MLP), and its layers as
float arrays; torch is imported where a network is built."""

from __future__ import annotations

import numpy as np

__all__ = ["build_network", "network_layers"]


def build_network(inputs: int, hidden: list[int], outputs: int):
    """A ReLU MLP as ``torch.nn.Sequential``."""
    import torch

    layers: list = []
    width = inputs
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.ReLU()]
        width = h
    layers.append(torch.nn.Linear(width, outputs))
    return torch.nn.Sequential(*layers)


def network_layers(net) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (weight, bias) pairs of a ``torch.nn.Sequential`` MLP as float64 arrays."""
    import torch

    linears = [mod for mod in net if isinstance(mod, torch.nn.Linear)]
    return [(lin.weight.detach().double().numpy(), lin.bias.detach().double().numpy()) for lin in linears]
