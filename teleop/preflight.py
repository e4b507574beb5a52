"""`safegil preflight URI`: what to check before a flight, one line per check, with the fix for each
failure.

Each check is a small function returning a `Check` (name, ok, the measured value, the fix); `run()`
connects once, reads the parameters and logs one second of the drone standing still, and runs them
all. The drone is only read: nothing is flashed, armed or commanded (a sim:// drone carries the
on-board guidance only if a session or a test installed it, as on a real drone only a flash does).

With --policy C_DIR, the app must carry that exported policy: its safegil.layout (the input layout
id of policy.h) and safegil.inputs are the folder's.

Thresholds (module constants, stated in docs/teleop.md "Preflight"): battery TAKEOFF_VBAT_V at rest;
the Flow deck's range.zrange at most STANDING_ZRANGE_MAX_MM (the drone stands on the floor); every
ToF zone within TOF_RANGE_MM and the sensor ranging (tofrow.state, where the firmware logs it);
|roll|, |pitch| at most LEVEL_MAX_DEG; every gyro axis within STILL_GYRO_MAX_DEG_S and the
accelerometer's norm within STILL_ACC_MAX_G of 1 g over the second.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from urllib.parse import urlsplit

from crazy_safegil.course import frames
from crazy_safegil.errors import UserError

TAKEOFF_VBAT_V = 3.8             # a rested 1S LiPo below this has a minute of hover left, or less
STANDING_ZRANGE_MAX_MM = 150     # the Flow deck's VL53L1x on a drone standing on the floor
TOF_RANGE_MM = (0, 4000)         # the VL53L5CX row (4000 mm: nothing seen); tofrow.state says if it ranges
LEVEL_MAX_DEG = 5.0
STILL_GYRO_MAX_DEG_S = 5.0
STILL_ACC_MAX_G = 0.1
MIN_PROTOCOL_VERSION = 9         # the current generic setpoints (zdistance) the app sends
SAMPLE_S = 1.0                   # how long the drone is logged standing still
SAMPLE_PERIOD_MS = 20
PARAM_TIMEOUT_S = 10.0

FLOW_DECK_FIX = ("seat the Flow deck v2 on the drone's underside (pins aligned, arrow forward) and restart "
                 "the drone; `deck.bcFlow2` must read 1")
# What is logged for a second: (variable, cflib fetch type), in 26-byte blocks.
SAMPLED = (
    (("pm.vbat", "float"), ("stateEstimate.roll", "float"), ("stateEstimate.pitch", "float"),
     ("range.zrange", "uint16_t"), ("gyro.x", "float"), ("gyro.y", "float")),
    (("gyro.z", "float"), ("acc.x", "float"), ("acc.y", "float"), ("acc.z", "float")),
    tuple((v, "uint16_t") for v in frames.TOF_LOG_VARS) + (("tofrow.state", "uint8_t"),),
)
TOF_RANGING = 1                  # tofrow.state of firmware_policy/src/tof_vl53l5cx.c


@dataclass(frozen=True)
class Check:
    """One line of the preflight: ok None means not checked (an earlier check it needs failed)."""
    name: str
    ok: bool | None
    value: str
    fix: str = ""

    def line(self) -> str:
        status = {True: "PASS", False: "FAIL", None: "SKIP"}[self.ok]
        text = f"{status}  {self.name:<10} {self.value}"
        return f"{text}  -> {self.fix}" if self.fix and not self.ok else text


def passed(checks: list[Check]) -> bool:
    return all(c.ok for c in checks)


def report(checks: list[Check]) -> str:
    ok = passed(checks)
    failed = sum(c.ok is False for c in checks)
    tail = "ready to fly" if ok else f"{failed} check(s) failed: not ready to fly"
    return "\n".join([c.line() for c in checks] + [tail])


# ---------------------------------------------------------------------- checks before the link
def check_radio(uri: str) -> Check | None:
    """radio:// only: a Crazyradio on USB (None for every other URI)."""
    if not uri.startswith("radio://"):
        return None
    from crazy_safegil.teleop.flight import NO_CRAZYRADIO, advice

    try:
        from cflib.drivers.crazyradio import get_serials

        serials = get_serials()
    except Exception as exc:  # noqa: BLE001 - pyusb's errors (no backend, access denied)
        return Check("radio", False, f"not usable ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})",
                     advice(uri, str(exc)) or NO_CRAZYRADIO)
    if not serials:
        return Check("radio", False, "no Crazyradio on USB", NO_CRAZYRADIO)
    return Check("radio", True, f"Crazyradio {', '.join(serials)}")


