"""Wall time of the default full study: `safegil study dubins --jobs 2` (all nine
methods, demos 5,10,20,40, 10 seeds, 500 held-out starts, seed base 0) plus the dmax ablation
0.2,0.4,0.6, with the value function already cached (its first computation is
reported separately in results.json: timing.value_s). Goal: <= 15 min on 2 cores.
Usage: .venv/bin/python benchmarks/study_full.py [--out DIR] [--no-ablation]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="out/bench-study-dubins")
    ap.add_argument("--no-ablation", action="store_true")
    ap.add_argument("--ray", action="store_true", help="on a local Ray cluster instead of the process pool")
    a = ap.parse_args()
    cmd = [sys.executable, "-m", "crazy_safegil.cli", "study", "dubins", "--jobs", "2",
           "--out", a.out, "--quiet"]
    if a.ray:
        cmd += ["--ray"]
    if not a.no_ablation:
        cmd += ["--ablate-dmax", "0.2,0.4,0.6"]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    res = json.load(open(f"{a.out}/results.json"))
    print(f"{' '.join(cmd[2:])}: {wall:.0f} s wall ({res['timing']['tasks']} tasks; value function "
          f"{res['timing']['value_s']:.1f} s); load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
