"""Is `safegil demo` reproducible? Run it twice from two cold caches and compare what each stage made.

Run: .venv/bin/python tools/demo_repro.py [--tiny] [--keep DIR]

Compares, stage by stage, the guidance models (value_net.onnx bytes), the collected datasets
(every frame column), the trained policies (weights), the exported C (every file of each export) and results.json's
"runs". Prints one line per stage: identical, or what differs. Exit status 1 when anything differs.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def stage_digests(cache: Path) -> dict:
    from crazy_safegil.dataset import store

    out = {}
    for p in sorted(cache.glob("guidance/*/value_net.onnx")):
        out[f"guidance/{p.parent.name}"] = digest(p)
    for d in sorted(p for p in cache.glob("collect/*") if store.is_dataset(p)):
        t = store.read_frames(d)
        h = hashlib.sha256()
        for name in sorted(t.column_names):
            if name in ("loop.dt",):          # wall-clock time between loop steps: not a result
                continue
            h.update(name.encode())
            h.update(store.column(t, name).tobytes())
        out[f"collect/{d.name}"] = h.hexdigest()[:16]
    for p in sorted(cache.glob("train/*/model.pt")):
        out[f"train/{p.parent.name}"] = digest(p)
    for d in sorted(p for p in cache.glob("export/*") if p.is_dir()):
        # every file: policy.c is the same code for every policy, the weights are in policy_weights.c
        files = "".join(digest(p) for p in sorted(d.iterdir()))
        out[f"export/{d.name}"] = hashlib.sha256(files.encode()).hexdigest()[:16]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="the tiny configuration (minutes instead of a demo each)")
    ap.add_argument("--keep", default=None, help="keep both runs under this folder")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="demo-repro-"))
    runs = []
    for i in (1, 2):
        cache, out = root / f"cache{i}", root / f"out{i}"
        cmd = [sys.executable, "-m", "crazy_safegil.cli", "demo", "--out", str(out), "--cache", str(cache)]
        subprocess.run(cmd + (["--tiny"] if args.tiny else []), check=True, stdout=subprocess.DEVNULL)
        runs.append((stage_digests(cache), json.loads((out / "results.json").read_text())["runs"]))
    (a, ra), (b, rb) = runs
    same = True
    for stage in ("guidance", "collect", "train", "export"):
        ka = {k: v for k, v in a.items() if k.startswith(stage)}
        kb = {k: v for k, v in b.items() if k.startswith(stage)}
        diff = [k for k in sorted(set(ka) | set(kb)) if ka.get(k) != kb.get(k)]
        same &= not diff
        print(f"{stage:9s} {len(ka)} artefacts: " + ("identical" if not diff else f"differ: {', '.join(diff)}"))
    print(f"runs      {len(ra)} entries: " + ("identical" if ra == rb else "differ"))
    same &= ra == rb
    print(f"(runs kept in {root})" if args.keep else "")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
