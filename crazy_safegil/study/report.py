"""The study's outputs next to results.json: a markdown table and paper-style plots
(matplotlib, Agg backend).

    results.md            summary table (mean [95 % interval] over seeds, per-base means), paired
                          comparisons and the dmax ablation
    fig_safety.png        collision rate and cost vs demos, BC vs SAFE-GIL (Fig. 2 right / Fig. 4 bottom)
    fig_noise.png         the same for the noise baselines (Fig. 3)
    fig_dagger.png        DAgger and SAFE-GIL + DAgger (Fig. 4 / Fig. 5)
    fig_filter.png        the filtered variants (Fig. 5)
    fig_demos.png         demonstrations without (blue) and with (orange) guidance over the BRT
    fig_rollouts.png      BC and SAFE-GIL policy rollouts from held-out states
    fig_values.png        distribution of V*(x; 0) over the demonstration data (Fig. 4 right)
    fig_camera.png        sample nose-camera images (camera-based taxiing)
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from crazy_safegil.errors import UserError
from crazy_safegil.files import MADE_BY, atomic_write_bytes, check_output_file

COLORS = {"bc": "tab:blue", "safegil": "tab:orange", "gaussian": "tab:green", "uniform": "tab:purple",
          "dart": "tab:brown", "dagger": "tab:gray", "safegil+dagger": "tab:red", "bc+filter": "tab:cyan",
          "safegil+filter": "tab:olive"}
GROUPS = {"fig_safety.png": ["bc", "safegil"],
          "fig_noise.png": ["bc", "safegil", "gaussian", "uniform", "dart"],
          "fig_dagger.png": ["bc", "safegil", "dagger", "safegil+dagger"],
          "fig_filter.png": ["bc", "safegil", "bc+filter", "safegil+filter"]}


def _fmt(m, s, digits=2):
    if m is None:
        return "-"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def _ci(row: dict, f: str, digits: int = 2) -> str:
    """mean [95 % interval] of metric f in a summary row; a rate's interval is clipped to [0, 1] and a
    cost's to >= 0 (the t-interval is symmetric and can cross the bounds a rate or cost cannot)."""
    m = row.get(f"{f}_mean")
    if m is None:
        return "-"
    lo, hi = row[f"{f}_lo"], row[f"{f}_hi"]
    if f.endswith("_rate"):
        lo, hi = max(lo, 0.0), min(hi, 1.0)
    elif f == "cost":
        lo = max(lo, 0.0)
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _bases(row: dict, f: str, digits: int = 2) -> str:
    vals = row.get(f"{f}_by_base") or []
    return " / ".join("-" if v is None else f"{v:.{digits}f}" for v in vals)


def _a_better(result: dict, p: dict) -> int:
    """Pairs in which a beat b on p's metric: stats.paired counts a strictly lower; for a metric
    where higher is better, that count of b against a."""
    if BETTER.get(p["metric"], "lower") == "lower":
        return p["a_lower"]
    from crazy_safegil.study.stats import paired
    return next(q["a_lower"] for q in paired(result["runs"], p["b"], p["a"], p["metric"]) if q["demos"] == p["demos"])


