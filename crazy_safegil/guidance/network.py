"""The tiny guidance network: normalised (x, y, vx, vy, dbar) -> V (m), and its exact input gradient.

A tanh MLP of at most 3 x 64 (the published on-board size). Normalisation is
part of the module (fixed buffers), so the exported ONNX graph takes raw state
units. `ValueAndGradient` writes the backward pass of the MLP out as matrix
products, so the gradient travels through ONNX too (the gradient mode of the
runtime needs dV/dvx and dV/dvy without autograd).
"""
from __future__ import annotations

import torch
from torch import nn

INPUT_NAMES = ("x", "y", "vx", "vy", "dbar")


class ValueNet(nn.Module):
    def __init__(self, lo, hi, hidden: tuple[int, ...] = (64, 64, 64), v_scale_m: float = 1.0):
        super().__init__()
        if len(hidden) > 3 or max(hidden) > 64:
            raise ValueError("the guidance network is at most 3 x 64")
        lo = torch.as_tensor(lo, dtype=torch.float32)
        hi = torch.as_tensor(hi, dtype=torch.float32)
        self.register_buffer("center", (lo + hi) / 2)
        self.register_buffer("half_range", (hi - lo) / 2)
        self.register_buffer("v_scale", torch.tensor(float(v_scale_m)))
        sizes = (len(INPUT_NAMES),) + tuple(hidden)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.out = nn.Linear(sizes[-1], 1)
        self.hidden_sizes = tuple(hidden)

    def normalise(self, inputs: torch.Tensor) -> torch.Tensor:
        return (inputs - self.center) / self.half_range

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """inputs [B, 5] raw (m, m/s, dbar) -> V [B] (m)."""
        h = self.normalise(inputs)
        for layer in self.hidden:
            h = torch.tanh(layer(h))
        return self.out(h)[:, 0] * self.v_scale


class ValueAndGradient(nn.Module):
    """(V [B], dV/d inputs [B, 5]) of a ValueNet, with the backward pass written out."""

    def __init__(self, net: ValueNet):
        super().__init__()
        self.net = net

    def forward(self, inputs: torch.Tensor):
        net = self.net
        h = net.normalise(inputs)
        acts = []
        for layer in net.hidden:
            h = torch.tanh(layer(h))
            acts.append(h)
        v = net.out(h)[:, 0] * net.v_scale
        g = net.out.weight.expand(inputs.shape[0], -1) * net.v_scale       # dV/dh_last [B, H]
        for layer, a in zip(reversed(list(net.hidden)), reversed(acts)):
            g = (g * (1 - a * a)) @ layer.weight                             # through tanh and the layer
        return v, g / net.half_range