def check_pad(pilot: str | None, mapping: str | None, wait_s: float = 1.0) -> Check | None:
    """--pilot gamepad or --mapping: the mapping loads and a pad is connected with the axes and
    buttons it names (None when no pad is to fly)."""
    if pilot != "gamepad" and mapping is None:
        return None
    from crazy_safegil.teleop.pilots import make_pilot
    from crazy_safegil.teleop.sticks import Mapping

    name = mapping or "xbox (default)"
    try:
        m = Mapping.load(mapping) if mapping else Mapping()
    except UserError as exc:
        return Check("pad", False, f"mapping {name} does not load", str(exc))
    try:
        pad = make_pilot("gamepad", None, 0, m, wait_for_pad_s=wait_s)
    except UserError as exc:
        return Check("pad", False, f"mapping {name}; no pad", str(exc))
    dev = pad._pads[pad.active]
    axes, buttons = dev.get_numaxes(), dev.get_numbuttons()
    need_axis = max(m.roll_axis, m.pitch_axis, m.yaw_axis, m.height_axis)
    need_button = max(m.buttons.values())
    value = f"{pad.names[pad.active]} ({axes} axes, {buttons} buttons), mapping {name}"
    if need_axis >= axes or need_button >= buttons:
        return Check("pad", False, value, f"the mapping uses axis {need_axis} and button {need_button}: write one "
                                          f"for this pad with `safegil pad` and give it as --mapping")
    return Check("pad", True, value)


def check_guidance(scene, guidance=None, guidance_onboard=None) -> Check | None:
    """The guidance folder the user means to fly, on the host: built for this course (and, for the
    on-board C, for this input layout). None when no guidance is given."""
    from crazy_safegil.guidance.runtime import GuidanceError

    try:
        if guidance is not None:
            from crazy_safegil.guidance.runtime import GuidanceRuntime

            rt = GuidanceRuntime(guidance, scene)
            return Check("guidance", True, f"host guidance {guidance}: scene '{scene.name}', dbar levels "
                                           f"{len(rt.levels)}; the drone needs no app for it")
        if guidance_onboard is not None:
            from crazy_safegil.guidance.onboard import check_guidance_c

            h = check_guidance_c(guidance_onboard, scene)
            return Check("guidance", True, f"C {guidance_onboard}: scene '{h['scene']}' (0x{h['scene_id']:08x}), "
                                           f"layout 0x{h['layout']:08x}")
    except GuidanceError as exc:
        return Check("guidance", False, "does not fit the flight", str(exc))
    return None


# ---------------------------------------------------------------------- checks over the link
def check_link(uri: str, timeout_s: float):
    """(Check, the SyncCrazyflie or None): the link opens, its TOCs and parameter values arrive."""
    from crazy_safegil.teleop.flight import LinkError, connect

    name = "radio link" if uri.startswith("radio://") else "link"
    t0 = time.monotonic()
    try:
        scf = connect(uri, timeout_s=timeout_s)
    except LinkError as exc:
        return Check(name, False, "no connection", str(exc)), None
    if not scf._params_updated_event.wait(PARAM_TIMEOUT_S):
        scf.close_link()
        return Check(name, False, f"parameter values did not arrive in {PARAM_TIMEOUT_S:.0f} s",
                     "move closer or pick a free radio channel, then run preflight again"), None
    return Check(name, True, f"{uri} connected in {time.monotonic() - t0:.1f} s"), scf


def _param(cf, name: str):
    group, var = name.split(".")
    return cf.param.values.get(group, {}).get(var)