def markdown(result: dict, command: str) -> str:
    cfg, ex = result["config"], result["execution"]
    sysname = cfg["system"]
    coll = "excursion rate" if sysname == "taxi" else "collision rate"
    cost = "mean sq. distance to centre line (m²)" if sysname == "taxi" else "cost of safe trajectories"
    digits = 1 if sysname == "dubins" else 2
    bases = ", ".join(str(b) for b in cfg["seed_bases"])
    lines = [f"# SAFE-GIL study: {sysname} ({cfg['observation']['observation']} policy)", "",
             f"Command: `{command}`", "",
             f"Machine: {ex['machine']['cpu']}, {ex['machine']['cores']} cores, torch {ex['machine']['torch']}; "
             f"{ex['backend']} ({ex['jobs']} jobs); wall time {result['timing']['total_s']:.0f} s "
             f"({result['timing']['tasks']} tasks; value function {result['timing']['value_s']:.0f} s).", "",
             f"dmax {cfg['dmax']}, {cfg['seeds']} seeds per seed base, seed bases {bases}, "
             f"{cfg['eval_states']} held-out evaluation starts per base. Each cell: mean over all "
             f"(base, seed) runs [95 % t-interval over them]; 'by base': the mean of each seed base.", "",
             f"| method | demos | {coll} | by base | goal rate | by base | time-out | {cost} | filter use |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["summary"]:
        lines.append(f"| {r['method']} | {r['demos']} | {_ci(r, 'collision_rate')} | {_bases(r, 'collision_rate')} | "
                     f"{_ci(r, 'goal_rate')} | {_bases(r, 'goal_rate')} | {r['timeout_rate_mean']:.2f} | "
                     f"{_ci(r, 'cost', digits)} | {r['filter_rate_mean']:.3f} |")
    if any(r.get("left_area_rate_mean") is not None for r in result["summary"]):
        lines += ["", "Left the course's drawn 10 m x 10 m area at some step (a diagnostic: not a failure, "
                  "the episode goes on): " + ", ".join(f"{r['method']}/{r['demos']} {r['left_area_rate_mean']:.2f}"
                                                      for r in result["summary"])]
    if result.get("paired"):
        lines += ["", "## Paired by seed (same seed base, demonstration starts and seed)", "",
                  "'a better': in how many pairs a was strictly better than b (lower collision rate or "
                  "cost, higher goal rate).", "",
                  "| comparison | metric | demos | mean a | mean b | a / b | a - b [95 %] | a better |",
                  "|---|---|---|---|---|---|---|---|"]
        for p in result["paired"]:
            ratio = "-" if p["ratio"] is None else f"{p['ratio']:.2f}"
            dg = digits if p["metric"] == "cost" else 2
            better = BETTER.get(p["metric"], "lower")
            # a difference of two rates lies in [-1, 1]; the symmetric t-interval can cross that
            lo, hi = (max(p["diff_lo"], -1.0), min(p["diff_hi"], 1.0)) if p["metric"].endswith("_rate") \
                else (p["diff_lo"], p["diff_hi"])
            lines.append(f"| {p['a']} vs {p['b']} | {p['metric']} ({better} is better) | {p['demos']} | "
                         f"{p['a_mean']:.{dg}f} | {p['b_mean']:.{dg}f} | {ratio} | {p['diff']:+.{dg}f} "
                         f"[{lo:+.{dg}f}, {hi:+.{dg}f}] | {_a_better(result, p)}/{p['pairs']} |")
    if result.get("ablation"):
        rows = [r for r in result["ablation"] if "demos" not in r]
        lines += ["", f"## Disturbance bound (SAFE-GIL, mean over demos {cfg['demos']}, seeds and bases)", "",
                  "| dmax | " + " | ".join(f"{r['dmax']:g}" for r in rows) + " |",
                  "|---|" + "---|" * len(rows),
                  f"| {coll} | " + " | ".join(_ci(r, "collision_rate") for r in rows) + " |",
                  "| goal rate | " + " | ".join(_ci(r, "goal_rate") for r in rows) + " |",
                  "| cost | " + " | ".join(_ci(r, "cost", digits) for r in rows) + " |"]
        per = [r for r in result["ablation"] if "demos" in r]
        lines += ["", "Per demonstration count:", "", f"| dmax | demos | {coll} | goal rate | cost |",
                  "|---|---|---|---|---|"]
        for r in per:
            lines.append(f"| {r['dmax']:g} | {r['demos']} | {_ci(r, 'collision_rate')} | {_ci(r, 'goal_rate')} | "
                         f"{_ci(r, 'cost', digits)} |")
    # a magnitude belongs to each method built on it (safegil+dagger uses safegil's and dagger's)
    ran = {part for r in result["runs"] for part in r["method"].split("+")} | {"units"}
    lines += ["", "Noise magnitudes: " + "; ".join(f"{k}: {v}" for k, v in cfg["noise"].items() if k in ran), "",
              f"<!-- written by {MADE_BY} -->", ""]         # files.made_here: a rerun may replace it
    return "\n".join(lines)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# Which way each metric is good: the axis labels and the paired table say so.
BETTER = {"collision_rate": "lower", "goal_rate": "higher", "timeout_rate": "lower", "cost": "lower"}


def _rate_label(f: str, taxi: bool) -> str:
    name = {"collision_rate": "excursion rate" if taxi else "collision rate"}.get(f, f.replace("_", " "))
    return f"{name} (fraction)\n{BETTER[f]} is better"


def _cost_label(taxi: bool) -> str:
    unit = "mean sq. distance to centre line (m²)" if taxi else "cost of safe trajectories (m·steps)"
    return f"{unit}\n{BETTER['cost']} is better"


def curves_figure(result: dict, methods: list):
    """Collision (excursion) rate and cost against demonstrations of `methods` that ran, each with
    its 95 % interval over seeds; a rate's axis and interval are within [0, 1]. Returns the Figure."""
    plt = _plt()
    taxi = result["config"]["system"] == "taxi"
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.7), constrained_layout=True)
    for m in methods:
        rows = [r for r in result["summary"] if r["method"] == m]
        if not rows:
            continue
        k = [r["demos"] for r in rows]
        for ax, f in zip(axes, ("collision_rate", "cost")):
            mu, lo, hi = (np.array([np.nan if r[f"{f}_{s}"] is None else r[f"{f}_{s}"] for r in rows])
                          for s in ("mean", "lo", "hi"))
            if f.endswith("_rate"):     # the t-interval is symmetric and crosses bounds a rate cannot
                lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
            else:                       # ... and below 0, which a cost (a sum of distances) cannot
                lo = np.maximum(lo, 0.0)
            ax.plot(k, mu, "o-", color=COLORS[m], label=m, clip_on=False)   # a rate of 0 shows whole
            ax.fill_between(k, lo, hi, color=COLORS[m], alpha=0.15)   # 95 % interval over seeds
    axes[0].set_ylabel(_rate_label("collision_rate", taxi))
    axes[0].set_ylim(0.0, 1.0)
    axes[1].set_ylabel(_cost_label(taxi))
    axes[1].set_ylim(bottom=0.0)
    ks = sorted({r["demos"] for r in result["summary"]})
    for ax in axes:
        ax.set_xlabel("demonstrations"); ax.grid(alpha=0.3)
        if len(ks) > 1:
            ax.set_xscale("log")
        ax.set_xticks(ks)
        ax.get_xaxis().set_major_formatter(plt.matplotlib.ticker.ScalarFormatter())
        ax.get_xaxis().set_minor_formatter(plt.matplotlib.ticker.NullFormatter())
    axes[0].legend(fontsize=8)
    fig.suptitle("mean over seeds; band: 95 % t-interval over seeds (a rate's within [0, 1], a cost's >= 0)",
                 fontsize=9)
    return fig


