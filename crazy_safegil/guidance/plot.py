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
    fig = slices_figure(gx, gy, v_grid, v_net.reshape(gx.shape), d_net, scene, dbar, v)
    out = save_figure(fig, out)
    plt.close(fig)
    return out


def slices_figure(gx: np.ndarray, gy: np.ndarray, v_grid: np.ndarray, v_net: np.ndarray, d_net: np.ndarray,
                  scene: dict, dbar: float, v: tuple[float, float]):
    """The grid's V beside the distilled net's V and d* on one colour scale (V in m, white at
    V = 0, so the panels compare by colour), with the scene's cylinders, start and goal boxes.
    gx, gy: the slice's x, y (m, meshgrid); d_net: [gx.size, 2] (d_roll, d_pitch) in degrees;
    scene: Scene.to_dict(); dbar: the level (a fraction of d_scale_deg); v: the slice's (vx, vy)
    in m/s. Returns the Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    finite = np.concatenate([v_grid[np.isfinite(v_grid)], v_net[np.isfinite(v_net)]])
    lo = min(float(finite.min()), -1e-3) if finite.size else -1.0
    hi = max(float(finite.max()), 1e-3) if finite.size else 1.0
    levels = np.linspace(lo, hi, 21)
    norm = TwoSlopeNorm(vmin=lo, vcenter=0.0, vmax=hi)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), constrained_layout=True)
    for ax, val, title in ((axes[0], v_grid, "grid V"), (axes[1], v_net, "distilled net V and d*")):
        im = ax.contourf(gx, gy, val, levels=levels, cmap="RdBu", norm=norm, extend="both")
        ax.contour(gx, gy, val, levels=[0.0], colors="k", linewidths=2)
        for c in scene["cylinders"]:
            ax.add_patch(plt.Circle((c["x_m"], c["y_m"]), c["radius_m"], color="0.3"))
        for key, colour in (("start", "tab:orange"), ("goal", "tab:green")):
            (x0, y0), (x1, y1) = scene[f"{key}_lo_m"], scene[f"{key}_hi_m"]
            ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=colour, lw=2, ls="--"))
        ax.set_xlim(gx.min(), gx.max())
        ax.set_ylim(gy.min(), gy.max())
        ax.set_aspect("equal")
        ax.set_title(f"{title} (dbar {dbar:g} x d_scale, v = {v[0]:.2f}, {v[1]:.2f} m/s)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.colorbar(im, ax=axes, label="V (m): < 0 fails, > 0 safe", shrink=0.9, ticks=MaxNLocator(8))
    points = gx.shape[1]
    step = max(1, points // 20)
    sub = (slice(None, None, step), slice(None, None, step))
    # A disturbance (d_roll, d_pitch) in degrees pushes by g tan: +pitch -> +x, +roll -> -y.
    dpitch = d_net[:, 1].reshape(gx.shape)[sub]
    droll = d_net[:, 0].reshape(gx.shape)[sub]
    axes[1].quiver(gx[sub], gy[sub], dpitch, -droll, color="k", width=0.003)
    handles = [Line2D([], [], color="k", lw=2, label="V = 0 (edge of the safe set)"),
               Line2D([], [], color="k", ls="none", marker=r"$\rightarrow$", markersize=14,
                      label="d* (the disturbance's push)"),
               Patch(fc="0.3", label="cylinder"),
               Patch(fill=False, ec="tab:orange", ls="--", lw=2, label="start"),
               Patch(fill=False, ec="tab:green", ls="--", lw=2, label="goal")]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9)
    fig.set_dpi(110)
    return fig
