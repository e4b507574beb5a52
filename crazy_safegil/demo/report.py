"""The demo's report: the Table III layout (collision and goal rates with intervals), the paper's
figures for the Crazyflie (V slices with d*, value distributions, trajectories) and report.md."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from crazy_safegil import __version__
from crazy_safegil.demo.config import EVAL_SCENES, METHOD_LABELS, TRAIN_SCENES, UNSEEN, DemoConfig, DemoResult
from crazy_safegil.files import atomic_write_bytes

COLOURS = {"BC": "tab:purple", "SAFE-GIL": "tab:blue", "BC + filter": "tab:green"}


def _pct(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:.0f}"


def _bounds(c: dict) -> str:
    """A pooled rate's interval in %, within 0-100 %."""
    return f"[{_pct(max(c['lo'], 0.0))}, {_pct(min(c['hi'], 1.0))}]"


def _points(d: dict) -> str:
    """A pooled difference and its interval, in percentage points."""
    return f"{100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]"


def table_markdown(res: DemoResult, metric: str = "collision_rate") -> str:
    """The pooled table at the table's demonstration count (`metric` collision_rate or goal_rate):
    per method and course the mean over pilots of each pilot's mean over its seeds, [the 95 %
    nested-bootstrap interval: pilots resampled, then seeds within each], then one row per pilot.

    The interval is over pilots and seeds, not flights: the flights of one policy are not
    independent (they share its route), and a pilot's policies share that pilot's data."""
    table = res.pooled["table"][metric]
    names = [f"{s} ({'unseen' if s in UNSEEN else 'seen'})" for s in EVAL_SCENES]
    head = "| method | pilot | " + " | ".join(names) + " |"
    rows = [head, "|---|---|" + "---|" * len(EVAL_SCENES)]
    pilots = res.pooled["pilots"]
    for m, by_course in table.items():
        label = METHOD_LABELS[m]
        rows.append(f"| **{label}** | pooled | " + " | ".join(
            f"**{_pct(c['mean'])} %** {_bounds(c)}"
            for c in (by_course[s] for s in EVAL_SCENES)) + " |")
        for i, p in enumerate(pilots):
            rows.append(f"| {label} | {p} | " + " | ".join(f"{_pct(by_course[s]['per_pilot'][i])} %"
                                                          for s in EVAL_SCENES) + " |")
    return "\n".join(rows)


def time_markdown(res: DemoResult) -> str:
    """The median time to the goal (s, from the start to the beginning of the stop that reached it)."""
    t = res.pooled["time_to_goal_s"]
    rows = ["| method | " + " | ".join(EVAL_SCENES) + " |", "|---|" + "---|" * len(EVAL_SCENES)]
    for m, by in t.items():
        rows.append(f"| {METHOD_LABELS[m]} | " + " | ".join("-" if by[s] is None else f"{by[s]:.1f} s"
                                                           for s in EVAL_SCENES) + " |")
    return "\n".join(rows)


def reading_markdown(res: DemoResult) -> str:
    """Per course the paired SAFE-GIL - BC difference (collisions, goal) and the unseen ratio, each
    with its interval and what it says."""
    read, goal = res.pooled["reading"], res.pooled["goal_difference"]
    rows = ["| course | collisions, SAFE-GIL - BC (points) [95 %] | reading "
            "| goal rate, SAFE-GIL - BC (points) [95 %] |",
            "|---|---|---|---|"]
    for c, d in read["courses"].items():
        rows.append(f"| {c} | {_points(d)} | {d['verdict']} | {_points(goal[c])} |")
    r = read["unseen_ratio"]
    rows.append(f"| unseen ({', '.join(UNSEEN)}), ratio SAFE-GIL / BC | {r['mean']:.2f} [{r['lo']:.2f}, "
                f"{r['hi']:.2f}] | {r['verdict']} | |")
    return "\n".join(rows)


def sweep_markdown(res: DemoResult) -> list[str]:
    sweep = res.pooled.get("sweep") or {}
    if not sweep:
        return []
    rows = ["| SAFE-GIL dmax (x 25 deg) | " + " | ".join(f"{s} collisions" for s in EVAL_SCENES)
            + " | unseen goal rate |", "|---|" + "---|" * (len(EVAL_SCENES) + 1)]
    for d, by in sweep.items():
        goal = np.mean([by["goal"][s]["mean"] for s in UNSEEN])
        rows.append(f"| {float(d):g} | " + " | ".join(f"{_pct(by[s]['mean'])} % {_bounds(by[s])}" for s in EVAL_SCENES)
                    + f" | {_pct(goal)} % |")
    return ["## dmax sweep (the paper's Table I question)", "",
            f"SAFE-GIL at {res.pooled['demos']} demonstrations with each dmax, pooled over pilots.", "", *rows, ""]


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
    fig = value_slices_figure(guidance, dmax, cruise_m_s)
    fig.savefig(fig_path, dpi=110)
    plt.close(fig)


