"""The onboard Crazyflie policy: the MLP, and behaviour cloning from recorded datasets.

Inputs: a subset of the sources of the policy's input contract, crazy_safegil.dataset.observation
(names, units, conventions, the default features and why).

Model
-----
``PolicyMLP``: clamp inputs to [in_lo, in_hi] (the training range, widened), then issue 3's
``BCPolicy`` (crazy_safegil.train.bc): normalise (mean/std of the training split), a tanh MLP
(default 3 x 32 on the 14 default inputs: 14*32 + 2*32*32 + 32*2 = 2560 multiply-adds), de-normalise to degrees.
Training is bc.train_bc (split by episode, seeded, best validation checkpoint). The statistics
are buffers of the state dict, so ``model.pt`` alone reproduces the policy; the exporter folds
them into the first and last layers.

Outputs: roll and pitch (deg) in the cflib ``send_setpoint`` sense (positive pitch =
forward, positive roll = towards -y), the dataset's ``action`` column.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from crazy_safegil import validate
from crazy_safegil.course.body import MAX_TILT_DEG
from crazy_safegil.dataset import tofmemory
from crazy_safegil.dataset.observation import (
    OUTPUTS,
    OUTPUTS_DOC,
    SOURCE_DOC,
    TOF_MAX_M,
    TOF_NAMES,
    parse_features,
    raw_from_dataset,
    source_index,
)
from crazy_safegil.errors import UserError
from crazy_safegil.files import check_output_dir, make_temp_dir, publish_dir
from crazy_safegil.progress import ProgressBar
from crazy_safegil.train.config import MAX_INPUTS, MAX_LAYERS, MAX_WIDTH, TrainConfig, TrainError

ACTIVATIONS = ("tanh", "relu")


# ---------------------------------------------------------------------- model
class PolicyMLP(nn.Module):
    """clamp to [in_lo, in_hi] -> BCPolicy (normalise -> MLP -> de-normalise, deg).

    The MLP and its normalisation are `crazy_safegil.train.bc.BCPolicy` (issue 3's BC), held
    as `.bc`; this wrapper adds the input clamp the onboard code applies, so the torch model,
    the ONNX file and the C code compute the same function."""

    def __init__(self, n_in: int, hidden=(32, 32, 32), n_out: int = 2, activation: str = "tanh"):
        super().__init__()
        from crazy_safegil.train.bc import ACTIVATIONS as BC_ACTIVATIONS
        from crazy_safegil.train.bc import BCPolicy

        if activation not in BC_ACTIVATIONS:
            raise TrainError(f"activation {activation!r} not supported; choose from {', '.join(BC_ACTIVATIONS)} "
                             f"(the C exporter takes {', '.join(ACTIVATIONS)})")
        # Checked before anything is allocated: a run's config.json asking for [3000000, 3000000]
        # would try 36 TB, and [-1] fails inside torch.
        validate.integer(n_in, "model inputs (n_in)", 1, MAX_INPUTS)
        validate.integer(n_out, "model outputs (n_out)", 1, MAX_INPUTS)
        if not 1 <= len(hidden) <= MAX_LAYERS:
            raise TrainError(f"the model needs 1 to {MAX_LAYERS} hidden layers, got {len(hidden)}")
        for h in hidden:
            validate.integer(h, "a hidden layer width", 1, MAX_WIDTH)
        self.activation = activation
        self.bc = BCPolicy(n_in, n_out, tuple(int(h) for h in hidden), activation)
        self.register_buffer("in_lo", torch.full((n_in,), -1e6))
        self.register_buffer("in_hi", torch.full((n_in,), 1e6))

    @property
    def n_in(self) -> int:
        return self.bc.n_in

    @property
    def net(self) -> nn.Sequential:
        return self.bc.net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bc(torch.maximum(torch.minimum(x, self.in_hi), self.in_lo))


# ---------------------------------------------------------------------- data
@dataclass
class Demonstrations:
    raw: np.ndarray          # [N, 20] sources (observation.SOURCES)
    action: np.ndarray       # [N, 2] deg
    episode: np.ndarray      # [N] global episode id
    episodes: list[dict]     # per global id: dataset, episode_index, scene, outcome, length
    dropped: dict = field(default_factory=dict)


def load_demonstrations(dirs, include_crashed: bool = False, max_episodes: int | None = None,
                        skip_gappy: bool = False) -> Demonstrations:
    """Frames of every usable episode of the datasets. Crashed episodes are left out unless
    include_crashed (a crash ends a bad demonstration); with skip_gappy, so are episodes whose
    telemetry gaps exceed dataset/gaps.py's thresholds (unknown gaps, older recordings, are kept);
    frames with non-finite inputs or labels, or flagged crashed / link lost, are dropped. With
    max_episodes, only the first that many recorded episodes of each dataset are considered
    (studies of the number of demonstrations).
    TrainError when nothing usable remains."""
    from crazy_safegil.dataset import gaps, store

    if not dirs:
        raise TrainError("no dataset given; pass one or more DATA_DIR recorded with `safegil fly --out`")
    raws, acts, eps, info = [], [], [], []
    dropped = {"crashed_episodes": 0, "empty_episodes": 0, "gappy_episodes": 0, "bad_frames": 0}
    for d in dirs:
        d = Path(d)
        store.read_info(d)
        episodes = store.read_episodes(d)
        if max_episodes is not None:
            episodes = episodes[:max_episodes]
        keep = []
        for e in episodes:
            if not e["length"]:
                dropped["empty_episodes"] += 1
            elif e.get("outcome") == "crashed" and not include_crashed:
                dropped["crashed_episodes"] += 1
            elif skip_gappy and gaps.episode_gap_problem(e) is not None:
                dropped["gappy_episodes"] += 1
            else:
                keep.append(e)
        if not keep:
            continue
        table = store.read_frames(d, keep)
        state = store.column(table, "observation.state")
        tof = store.column(table, "observation.environment_state")
        act = store.column(table, "action").astype(np.float32)
        worst = float(np.abs(np.where(np.isfinite(act), act, 0.0)).max(initial=0.0))
        if worst > MAX_TILT_DEG:
            # A label no Crazyflie can fly is a damaged recording: refused before any training.
            raise TrainError(f"{d}: the action reaches {worst:.3g} deg, beyond the {MAX_TILT_DEG:g} deg any "
                             f"Crazyflie command can lean; `safegil data check {d}` names the episodes")
        ep = store.column(table, "episode_index")
        bad = store.column(table, "flag.crashed").astype(bool) | store.column(table, "flag.link_lost").astype(bool)
        # the ToF memory replays each episode from its first frame, before any frame is dropped
        raw = raw_from_dataset(state, tof, ep)
        ok = np.isfinite(raw).all(1) & np.isfinite(act).all(1) & ~bad
        dropped["bad_frames"] += int((~ok).sum())
        by_index = {e["episode_index"]: e for e in keep}
        for k in np.unique(ep[ok]):
            gid = len(info)
            e = by_index[int(k)]
            info.append({"dataset": str(d), "episode_index": int(k), "scene": e.get("scene"),
                         "outcome": e.get("outcome"), "guided": bool(e.get("guided")), "frames": 0})
            m = ok & (ep == k)
            info[gid]["frames"] = int(m.sum())
            raws.append(raw[m])
            acts.append(act[m])
            eps.append(np.full(int(m.sum()), gid))
    if not raws:
        raise TrainError(f"no usable frames in {', '.join(str(d) for d in dirs)} "
                         f"({dropped['crashed_episodes']} crashed and {dropped['empty_episodes']} empty episodes "
                         f"left out); record demonstrations first, or pass --include-crashed")
    return Demonstrations(np.concatenate(raws), np.concatenate(acts), np.concatenate(eps), info, dropped)


# ---------------------------------------------------------------------- training


def split_episodes(n_episodes: int, val_frac: float, seed: int) -> tuple[list[int], list[int]]:
    """The episode split train_bc makes for groups 0..n-1 with this seed (its own _split)."""
    from crazy_safegil.train import bc

    groups = np.arange(n_episodes)
    tr, va = bc._split(groups, val_frac, np.random.default_rng(seed))
    return sorted(int(i) for i in groups[tr]), sorted(int(i) for i in groups[va])


@dataclass
class _Fit:
    """One policy to fit: its inputs, labels, split and the BC problem train_bc_many solves."""
    demos: Demonstrations
    cfg: TrainConfig
    x_all: np.ndarray
    y_all: np.ndarray
    train_ep: list
    val_ep: list
    tr: np.ndarray
    steps: int
    problem: object


def _fit_problem(demos: Demonstrations, cfg: TrainConfig) -> _Fit:
    from crazy_safegil.train.bc import BCConfig, BCProblem

    idx = source_index(cfg.features)
    x_all = demos.raw[:, idx].astype(np.float32)
    y_all = demos.action.astype(np.float32)
    train_ep, val_ep = split_episodes(len(demos.episodes), cfg.val_frac, cfg.seed)
    tr = np.isin(demos.episode, train_ep)
    if tr.sum() < 2:
        raise TrainError(f"only {int(tr.sum())} training frames; record longer demonstrations")
    steps = cfg.steps or max(1, cfg.epochs * math.ceil(int(tr.sum()) / cfg.batch_size))
    bcc = BCConfig(hidden=tuple(int(h) for h in cfg.hidden), activation=cfg.activation, steps=int(steps),
                   batch_size=cfg.batch_size, lr=cfg.lr, lr_final=cfg.lr * 0.03, weight_decay=cfg.weight_decay,
                   val_fraction=cfg.val_frac, eval_every=max(1, int(steps) // 50), seed=cfg.seed,
                   threads=cfg.threads)
    return _Fit(demos, cfg, x_all, y_all, train_ep, val_ep, tr, int(steps),
                BCProblem(x_all, y_all, bcc, groups=demos.episode))


def _fit_result(f: _Fit, bc_policy, rep, n_models: int) -> tuple[PolicyMLP, dict]:
    cfg, demos, x_all, y_all, tr = f.cfg, f.demos, f.x_all, f.y_all, f.tr
    if not math.isfinite(rep.train_loss):
        raise TrainError("training diverged (the loss is not finite); lower --lr")
    model = PolicyMLP(len(cfg.features), cfg.hidden, 2, cfg.activation)
    model.bc.load_state_dict(bc_policy.state_dict())
    xt = x_all[tr]
    lo, hi = xt.min(0), xt.max(0)
    span = np.maximum(hi - lo, 1e-3)
    in_lo, in_hi = lo - cfg.input_margin * span, hi + cfg.input_margin * span
    for j, feat in enumerate(cfg.features):
        if feat in TOF_NAMES or feat == "seen_m":        # distances (m): never below 0 nor beyond the range
            in_lo[j], in_hi[j] = max(0.0, in_lo[j]), min(TOF_MAX_M, in_hi[j])
        elif feat in ("seen_ux", "seen_uy"):           # components of a unit vector
            in_lo[j], in_hi[j] = max(-1.0, in_lo[j]), min(1.0, in_hi[j])
    with torch.no_grad():
        model.in_lo.copy_(torch.from_numpy(in_lo.astype(np.float32)))
        model.in_hi.copy_(torch.from_numpy(in_hi.astype(np.float32)))
    model.eval()
    with torch.no_grad():
        def rmse(mask):
            if not mask.any():
                return None
            p = model(torch.from_numpy(x_all[mask])).numpy()
            return [float(v) for v in np.sqrt(((p - y_all[mask]) ** 2).mean(0))]
        va = np.isin(demos.episode, f.val_ep)
        final = {"train_rmse_deg": rmse(tr), "val_rmse_deg": rmse(va)}
    hist = {"step": [h[0] for h in rep.history], "train_mse_norm": [h[1] for h in rep.history],
            "val_mse_norm": [h[2] for h in rep.history], "best_step": rep.best_step, "steps": f.steps,
            "train_episodes": f.train_ep, "val_episodes": f.val_ep, "train_frames": rep.n_train,
            "val_frames": rep.n_val, "seconds": rep.wall_s, "batch_models": n_models, **final}
    if rep.n_train != int(tr.sum()):
        raise TrainError("internal: the episode split disagrees with train_bc's; please report this")
    return model, hist


def fit_many(demos: list[Demonstrations], cfgs: list[TrainConfig],
             progress=sys.stderr) -> list[tuple[PolicyMLP, dict]]:
    """fit of each (demos[i], cfgs[i]), all trained in one bc.train_bc_many call (models of the same
    shape as one batched model; each the policy it would be alone). A history's "seconds" are the
    whole call's, shared by its "batch_models" policies."""
    from crazy_safegil.train.bc import train_bc_many

    if len(demos) != len(cfgs):
        raise TrainError(f"fit_many needs one config per demonstration set, got {len(demos)} and {len(cfgs)}")
    fits = [_fit_problem(d, c) for d, c in zip(demos, cfgs)]
    with ProgressBar("training", progress) if progress is not None else contextlib.nullcontext() as bar:
        try:
            trained = train_bc_many([f.problem for f in fits], on_step=bar)
        except UserError as exc:
            raise TrainError(str(exc)) from None
    return [_fit_result(f, pol, rep, len(fits)) for f, (pol, rep) in zip(fits, trained)]


def fit(demos: Demonstrations, cfg: TrainConfig, progress=sys.stderr) -> tuple[PolicyMLP, dict]:
    """Behaviour cloning on the demonstrations with train_bc (issue 3's loop: normalisation from the
    training split, validation split by episode, seeded, best validation checkpoint kept)."""
    return fit_many([demos], [cfg], progress)[0]


# ---------------------------------------------------------------------- run directories
MODEL_FILE, CONFIG_FILE, CURVES_FILE = "model.pt", "config.json", "curves.png"


def plot_curves(hist: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    ax.plot(hist["step"], hist["train_mse_norm"], label="train")
    if any(v is not None for v in hist["val_mse_norm"]):
        ax.plot(hist["step"], hist["val_mse_norm"], label="validation (held-out episodes)")
    ax.axvline(hist["best_step"], color="grey", lw=0.8, ls="--", label=f"kept (step {hist['best_step']})")
    vals = [v for v in hist["train_mse_norm"] + hist["val_mse_norm"] if v is not None]
    if vals and min(vals) > 0:
        ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("MSE of roll/pitch (normalised)")
    ax.set_title("BC policy training")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


RUN_KIND = "training run"        # the output marker's kind (crazy_safegil/files.py)


class TrainJob(NamedTuple):
    """One run of train_runs: its datasets, RUN_DIR, config and the episodes taken per dataset."""
    dirs: list
    out_dir: str | Path
    cfg: TrainConfig
    max_episodes: int | None = None


def train_run(dirs, out_dir, cfg: TrainConfig, overwrite: bool = False, progress=sys.stderr,
              max_episodes: int | None = None, plot: bool = True) -> dict:
    """Train and write RUN_DIR (model.pt state dict, config.json, curves.png) atomically."""
    return train_runs([TrainJob(dirs, out_dir, cfg, max_episodes)], overwrite, progress, plot)[0]


def train_runs(jobs, overwrite: bool = False, progress=sys.stderr, plot: bool = True) -> list[dict]:
    """train_run of each job (a TrainJob, or a (dirs, out_dir, cfg, max_episodes) tuple), with all
    the policies trained at once by fit_many; each RUN_DIR is what train_run alone writes. Every
    RUN_DIR is checked before any training, and jobs on the same data load it once. plot=False
    writes no curves.png (plotting takes longer than training a small policy in a batch);
    config.json's "curves" names the file or is null. Returns the configs in the order of jobs."""
    jobs = [TrainJob(*j) for j in jobs]
    outs = [_check_out(j.dirs, j.out_dir, overwrite) for j in jobs]
    if len({Path(out).resolve() for out in outs}) < len(outs):
        raise TrainError("two training jobs write the same RUN_DIR; give each its own")
    loaded: dict = {}
    demos = []
    for j in jobs:
        key = (tuple(str(Path(d).resolve()) for d in j.dirs), j.cfg.include_crashed, j.max_episodes,
               j.cfg.skip_gappy)
        if key not in loaded:
            loaded[key] = load_demonstrations(j.dirs, j.cfg.include_crashed, j.max_episodes, j.cfg.skip_gappy)
        demos.append(loaded[key])
    fitted = fit_many(demos, [j.cfg for j in jobs], progress)
    return [_write_run(j.dirs, out, j.cfg, d, model, hist, plot)
            for j, out, d, (model, hist) in zip(jobs, outs, demos, fitted)]


def _check_out(dirs, out_dir, overwrite: bool) -> Path:
    out = Path(out_dir)
    for d in dirs:
        a, b = Path(d).resolve(), out.resolve()
        if a == b or b in a.parents or a in b.parents:
            raise TrainError(f"--out {out} overlaps the input dataset {d}; write the run somewhere else")
    # --overwrite replaces a training run this command made, never anything else that sits at --out.
    try:
        out = check_output_dir(out, RUN_KIND, overwrite)
    except UserError as exc:
        raise TrainError(str(exc)) from None
    return out


def _write_run(dirs, out: Path, cfg: TrainConfig, demos: Demonstrations, model: PolicyMLP, hist: dict,
               plot: bool) -> dict:
    config = {
        "format": "crazy_safegil.policy/1",
        "model": {"class": "PolicyMLP", "n_in": len(cfg.features), "hidden": list(cfg.hidden), "n_out": 2,
                  "activation": cfg.activation},
        "features": list(cfg.features),
        "tof_memory": tofmemory.definition(),
        "feature_doc": {f: {"unit": SOURCE_DOC[f][0], "doc": SOURCE_DOC[f][1]} for f in cfg.features},
        "outputs": {"names": list(OUTPUTS), "unit": "deg", "doc": OUTPUTS_DOC},
        "train": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "data": {"datasets": [str(d) for d in dirs], "episodes": demos.episodes, "dropped": demos.dropped,
                 "frames": int(len(demos.raw))},
        "history": hist,
        "curves": CURVES_FILE if plot else None,
        "torch": torch.__version__,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out.parent, f".{out.name}.")
    try:
        torch.save(model.state_dict(), tmp / MODEL_FILE)
        config["model_sha256"] = hashlib.sha256((tmp / MODEL_FILE).read_bytes()).hexdigest()
        (tmp / CONFIG_FILE).write_text(json.dumps(config, indent=2, allow_nan=False) + "\n")
        if plot:
            plot_curves(hist, tmp / CURVES_FILE)
        publish_dir(tmp, out, RUN_KIND)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return config


def load_run(run_dir) -> tuple[PolicyMLP, dict]:
    """The model and config of a run directory (weights_only torch.load: no pickle)."""
    run = Path(run_dir)
    cpath, mpath = run / CONFIG_FILE, run / MODEL_FILE
    if not cpath.is_file() or not mpath.is_file():
        raise TrainError(f"{run} is not a training run (needs {CONFIG_FILE} and {MODEL_FILE}); "
                         f"make one with `safegil train DATA_DIR --out {run}`")
    try:
        config = validate.load_json(cpath)
        m = config["model"]
        if not isinstance(m, dict) or not isinstance(m.get("hidden"), list):
            raise TrainError("'model' must be an object with a 'hidden' list")
        features = parse_features(config["features"])
        model = PolicyMLP(m["n_in"], tuple(m["hidden"]), m["n_out"], m["activation"])
    except UserError as exc:
        raise TrainError(f"{cpath} is not a valid run config ({exc}); retrain with `safegil train`") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise TrainError(f"{cpath} is not a valid run config ({type(exc).__name__}: {exc}); "
                         "retrain with `safegil train`") from None
    if len(features) != model.n_in:
        raise TrainError(f"{cpath}: {len(features)} features but the model takes {model.n_in} inputs")
    # A policy that reads the ToF memory learned it as it was defined then; fed another one (on
    # board, in the simulator) it would fly on inputs it never saw. Runs from before the definition
    # was recorded used the 2 s memory.
    trained_with = config.get("tof_memory", tofmemory.LEGACY_DEFINITION)
    if tofmemory.read_by(features) and trained_with != tofmemory.definition():
        raise TrainError(f"{run} was trained with another ToF memory ({tofmemory.describe(trained_with)}; "
                         f"this version keeps {tofmemory.describe(tofmemory.definition())}): retrain it "
                         f"with `safegil train`")
    if mpath.stat().st_size == 0:
        raise TrainError(f"{mpath} is empty (an interrupted copy?); retrain with `safegil train`")
    try:
        state = torch.load(mpath, map_location="cpu", weights_only=True)
        model.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - any failure here is a corrupt or mismatched file
        why = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise TrainError(f"{mpath} does not load into the model of {cpath.name} ({why}); "
                         f"retrain with `safegil train`") from None
    model.eval()
    config["features"] = list(features)
    return model, config
