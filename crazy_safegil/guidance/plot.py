"""V and d* slices of a guidance model over its scene (grid solution beside the distilled net)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from crazy_safegil.files import figure_path, save_figure


def plot_slices(directory: str | Path, out: str | Path | None = None, dbar: float = 0.3,
                v: tuple[float, float] = (0.5, 0.0), points: int = 120) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from crazy_safegil.guidance.runtime import GRID_FILE, GuidanceRuntime
    from crazy_safegil.reach import io as reach_io

    d = Path(directory)
    out = figure_path(out if out else d / "slices.png")        # refused before the work, not after
    rt = GuidanceRuntime(d)
    vf = reach_io.load(d / GRID_FILE)
    scene = rt.meta["scene"]
    lo, hi = rt.lo, rt.hi
    xs = np.linspace(lo[0], hi[0], points)
    ys = np.linspace(lo[1], hi[1], int(points * (hi[1] - lo[1]) / (hi[0] - lo[0])) + 2)
    gx, gy = np.meshgrid(xs, ys)
    states = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, v[0]), np.full(gx.size, v[1])], 1).astype(np.float32)
    b = np.full(len(states), dbar, dtype=np.float32)
    v_grid = vf.value(torch.as_tensor(states), torch.as_tensor(b)).numpy().reshape(gx.shape)
    d_net, v_net = rt.disturbance_batch(states, b)
    v_net = v_net.reshape(gx.shape)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for ax, val, title in ((axes[0], v_grid, "grid V"), (axes[1], v_net, "distilled net V and d*")):
        im = ax.contourf(gx, gy, val, levels=20, cmap="RdBu")
        ax.contour(gx, gy, val, levels=[0.0], colors="k", linewidths=2)
        for c in scene["cylinders"]:
            ax.add_patch(plt.Circle((c["x_m"], c["y_m"]), c["radius_m"], color="0.3"))
        ax.set_aspect("equal")
        ax.set_title(f"{title} (dbar {dbar}, v = {v[0]:.2f}, {v[1]:.2f} m/s)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, label="V (m)")
    step = max(1, points // 20)
    sub = (slice(None, None, step), slice(None, None, step))
    # A disturbance (d_roll, d_pitch) in degrees pushes by g tan: +pitch -> +x, +roll -> -y.
    dpitch = d_net[:, 1].reshape(gx.shape)[sub]
    droll = d_net[:, 0].reshape(gx.shape)[sub]
    axes[1].quiver(gx[sub], gy[sub], dpitch, -droll, color="k", width=0.003)
    fig.set_dpi(110)
    out = save_figure(fig, out)
    plt.close(fig)
    return out