def value_slices_figure(guidance: dict, dmax: float, cruise_m_s: float):
    """The paper's Fig. 3 (top) per course: V(x, y, vx = cruise, vy = 0; dbar = dmax) with the d* it
    injects there drawn as acceleration arrows, every course on one colour scale. Returns the Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from crazy_safegil.course import frames
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.guidance.runtime import GuidanceRuntime

    fig, axes = plt.subplots(1, len(guidance), figsize=(4.2 * len(guidance), 3.8), constrained_layout=True)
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
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{name}: V and d*; vx {cruise_m_s} m/s", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.8, label="V (m): < 0 fails")
    fig.legend(handles=[Line2D([], [], color="k", lw=1.2, label="V = 0 (edge of the safe set)"),
                        Line2D([], [], color="k", ls="none", marker=r"$\rightarrow$", markersize=12,
                               label="d* (acceleration it causes)")],
               loc="outside lower center", ncol=2, fontsize=8)
    return fig


TRAJECTORY_METHODS = ("BC", "SAFE-GIL", "BC + filter")


def trajectories_figure(res: DemoResult):
    """The paper's Fig. 7: the flights of each method that was flown (first pilot, first seed, the
    table's count) per course, a crashed flight's last point marked x (a crashed drone is held
    where it crashed, so its last recorded point is where it hit). Returns the Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from crazy_safegil.course.scene import load_scene

    methods = [m for m in TRAJECTORY_METHODS if any(m in by for by in res.trajectories.values())]
    fig, axes = plt.subplots(max(1, len(methods)), len(EVAL_SCENES),
                             figsize=(4.2 * len(EVAL_SCENES), 2.9 * max(1, len(methods)) + 0.4),
                             constrained_layout=True, squeeze=False)
    for row, label in enumerate(methods):
        for col, s in enumerate(EVAL_SCENES):
            ax = axes[row, col]
            _course(ax, load_scene(s), plt)
            flown = res.trajectories.get(s, {}).get(label, {})
            xy = np.array(flown.get("xy", []))
            n = xy.shape[1] if xy.ndim == 3 else 0
            for i in range(n):
                ax.plot(xy[:, i, 0], xy[:, i, 1], color=COLOURS.get(label, "k"), lw=0.6, alpha=0.5)
            crashed = [i for i, o in enumerate(flown.get("outcome", [])[:n]) if o == "crash"]
            if crashed:
                ax.plot(xy[-1, crashed, 0], xy[-1, crashed, 1], "x", color="red", ms=6, mew=1.5, ls="none",
                        label="crash")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_title(f"{label}, {s} ({'unseen' if s in UNSEEN else 'seen'}): {n} flights, "
                         f"{len(crashed)} crashed", fontsize=9)
    handles = [Line2D([], [], color=COLOURS.get(m, "k"), lw=1.5, label=m) for m in methods]
    handles.append(Line2D([], [], color="red", marker="x", ls="none", mew=1.5, label="crash"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9)
    return fig


def _trajectories(fig_path: Path, res: DemoResult, plt) -> None:
    fig = trajectories_figure(res)
    fig.savefig(fig_path, dpi=100)
    plt.close(fig)


def value_distribution_figure(res: DemoResult):
    """V of the collected data's states, unguided against guided (the paper's Fig. 5 right)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
    for m, label in (("bc", "unguided (BC data)"), ("safegil", "guided (SAFE-GIL data)")):
        v = np.array(res.data_values.get(m, []))
        if len(v):
            ax.hist(np.clip(v, -0.5, 2.0), bins=50, alpha=0.6, density=True, label=f"{label}, mean {v.mean():.2f} m",
                    color=COLOURS[METHOD_LABELS[m]])
    ax.set_xlabel("V(x; 0) of the recorded states (m), < 0 fails")
    ax.set_ylabel("density (1/m)")
    ax.legend(fontsize=8)
    return fig


def collisions_figure(res: DemoResult):
    """The collision rate on the unseen courses against the demonstrations per training scene,
    per method, with the pooled 95 % nested-bootstrap interval (within 0-100 %)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
    curve = res.pooled["curve"]
    for i, (m, by_k) in enumerate(curve.items()):
        ks = sorted(by_k, key=int)
        mean = np.array([by_k[k]["mean"] for k in ks]) * 100
        err = np.array([[by_k[k]["mean"] - max(by_k[k]["lo"], 0), min(by_k[k]["hi"], 1) - by_k[k]["mean"]]
                        for k in ks]).T * 100
        x = np.array([int(k) for k in ks]) + (i - 0.5) * 0.08      # side by side, not on top of each other
        ax.errorbar(x, mean, yerr=err, marker="o", capsize=3, label=METHOD_LABELS[m], color=COLOURS[METHOD_LABELS[m]],
                    clip_on=False)
    ax.set_xticks([int(k) for k in sorted({int(k) for by_k in curve.values() for k in by_k})])
    ax.set_ylim(0, 100)
    ax.set_xlabel("demonstrations per training scene")
    ax.set_ylabel("collision rate on unseen courses (%)\nlower is better")
    ax.set_title("pooled over pilots; 95 % nested bootstrap", fontsize=9)
    ax.legend()
    return fig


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

    from crazy_safegil.teleop.scripted import PILOT_RANGES, PilotStyle

    out.mkdir(parents=True, exist_ok=True)
    _trajectories(out / "trajectories.png", res, plt)
    if guidance:
        _value_slices(out / "value_slices.png", guidance, max(cfg.dmax, 1e-3), PilotStyle().cruise_m_s, plt)
    for fig, name in ((value_distribution_figure(res), "value_distribution.png"),
                      (collisions_figure(res), "collisions_vs_demos.png")):
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
    bare = replace(cfg, firmware=None)      # the firmware's loops do not change which size this is
    tiny, full = bare == DemoConfig.tiny(), bare == DemoConfig.full()
    pilots = ", ".join(str(p["pilot"]) for p in res.pilots)
    lines = [
        "# SAFE-GIL on the simulated Crazyflie",
        "",
        *(["**A --tiny run: a smoke test of the pipeline whose numbers mean nothing.**", ""] if tiny else []),
        f"Command: `safegil demo{' --full' if full else ' --tiny' if tiny else ''}` with "
        f"{cfg.pilots} pilots (seeds {pilots}; pilot seed base {cfg.pilot_seed_base}), eval seed base "
        f"{cfg.eval_seed_base}; crazy_safegil {__version__}.",
        f"Table at {cfg.table_demos} demonstrations per training scene ({', '.join(TRAIN_SCENES)}); curve over "
        f"{', '.join(map(str, cfg.demos))}; policy seeds per pilot: {cfg.seeds}; evaluation flights per cell and "
        f"seed: {cfg.trials}; dmax {cfg.dmax} (x 25 deg); C policies flown on board. A flight reaches the goal "
        "when it stops in the goal box (inside at <= 0.2 m/s for 0.5 s).",
        f"Flight code (collection and evaluation): {res.config.get('sim', 'python')}"
        + ("" if res.config.get("sim", "python") == "python" else " (crazyflie-firmware's controller and Kalman "
           "core in the loop, docs/simulator.md)") + ".",
        "",
        "## The reading",
        "",
        res.pooled["reading"]["sentence"],
        "",
        reading_markdown(res),
        "",
        "Decided before the data (docs/results.md): ahead when the 95 % interval of the paired difference "
        "lies below 0 (of the ratio, below 1), behind when above, otherwise the data cannot tell.",
        "",
        "## Collision rate (the layout of the paper's Table III), pooled over pilots",
        "",
        "Per method: the pooled mean (pilots weigh the same), [its 95 % nested-bootstrap interval: pilots",
        "resampled, then the training seeds within each], then each pilot's mean over its seeds.",
        "",
        table_markdown(res),
        "",
        "Paper, Table III (hardware): BC 20-80 % collisions, SAFE-GIL 0 %; BC + filter safe at a cost in "
        "performance.",
        "",
        "## Goal rate (stopped in the goal box within the time limit; the rest collided or timed out)",
        "",
        table_markdown(res, "goal_rate"),
        "",
        "Median time to the goal (the flights that reached it):",
        "",
        time_markdown(res),
        "",
        "A collision rate alone can flatter a policy that stops short of the goal: read both tables.",
        "",
        *sweep_markdown(res),
        "## The pilots",
        "",
        "Each pilot's style (teleop.scripted.PilotStyle.drawn; docs/teleop.md):",
        "",
        *[f"- {p['pilot']}: " + ", ".join(f"{k} {p['style'][k]:g}" for k in PILOT_RANGES) for p in res.pilots],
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
        "slope on d would be compensation of the disturbance taught to the policy). First pilot's data.",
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
    atomic_write_bytes(out / "report.md", ("\n".join(lines) + "\n").encode())
