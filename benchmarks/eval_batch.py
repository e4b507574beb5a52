"""The batched on-board evaluation of many exported C policies on one course (issue 31 item 5), the
old way against the new, in one run:

- making P OnboardPolicyApps: old = one `cc` call per policy compiling policy.c, policy_weights.c
  and the shim together (crazy_safegil.cbuild before its cache); new, cold = through the compile
  cache starting empty (policy.c and the shim compile once, each policy its weights and a link);
  new, warm = the same cache again (nothing compiled);
- flying P policies x T trials in one fly_batch_many: old = the old build and
  SideBySide.one_call False (one CPolicy.command ctypes call per policy per 10 ms step); new =
  the cached build (cbuild.OBJECT_FLAGS) and one C call per step for all (host.PolicySet); the
  outcomes, closest approaches and end times of the two are checked equal.

Each figure is the median of --repeats runs, wall and CPU (process) seconds; on a shared machine
the CPU seconds say more. SOURCE: a folder of training runs (exported here first, with the current
exporter) or of exported C folders (policy.c, policy.h, policy_weights.c).
Usage: .venv/bin/python benchmarks/eval_batch.py SOURCE [--policies 40] [--trials 40]
       [--scene w22c] [--repeats 3]
"""
from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from crazy_safegil import cbuild
from crazy_safegil.course.scene import load_scene
from crazy_safegil.export import host
from crazy_safegil.export.evaluate import SideBySide, fly_batch_many
from crazy_safegil.export.onboard import OnboardPolicyApp


def old_load_shared(c_dir, sources, shim, name, error, hint, cc=None):
    """crazy_safegil.cbuild.load_shared before the cache: everything in one compiler call."""
    c_dir, cc = Path(c_dir), cc or cbuild.find_cc()
    with tempfile.TemporaryDirectory(prefix=f"safegil-{name}-") as tmp:
        (Path(tmp) / "host_shim.c").write_text(shim)
        so = Path(tmp) / f"lib{name}.so"
        r = subprocess.run([cc, *cbuild.STRICT_FLAGS, "-fPIC", "-shared", "-I", str(c_dir),
                            *(str(c_dir / s) for s in sources), str(Path(tmp) / "host_shim.c"), "-o", str(so)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise error(f"compiling {c_dir} failed; {hint}")
        return ctypes.CDLL(str(so))


def c_dirs(source: Path, n: int, out: Path) -> list[Path]:
    found = sorted(p for p in source.iterdir() if p.is_dir())
    runs = [p for p in found if (p / "config.json").is_file()]
    if runs:
        from crazy_safegil.export.writer import export_run

        dirs = []
        for r in runs[:n]:
            export_run(r, None, out / r.name)
            dirs.append(out / r.name)
    else:
        dirs = [p for p in found if (p / "policy.c").is_file()][:n]
    if len(dirs) < n:
        sys.exit(f"{source} holds {len(dirs)} policies (training runs or exported C folders); {n} asked")
    return dirs


def cpu_s() -> float:
    """This process's CPU seconds and its finished children's (the compilers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed(fn):
    t0, c0 = time.perf_counter(), cpu_s()
    out = fn()
    return out, time.perf_counter() - t0, cpu_s() - c0


def median(xs):
    return statistics.median(xs)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("source", type=Path)
    ap.add_argument("--policies", type=int, default=40)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--scene", default="w22c")
    ap.add_argument("--seed-base", type=int, default=10000)
    ap.add_argument("--max-time", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    scene = load_scene(a.scene)
    z = scene.flight_height_m
    work = Path(tempfile.mkdtemp(prefix="eval-batch-"))
    dirs = c_dirs(a.source, a.policies, work / "c")
    shared_h = len({(d / "policy.h").read_bytes() for d in dirs})
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; {a.policies} policies "
          f"({shared_h} distinct policy.h) x {a.trials} trials on {a.scene}, up to {a.max_time:g} s; "
          f"medians of {a.repeats}")
    rows = {}

    def make_apps():
        return [OnboardPolicyApp(d, z) for d in dirs]

    new_load = host.load_shared
    for r in range(a.repeats):
        host.load_shared = old_load_shared
        try:
            _, w, c = timed(make_apps)
        finally:
            host.load_shared = new_load
        rows.setdefault("make apps, old (cc per policy)", []).append((w, c))
        cache = work / f"cc{r}"
        os.environ[cbuild.CACHE_ENV] = str(cache)
        _, w, c = timed(make_apps)
        rows.setdefault("make apps, new, cold cache", []).append((w, c))
        _, w, c = timed(make_apps)
        rows.setdefault("make apps, new, warm cache", []).append((w, c))
    results = {}
    for r in range(a.repeats):
        for one_call in (False, True):
            host.load_shared = new_load if one_call else old_load_shared
            try:
                apps = make_apps()
            finally:
                host.load_shared = new_load
            SideBySide.one_call = one_call
            out, w, c = timed(lambda: fly_batch_many(apps, scene, a.trials, a.seed_base, a.max_time))
            rows.setdefault(f"fly, {'new (one C call a step)' if one_call else 'old (a call per policy)'}",
                            []).append((w, c))
            results.setdefault(one_call, out)
    SideBySide.one_call = True
    same = all(x.outcome == y.outcome and np.array_equal(x.closest_m, y.closest_m)
               and np.array_equal(x.time_s, y.time_s)
               for x, y in zip(results[False], results[True]))
    print(f"{'':40s} {'wall s':>8s} {'CPU s':>8s}")
    med = {}
    for k, v in rows.items():
        med[k] = (median([x[0] for x in v]), median([x[1] for x in v]))
        print(f"{k:40s} {med[k][0]:8.3f} {med[k][1]:8.3f}")
    old, cold, warm = (med[f"make apps, {k}"][0] for k in ("old (cc per policy)", "new, cold cache",
                                                             "new, warm cache"))
    fo, fn = med["fly, old (a call per policy)"], med["fly, new (one C call a step)"]
    print(f"ratios (old / new, wall): make apps cold {old / cold:.1f}x, warm {old / warm:.0f}x; "
          f"fly {fo[0] / fn[0]:.2f}x (CPU {fo[1] / fn[1]:.2f}x)")
    steps = max(float(np.max(x.time_s)) for x in results[True]) / 0.01
    print(f"fly, new: {fn[0] / steps * 1e3:.2f} ms per 10 ms step of {a.policies * a.trials} drones "
          f"(~{steps:.0f} steps); outcomes and closest approaches old == new: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