def check_firmware(cf) -> Check:
    protocol = cf.platform.get_protocol_version()
    rev, modified = _param(cf, "firmware.revision0"), _param(cf, "firmware.modified")
    value = f"protocol {protocol}"
    if rev is not None:
        value += f", revision {int(rev):08x}{' (modified)' if modified and int(modified) else ''}"
    if protocol < MIN_PROTOCOL_VERSION:
        return Check("firmware", False, f"{value}, below {MIN_PROTOCOL_VERSION}",
                     "flash a current crazyflie-firmware with the SAFE-GIL app (docs/onboard_policy.md, "
                     "`safegil flash`)")
    return Check("firmware", True, value)


def check_app(cf, scene, guidance_onboard=None) -> Check:
    """The SAFE-GIL app with the on-board guidance the user means to fly: the drone's safeguide.scene
    and safeguide.layout against the course and this version's input layout (the check
    `fly --guidance-onboard` makes, teleop/onboard_guidance.py)."""
    if guidance_onboard is None:
        return Check("app", True, "no on-board guidance asked for (give --guidance-onboard C_DIR to check it)")
    from crazy_safegil.teleop.onboard_guidance import check_drone_guidance

    try:
        got_scene, got_layout = check_drone_guidance(cf, scene)
    except UserError as exc:
        what = "no SAFE-GIL guidance on board" if "no on-board guidance" in str(exc) else "another guidance on board"
        return Check("app", False, what, str(exc))
    return Check("app", True, f"on-board guidance for '{scene.name}' (0x{got_scene:08x}), layout 0x{got_layout:08x}")


def policy_fix(uri: str, policy_c) -> str:
    return (f"build the firmware with the policy of {policy_c} and flash it: `safegil export RUN --c {policy_c}` "
            f"(if it is not that run's), `tools/build_firmware.sh CRAZYFLIE_BASE {policy_c}`, "
            f"`safegil flash firmware_policy/build/cf2.bin --uri {uri}` (docs/onboard_policy.md)")


def policy_identity(policy_c):
    """(the identity of the exported policy folder: observation.policy_c_identity, or None; the Check
    that says why it cannot be read, or None)."""
    from crazy_safegil.dataset.observation import policy_c_identity

    try:
        return policy_c_identity(policy_c), None
    except UserError as exc:
        return None, Check("policy", False, f"{policy_c} is not a policy export", str(exc))


def check_policy(cf, uri: str, policy_c, want: dict) -> Check:
    """The SAFE-GIL app carries the policy the pilot means to fly: the drone's safegil.layout (the
    policy's input layout id, POLICY_INPUT_LAYOUT of policy.h) and safegil.inputs are the exported
    folder's (`want`: policy_identity)."""
    layout, inputs = _param(cf, "safegil.layout"), _param(cf, "safegil.inputs")
    mine = f"layout 0x{want['layout']:08x}, {want['inputs']} inputs"
    if layout is None:
        what = "a SAFE-GIL app built before safegil.layout" if _param(cf, "safegil.enable") is not None else \
            "no SAFE-GIL policy app on board"
        return Check("policy", False, f"{what} ({policy_c}: {mine})", policy_fix(uri, policy_c))
    got = f"layout 0x{int(layout):08x}, {int(inputs) if inputs is not None else '?'} inputs"
    if int(layout) != want["layout"] or (inputs is not None and int(inputs) != want["inputs"]):
        return Check("policy", False, f"another policy on board ({got}; {policy_c}: {mine})",
                     policy_fix(uri, policy_c))
    return Check("policy", True, f"the policy of {policy_c} on board ({got})")


