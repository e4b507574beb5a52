"""Open fresh recordings with LeRobot's own code: load, DataLoader, stats, delete, split, merge.

Not part of CI: LeRobot 0.7.1 needs Python >= 3.12 and a multi-GB install. Create its venv with
`sh tools/lerobot_venv.sh /work/lerobot-venv`, then, from the repository root (whose .venv has
crazy_safegil installed, `make install`):

    /work/lerobot-venv/bin/python tools/lerobot_check.py [--keep DIR]

It records datasets with `safegil fly --pilot scripted` over the simulated Crazyflie (the
project's .venv), then uses only LeRobot's API and commands on them and prints what it sees:
`lerobot-train` with ACT and diffusion for 20 steps on a fresh recording as it is (the commands
of docs/dataset.md, "Train with LeRobot"), load, batch, statistics, delete, split, merge and
add_features, then `safegil data check` on what LeRobot wrote. Every check that fails raises;
the last line says OK. Offline: HF_HUB_OFFLINE=1, nothing goes to the Hub.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
REPO = Path(__file__).resolve().parents[1]


class Warnings(logging.Handler):
    """LeRobot's warnings while it reads our data (an unknown info.json key is one)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.seen: list[str] = []

    def emit(self, record):
        if record.name.startswith("lerobot.datasets"):
            self.seen.append(f"{record.name}: {record.getMessage()}")


def record(out: Path, episodes: int, seed: int, safegil: Path) -> None:
    cmd = [str(safegil), "fly", "--uri", f"sim://w22?lockstep=1&seed={seed}", "--pilot", "scripted",
           "--episodes", str(episodes), "--seed", str(seed), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
                          timeout=600)
    if proc.returncode:
        sys.exit(f"recording failed: {proc.stderr.strip()}")
    print(f"recorded {out.name}: {proc.stdout.strip().splitlines()[-1]}")


TRAIN_STEPS = 20


def train_command(policy: str, root: Path, out: Path) -> list[str]:
    """The `lerobot-train` command of docs/dataset.md ("Train with LeRobot"), as written there, with
    this run's recording, policy and output folder put in."""
    doc = (REPO / "docs" / "dataset.md").read_text().split("## Train with LeRobot", 1)[1]
    block = doc.split("```sh\n", 1)[1].split("```", 1)[0].replace("\\\n", " ")
    words = [w for w in shlex.split(block) if "=" not in w or w.startswith("--")]     # less HF_HUB_OFFLINE=1
    assert words[0] == "lerobot-train" and f"--steps={TRAIN_STEPS}" in words and "--policy.device=cpu" in words, words
    put = {"--dataset.repo_id": f"local/{root.name}", "--dataset.root": str(root), "--policy.type": policy,
           "--output_dir": str(out)}
    args = [f"{w.split('=')[0]}={put[w.split('=')[0]]}" if w.split("=")[0] in put else w for w in words[1:]]
    return [str(Path(sys.executable).parent / "lerobot-train"), *args]


