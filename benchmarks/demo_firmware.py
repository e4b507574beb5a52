"""The demo's three methods with the Python loops and with crazyflie-firmware in the loop, side by side.

Runs `safegil demo` twice with the same pilot, seeds, trials and demonstration count, once with the
embedded Python models and once with `--firmware CHECKOUT` (the firmware's PID controller, power
distribution and Kalman core in the demonstrations and the evaluation; docs/simulator.md), in their
own output folders and one stage cache (the firmware's commit is in the collect and evaluate keys,
so the two never mix; guidance is shared). Then reads the two results.json files and prints the
table at the table's demonstration count (mean over seeds per course, then over the courses) in
markdown, with each run's flight code and stage times as results.json records them.

    .venv/bin/python benchmarks/demo_firmware.py --firmware CHECKOUT [--pilots 1 --seeds 3 --trials 20
        --demos 5 --cache cache/demo --out out/demo_firmware --jobs 2] [--table-only]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

METHODS = (("bc", "BC"), ("safegil", "SAFE-GIL"), ("bc+filter", "BC + filter"))
COURSES = (("w11", "seen"), ("w22", "seen"), ("w23", "unseen"), ("w22c", "unseen"))


def demo_command(args, firmware: str | None, out: Path) -> list[str]:
    cmd = [str(Path(sys.executable).parent / "safegil"), "demo", "--pilots", str(args.pilots), "--seeds",
           str(args.seeds), "--trials", str(args.trials), "--demos", args.demos, "--cache", str(args.cache),
           "--out", str(out), "--jobs", str(args.jobs)]
    return cmd + (["--firmware", firmware] if firmware else [])


def rates(res: dict) -> dict:
    """(method, course) -> (collision rate, goal rate), each the mean over the seeds at the table's count."""
    k = res["config"]["table_demos"]
    cells: dict = {}
    for r in res["runs"]:
        if r["demos"] == k and (r["method"] != "safegil" or r["dmax"] == res["config"]["dmax"]):
            cells.setdefault((r["method"], r["course"]), []).append((r["collision_rate"], r["goal_rate"]))
    return {key: tuple(sum(v[i] for v in vs) / len(vs) for i in range(2)) for key, vs in cells.items()}


def table(py: dict, fw: dict) -> str:
    a, b = rates(py), rates(fw)
    lines = ["| method | course | collisions, Python | collisions, firmware | goal, Python | goal, firmware |",
             "|---|---|---|---|---|---|"]
    for m, label in METHODS:
        for c, kind in (*COURSES, ("all", "")):
            if c == "all":
                pa = [a[(m, cc)] for cc, _ in COURSES]
                pb = [b[(m, cc)] for cc, _ in COURSES]
                va = tuple(sum(x[i] for x in pa) / len(pa) for i in range(2))
                vb = tuple(sum(x[i] for x in pb) / len(pb) for i in range(2))
                name = "**mean of 4**"
            else:
                va, vb, name = a[(m, c)], b[(m, c)], f"{c} ({kind})"
            lines.append(f"| {label} | {name} | {va[0]:.0%} | {vb[0]:.0%} | {va[1]:.0%} | {vb[1]:.0%} |")
    return "\n".join(lines)


def describe(res: dict, cmd: list[str]) -> str:
    t = res["stage_times_s"]
    c = res["config"]
    return (f"- `{' '.join(['safegil', *cmd[1:]])}`: flight code `{c['sim']}`, {c['pilots']} pilot, "
            f"{c['seeds']} seeds, {c['trials']} flights per cell, {c['table_demos']} demonstrations; stages "
            + ", ".join(f"{k} {v:.0f} s" for k, v in t.items()) + f"; total {sum(t.values()):.0f} s")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--firmware", default=os.environ.get("CRAZY_SAFEGIL_FIRMWARE"),
                   help="crazyflie-firmware checkout (default $CRAZY_SAFEGIL_FIRMWARE)")
    p.add_argument("--pilots", type=int, default=1)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--demos", default="5")
    p.add_argument("--cache", type=Path, default=Path("cache/demo"))
    p.add_argument("--out", type=Path, default=Path("out/demo_firmware"))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--table-only", action="store_true", help="print the table of the runs already in --out")
    args = p.parse_args(argv)
    if not args.firmware and not args.table_only:
        p.error("no crazyflie-firmware checkout: give --firmware CHECKOUT or set $CRAZY_SAFEGIL_FIRMWARE")
    runs = {"firmware": (args.firmware, args.out / "firmware"), "python": (None, args.out / "python")}
    cmds = {name: demo_command(args, fw, out) for name, (fw, out) in runs.items()}
    env = {k: v for k, v in os.environ.items() if k != "CRAZY_SAFEGIL_FIRMWARE"}   # the Python run is Python
    if not args.table_only:
        for name, cmd in cmds.items():
            print(f"$ {' '.join(cmd)}", file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, env=env, stdout=sys.stderr)
    res = {name: json.loads((out / "results.json").read_text()) for name, (_, out) in runs.items()}
    print(table(res["python"], res["firmware"]))
    print()
    for name in runs:
        print(describe(res[name], cmds[name]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
