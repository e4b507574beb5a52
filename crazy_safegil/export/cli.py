"""`safegil export`, `safegil sim-eval`, `safegil flash` and `safegil guidance export`."""
from __future__ import annotations

import sys

from crazy_safegil import validate
from crazy_safegil.course.body import MAX_TILT_DEG

# Inputs a --check compares: 10000 take about a second; a million, minutes.
MAX_CHECK = 1_000_000


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="export a trained policy to ONNX and C arrays",
        description="Write the policy of RUN_DIR as ONNX and as C99 (policy.h, policy_weights.c, policy.c) for "
                    "firmware_policy/. The C is compiled on the host and checked against onnxruntime.")
    p.add_argument("run", metavar="RUN_DIR", help="a run directory written by `safegil train`")
    p.add_argument("--onnx", metavar="FILE.onnx", help="ONNX model file to write")
    p.add_argument("--c", dest="c_dir", metavar="DIR",
                   help="folder to write the three C files into (made if missing)")
    p.add_argument("--check", type=validate.arg_int(0, MAX_CHECK), default=10000, metavar="N",
                   help="compare the host-built C with onnxruntime on N seeded inputs (0: skip; default 10000)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --onnx file or C files in --c (only ones this project wrote)")
    p.set_defaults(func=run_export)

    e = subparsers.add_parser(
        "sim-eval", help="fly an exported C policy on board the simulator",
        description="Compile the exported C policy on the host and fly it as the onboard app of N simulated "
                    "Crazyflies (batched, 100 Hz, on their own simulated sensors). Prints and writes (JSON) the "
                    "collision rate, goal rate and closest approaches.")
    e.add_argument("--policy-c", required=True, metavar="DIR", help="folder written by `safegil export --c`")
    e.add_argument("--scene", required=True, help="w11, w22, w23, w22c, empty or a scene .json")
    e.add_argument("--trials", type=validate.arg_int(1, 100_000), default=20, help="simulated flights")
    e.add_argument("--seed-base", type=validate.arg_seed(), default=0, help="trial k starts from seed B + k")
    e.add_argument("--max-time", type=validate.arg_float(0.0, 3600.0, lo_open=True, unit="s"), default=20.0,
                   help="s per trial")
    e.add_argument("--max-angle", type=validate.arg_float(0.0, MAX_TILT_DEG, lo_open=True,
                                                          unit="deg (the firmware's tilt limit)"),
                   default=15.0, help="deg: the app's angle cap (safegil.maxAngle)")
    e.add_argument("--noise", type=validate.arg_float(0.0, 10.0), default=1.0,
                   help="sensor noise scale (0 = exact sensors)")
    e.add_argument("--out", metavar="FILE.json",
                   help="results file to write (.json; default out/sim_eval/SCENE-seedB.json)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    e.add_argument("--torch-run", metavar="RUN_DIR", help="also fly the torch policy of RUN_DIR on the same trials")
    e.set_defaults(func=run_sim_eval)

    f = subparsers.add_parser(
        "flash", help="flash a firmware image to a Crazyflie over the radio",
        description="Flash FIRMWARE.bin (e.g. crazyflie-firmware/build/cf2.bin built with firmware_policy/) to the "
                    "STM32 with cflib's bootloader, then read it back to verify.")
    f.add_argument("image", metavar="FIRMWARE.bin", help="the firmware image to flash")
    f.add_argument("--uri", required=True, help="the Crazyflie over a Crazyradio, e.g. radio://0/80/2M/E7E7E7E7E7 "
                                                "(cflib reaches the bootloader over a radio only)")
    f.add_argument("--no-verify", action="store_true", help="skip reading the image back")
    f.set_defaults(func=run_flash)


def register_nested(command: str, parser) -> None:
    """`safegil guidance export`: an action of the guidance command whose library is the exporter."""
    assert command == "guidance", command
    e = parser.actions.add_parser(
        "export", help="write the guidance network and the on-board search as C",
        description="Write the distilled network of DIR and the published on-board 4-corner search as C99 "
                    "(guidance.h, guidance_weights.c, guidance.c) for firmware_policy/ (tools/build_firmware.sh) and "
                    "the simulator. The C is compiled on the host and checked against onnxruntime, and its d* against "
                    "the host's search.")
    e.add_argument("dir", help="a folder written by `safegil guidance build`")
    e.add_argument("--c", dest="c_dir", required=True, metavar="OUT", help="folder for the three C files")
    e.add_argument("--scene", help="refuse unless DIR was built for this scene (name or .json)")
    e.add_argument("--check", type=validate.arg_int(0, MAX_CHECK), default=10000, metavar="N",
                   help="compare the host-built C with onnxruntime, and its d* with the host search, on N seeded "
                        "states (0: skip; default 10000)")
    e.add_argument("--overwrite", action="store_true",
                   help="replace the C files in an existing --c (only ones this project wrote)")
    e.set_defaults(func=run_guidance_export)


def check_not_replaced(overwrite: bool, c_dir=None, c_files=(), onnx=None) -> None:
    """The overwrite rule of train and sim-eval for the exporters, before any work: an existing --onnx
    file or C file in --c is replaced only with --overwrite (and then only one this project wrote)."""
    from crazy_safegil.export.writer import check_c_dir
    from crazy_safegil.files import check_output_file

    if onnx is not None:
        check_output_file(onnx, overwrite, "--onnx", "ONNX model")
    if c_dir is not None:
        check_c_dir(c_dir, c_files, overwrite=overwrite)


def run_guidance_export(args) -> int:
    from crazy_safegil.export.guidance_c import GUIDANCE_C_FILES, compare_search, export_guidance
    from crazy_safegil.guidance.runtime import GuidanceError, load_meta

    check_not_replaced(args.overwrite, args.c_dir, GUIDANCE_C_FILES)
    if args.scene:
        from crazy_safegil.course.scene import load_scene

        scene = load_scene(args.scene)
        meta = load_meta(args.dir)
        if meta["scene_hash"] != scene.content_hash():
            raise GuidanceError(f"{args.dir} was built for scene '{meta['scene']['name']}' "
                                f"(hash {meta['scene_hash'][:12]}), not for '{scene.name}' "
                                f"({scene.content_hash()[:12]}); "
                                f"build this scene's guidance with `safegil guidance build --scene {args.scene}`")
    r = export_guidance(args.dir, args.c_dir, check=args.check)
    print(f"wrote {args.c_dir}/guidance.h, guidance_weights.c, guidance.c (scene {r['scene']}; {r['macs']} "
          f"multiply-adds per evaluation, 5 per step)")
    if args.check > 0:
        print(f"host C (cc -std=c99 -Wall -Wextra -Werror) vs onnxruntime on {r['checked']} inputs: max |diff| "
              f"{r['c_vs_onnxruntime_max_abs_m']:.2g} m: ok")
        a = compare_search(args.dir, args.c_dir, args.check)
        print(f"d* of the C search vs the host search (onnxruntime) on {a['states']} states: same on "
              f"{a['same']} ({a['same_share']:.2%}); of the {a['differ']} others, {a['near_ties']} are near-ties "
              f"(best two corners within {a['tie_m']:.0e} m); |V| differs by at most {a['value_max_abs_m']:.2g} m; "
              f"the host's gradient mode picks the same d* on {a['same_as_gradient_mode_share']:.2%} (the rule "
              f"`fly --guidance` uses; it ignores the pilot's command, so it differs by design: not an export "
              f"error)")
    return 0


def run_export(args) -> int:
    from crazy_safegil.export.writer import C_FILES, export_run

    check_not_replaced(args.overwrite, args.c_dir, C_FILES, args.onnx)
    r = export_run(args.run, args.onnx, args.c_dir)
    if args.onnx:
        print(f"wrote {args.onnx} (onnxruntime vs torch max |diff| {r['onnx_vs_torch_max_abs_deg']:.2g} deg)")
    if args.c_dir:
        print(f"wrote {args.c_dir}/policy.h, policy_weights.c, policy.c ({r['n_in']} inputs: "
              f"{','.join(r['features'])}; {r['macs']} multiply-adds)")
        if args.check > 0:
            import numpy as np
            import onnx

            from crazy_safegil.export.fold import fold
            from crazy_safegil.export.host import CPolicy
            from crazy_safegil.export.onnx_io import to_onnx_bytes
            from crazy_safegil.export.writer import onnx_outputs, sample_inputs
            from crazy_safegil.train.policy import load_run

            model, config = load_run(args.run)
            folded = fold(model, config["features"])
            x = sample_inputs(folded, args.check, seed=0)
            ref = onnx_outputs(to_onnx_bytes(folded) if not args.onnx else
                               onnx.load(args.onnx).SerializeToString(), x)
            got = CPolicy(args.c_dir).forward(x)
            ok = np.allclose(got, ref, rtol=1e-4, atol=1e-5)
            print(f"host C (cc -std=c99 -Wall -Wextra -Werror) vs onnxruntime on {args.check} inputs: max |diff| "
                  f"{np.abs(got - ref).max():.2g} deg: {'ok' if ok else 'MISMATCH'}")
            if not ok:
                return 1
    return 0


def run_sim_eval(args) -> int:
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.export.evaluate import fly_batch, write_json
    from crazy_safegil.export.host import CPolicy
    from crazy_safegil.export.onboard import OnboardPolicyApp, TorchPolicyApp
    from crazy_safegil.files import MADE_BY, check_new_file

    scene = load_scene(args.scene)
    out = check_new_file(args.out or f"out/sim_eval/{scene.name}-seed{args.seed_base}.json", args.overwrite)
    if args.torch_run:      # checked before the C policy is built and flown, not after its flights
        from crazy_safegil.train.policy import load_run

        model, config = load_run(args.torch_run)
    policy = CPolicy(args.policy_c)
    z = scene.flight_height_m
    res = fly_batch(OnboardPolicyApp(policy, z, args.max_angle), scene, args.trials, args.seed_base, args.max_time,
                    args.noise)
    extra = {"made_by": MADE_BY, "policy_c": str(args.policy_c), "max_angle_deg": args.max_angle,
             "noise_scale": args.noise, "max_time_s": args.max_time}
    if args.torch_run:
        tres = fly_batch(TorchPolicyApp(model, config["features"], z, args.max_angle), scene, args.trials,
                         args.seed_base, args.max_time, args.noise)
        extra["torch"] = {k: v for k, v in tres.summary().items() if k != "outcome"}
        extra["torch"]["outcome"] = tres.outcome
    s = write_json(res, out, extra)
    cl = s["closest_approach_m"]
    print(f"{scene.name}: {args.trials} trials (seeds {args.seed_base}..{args.seed_base + args.trials - 1}), "
          f"C policy {args.policy_c} on board")
    print(f"  collision rate {s['collision_rate']:.0%}, goal rate {s['goal_rate']:.0%}, "
          f"timeouts {s['timeout_rate']:.0%}" + (f"; collisions {s['collisions']}" if s["collisions"] else ""))
    if cl["min"] is not None:
        print(f"  closest approach to an obstacle: min {cl['min']:.3f} m, median {cl['median']:.3f} m")
    if args.torch_run:
        t = extra["torch"]
        print(f"  torch policy, same trials: collision rate {t['collision_rate']:.0%}, goal rate {t['goal_rate']:.0%}")
    print(f"wrote {out}")
    return 0


def run_flash(args) -> int:
    from crazy_safegil.export.flash import flash

    r = flash(args.image, args.uri, verify_after=not args.no_verify, out=sys.stderr)
    print(f"flashed {r['bytes']} bytes ({r['pages']} pages) to {args.uri}"
          + (", verified" if r["verified"] else " (not verified)") + "; the Crazyflie restarts into the new firmware")
    return 0
