"""The generated C for the Crazyflie's STM32F405 (Cortex-M4F, 168 MHz): cross-compilation with
arm-none-eabi-gcc, flash and RAM use, FLOPs and an estimated inference time.

Flash = .text + .rodata + .data of P.o and P_weights.o (what the policy, P = policy, or the
guidance network, P = guidance, adds to the firmware image), RAM = .data + .bss (the two static
activation buffers). The generated C is compiled with -ffreestanding, and the objects must not call
any helper: no C library, no soft-float double routines (__aeabi_d*), no libm, no malloc.

`arm_toolchain()` also asks for the C library headers (newlib): the firmware and the app's ToF
driver need them, and a Debian install of gcc-arm-none-eabi without its recommends has none.
On a root Debian machine `make install` installs all of it (tools/install_system_deps.sh), so the
tests' gate (`arm_gcc` in tests/conftest.py) fails there instead of skipping.

Inference time is a cycle model (no drone here to time it; the app logs the measured time as
`safegil.us` on the real one). Per multiply-add of the 4x-unrolled inner loop: two VLDR, VMUL,
VADD and a quarter of the loop's add/compare/branch, ~6 cycles, plus ~1.25 cycles of flash
wait states (weights stream from flash through the ART cache: one 5-wait-state miss per
128-bit line of 4 floats) = 7.5; per tanh ~50 (about 25 FPU instructions and a 14-cycle VDIV);
per neuron ~12 (bias load, activation dispatch, store); per input ~15 (finite check and clamp);
~200 per call. Published Cortex-M4 timings (VLDR 2, VMUL/VADD 1, VDIV 14, taken branch 2-4
cycles) put this on the conservative side.

One on-board guidance step (`guidance_step`) is 5 such forward passes (V of the state, then of the
4 stepped corners) plus the search: per corner two tan (sin and cos polynomials, ~12 FPU
multiply-adds and a 14-cycle VDIV each, ~45) and the state step and comparison (~30), plus the
finite checks, clamps and xorshift32 (~150) and the call (~200).

The ToF memory's step inside `policy_features` (`memory_step_cost`) is modelled for its worst
call: a sampling step with every kept zone a hit. Per kept (row, zone) of the scan: the hit byte
and its branch, two VLDR of the stored point, two VSUB, VMUL + VMLA, VCMP/VMRS and the branch,
~14 cycles (the memory lives in RAM: no flash wait states); per zone stored on a sampling step
~25 (the zone's cos and sin from flash, 4 FPU multiply-adds, the range test, three stores); a
second scan that adds up the hits near the nearest one (the direction's aim), per kept (row, zone)
the same ~14 and, at worst every hit in that cluster, two VSUB and two VADD more, ~18; and ~360
fixed: the yaw's sin/cos polynomials (~60), the finite checks and slot index, two Newton sqrt (4
VDIV each) and the two divisions of the unit vector, and the call.
"""
from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
from pathlib import Path

from crazy_safegil.export import ExportError
from crazy_safegil.export.host import check_c_dir

ARM_CC, ARM_SIZE, ARM_NM = "arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm"
MCU_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard")
ARM_FLAGS = ("-std=c99", "-ffreestanding", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion", "-O2",
             "-ffunction-sections", "-fdata-sections", *MCU_FLAGS)
CPU_HZ = 168e6
CYCLES = {"mac": 7.5, "tanh": 50.0, "neuron": 12.0, "input": 15.0, "call": 200.0,
          "tan": 45.0, "corner": 30.0, "search": 150.0,
          "memory_scan": 14.0, "memory_aim": 18.0, "memory_store": 25.0,
          "memory_fixed": 360.0}
GUIDANCE_EVALUATIONS = 5          # V(x; dbar) and the 4 corners
BUDGET_MS = 10.0                  # the app's 100 Hz period
TANH_FLOPS = 21           # 6 FMA-like steps (12) + 1 mul in p, 3 in q (6), 1 div, x*x
GOAL_MS, GOAL_FLASH_BYTES = 0.2, 16 * 1024
ARM_PACKAGES = "gcc-arm-none-eabi binutils-arm-none-eabi libnewlib-arm-none-eabi"
INSTALL_HINT = f"install it with `apt-get install {ARM_PACKAGES}` (or `make install` as root)"


@functools.cache
def arm_toolchain() -> str | None:
    """Path of arm-none-eabi-gcc when the toolchain (gcc, size, nm) and its C library headers are
    installed, else None."""
    if not all(shutil.which(t) for t in (ARM_CC, ARM_SIZE, ARM_NM)):
        return None
    probe = subprocess.run([ARM_CC, "-x", "c", "-E", "-o", os.devnull, "-"], input="#include <string.h>\n",
                           capture_output=True, text=True)
    return shutil.which(ARM_CC) if probe.returncode == 0 else None


