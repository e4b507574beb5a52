"""`safegil data info|check|migrate DIR`."""
from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="summarise, validate or migrate a recorded dataset",
                       description="Look at a dataset recorded by `safegil fly` (a LeRobot v3.0 folder).")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    i = dsub.add_parser("info", help="episodes, frames, outcomes, guided vs unguided value, clock",
                        description="Summarise DIR: episodes, frames, scenes, pilots, outcomes, the mean value "
                                    "with and without guidance, and the drone clock.")
    i.add_argument("dir", metavar="DIR", help="a dataset folder")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=run_info)
    c = dsub.add_parser("check", help="validate the LeRobot v3.0 layout, indices, statistics, finiteness "
                                      "and disturbance bounds",
                        description="Validate DIR: the LeRobot v3.0 layout, indices, statistics, finite values "
                                    "and disturbance bounds; prints each problem, exit 1 if any. Episodes whose "
                                    "telemetry gaps exceed the thresholds are listed too, not as problems.")
    c.add_argument("dir", metavar="DIR", help="a dataset folder")
    c.add_argument("--recover", action="store_true", help="first turn an interrupted episode's journal into an episode")
    c.set_defaults(func=run_check)
    m = dsub.add_parser("migrate", help="upgrade an older recording in place to the layout LeRobot reads",
                        description="Rewrite an older recording in DIR, in place, to the current layout "
                                    "(nothing is done to one already in it).")
    m.add_argument("dir", metavar="DIR", help="a dataset folder")
    m.set_defaults(func=run_migrate)


def run_info(args) -> int:
    from crazy_safegil.dataset.check import summary

    s = summary(args.dir)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{args.dir}: {s['episodes']} episodes, {s['frames']} frames ({s['duration_s']:.1f} s at {s['fps']} Hz)")
    print(f"  scenes {', '.join(s['scenes']) or '-'}; pilots {', '.join(s['pilots']) or '-'}; "
          f"guided {s['guided_episodes']}; interrupted {s['interrupted_episodes']}")
    print("  outcomes: " + (", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items())) or "-"))
    fmt = lambda v: "-" if v is None else f"{v:.3f} m"  # noqa: E731
    print(f"  mean V: guided {fmt(s['mean_value_guided_m'])}, unguided {fmt(s['mean_value_unguided_m'])}")
    print(f"  drone clock: {s['late_frames']} missed telemetry samples, at most "
          f"{s['max_clock_drift_ms']:.1f} ms from timestamp = frame_index / fps")
    if s["extra_features"]:
        print(f"  extra features (added by another tool): {', '.join(s['extra_features'])}")
    if s["layout"] in (1, 2):
        print(f"  older layout: `safegil data migrate {args.dir}` makes it one LeRobot loads and trains on")
    return 0


def run_check(args) -> int:
    from crazy_safegil.dataset import store
    from crazy_safegil.dataset.check import extra_features, gap_report, validate

    if args.recover:
        migrated = store.is_dataset(args.dir) and store.migrate(args.dir)
        if migrated:
            print("migrated to the current layout")
        for i in store.recover(args.dir):
            print(f"recovered episode {i} (marked interrupted)")
    problems = validate(args.dir)
    for p in problems:
        print(f"problem: {p}")
    if store.is_dataset(args.dir):
        for g in gap_report(args.dir):
            print(f"telemetry gaps: {g}")
        for note in extra_features(args.dir):
            print(note)
    print(f"{args.dir}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 0 if not problems else 1


def run_migrate(args) -> int:
    from crazy_safegil.dataset import store

    if store.migrate(args.dir):
        print(f"{args.dir}: migrated to the current layout (LeRobot v3.0, the ToF row as "
              f"observation.environment_state, flags float32 0/1)")
    else:
        print(f"{args.dir}: already in the current layout")
    return 0
