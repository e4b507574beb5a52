"""Onboard cost of the policy and of the on-board guidance step: Cortex-M4F flash/RAM
(arm-none-eabi-gcc + arm-none-eabi-size), FLOPs, the estimated time at 168 MHz (cycle model in
crazy_safegil/export/cross.py) beside the app's 10 ms budget, and host timings of the same C against
torch and onnxruntime (medians; the machine is shared, so compare ratios). Sizes and cycles do not
depend on the weight values, so seeded random weights stand in for training and distillation.

    .venv/bin/python benchmarks/policy_mcu.py [--json out/bench/policy_mcu.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import tofmemory
from crazy_safegil.dataset.observation import DEFAULT_FEATURES, TOF_ZONES
from crazy_safegil.export.cross import (
    BUDGET_MS,
    GOAL_FLASH_BYTES,
    GOAL_MS,
    arm_toolchain,
    cost,
    cross_compile,
    guidance_step_cost,
    layers_of,
    memory_step_cost,
)
from crazy_safegil.export.fold import fold
from crazy_safegil.export.guidance_c import fold_value_net, generate_c
from crazy_safegil.export.host import CPolicy
from crazy_safegil.export.onnx_io import to_onnx_bytes
from crazy_safegil.export.writer import export_model, sample_inputs, write_c_dir
from crazy_safegil.guidance.distill import DistillConfig
from crazy_safegil.guidance.network import ValueNet
from crazy_safegil.guidance.onboard import CGuidance
from crazy_safegil.train.policy import PolicyMLP

ARCHS = [(16, 16, 16), (32, 32, 32), (64, 64), (256, 256)]


def model_for(hidden, seed=0):
    torch.manual_seed(seed)
    m = PolicyMLP(len(DEFAULT_FEATURES), hidden)
    with torch.no_grad():
        m.in_lo.fill_(-1.0)
        m.in_hi.fill_(4.0)
        m.bc.out_std.fill_(5.0)
    return m.eval()


def median_us(fn, reps=300, inner=20):
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t) / inner * 1e6)
    return statistics.median(times)


def guidance_row(tmp: Path, tool) -> dict:
    """The default guidance network (DistillConfig.hidden, 3 x 64) as exported for w22, random weights."""
    scene = load_scene("w22")
    lo, hi = [*scene.arena_lo_m, -1.5, -1.5, 0.0], [*scene.arena_hi_m, 1.5, 1.5, 0.5]
    torch.manual_seed(0)
    folded = fold_value_net(ValueNet(lo, hi, DistillConfig().hidden).eval(), 0.5, 9.81)
    meta = {"scene": {"name": scene.name}, "scene_hash": scene.content_hash(), "lo": lo, "hi": hi, "dbar_max": 0.5,
            "config": {"d_scale_deg": 25.0, "gravity_m_s2": 9.81}}
    d = tmp / "guidance"
    write_c_dir(d / "c", generate_c(folded, meta))
    row = {"hidden": list(DistillConfig().hidden), **guidance_step_cost(layers_of(folded))}
    if tool:
        r = cross_compile(d / "c", d / "arm", prefix="guidance")
        row.update(flash_bytes=r["flash_bytes"], ram_bytes=r["ram_bytes"], undefined_symbols=r["undefined_symbols"])
    g = CGuidance(d / "c")
    rng = np.zeros(1, np.uint32)
    log = np.array([1.0, 0.2, 0.5, 0.5, 0.0, 0, 0, 0, 0], np.float32)
    row["host_c_us_step"] = median_us(lambda: g.step(log, 0.3, (0.0, 0.0), rng))
    sess_opts = ort.SessionOptions()
    sess_opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(to_onnx_bytes(folded), sess_opts, providers=["CPUExecutionProvider"])
    one, four = np.zeros((1, 5), np.float32), np.zeros((4, 5), np.float32)
    row["onnxruntime_us_step"] = median_us(lambda: (sess.run(None, {"input": one}), sess.run(None, {"input": four})))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default="out/bench/policy_mcu.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    tool = arm_toolchain()
    if tool is None:
        print("arm-none-eabi-gcc not found: flash/RAM columns skipped (apt-get install gcc-arm-none-eabi, "
              "or tools/install_system_deps.sh)", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory(prefix="policy-bench-") as tmp:
        for hidden in ARCHS:
            m = model_for(hidden)
            d = Path(tmp) / "x".join(map(str, hidden))
            export_model(m, DEFAULT_FEATURES, None, d / "c")
            folded = fold(m, DEFAULT_FEATURES)
            c = cost(layers_of(folded))
            row = {"hidden": list(hidden), **c}
            if tool:
                r = cross_compile(d / "c", d / "arm")
                row.update(flash_bytes=r["flash_bytes"], ram_bytes=r["ram_bytes"],
                           undefined_symbols=r["undefined_symbols"], compiler=r["compiler"])
            cp = CPolicy(d / "c")
            x1 = sample_inputs(folded, 1, seed=0)
            xt = torch.from_numpy(x1)
            sess_opts = ort.SessionOptions()
            sess_opts.intra_op_num_threads = 1
            sess = ort.InferenceSession(to_onnx_bytes(folded), sess_opts, providers=["CPUExecutionProvider"])
            xb = sample_inputs(folded, 10000, seed=1)
            t = time.perf_counter()
            cp.forward(xb)
            row["host_c_us_per_inference_batched"] = (time.perf_counter() - t) / len(xb) * 1e6
            row["host_c_us_single_call"] = median_us(lambda: cp.forward(x1))
            with torch.no_grad():
                row["torch_us_single"] = median_us(lambda: m(xt))
            row["onnxruntime_us_single"] = median_us(lambda: sess.run(None, {"input": x1}))
            rows.append(row)
        grow = guidance_row(Path(tmp), tool)
    hdr = (f"{'hidden':>10} {'MACs':>6} {'FLOPs':>7} {'cycles':>7} {'M4F ms':>7} {'flash B':>8} {'RAM B':>6} "
           f"{'host C us':>9} {'torch us':>8} {'ORT us':>7}")
    print(f"Onboard policy, {len(DEFAULT_FEATURES)} inputs ({', '.join(DEFAULT_FEATURES)}) -> 2 outputs; "
          "M4F time = cycle model at 168 MHz (forward pass; the ToF memory's step is below)")
    print(hdr)
    for r in rows:
        print(f"{'x'.join(map(str, r['hidden'])):>10} {r['macs']:>6} {r['flops']:>7} {r['cycles_est']:>7} "
              f"{r['time_ms_est_168mhz']:>7.3f} {r.get('flash_bytes', '-'):>8} {r.get('ram_bytes', '-'):>6} "
              f"{r['host_c_us_per_inference_batched']:>9.2f} {r['torch_us_single']:>8.1f} "
              f"{r['onnxruntime_us_single']:>7.1f}")
    d = next(r for r in rows if r["hidden"] == [32, 32, 32])
    ok_t = d["time_ms_est_168mhz"] < GOAL_MS
    ok_f = d.get("flash_bytes", 0) < GOAL_FLASH_BYTES
    print(f"3x32 (default): {d['time_ms_est_168mhz']:.3f} ms estimated (goal < {GOAL_MS} ms: "
          f"{'met' if ok_t else 'MISSED'}), flash {d.get('flash_bytes', '?')} B (goal < {GOAL_FLASH_BYTES} B: "
          f"{'met' if ok_f else 'MISSED'}); host: C {d['host_c_us_per_inference_batched']:.2f} us/inference "
          f"batched, single call C {d['host_c_us_single_call']:.1f} us vs torch {d['torch_us_single']:.1f} us "
          f"({d['torch_us_single'] / d['host_c_us_single_call']:.1f}x) vs onnxruntime "
          f"{d['onnxruntime_us_single']:.1f} us")
    mem = memory_step_cost(tofmemory.SLOTS, TOF_ZONES)
    policy_ms = d["time_ms_est_168mhz"] + (mem["time_ms_est_168mhz"] if tofmemory.read_by(DEFAULT_FEATURES) else 0.0)
    print(f"ToF memory step in policy_features (worst call: a sampling step, all {tofmemory.SLOTS * TOF_ZONES} "
          f"kept zones hits, scanned twice: {mem['distance_tests']} distance tests): {mem['cycles_est']} "
          f"cycles estimated = {mem['time_ms_est_168mhz']:.3f} ms; the default "
          f"policy's command = forward + memory = {policy_ms:.3f} ms")
    g = grow
    total = policy_ms + g["time_ms_est_168mhz"]
    print(f"On-board guidance step ({'x'.join(map(str, g['hidden']))} value net, {g['evaluations']} evaluations + "
          f"4-corner search): {g['macs']} MACs, {g['cycles_est']} cycles estimated ({g['evaluations']} x "
          f"{g['forward_cycles_est']} + search {g['search_cycles_est']}) = {g['time_ms_est_168mhz']:.3f} ms "
          f"at 168 MHz; flash {g.get('flash_bytes', '?')} B, RAM {g.get('ram_bytes', '?')} B; host: C "
          f"{g['host_c_us_step']:.1f} us per step vs onnxruntime {g['onnxruntime_us_step']:.1f} us")
    print(f"Both in one 100 Hz step: policy with its memory {policy_ms:.3f} ms + guidance "
          f"{g['time_ms_est_168mhz']:.3f} ms = {total:.3f} ms of the {BUDGET_MS:.0f} ms budget "
          f"({total / BUDGET_MS:.0%})")
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "memory_step": mem, "guidance": g}, indent=2) + "\n")
    print(f"wrote {out}")
    return 0 if ok_t and ok_f and total < BUDGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