def sample(cf, seconds: float = SAMPLE_S, period_ms: int = SAMPLE_PERIOD_MS, timeout_s: float = 3.0) -> dict:
    """Every variable of SAMPLED the drone logs, as lists of values over `seconds`; a variable the
    log TOC lacks is absent. Bounded: at most seconds + timeout_s."""
    from cflib.crazyflie.log import LogConfig

    toc = cf.log.toc.toc
    values: dict[str, list] = {}
    lock = threading.Lock()
    confs = []

    def on_data(ts, data, conf):
        with lock:
            for k, v in data.items():
                values.setdefault(k, []).append(v)

    for k, block in enumerate(SAMPLED):
        have = [(v, f) for v, f in block if v.split(".")[1] in toc.get(v.split(".")[0], {})]
        if not have:
            continue
        conf = LogConfig(name=f"preflight{k}", period_in_ms=period_ms)
        for v, f in have:
            conf.add_variable(v, f)
        cf.log.add_config(conf)
        conf.data_received_cb.add_callback(on_data)
        confs.append(conf)
    try:
        for conf in confs:
            conf.start()
        deadline = time.monotonic() + timeout_s
        while not all(c.started for c in confs) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(seconds)
        # A slow link delivers late: wait (bounded) for half the samples the second should give.
        want = max(2, int(seconds * 1000 / period_ms) // 2)
        deadline += seconds
        while time.monotonic() < deadline and any(len(values.get(c.variables[0].name, [])) < want for c in confs):
            time.sleep(0.02)
    finally:
        for conf in confs:
            try:
                conf.stop()
                conf.delete()
            except Exception:  # noqa: BLE001 - the link may be gone
                pass
    with lock:
        return {k: list(v) for k, v in values.items()}


def _no_data(name: str, var: str) -> Check:
    return Check(name, False, f"no {var} samples in {SAMPLE_S:g} s",
                 "the drone's log does not answer: restart it (a sim:// lockstep drone's clock runs only with "
                 "setpoints: preflight a real-time one)")


def check_flow_deck(cf, s: dict) -> Check:
    present = _param(cf, "deck.bcFlow2")
    if present is None or not int(present):
        return Check("flow deck", False, "deck.bcFlow2 = 0 (not detected)", FLOW_DECK_FIX)
    z = s.get("range.zrange")
    if not z:
        return _no_data("flow deck", "range.zrange")
    value = f"detected, range.zrange {min(z)}..{max(z)} mm"
    if max(z) > STANDING_ZRANGE_MAX_MM:
        return Check("flow deck", False, f"{value} (> {STANDING_ZRANGE_MAX_MM} mm)",
                     "stand the drone on the floor for the preflight; if it stands there, clean the Flow deck's "
                     "range sensor window")
    return Check("flow deck", True, f"{value} (<= {STANDING_ZRANGE_MAX_MM} mm standing)")


def check_tof(s: dict) -> Check:
    rows = [s.get(v) for v in frames.TOF_LOG_VARS]
    fix = ("build and flash the firmware with the SAFE-GIL app (its VL53L5CX driver logs tofrow.d0..d7; "
           "docs/onboard_policy.md)")
    if any(r is None for r in rows):
        return Check("tof", False, "no tofrow.d0..d7 in the log (no VL53L5CX driver)", fix)
    if not all(rows):
        return _no_data("tof", "tofrow")
    lo, hi = TOF_RANGE_MM
    low, high = min(min(r) for r in rows), max(max(r) for r in rows)
    value = f"8 zones {low}..{high} mm"
    state = s.get("tofrow.state")
    if state is not None and state[-1] != TOF_RANGING:
        return Check("tof", False, f"tofrow.state {state[-1]} (not ranging)",
                     "check the VL53L5CX's wiring and LPn pin (firmware_policy/src/tof_vl53l5cx.c) and restart; "
                     "the console says why it stopped")
    if low < lo or high > hi:
        return Check("tof", False, f"{value}, outside {lo}..{hi} mm",
                     "the sensor's readings are garbage: check its wiring and restart the drone")
    return Check("tof", True, f"{value} (within {lo}..{hi})")


def check_battery(s: dict) -> Check:
    v = s.get("pm.vbat")
    if not v:
        return _no_data("battery", "pm.vbat")
    mean = sum(v) / len(v)
    value = f"{mean:.2f} V at rest"
    if not mean >= TAKEOFF_VBAT_V:
        return Check("battery", False, f"{value}, below the take-off level {TAKEOFF_VBAT_V:.2f} V",
                     "charge the battery (or fit a charged one) and run preflight again")
    return Check("battery", True, f"{value} (>= {TAKEOFF_VBAT_V:.2f} V)")


def check_level_still(s: dict) -> Check:
    need = ("stateEstimate.roll", "stateEstimate.pitch", "gyro.x", "gyro.y", "gyro.z", "acc.x", "acc.y", "acc.z")
    missing = [n for n in need if not s.get(n)]
    if missing:
        return _no_data("level", missing[0])
    tilt = max(max(abs(a) for a in s["stateEstimate.roll"]), max(abs(a) for a in s["stateEstimate.pitch"]))
    gyro = max(max(abs(a) for a in s[f"gyro.{k}"]) for k in "xyz")
    n = min(len(s[f"acc.{k}"]) for k in "xyz")
    acc = max(abs(math.sqrt(sum(s[f"acc.{k}"][i] ** 2 for k in "xyz")) - 1.0) for i in range(n))
    value = f"tilt {tilt:.1f} deg, gyro {gyro:.1f} deg/s, |acc| off 1 g by {acc:.3f} g"
    if not (tilt <= LEVEL_MAX_DEG and gyro <= STILL_GYRO_MAX_DEG_S and acc <= STILL_ACC_MAX_G):
        return Check("level", False, f"{value} (limits {LEVEL_MAX_DEG:g} deg, {STILL_GYRO_MAX_DEG_S:g} deg/s, "
                                     f"{STILL_ACC_MAX_G:g} g)",
                     "set the drone down on a flat floor, let go and keep it still for the preflight")
    return Check("level", True, value)


# ---------------------------------------------------------------------- all of them
def scene_for(uri: str, scene_name: str | None):
    """The course: --scene, or a sim:// URI's scene; UserError when neither says it."""
    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.sim import link

    if scene_name is None and uri.startswith("sim://"):
        scene_name = link.parse_uri(uri)["scene"]
    if scene_name is None:
        raise UserError("--scene is needed for a real or UDP drone: name the course to be flown (e.g. --scene w22)")
    return load_scene(scene_name)


def run(uri: str, scene=None, *, guidance=None, guidance_onboard=None, policy=None, pilot: str | None = None,
        mapping: str | None = None, connect_timeout_s: float = 10.0, seconds: float = SAMPLE_S) -> list[Check]:
    """Every check, in the order a pilot would fix them. scene: a Scene (default: the sim:// URI's).
    policy: an exported policy C folder whose policy the drone's app must carry."""
    import cflib.crtp

    from crazy_safegil.sim import link

    if guidance is not None and guidance_onboard is not None:
        raise UserError("give --guidance (the host computes the disturbance) or --guidance-onboard (the drone does), "
                        "not both")
    if scene is None:
        scene = scene_for(uri, None)
    checks: list[Check] = []
    radio = check_radio(uri)
    if radio is not None:
        checks.append(radio)
    cflib.crtp.init_drivers()
    link.register()
    want, bad_policy = policy_identity(policy) if policy is not None else (None, None)
    drone_checks = ("firmware", "app", *(("policy",) if want else ()), "flow deck", "tof", "battery", "level")
    if radio is not None and not radio.ok:
        checks += [Check(n, None, "not checked: no radio") for n in ("radio link", *drone_checks)]
    else:
        link_check, scf = check_link(uri, connect_timeout_s)
        checks.append(link_check)
        if scf is None:
            checks += [Check(n, None, "not checked: no link") for n in drone_checks]
        else:
            try:
                cf = scf.cf
                checks.append(check_firmware(cf))
                checks.append(check_app(cf, scene, guidance_onboard))
                if want is not None:
                    checks.append(check_policy(cf, uri, policy, want))
                s = sample(cf, seconds)
                checks += [check_flow_deck(cf, s), check_tof(s), check_battery(s), check_level_still(s)]
            finally:
                scf.close_link()
    for c in (bad_policy, check_guidance(scene, guidance, guidance_onboard), check_pad(pilot, mapping)):
        if c is not None:
            checks.append(c)
    return checks


def hint_for(uri: str) -> str | None:
    """The scheme a URI must have, for a one-line refusal of a typo before anything is opened."""
    if urlsplit(uri).scheme in ("radio", "usb", "udp", "sim", "tcp", "serial"):
        return None
    return f"unknown URI {uri!r}: use radio://0/80/2M/E7E7E7E7E7, udp://127.0.0.1:19850 or sim://w22"
