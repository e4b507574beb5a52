"""The Crazyflie app (firmware_policy/src) without a firmware checkout: every source cross-compiled
for the Cortex-M4F against stand-in firmware headers (tests/firmware_standin) and ST's ULD API
(fetched by make install) under the firmware's warning flags, as -Werror; the pieces it links
against are only the firmware's API; mismatched exports are refused by the Makefile and the C.
The real build against crazyflie-firmware is tools/build_firmware.sh (docs/onboard_policy.md)."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset.observation import DEFAULT_FEATURES
from crazy_safegil.export.guidance_c import fold_value_net
from crazy_safegil.export.guidance_c import generate_c as guidance_c
from crazy_safegil.export.writer import export_model, write_c_dir
from crazy_safegil.guidance.network import ValueNet
from crazy_safegil.train.policy import PolicyMLP

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "firmware_policy"
STANDIN = Path(__file__).resolve().parent / "firmware_standin"
ULD = ROOT / "cache" / "vl53l5cx" / "VL53L5CX_ULD_API"
MCU = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]
# crazyflie-firmware's flags for app code (Makefile + scripts/Makefile.build), -Werror included.
FIRMWARE_FLAGS = ["-std=gnu11", "-Os", "-Werror", "-Wall", "-Wmissing-braces", "-Wdouble-promotion",
                  "-fno-strict-aliasing", "-ffunction-sections", "-fdata-sections", "-Wno-pointer-sign",
                  "-fno-math-errno", *MCU]
# What the app may leave to the firmware and newlib when linked: the firmware API it calls.
FIRMWARE_API = {
    "vTaskDelay", "vTaskDelayUntil", "xTaskGetTickCount", "vPortEnterCritical", "vPortExitCritical",
    "xTaskCreateStatic", "commanderSetSetpoint", "commanderGetActivePriority", "commanderRelaxPriority",
    "controllerGetType", "controllerPidInit", "controllerPidTest", "controllerPid", "consolePrintf",
    "logGetVarId", "logGetFloat", "usecTimestamp", "pinMode", "digitalWrite", "DECK_GPIO_IO4",
    "i2cdevReadReg16", "i2cdevWriteReg16", "deckBus", "memcpy", "memset", "memmove",
}


# What a build leaves in firmware_policy/ (copies of generated files, objects): not the app's sources.
GENERATED = shutil.ignore_patterns("build", "*.o", ".*.cmd", "policy.[ch]", "policy_weights.c", "guidance.[ch]",
                                   "guidance_weights.c", "vl53l5cx_*")


def policy_c(out: Path) -> Path:
    torch.manual_seed(0)
    export_model(PolicyMLP(len(DEFAULT_FEATURES), (16, 16)).eval(), DEFAULT_FEATURES, None, out)
    return out


def fake_guidance_c(out: Path, hidden=(16, 16)) -> Path:
    """A guidance export of a random network for w22 (no solve: the C's shape is what matters here)."""
    scene = load_scene("w22")
    lo = [*scene.arena_lo_m, -1.5, -1.5, 0.0]
    hi = [*scene.arena_hi_m, 1.5, 1.5, 0.5]
    torch.manual_seed(1)
    meta = {"scene": {"name": scene.name}, "scene_hash": scene.content_hash(), "lo": lo, "hi": hi, "dbar_max": 0.5,
            "config": {"d_scale_deg": 25.0, "gravity_m_s2": 9.81}}
    write_c_dir(out, guidance_c(fold_value_net(ValueNet(lo, hi, hidden).eval(), 0.5, 9.81), meta))
    return out


def app_tree(tmp: Path, guidance: bool) -> Path:
    """firmware_policy/src as the Makefile leaves it: generated files and ST's ULD copied in."""
    if not (ULD / "src" / "vl53l5cx_api.c").is_file():
        pytest.fail(f"ST's VL53L5CX ULD API is missing from {ULD.parent}: `make install` fetches it "
                    "(or run `sh tools/fetch_vl53l5cx.sh cache/vl53l5cx`)")
    src = tmp / "src"
    shutil.copytree(APP / "src", src, ignore=GENERATED)
    for f in policy_c(tmp / "policy_c").iterdir():
        shutil.copy(f, src)
    if guidance:
        for f in fake_guidance_c(tmp / "guidance_c").iterdir():
            shutil.copy(f, src)
    for f in ("inc/vl53l5cx_api.h", "inc/vl53l5cx_buffers.h", "src/vl53l5cx_api.c"):
        shutil.copy(ULD / f, src / "uld")
    return src


def compile_app(cc: str, src: Path, defines: list[str]) -> Path:
    objs = []
    for c in sorted(src.rglob("*.c")):
        ours = c.parent == src or c.name == "platform.c"
        flags = FIRMWARE_FLAGS + (["-Wextra"] if ours else [])      # ST's code: the firmware's flags only
        obj = c.with_suffix(".o")
        r = subprocess.run([cc, *flags, *defines, "-I", str(STANDIN), "-I", str(src), "-c", str(c), "-o", str(obj)],
                           capture_output=True, text=True)
        assert r.returncode == 0 and not r.stderr, f"{c.name}: {r.stderr}"
        objs.append(obj)
    linked = src / "app.o"
    subprocess.run([cc, *MCU, "-nostdlib", "-r", "-o", str(linked), *map(str, objs)], check=True)
    return linked


def undefined(obj: Path) -> set[str]:
    out = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
    return {ln.split()[-1] for ln in out.splitlines() if ln.strip()}


def test_app_cross_compiles_clean_with_guidance_and_needs_only_the_firmware_api(arm_gcc, tmp_path):
    src = app_tree(tmp_path, guidance=True)
    linked = compile_app(arm_gcc, src, ["-DSAFEGIL_GUIDANCE=1", "-DTOF_LPN_PIN=DECK_GPIO_IO4"])
    missing = undefined(linked)
    assert missing <= FIRMWARE_API, missing - FIRMWARE_API          # every app symbol is defined in the app
    assert {"guidance_step", "tofrow_reduce", "vl53l5cx_init", "policy_command"}.isdisjoint(missing)
    assert {"controllerPid", "i2cdevReadReg16", "commanderGetActivePriority", "logGetFloat",
            "commanderSetSetpoint"} <= missing


def test_app_cross_compiles_clean_without_guidance_and_without_the_lpn_pin(arm_gcc, tmp_path):
    src = app_tree(tmp_path, guidance=False)
    missing = undefined(compile_app(arm_gcc, src, []))
    assert missing <= FIRMWARE_API - {"pinMode", "digitalWrite", "DECK_GPIO_IO4"}
    assert "controllerPid" in missing               # the out-of-tree controller is the PID controller


def test_policy_and_guidance_of_different_layouts_are_refused(arm_gcc, tmp_path):
    src = app_tree(tmp_path, guidance=True)
    h = src / "guidance.h"
    h.write_text(re.sub(r"GUIDANCE_STATE_LAYOUT 0x[0-9a-f]{8}u", "GUIDANCE_STATE_LAYOUT 0x00000001u", h.read_text()))
    r = subprocess.run([arm_gcc, *FIRMWARE_FLAGS, "-DSAFEGIL_GUIDANCE=1", "-I", str(STANDIN), "-I", str(src), "-c",
                        str(src / "guide_app.c"), "-o", str(tmp_path / "g.o")], capture_output=True, text=True)
    assert r.returncode != 0 and "different input layouts" in r.stderr
    # The Makefile says so before copying anything or looking for a firmware checkout.
    app = tmp_path / "app"
    shutil.copytree(APP, app, ignore=GENERATED)
    r = subprocess.run(["make", "-s", "-C", str(app), f"POLICY_C={tmp_path / 'policy_c'}", f"GUIDANCE_C={src}",
                        "CRAZYFLIE_BASE=/nonexistent"], capture_output=True, text=True)
    errors = [ln for ln in r.stderr.splitlines() if "***" in ln]
    assert r.returncode != 0 and len(errors) == 1 and "different input layouts" in errors[0]
    assert not (app / "src" / "guidance.h").exists()
    r = subprocess.run(["make", "-s", "-C", str(app), f"POLICY_C={tmp_path / 'policy_c'}",
                        f"GUIDANCE_C={tmp_path / 'nope'}"], capture_output=True, text=True)
    errors = [ln for ln in r.stderr.splitlines() if "***" in ln]
    assert len(errors) == 1 and "guidance.h missing: run `safegil guidance export" in errors[0]


def _param_group(c_text: str, group: str) -> dict:
    """name -> (type flags, variable) of a PARAM_GROUP in a C source."""
    body = re.search(rf"PARAM_GROUP_START\({group}\)(.*?)PARAM_GROUP_STOP\({group}\)", c_text, re.S).group(1)
    return {m.group(2): (m.group(1).replace(" ", ""), m.group(3))
            for m in re.finditer(r"PARAM_ADD\(([^,]+),\s*(\w+),\s*&(\w+)\)", body)}


def test_the_app_declares_its_policys_layout_and_the_simulated_app_exposes_the_same(tmp_path):
    from crazy_safegil.dataset.observation import input_layout_id, policy_c_identity
    from crazy_safegil.export.onboard import OnboardPolicyApp
    from crazy_safegil.sim.crtp import UINT8, UINT32

    text = (APP / "src" / "policy_app.c").read_text()
    group = _param_group(text, "safegil")
    assert group["layout"][0] == "PARAM_UINT32|PARAM_RONLY" and group["inputs"][0] == "PARAM_UINT8|PARAM_RONLY"
    assert re.search(rf"static uint32_t {group['layout'][1]} = POLICY_INPUT_LAYOUT;", text)
    assert re.search(rf"static uint8_t {group['inputs'][1]} = POLICY_INPUT_DIM;", text)
    c_dir = policy_c(tmp_path / "policy_c")
    want = policy_c_identity(c_dir)
    assert want == {"layout": input_layout_id(DEFAULT_FEATURES), "inputs": len(DEFAULT_FEATURES)}
    # The simulated app: the same group, its values from the compiled C.
    sim = {p.name: p for p in OnboardPolicyApp(c_dir, 0.5).params()}
    assert set(sim) <= set(group)
    for name, vtype in (("layout", UINT32), ("inputs", UINT8)):
        assert sim[name].type is vtype and sim[name].write is None and sim[name].read() == want[name]
    assert sim["enable"].default == 0 and sim["enable"].write is not None