def _scene_background(ax, vf, env, system):
    if system == "dubins":
        xs = np.linspace(-5, 5, 201)
        X, Y = np.meshgrid(xs, xs, indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1).astype(np.float32)
        l = env.failure(pts.astype(np.float64)).reshape(X.shape)
        if vf is not None:
            v = np.asarray(vf.value(pts, float(max(vf.levels)))).reshape(X.shape)
            ax.contourf(X, Y, v, levels=[-1e9, 0], colors=["#f4a0a0"], alpha=0.6)
        ax.contourf(X, Y, l, levels=[-1e9, 0], colors=["0.5"])
        g = env.scene.goal
        ax.add_patch(_plt().Circle(g.center, g.radius, color="tab:green", alpha=0.5))
        ax.set_xlim(-5, 5); ax.set_ylim(-5, 5); ax.set_aspect("equal")
    else:
        ax.axvspan(-15, -10, color="0.5"); ax.axvspan(10, 15, color="0.5")
        ax.axvline(0, color="k", lw=0.5, ls="--")
        ax.set_xlim(-15, 15); ax.set_ylim(0, 205)


def trajectories(ill: dict, vf, env, system: str, path: Path, what: str) -> None:
    """what: 'demos' (bc vs safegil demonstrations) or 'rollouts' (their policies)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for ax, m in zip(axes, ("bc", "safegil")):
        _scene_background(ax, vf, env, system)
        r = ill[m]["_demos" if what == "demos" else "_rollouts"]
        n = min(r.outcome.shape[0], 20)
        for i in range(n):
            tr = r.trajectory(i)
            c = "tab:blue" if m == "bc" else "tab:orange"
            if what == "rollouts" and r.outcome[i] == 2:
                c = "tab:red"
            xi, yi = (tr[:, 0], tr[:, 1])
            ax.plot(xi, yi, color=c, lw=0.8)
        title = {"demos": {"bc": "demonstrations (no guidance)", "safegil": "demonstrations with d* (SAFE-GIL)"},
                 "rollouts": {"bc": "BC policy rollouts", "safegil": "SAFE-GIL policy rollouts"}}[what][m]
        ax.set_title(f"{title}, K={ill[m]['demos']}", fontsize=9)
    fig.tight_layout(); _save(fig, path)


def value_hist_figure(result: dict):
    """The density of V*(x; 0) (m) over the demonstration states of each data-collecting method
    that ran. Returns the Figure."""
    from crazy_safegil.study.runner import DEFAULTS
    plt = _plt()
    lo, hi, nb = DEFAULTS[result["config"]["system"]]["hist"]
    edges = np.linspace(lo, hi, nb + 1)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for m in ("bc", "safegil", "gaussian", "uniform"):
        h = [r["data_value_hist"] for r in result["runs"] if r["method"] == m]
        if not h:
            continue
        h = np.sum(h, 0).astype(float)
        h /= h.sum() * (edges[1] - edges[0])
        ax.stairs(h, edges, label=m, color=COLORS[m])
    ax.set_xlabel("V*(x; 0) of demonstration states (m), < 0 fails"); ax.set_ylabel("density (1/m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def camera_samples(cam_cfg: dict, path: Path) -> None:
    """Sample camera images: states across the runway in clear light at a high resolution
    (what the camera looks at), the same at the policy's resolution, under sampled looks,
    and those standardised per image (what the policy is fed)."""
    from crazy_safegil.study.camera import Camera, render, sample_looks
    from crazy_safegil.study.observe import standardise
    plt = _plt()
    cam = Camera(**{k: v for k, v in cam_cfg.items() if k != "observation"})
    states = np.array([[0.0, 0.0, 0.0], [4.0, 20.0, 0.0], [-4.0, 20.0, 0.0], [8.5, 40.0, 0.1],
                       [0.0, 60.0, 0.3], [-6.0, 80.0, -0.3]])
    looks = sample_looks(len(states), np.random.default_rng(0))
    looked = render(states, cam, looks, np.random.default_rng(1))
    flat = standardise(looked.reshape(len(states), -1))
    # shown at +-2.5 standard deviations around mid-grey
    fed = np.clip(0.5 + flat.reshape(looked.shape) / 5.0, 0.0, 1.0)
    rows = [("clear, 12x finer", render(states, Camera(rows=cam.rows * 6, cols=cam.cols * 6, supersample=1,
                                                          hfov_deg=cam.hfov_deg, pitch_deg=cam.pitch_deg,
                                                          height_m=cam.height_m))),
            (f"clear, {cam.rows}x{cam.cols}", render(states, cam)),
            (f"sampled looks, {cam.rows}x{cam.cols}", looked),
            ("standardised (policy input)", fed)]
    fig, axes = plt.subplots(len(rows), len(states), figsize=(2.2 * len(states), 6.0))
    for i, (label, imgs) in enumerate(rows):
        for j, im in enumerate(imgs):
            ax = axes[i, j]
            ax.imshow(im, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            ax.set_xticks([]); ax.set_yticks([])
            if i == 0:
                ax.set_title(f"px {states[j, 0]:g} m, py {states[j, 1]:g} m,\nheading {states[j, 2]:g} rad",
                             fontsize=7)
            if i == len(rows) - 1:
                ax.set_xlabel(f"b {looks.brightness[j]:.2f} c {looks.contrast[j]:.2f}\n"
                              f"vis {looks.visibility_m[j]:.0f} m n {looks.noise[j]:.3f}", fontsize=6)
        axes[i, 0].set_ylabel(label, fontsize=7)
    fig.tight_layout(); _save(fig, path)


def _save(fig, path: Path) -> None:
    import io
    buf = io.BytesIO()
    fig.savefig(buf, dpi=120, format="png")
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())


def figure_groups(present: set) -> dict:
    """The curve figures worth writing for the methods that ran, each with the methods it draws:
    fig_safety when BC or SAFE-GIL ran; another group only when one of its own methods (beyond BC
    and SAFE-GIL, its reference lines) ran, so no figure repeats fig_safety."""
    out = {}
    for name, ms in GROUPS.items():
        own = set(ms) if name == "fig_safety.png" else set(ms) - set(GROUPS["fig_safety.png"])
        if present & own:
            out[name] = [m for m in ms if m in present]
    return out


def check_out(folder: str | Path) -> Path:
    """The results.json of the results folder `folder` (--out), where write() may put it and the .md
    beside it: new files, or ones a study wrote (crazy_safegil/files.py check_output_file). Call it
    before the study runs. A .json path (what --out named before it was a folder) is refused."""
    folder = Path(folder)
    if folder.suffix.lower() == ".json":
        raise UserError(f"--out is the results folder (results.json, results.md and the figures go inside it), "
                        f"not a .json file: use --out {folder.parent / folder.stem}")
    out = check_output_file(folder / "results.json", True, "--out", "study result")
    check_output_file(out.parent / (out.stem + ".md"), True, "--out", "study report")
    return out


def write(result: dict, out: Path, command: str) -> list[Path]:
    """results.json, results.md and the summary figures beside them; each file is written
    to a temporary name and renamed, so an interrupted run leaves no half-written file."""
    out = Path(out)
    atomic_write_bytes(out, json.dumps({"made_by": MADE_BY, **result}, indent=1, default=float).encode())
    d = out.parent
    files = [out]
    md = d / (out.stem + ".md")
    atomic_write_bytes(md, markdown(result, command).encode())
    files.append(md)
    for name, ms in figure_groups({r["method"] for r in result["summary"]}).items():
        _save(curves_figure(result, ms), d / name)
        files.append(d / name)
    if any(r["method"] in ("bc", "safegil") for r in result["runs"]):
        _save(value_hist_figure(result), d / "fig_values.png"); files.append(d / "fig_values.png")
    if result["config"]["observation"]["observation"] == "camera":
        camera_samples(result["config"]["observation"], d / "fig_camera.png")
        files.append(d / "fig_camera.png")
    return files


def write_illustration(result: dict, out: Path, illustration: dict, vf, env) -> list[Path]:
    """The demonstration and rollout figures of one BC and one SAFE-GIL run."""
    d = Path(out).parent
    sysname = result["config"]["system"]
    trajectories(illustration, vf, env, sysname, d / "fig_demos.png", "demos")
    trajectories(illustration, vf, env, sysname, d / "fig_rollouts.png", "rollouts")
    return [d / "fig_demos.png", d / "fig_rollouts.png"]
