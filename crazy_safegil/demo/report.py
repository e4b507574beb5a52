"""The demo's report: the Table III layout (collision and goal rates with intervals), the paper's
figures for the Crazyflie (V slices with d*, value distributions, trajectories) and report.md."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from crazy_safegil import __version__
from crazy_safegil.demo.config import EVAL_SCENES, TRAIN_SCENES, UNSEEN, DemoConfig, DemoResult
from crazy_safegil.study.stats import mean_ci

COLOURS = {"BC": "tab:red", "SAFE-GIL": "tab:blue", "BC + filter": "tab:green"}


def table_markdown(res: DemoResult, which: str = "table") -> str:
    """The collision-rate table (`which="table"`) or the goal-rate table (`"goal"`): per cell the
    mean of the per-seed rates (every seed flies the same number of flights, so it is also the
    rate over all flights), the 95 % t-interval of that mean over seeds, and the seeds' spread.

    The interval is over seeds, not flights: the flights of one policy are not independent (they
    share its route), so an interval over the pooled flights would understate the error."""
    head = "| method | " + " | ".join(f"{s} ({'unseen' if s in UNSEEN else 'seen'})" for s in EVAL_SCENES) + " |"
    rows = [head, "|---|" + "---|" * len(EVAL_SCENES)]
    for label, by_scene in getattr(res, which).items():
        cells = []
        for s in EVAL_SCENES:
            r = np.array(by_scene[s], dtype=np.float64)
            mean, lo, hi = mean_ci(r)
            if len(r) > 1:
                cells.append(f"{100 * mean:.0f} % [{100 * max(lo, 0.0):.0f}, {100 * min(hi, 1.0):.0f}], "
                             f"seeds ± {100 * r.std():.0f}")
            else:
                cells.append(f"{100 * mean:.0f} %")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def _course(ax, scene, plt):
    """Arena, cylinders, start box and goal box of a course on a top view."""
    (ax0, ay0), (ax1, ay1) = scene.arena_lo_m, scene.arena_hi_m
    ax.add_patch(plt.Rectangle((ax0, ay0), ax1 - ax0, ay1 - ay0, fill=False, lw=1.5, ec="k"))
    for c in scene.cylinders:
        ax.add_patch(plt.Circle((c.x_m, c.y_m), c.radius_m, color="0.35"))
    for (lo, hi), colour, name in (((scene.start_lo_m, scene.start_hi_m), "tab:orange", "start"),
                                   ((scene.goal_lo_m, scene.goal_hi_m), "tab:green", "goal")):
        ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=True, alpha=0.18, color=colour))
        ax.text(lo[0], hi[1], name, fontsize=7, va="bottom", color=colour)
    ax.set_xlim(ax0 - 0.1, ax1 + 0.1)
    ax.set_ylim(ay0 - 0.1, ay1 + 0.1)
    ax.set_aspect("equal")


def _value_slices(fig_path: Path, guidance: dict, dmax: float, cruise_m_s: float, plt) -> None:
    """The paper's Fig. 3 (top) per course: V(x, y, vx = cruise, vy = 0; dbar = dmax) with the d* it
    injects there drawn as acceleration arrows."""
    from crazy_safegil.course import frames
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.guidance.runtime import GuidanceRuntime

    fig, axes = plt.subplots(1, len(guidance), figsize=(4.2 * len(guidance), 3.4), constrained_layout=True)
    for ax, (name, gdir) in zip(np.atleast_1d(axes), guidance.items()):
        scene = load_scene(name)
        rt = GuidanceRuntime(gdir, scene)
        (x0, y0), (x1, y1) = scene.arena_lo_m, scene.arena_hi_m
        xs, ys = np.linspace(x0, x1, 120), np.linspace(y0, y1, 70)
        X, Y = np.meshgrid(xs, ys)
        st = np.stack([X.ravel(), Y.ravel(), np.full(X.size, cruise_m_s), np.zeros(X.size)], 1).astype(np.float32)
        _, v = rt.disturbance_batch(st, np.full(len(st), dmax, np.float32))
        im = ax.contourf(X, Y, v.reshape(X.shape), levels=np.linspace(-0.5, 1.5, 21), cmap="RdYlGn", extend="both")
        ax.contour(X, Y, v.reshape(X.shape), levels=[0.0], colors="k", linewidths=1.2)
        qx, qy = np.meshgrid(np.linspace(x0 + 0.2, x1 - 0.2, 16), np.linspace(y0 + 0.2, y1 - 0.2, 9))
        q = np.stack([qx.ravel(), qy.ravel(), np.full(qx.size, cruise_m_s), np.zeros(qx.size)], 1).astype(np.float32)
        d, _ = rt.disturbance_batch(q, np.full(len(q), dmax, np.float32))
        axx, ayy = frames.planar_acceleration(d[:, 0], d[:, 1])
        ax.quiver(qx.ravel(), qy.ravel(), axx, ayy, scale=40, width=0.004, color="k")
        _course(ax, scene, plt)
        ax.set_title(f"{name}: V (m), d* arrows; vx {cruise_m_s} m/s", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)


def _trajectories(fig_path: Path, res: DemoResult, plt) -> None:
    """The paper's Fig. 7: the flights of each method (first seed, largest demo count) per course."""
    from crazy_safegil.course.scene import load_scene

    methods = list(res.table)
    fig, axes = plt.subplots(len(methods), len(EVAL_SCENES), figsize=(4.2 * len(EVAL_SCENES), 2.9 * len(methods)),
                             constrained_layout=True, squeeze=False)
    for row, label in enumerate(methods):
        for col, s in enumerate(EVAL_SCENES):
            ax = axes[row, col]
            scene = load_scene(s)
            _course(ax, scene, plt)
            xy = np.array(res.trajectories.get(s, {}).get(label, []))
            for i in range(xy.shape[1] if xy.ndim == 3 else 0):
                ax.plot(xy[:, i, 0], xy[:, i, 1], color=COLOURS.get(label, "k"), lw=0.6, alpha=0.5)
            ax.set_title(f"{label}, {s} ({'unseen' if s in UNSEEN else 'seen'})", fontsize=9)
    fig.savefig(fig_path, dpi=100)
    plt.close(fig)