def train(policy: str, root: Path, work: Path) -> None:
    out = work / f"train-{policy}"
    shutil.rmtree(out, ignore_errors=True)             # lerobot-train refuses an existing output_dir
    cmd = train_command(policy, root, out)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800,
                          env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    log = (proc.stdout + proc.stderr).replace("\r", "\n")
    (work / f"train-{policy}.log").write_text(log)
    lines = [ln for ln in log.splitlines() if ln.strip() and "orchCodec" not in ln and "Training:" not in ln]
    steps = re.findall(r"INFO \S+ \S+ \S+ step:\d+ [^\n]*", log)     # tqdm's bar shares their lines
    print(f"\nTRAIN {policy}: {shlex.join(['lerobot-train'] + cmd[1:])}")
    print(f"      rc {proc.returncode} after {time.monotonic() - t0:.0f} s; log tail ({work / f'train-{policy}.log'}):")
    for ln in (steps[-2:] + lines[-1:]) if proc.returncode == 0 else lines[-12:]:
        print(f"        {ln[:160]}")
    assert proc.returncode == 0, f"lerobot-train --policy.type={policy} failed"
    assert steps and f"step:{TRAIN_STEPS} " in steps[-1], "no log line of the last step"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--safegil", type=Path, default=REPO / ".venv" / "bin" / "safegil")
    ap.add_argument("--keep", type=Path, help="work in this folder (kept; recordings there are reused) "
                                                  "instead of a temporary one")
    args = ap.parse_args()

    import lerobot
    import numpy as np
    import torch
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, recompute_stats, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    warnings = Warnings()
    logging.getLogger().addHandler(warnings)
    work = args.keep or Path(tempfile.mkdtemp(prefix="lerobot-check-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"lerobot {lerobot.__version__}, torch {torch.__version__}, python {sys.version.split()[0]}; work {work}")
    for derived in ("flights-a-without-1", "flights-a-split", "merged", "merged-without-0", "legacy-0.1",
                    "layout-2", "flights-a-added", "flights-train"):
        shutil.rmtree(work / derived, ignore_errors=True)      # LeRobot refuses to write into them
    a, b = work / "flights-a", work / "flights-b"
    for path, n, seed in ((a, 3, 0), (b, 2, 7)):
        if not path.exists():
            record(path, n, seed, args.safegil)

    # --- train: LeRobot's policies on a fresh recording, unedited
    fresh = work / "flights-train"
    record(fresh, 2, 3, args.safegil)
    for policy in ("act", "diffusion"):
        train(policy, fresh, work)

    # --- load
    ds = LeRobotDataset(repo_id="local/flights-a", root=a)
    print(f"\nLOAD  LeRobotDataset(root={a.name}): {ds.num_episodes} episodes, {ds.num_frames} frames, "
          f"fps {ds.fps}, codebase {ds.meta.info.codebase_version}")
    print(f"      features: {', '.join(ds.features)}")
    item = ds[ds.meta.episodes[1]['dataset_from_index'] + 5]
    print(f"      ds[episode 1, frame 5]: episode_index {int(item['episode_index'])}, frame_index "
          f"{int(item['frame_index'])}, timestamp {float(item['timestamp']):.3f} s, task {item['task']!r}, "
          f"observation.state {tuple(item['observation.state'].shape)}, action {item['action'].tolist()}")
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 5

    # --- DataLoader, and delta_timestamps against the drone's clock
    dsd = LeRobotDataset(repo_id="local/flights-a", root=a, delta_timestamps={"action": [0.0, 0.1, 0.2],
                                                                              "time.firmware": [0.0, 0.1, 0.2]})
    loader = torch.utils.data.DataLoader(dsd, batch_size=64, shuffle=True, num_workers=0,
                                         generator=torch.Generator().manual_seed(0))
    batch = next(iter(loader))
    print("\nBATCH DataLoader(batch_size=64, shuffle) with delta_timestamps action/time.firmware [0, 0.1, 0.2] s:")
    for key in ("observation.state", "observation.environment_state", "action", "time.firmware", "action_is_pad",
                "index", "flag.crashed"):
        print(f"      {key}: {tuple(batch[key].shape)} {batch[key].dtype}")
    fw = batch["time.firmware"]
    ok = ~batch["time.firmware_is_pad"]
    steps = (fw[:, 1:] - fw[:, :1])[ok[:, 1:]]
    print(f"      drone clock of the rows LeRobot picked for +0.1 / +0.2 s: "
          f"{float(steps.min()):.4f}..{float(steps.max()):.4f} s after the anchor")
    assert torch.allclose((fw[:, 1] - fw[:, 0])[ok[:, 1]], torch.tensor(0.1), atol=2e-3)
    n_batches = sum(1 for _ in torch.utils.data.DataLoader(ds, batch_size=256, num_workers=0))
    print(f"      a full pass: {n_batches} batches of 256")

    # --- statistics: LeRobot recomputes them from the data; ours must agree
    ours = json.loads((a / "meta" / "stats.json").read_text())
    ds_stats = LeRobotDataset(repo_id="local/flights-a", root=a)
    before = {k: {s: np.asarray(v) for s, v in d.items()} for k, d in ds_stats.meta.stats.items()}
    recompute_stats(ds_stats)
    worst, where = 0.0, ""
    for feat, d in ds_stats.meta.stats.items():
        for s, v in d.items():
            if feat in ours and np.isfinite(np.asarray(v, float)).all():
                diff = float(np.max(np.abs(np.asarray(v, float) - np.asarray(ours[feat][s], float))))
                if diff > worst:
                    worst, where = diff, f"{feat} {s}"
    print(f"\nSTATS stats.json has {len(ours)} features x {sorted(next(iter(ours.values())))}")
    print(f"      LeRobot's recompute_stats vs ours: max |difference| {worst:.2e}" + (f" ({where})" if where else ""))
    assert worst < 1e-4, where
    missing_q = [k for k, d in before.items() if "q01" not in d]
    assert not missing_q, missing_q

    # --- edit: delete and split
    deleted = delete_episodes(ds, [1], output_dir=work / "flights-a-without-1", repo_id="local/flights-a-del")
    print(f"\nEDIT  delete_episodes([1]): {deleted.num_episodes} episodes, {deleted.num_frames} frames; "
          f"episode 1 is now the former 2: {int(deleted[deleted.meta.episodes[1]['dataset_from_index']]['index'])} "
          f"= dataset_from_index {deleted.meta.episodes[1]['dataset_from_index']}")
    assert deleted.num_episodes == 2 and deleted.num_frames == ds.num_frames - ds.meta.episodes[1]["length"]
    splits = split_dataset(ds, {"train": [0, 2], "val": [1]}, output_dir=work / "flights-a-split")
    print("      split_dataset(train [0, 2], val [1]): " + ", ".join(
        f"{k} {v.num_episodes} episodes / {v.num_frames} frames" for k, v in splits.items()))
    assert splits["val"].num_frames == ds.meta.episodes[1]["length"]

    # --- merge
    dsb = LeRobotDataset(repo_id="local/flights-b", root=b)
    merged = merge_datasets([ds, dsb], output_repo_id="local/merged", output_dir=work / "merged")
    print(f"\nMERGE merge_datasets(a, b): {merged.num_episodes} episodes, {merged.num_frames} frames "
          f"(a {ds.num_frames} + b {dsb.num_frames}); tasks {list(merged.meta.tasks.index)}")
    assert merged.num_frames == ds.num_frames + dsb.num_frames and merged.num_episodes == 5
    last = merged[merged.num_frames - 1]
    print(f"      last frame: episode_index {int(last['episode_index'])}, index {int(last['index'])}")
    batch = next(iter(torch.utils.data.DataLoader(merged, batch_size=512, shuffle=True, num_workers=0)))
    print(f"      DataLoader over the merge: batch action {tuple(batch['action'].shape)}")
    again = delete_episodes(merged, [0], output_dir=work / "merged-without-0", repo_id="local/merged-del")
    print(f"      delete_episodes on the merge: {again.num_episodes} episodes, {again.num_frames} frames")

    # --- an older recording, after `safegil data migrate` (the project's code, from this checkout)
    sys.path.insert(0, str(REPO))
    from crazy_safegil.dataset import check, store

    old = work / "legacy-0.1"
    shutil.copytree(REPO / "tests" / "data" / "legacy-0.1", old)
    store.migrate(old)
    store.recover(old)
    legacy = LeRobotDataset(repo_id="local/legacy", root=old)
    fw = np.array(legacy.hf_dataset.with_format(None)["time.firmware"])
    ts = np.array(legacy.hf_dataset.with_format(None)["timestamp"])
    print(f"\nOLD   a 0.1 recording after migrate + recover: {legacy.num_episodes} episodes, "
          f"{legacy.num_frames} frames; "
          f"drone clock up to {1000 * np.abs(fw - ts).max():.0f} ms off timestamp (missed samples)")
    assert legacy.num_episodes == 3
    old2 = work / "layout-2"
    shutil.copytree(REPO / "tests" / "data" / "layout-2", old2)
    store.migrate(old2)
    migrated = LeRobotDataset(repo_id="local/layout-2", root=old2)
    batch = next(iter(torch.utils.data.DataLoader(migrated, batch_size=4, num_workers=0)))
    print(f"      a layout-2 recording (observation.tof, bool flags) after migrate: {migrated.num_frames} frames; "
          f"batch observation.environment_state {tuple(batch['observation.environment_state'].shape)}, "
          f"flag.filter {batch['flag.filter'].tolist()}")
    assert "observation.tof" not in migrated.features and batch["flag.filter"].dtype == torch.float32

    # --- what our own checker and reader make of LeRobot's outputs
    print("\nOURS  safegil's validate() / read_frames() on LeRobot's outputs:")
    for out in (work / "flights-a-without-1", work / "flights-a-split" / "train", work / "merged",
                work / "merged-without-0"):
        problems = check.validate(out)
        frames = len(store.read_frames(out))
        print(f"      {out.relative_to(work)}: {frames} frames read, "
              f"{'OK' if not problems else '; '.join(problems)}")
        assert not problems

    # --- add a feature with LeRobot's add_features: our check reports it and passes
    from lerobot.datasets.dataset_tools import add_features

    tof = np.asarray(ds.hf_dataset.with_format(None)["observation.environment_state"], dtype=np.float32)
    names = ds.features["observation.environment_state"]["names"]
    entry = {"dtype": "float32", "shape": [tof.shape[1]], "names": names}
    added = add_features(ds, {"observation.tof_copy": (tof, entry)}, output_dir=work / "flights-a-added",
                         repo_id="local/flights-a-added")
    print(f"\nADD   add_features(observation.tof_copy = observation.environment_state): {added.num_frames} frames, "
          f"features {', '.join(k for k in added.features if k.startswith('observation'))}")
    proc = subprocess.run([str(args.safegil), "data", "check", str(work / "flights-a-added")], capture_output=True,
                          text=True, timeout=300)
    print(f"      safegil data check {work / 'flights-a-added'} -> rc {proc.returncode}:")
    for ln in proc.stdout.strip().splitlines():
        print(f"        {ln}")
    assert proc.returncode == 0 and proc.stdout.strip().endswith(": OK"), proc.stdout + proc.stderr
    assert "extra feature 'observation.tof_copy' (added by another tool), not checked" in proc.stdout

    print(f"\nLeRobot warnings while reading our recordings: {warnings.seen or 'none'}")
    assert not [w for w in warnings.seen if "Unknown fields" in w]
    print("OK")


if __name__ == "__main__":
    main()
