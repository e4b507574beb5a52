"""BRT slice figures like the top row of the paper's Fig. 2 (matplotlib, Agg).

Red: the BRT {V <= 0} on a 2-D slice; gray: the failure set; green: the goal
(if the scene has one); red arrows: where the optimal disturbance d* pushes the
state. d* is an input (e.g. a turn rate), so an arrow shows its effect on the
two plotted axes: the displacement after a short look-ahead under d* minus the
one under d = 0 (u = 0 in both), normalised.
"""
from __future__ import annotations

from pathlib import Path

import torch

from crazy_safegil import validate
from crazy_safegil.errors import UserError
from crazy_safegil.files import figure_path, save_figure
from crazy_safegil.reach import sets
from crazy_safegil.reach.query import ValueFunction


def parse_slices(specs: list[str] | str | None, names: tuple[str, ...]) -> dict[str, float]:
    """'theta=0' or ['vx=0', 'vy=0'] (or 'vx=0,vy=0') -> {name: value}."""
    out: dict[str, float] = {}
    items = [specs] if isinstance(specs, str) else list(specs or [])
    for item in items:
        for part in str(item).split(","):
            if not part.strip():
                continue
            name, eq, val = part.partition("=")
            name = name.strip()
            if not eq or name not in names:
                raise UserError(f"bad --slice {part!r}: use NAME=VALUE with NAME one of {', '.join(names)}")
            try:
                out[name] = float(val)
            except ValueError:
                raise UserError(f"bad --slice {part!r}: {val!r} is not a number") from None
            validate.number(out[name], f"--slice {name}")
    return out


def _lookahead(vf: ValueFunction, x: torch.Tensor, d: torch.Tensor, seconds: float, steps: int = 10) -> torch.Tensor:
    sysm = vf.system
    m = len(sysm.control_names)
    dt = seconds / steps
    x = x.clone()
    for _ in range(steps):
        xs = [x[:, i] for i in range(x.shape[1])]
        u = [torch.zeros_like(xs[0]) for _ in range(m)]
        f = sysm.dynamics(xs, u, [d[:, j] for j in range(d.shape[1])])
        x = x + dt * torch.stack([torch.broadcast_to(fi, xs[0].shape) for fi in f], -1)
    return x


def plot_slice(vf: ValueFunction, slices: dict[str, float], dbar: float, out: str | Path,
               arrows: int = 15, lookahead: float = 1.0, resolution: int = 201) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = figure_path(out)                 # refused before the work, not after
    names, g = vf.system.state_names, vf.grid
    free = [i for i, n in enumerate(names) if n not in slices]
    if len(free) != 2:
        raise UserError(f"fix all but two of the axes {', '.join(names)} with --slice NAME=VALUE "
                        f"(got {len(slices)} fixed, {len(free)} free)")
    lo_d, hi_d = float(vf.dbar[0]), float(vf.dbar[-1])
    if not (lo_d - 1e-9 <= dbar <= hi_d + 1e-9):
        raise UserError(f"--dbar {dbar} is outside the file's levels [{lo_d:g}, {hi_d:g}]")
    a, b = free

    def states(na, nb):
        xa = torch.linspace(g.lo[a], g.hi[a], na)
        xb = torch.linspace(g.lo[b], g.hi[b], nb)
        A, B = torch.meshgrid(xa, xb, indexing="xy")
        x = torch.zeros(A.numel(), g.ndim)
        for i, n in enumerate(names):
            if n in slices:
                x[:, i] = slices[n]
        x[:, a], x[:, b] = A.reshape(-1), B.reshape(-1)
        return A, B, x

    A, B, x = states(resolution, resolution)
    vf_cpu = vf.to("cpu")
    V = vf_cpu.value(x, dbar).reshape(A.shape)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.contourf(A, B, V, levels=[float(V.min()) - 1.0, 0.0], colors=["#e03c31"], alpha=0.45)
    ax.contour(A, B, V, levels=[0.0], colors=["#b0201a"], linewidths=1.2)
    scene = vf.meta.get("scene_spec")
    if isinstance(scene, dict):
        comps = [x[:, i] for i in range(g.ndim)]
        for key, color in (("failure", "#7f7f7f"), ("goal", "#2ca02c")):
            if scene.get(key):
                L = sets.from_dict(scene[key])(comps).reshape(A.shape)
                ax.contourf(A, B, L, levels=[float(L.min()) - 1.0, 0.0], colors=[color], alpha=0.85)

    if arrows > 0:
        Aq, Bq, xq = states(arrows, arrows)
        dstar = vf_cpu.optimal_disturbance(xq, dbar)
        push = _lookahead(vf_cpu, xq, dstar, lookahead) - _lookahead(vf_cpu, xq, torch.zeros_like(dstar), lookahead)
        da, db = push[:, a], push[:, b]
        norm = torch.sqrt(da ** 2 + db ** 2)
        keep = norm > 1e-9
        if isinstance(scene, dict) and scene.get("failure"):
            keep &= sets.from_dict(scene["failure"])([xq[:, i] for i in range(g.ndim)]) > 0
        s = norm.clamp_min(1e-12)
        ax.quiver(xq[keep, a], xq[keep, b], (da / s)[keep], (db / s)[keep], color="#c00000",
                  angles="xy", scale_units="xy", scale=arrows / (0.6 * (g.hi[a] - g.lo[a])), width=0.004)

    fixed = ", ".join(f"{k}={v:g}" for k, v in slices.items())
    ax.set_title(f"{vf.system.name} BRT (red), d* (arrows): {fixed}, dbar={dbar:g}", fontsize=10)
    ax.set_xlabel(names[a])
    ax.set_ylabel(names[b])
    ax.set_xlim(g.lo[a], g.hi[a])
    ax.set_ylim(g.lo[b], g.hi[b])
    ax.set_aspect("equal" if abs((g.hi[a] - g.lo[a]) / (g.hi[b] - g.lo[b]) - 1) < 3 else "auto")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.set_dpi(120)
    out = save_figure(fig, out)
    plt.close(fig)
    return out