def _diagnostics_markdown(res: DemoResult) -> list[str]:
    lines = ["| data | course | frames | V max (m) | V median (m) | d* toward nearest failure (V < 0.5 m) | "
             "cos > 0.7 | label - stick: slope on d (roll, pitch) |", "|---|---|---|---|---|---|---|---|"]
    for m, by_scene in res.diagnostics.items():
        for s, dg in by_scene.items():
            aim = dg["aim"]
            toward = "-" if not math.isfinite(aim["toward_share"]) else f"{100 * aim['toward_share']:.1f} %"
            cos = "-" if not math.isfinite(aim["cos_gt_0_7_share"]) else f"{100 * aim['cos_gt_0_7_share']:.1f} %"
            sl = dg["label_minus_stick_deg"]["slope_on_d"]
            lines.append(f"| {m} | {s} | {dg['frames']} | {dg['value_m']['max']:.2f} | {dg['value_m']['median']:.2f} | "
                         f"{toward} | {cos} | {sl[0]:+.3f}, {sl[1]:+.3f} |")
    return lines


def _guidance_markdown(res: DemoResult) -> list[str]:
    lines = ["| course | grid converged | horizon (s) | steps | value MAE (m) | d* agreement, determined, per axis |",
             "|---|---|---|---|---|---|"]
    for s, g in res.guidance.items():
        gr, me = g["grid"], g["metrics"]
        agree = ", ".join(f"{a:.3f}" for a in me.get("dstar_agreement_determined_per_axis", []))
        lines.append(f"| {s} | {gr.get('converged')} | {gr.get('horizon_s', math.nan):.2f} | {gr.get('steps')} | "
                     f"{me.get('value_mae_m', math.nan):.3f} | {agree} |")
    return lines


