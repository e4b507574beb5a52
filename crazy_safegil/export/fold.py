"""A trained PolicyMLP as plain float32 arrays, with the input normalisation and output scaling folded in.

    first layer:  W (x - m) / s + b      = (W / s) x + (b - (W / s) m)
    last layer:   (W h + b) * so + mo    = (so W) h + (so b + mo)

The folding is done in float64 and rounded once to float32. Inputs are still clamped to
[in_lo, in_hi] first (in raw units), as the torch model does.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
from torch import nn

from crazy_safegil.export import ExportError

SUPPORTED_ACTIVATIONS = {nn.Tanh: "tanh", nn.ReLU: "relu"}
BUFFERS = ("in_lo", "in_hi", "in_mean", "in_std", "out_mean", "out_std")


@dataclass
class Layer:
    weight: np.ndarray     # float32 [out, in], row-major
    bias: np.ndarray       # float32 [out]
    activation: str        # "tanh" | "relu" | "none"

    @property
    def shape(self) -> tuple[int, int]:
        return self.weight.shape


@dataclass
class FoldedPolicy:
    features: tuple[str, ...]
    layers: list[Layer]
    in_lo: np.ndarray
    in_hi: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_in(self) -> int:
        return self.layers[0].weight.shape[1]

    @property
    def n_out(self) -> int:
        return self.layers[-1].weight.shape[0]

    @property
    def max_width(self) -> int:
        return max([self.n_in] + [la.weight.shape[0] for la in self.layers])

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Reference forward pass in float64 on the float32 arrays (for checks)."""
        h = np.clip(np.asarray(x, np.float64), self.in_lo, self.in_hi)
        for la in self.layers:
            h = h @ la.weight.astype(np.float64).T + la.bias
            h = np.tanh(h) if la.activation == "tanh" else np.maximum(h, 0) if la.activation == "relu" else h
        return h

    def digest(self) -> str:
        """sha256 over every array and the feature list: identifies the exported numbers."""
        h = hashlib.sha256(",".join(self.features).encode())
        for a in [self.in_lo, self.in_hi] + [x for la in self.layers for x in (la.weight, la.bias)]:
            h.update(np.ascontiguousarray(a, dtype="<f4").tobytes())
        h.update("".join(la.activation for la in self.layers).encode())
        return h.hexdigest()


def _finite(name: str, a: np.ndarray) -> None:
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).sum())
        raise ExportError(f"{name} has {bad} non-finite value(s) (NaN or inf): the training diverged or the "
                          f"file is corrupt; retrain with `safegil train` (e.g. with a lower --lr)")


def fold(model: nn.Module, features) -> FoldedPolicy:
    """Check the model is an MLP the C code supports and fold it. ExportError names what is not supported."""
    features = tuple(features)
    net = getattr(model, "net", None)
    if not isinstance(net, nn.Sequential):
        raise ExportError(f"cannot export a {type(model).__name__}: the exporter takes a PolicyMLP "
                          f"(crazy_safegil.train.policy) whose .net is an nn.Sequential of Linear and Tanh/ReLU")
    inner = getattr(model, "bc", model)     # PolicyMLP holds the normalisation in its BCPolicy
    buf = {}
    for b in BUFFERS:
        src = inner if hasattr(inner, b) else model
        if not hasattr(src, b):
            raise ExportError(f"model has no {b!r} buffer; export PolicyMLP models trained by `safegil train`")
        buf[b] = getattr(src, b).detach().double().cpu().numpy()
    for b, a in buf.items():
        _finite(f"buffer {b}", a)
    if (buf["in_std"] <= 0).any() or (buf["out_std"] <= 0).any():
        raise ExportError("normalisation std must be positive; retrain with `safegil train`")
    raw: list[list] = []   # [weight, bias, activation]
    for i, m in enumerate(net):
        if isinstance(m, nn.Linear):
            if m.bias is None:
                raise ExportError(f"layer net.{i} (Linear) has no bias; the exporter needs bias=True")
            w = m.weight.detach().double().cpu().numpy()
            bb = m.bias.detach().double().cpu().numpy()
            _finite(f"weight of net.{i}", w)
            _finite(f"bias of net.{i}", bb)
            raw.append([w, bb, "none"])
        elif type(m) in SUPPORTED_ACTIVATIONS:
            if not raw or raw[-1][2] != "none":
                raise ExportError(f"net.{i} ({type(m).__name__}) must follow a Linear layer")
            raw[-1][2] = SUPPORTED_ACTIVATIONS[type(m)]
        elif isinstance(m, nn.Identity):
            continue
        else:
            raise ExportError(f"layer net.{i} is a {type(m).__name__}, which the C exporter does not support; "
                              f"supported: Linear, Tanh, ReLU (train with `safegil train --activation tanh`)")
    if not raw:
        raise ExportError("model has no Linear layer to export")
    if raw[-1][2] != "none":
        raise ExportError("the last layer must be a Linear without activation (outputs are angles in deg)")
    for a, b in zip(raw, raw[1:]):
        if a[0].shape[0] != b[0].shape[1]:
            raise ExportError(f"layer widths do not chain: {a[0].shape} then {b[0].shape}")
    n_in = raw[0][0].shape[1]
    if n_in != len(features) or buf["in_mean"].shape[0] != n_in:
        raise ExportError(f"model takes {n_in} inputs but {len(features)} features are named")
    if buf["out_mean"].shape[0] != raw[-1][0].shape[0]:
        raise ExportError("output scaling does not match the last layer")
    w0 = raw[0][0] / buf["in_std"][None, :]
    raw[0][1] = raw[0][1] - w0 @ buf["in_mean"]
    raw[0][0] = w0
    so, mo = buf["out_std"], buf["out_mean"]
    raw[-1][0] = raw[-1][0] * so[:, None]
    raw[-1][1] = raw[-1][1] * so + mo
    layers = []
    for k, (w, b, act) in enumerate(raw):
        w32, b32 = w.astype(np.float32), b.astype(np.float32)
        _finite(f"folded weight of layer {k}", w32)   # overflow in the folding
        _finite(f"folded bias of layer {k}", b32)
        layers.append(Layer(np.ascontiguousarray(w32), b32, act))
    lo, hi = buf["in_lo"].astype(np.float32), buf["in_hi"].astype(np.float32)
    if (lo > hi).any():
        raise ExportError("input clamp range has lo > hi; retrain with `safegil train`")
    return FoldedPolicy(features, layers, lo, hi)