def cross_compile(c_dir, build_dir, prefix: str = "policy") -> dict:
    """Compile P.c and P_weights.c (P = prefix) for the Cortex-M4F; sizes and undefined symbols."""
    c_dir = Path(c_dir)
    if prefix == "policy":
        check_c_dir(c_dir)
    if arm_toolchain() is None:
        raise ExportError(f"{ARM_CC} not found; {INSTALL_HINT}")
    build = Path(build_dir)
    build.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in (f"{prefix}.c", f"{prefix}_weights.c"):
        obj = build / src.replace(".c", ".o")
        r = subprocess.run([ARM_CC, *ARM_FLAGS, "-I", str(c_dir), "-c", str(c_dir / src), "-o", str(obj)],
                           capture_output=True, text=True)
        if r.returncode:
            raise ExportError(f"{ARM_CC} failed on {src}: {'; '.join(r.stderr.strip().splitlines()[:3])}")
        objs.append(obj)
    sizes = {}
    for obj in objs:
        out = subprocess.run([ARM_SIZE, "-B", str(obj)], capture_output=True, text=True, check=True).stdout
        text, data, bss = (int(v) for v in out.strip().splitlines()[1].split()[:3])
        sizes[obj.name] = {"text": text, "data": data, "bss": bss}
    nm = subprocess.run([ARM_NM, "-u", *map(str, objs)], capture_output=True, text=True, check=True).stdout
    defined = subprocess.run([ARM_NM, "--defined-only", *map(str, objs)], capture_output=True, text=True,
                             check=True).stdout
    own = {ln.split()[-1] for ln in defined.splitlines() if len(ln.split()) == 3}
    undefined = sorted({ln.split()[-1] for ln in nm.splitlines() if re.match(r"\s+U ", ln)} - own)
    version = subprocess.run([ARM_CC, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    return {"compiler": version, "flags": " ".join(ARM_FLAGS), "objects": sizes,
            "flash_bytes": sum(s["text"] + s["data"] for s in sizes.values()),
            "ram_bytes": sum(s["data"] + s["bss"] for s in sizes.values()),
            "undefined_symbols": undefined}


def cost(layers) -> dict:
    """FLOPs and the cycle-model time of one policy_forward. layers: [(n_in, n_out, activation)]."""
    macs = sum(i * o for i, o, _ in layers)
    tanh = sum(o for _, o, a in layers if a == "tanh")
    relu = sum(o for _, o, a in layers if a == "relu")
    neurons = sum(o for _, o, _ in layers)
    n_in = layers[0][0]
    flops = 2 * macs + TANH_FLOPS * tanh + relu + 2 * n_in
    cycles = (CYCLES["mac"] * macs + CYCLES["tanh"] * tanh + CYCLES["neuron"] * neurons
              + CYCLES["input"] * n_in + CYCLES["call"])
    return {"macs": macs, "tanh": tanh, "flops": flops, "cycles_est": int(round(cycles)),
            "time_ms_est_168mhz": cycles / CPU_HZ * 1e3}


def guidance_step_cost(layers) -> dict:
    """Cycle-model time of one guidance_step on the layers of the guidance network."""
    one = cost(layers)
    search = 4 * (2 * CYCLES["tan"] + CYCLES["corner"]) + CYCLES["search"] + CYCLES["call"]
    cycles = GUIDANCE_EVALUATIONS * one["cycles_est"] + search
    return {"evaluations": GUIDANCE_EVALUATIONS, "macs": GUIDANCE_EVALUATIONS * one["macs"],
            "forward_cycles_est": one["cycles_est"], "search_cycles_est": int(search), "cycles_est": int(round(cycles)),
            "time_ms_est_168mhz": cycles / CPU_HZ * 1e3}


def memory_step_cost(slots: int, zones: int) -> dict:
    """Cycle-model time of the ToF memory's step at its worst (a sampling step, every kept zone a
    hit and in the nearest one's cluster): two scans of slots x zones distance tests, zones stores,
    the fixed part."""
    cycles = ((CYCLES["memory_scan"] + CYCLES["memory_aim"]) * slots * zones + CYCLES["memory_store"] * zones
              + CYCLES["memory_fixed"])
    return {"distance_tests": 2 * slots * zones, "cycles_est": int(round(cycles)),
            "time_ms_est_168mhz": cycles / CPU_HZ * 1e3}


def layers_of(policy) -> list[tuple[int, int, str]]:
    return [(la.weight.shape[1], la.weight.shape[0], la.activation) for la in policy.layers]