def write_report(res: DemoResult, cfg: DemoConfig, out: Path, guidance: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crazy_safegil.teleop.scripted import PilotStyle

    out.mkdir(parents=True, exist_ok=True)
    _trajectories(out / "trajectories.png", res, plt)
    if guidance:
        _value_slices(out / "value_slices.png", guidance, max(cfg.dmax, 1e-3), PilotStyle().cruise_m_s, plt)
    # Value distribution of the collected data (the paper's Fig. 5 right).
    fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
    for m, label in (("bc", "unguided (BC data)"), ("safegil", "guided (SAFE-GIL data)")):
        v = np.array(res.data_values.get(m, []))
        if len(v):
            ax.hist(np.clip(v, -0.5, 2.0), bins=50, alpha=0.6, density=True, label=f"{label}, mean {v.mean():.2f} m")
    ax.set_xlabel("V(x; 0) of the recorded states (m)")
    ax.legend(fontsize=8)
    fig.savefig(out / "value_distribution.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
    for label, by_k in res.curve.items():
        ks = sorted(by_k)
        m = np.array([np.mean(by_k[k]) for k in ks]) * 100
        sd = np.array([np.std(by_k[k]) for k in ks]) * 100
        ax.errorbar(ks, m, yerr=sd, marker="o", capsize=3, label=label, color=COLOURS.get(label))
    ax.set_xlabel("demonstrations per training scene")
    ax.set_ylabel("collision rate on unseen scenes (%)")
    ax.legend()
    fig.savefig(out / "collisions_vs_demos.png", dpi=110)
    plt.close(fig)
    lines = [
        "# SAFE-GIL on the simulated Crazyflie",
        "",
        f"Command: `safegil demo{' --full' if cfg == DemoConfig.full() else ''}` with eval seed base "
        f"{cfg.eval_seed_base}, pilot seed base {cfg.pilot_seed_base}; crazy_safegil {__version__}.",
        f"Demonstrations per training scene ({', '.join(TRAIN_SCENES)}): {max(cfg.demos)} (curve: "
        f"{', '.join(map(str, cfg.demos))}); policy seeds: {cfg.seeds}; evaluation flights per cell and seed: "
        f"{cfg.trials}; dmax {cfg.dmax} (x 25 deg); C policies flown on board.",
        "",
        "## Collision rate (the layout of the paper's Table III)",
        "",
        "Per cell: the mean of the per-seed rates, [its 95 % t-interval over the training seeds, the unit of",
        "replication], and the spread (standard deviation) of the per-seed rates.",
        "",
        table_markdown(res),
        "",
        "Paper, Table III (hardware): BC 20-80 % collisions, SAFE-GIL 0 %; BC + filter safe at a cost in "
        "performance.",
        "",
        "## Goal rate (reached the goal box within the time limit; the rest collided or timed out)",
        "",
        table_markdown(res, "goal"),
        "",
        "A collision rate alone can flatter a policy that stops short of the goal: read both tables.",
        "",
        "## The guidance (per course)",
        "",
        *_guidance_markdown(res),
        "",
        "![V slices with d*](value_slices.png)",
        "",
        "## The collected data",
        "",
        "What the disturbance aims at (share of frames with V < 0.5 m whose d* acceleration has a positive",
        "component toward the nearest failure surface), V of the recorded states, and the stored label",
        "against the stick the pilot moved (the label is its delay-free command at the recorded state; a",
        "slope on d would be compensation of the disturbance taught to the policy).",
        "",
        *_diagnostics_markdown(res),
        "",
        "![value distribution](value_distribution.png)",
        "",
        "![trajectories](trajectories.png)",
        "",
        "![collisions against demonstrations](collisions_vs_demos.png)",
        "",
    ]
    for m, by_ds in res.collected.items():
        for name, outcomes in by_ds.items():
            lines.append(f"- {m} `{name}`: " + ", ".join(f"{o} {outcomes.count(o)}" for o in sorted(set(outcomes))))
    lines.append("")
    lines.append("Rerun recordings of the collection flights: `cache/demo/collect/*/rerun/collection.rrd`.")
    tmp = out / "report.md.partial"
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(out / "report.md")
