"""The cflib programs Flow-deck users already have, flown with unmodified cflib against the
simulated firmware: estimator reset, parameters, high-level commander, every setpoint type,
supervisor, MotionCommander, crashes, memories, and bad input for every new packet type."""
from __future__ import annotations

import logging
import math
import struct
import threading
import time

import numpy as np
import pytest
from cflib.crazyflie.mem import MemoryElement, Poly4D
from cflib.crtp.crtpstack import CRTPPacket
from cfutil import FastClock, LogRecorder, Truth, open_link, wait_params, wait_until

from crazy_safegil.sim import dynamics, highlevel, supervisor
from crazy_safegil.sim.supervisor import State

X, Y, Z, ROLL, YAW = dynamics.X, dynamics.Y, dynamics.Z, dynamics.ROLL, dynamics.YAW


def lockstep_uri(scene="empty", **extra):
    q = "&".join(f"{k}={v}" for k, v in {"lockstep": 1, "noise": 0, **extra}.items())
    return f"sim://{scene}?{q}"


@pytest.fixture
def flyer(sim_link):
    """A connected lockstep drone in the empty scene: (cf, drone)."""
    uri = lockstep_uri()
    scf = open_link(uri)
    wait_params(scf)
    try:
        yield scf.cf, sim_link.get_drone(uri)
    finally:
        scf.close_link()


def param_round_trip(cf, name, value, timeout_s=5.0):
    cf.param.set_value(name, value)
    wait_until(lambda: float(cf.param.get_value(name)) == pytest.approx(float(value)), timeout_s, name)


def steps(cf, n, send):
    for _ in range(n):
        send()


# ---------------------------------------------------------------------------- estimator and params
def test_reset_estimator_completes(flyer):
    from cflib.utils.reset_estimator import reset_estimator

    cf, drone = flyer
    with FastClock(drone):
        t0 = drone.fw.t_s
        reset_estimator(cf)                          # waits for 10 settled kalman.varP* samples
        assert drone.fw.t_s - t0 >= 4.5              # 10 samples at 500 ms of simulated time


def test_estimator_and_controller_writes_round_trip_and_zero_picks_the_default(flyer):
    cf, drone = flyer
    assert cf.param.get_value("stabilizer.estimator") == "2" and cf.param.get_value("stabilizer.controller") == "1"
    param_round_trip(cf, "stabilizer.estimator", 1)
    param_round_trip(cf, "stabilizer.controller", 2)
    param_round_trip(cf, "commander.enHighLevel", 1)
    cf.param.set_value("stabilizer.controller", 0)       # auto-select: the PID controller
    wait_until(lambda: cf.param.get_value("stabilizer.controller") == "1", 5)
    assert drone.fw.controller_type == 1
    for name in ("pid_attitude.roll_kp", "pid_rate.yaw_kp", "cpu.flash", "motion.disable", "kalman.initialX",
                 "deck.bcLighthouse4", "deck.bcZRanger", "deck.bcFlow", "firmware.revision0", "system.selftestPassed"):
        cf.param.get_value(name)                     # all in the TOC
    assert cf.param.get_value("deck.bcLighthouse4") == "0" and cf.param.get_value("deck.bcFlow2") == "1"


def test_default_values_and_persistent_parameters_over_the_misc_channel(flyer):
    cf, drone = flyer
    got = {}
    done = threading.Event()

    def on(name, value):
        got[name] = value
        if len(got) == 3:
            done.set()

    cf.param.get_default_value("pid_attitude.roll_kp", on)
    cf.param.get_default_value("stabilizer.estimator", on)
    cf.param.get_default_value("deck.bcFlow2", on)      # read-only: no default value
    assert done.wait(5)
    assert got == {"pid_attitude.roll_kp": pytest.approx(6.0), "stabilizer.estimator": 0, "deck.bcFlow2": None}
    # The parameter thread is still alive after the misc requests: writes keep working.
    param_round_trip(cf, "supervisor.tmblChckEn", 0)
    assert cf.param.toc.get_element_by_complete_name("supervisor.tmblChckEn").is_persistent()
    assert not cf.param.toc.get_element_by_complete_name("stabilizer.stop").is_persistent()
    results = []
    cf.param.persistent_store("supervisor.tmblChckEn", lambda n, ok: results.append(ok))
    wait_until(lambda: results, 5)
    states = []
    cf.param.persistent_get_state("supervisor.tmblChckEn", lambda n, s: states.append(s))
    wait_until(lambda: states, 5)
    assert results == [True] and states[0].is_stored and states[0].stored_value == 0 and states[0].default_value == 1
    cf.param.set_value("sim.reset", 1)                   # a reboot: the stored value comes back
    wait_until(lambda: drone.fw.supervisor.params.tumble_check == 0 and drone.fw.t_s >= 0, 5)
    cf.param.persistent_clear("supervisor.tmblChckEn", lambda n, ok: results.append(ok))
    wait_until(lambda: len(results) == 2, 5)
    assert "supervisor.tmblChckEn" not in drone.services.persistent
    # Set by name (no TOC needed), answered with an error code the client may read.
    cf.param.set_value_raw("flightmode.althold", 0x08, 1)
    wait_until(lambda: drone.fw.rpyt.flightmode.althold == 1, 5)


# ---------------------------------------------------------------------------- high-level commander
def test_high_level_takeoff_go_to_land_reach_their_targets(flyer):
    cf, drone = flyer
    hl = cf.high_level_commander
    fw = drone.fw
    hl.takeoff(0.6, 2.0)
    wait_until(lambda: fw.hl.state == 1, 5)
    drone.advance(2.5)                                     # planned 2 s, 0.5 s to settle
    assert fw.state[0, Z] == pytest.approx(0.6, abs=0.03)
    x0, y0 = fw.state[0, X], fw.state[0, Y]
    hl.go_to(x0 + 1.0, y0 - 0.5, 0.8, math.pi / 2, 3.0)
    wait_until(lambda: fw.hl.trajectory.t_begin > 2.0, 5)
    drone.advance(4.0)
    assert fw.state[0, X] == pytest.approx(x0 + 1.0, abs=0.05) and fw.state[0, Y] == pytest.approx(y0 - 0.5, abs=0.05)
    assert fw.state[0, Z] == pytest.approx(0.8, abs=0.03) and fw.state[0, YAW] == pytest.approx(math.pi / 2, abs=0.05)
    assert fw.supervisor.info & supervisor.INFO_HL_ACTIVE and fw.supervisor.info & supervisor.INFO_HL_TRAJ_FINISHED
    hl.land(0.0, 2.5)
    wait_until(lambda: fw.hl.state == 3, 5)
    drone.advance(3.0)
    assert fw.state[0, Z] == 0.0 and fw.thrust_pwm == 0.0 and not fw.crashed and fw.hl.state == 0


def test_high_level_land_ends_on_the_floor_with_the_motors_running(flyer):
    """Issue 30: a land planned to end 0.2 m up (the motors cut there, a 0.2 m drop) passed the
    suite. The planner's last setpoint is on the floor and the motors run until the planned descent
    has ended; the firmware cuts them then (planner.h: "follow a trajectory, but cut motors when
    it ends"), with the drone its z loop's lag above the floor: a drop of a few cm (simulator truth)."""
    cf, drone = flyer
    fw = drone.fw
    hl = cf.high_level_commander
    hl.takeoff(0.5, 2.0)
    wait_until(lambda: fw.hl.state == highlevel.FLYING, 5)
    drone.advance(3.0)
    assert fw.state[0, Z] == pytest.approx(0.5, abs=0.03)
    truth = Truth(drone)
    goals = []                       # (t s, setpoint z m, motors running) of every planner output
    plan = fw.hl.get_setpoint

    def recorded(t, *estimate):
        goal = plan(t, *estimate)
        if isinstance(goal, highlevel.Eval):
            goals.append((t, goal.pos[2], fw.is_flying))
        return goal

    fw.hl.get_setpoint = recorded
    hl.land(0.0, 2.5)
    wait_until(lambda: fw.hl.state == highlevel.LANDING, 5)
    t_end = fw.hl.trajectory.t_begin + 2.5
    drone.advance(4.0)
    t_last, z_last, running = goals[-1]
    assert z_last == pytest.approx(0.0, abs=1e-3), f"the land's last setpoint is {z_last:.3f} m up"
    assert running and t_last >= t_end - 0.011, "the motors stopped before the planned descent ended"
    stops = truth.stops_in_air
    assert len(stops) <= 1 and all(z < 0.05 for z in stops), f"motors stopped at {stops} m"
    assert len(truth.touchdowns_m_s) == 1 and truth.touchdowns_m_s[0] < 1.0, truth.touchdowns_m_s
    assert fw.state[0, Z] == 0.0 and not fw.is_flying and not fw.crashed and fw.hl.state == highlevel.IDLE


def test_uploaded_trajectory_is_flown(flyer):
    cf, drone = flyer
    fw = drone.fw
    mem = cf.mem.get_mems(MemoryElement.TYPE_TRAJ)[0]
    # A 3 s piece from the origin along +x by 1 m (linear in time), at the height of the take-off.
    mem.trajectory = [Poly4D(3.0, Poly4D.Poly([0.0, 1.0 / 3.0] + [0.0] * 6), Poly4D.Poly(), Poly4D.Poly(),
                             Poly4D.Poly())]
    assert mem.write_data_sync()
    cf.high_level_commander.define_trajectory(1, 0, 1)
    cf.high_level_commander.takeoff(0.5, 1.5)
    wait_until(lambda: fw.hl.state == 1, 5)
    drone.advance(2.0)
    x0, y0 = fw.state[0, X], fw.state[0, Y]
    cf.high_level_commander.start_trajectory(1, relative_position=True)
    wait_until(lambda: fw.hl.trajectory.duration() == pytest.approx(3.0), 5)
    drone.advance(4.0)
    assert fw.state[0, X] == pytest.approx(x0 + 1.0, abs=0.05) and fw.state[0, Y] == pytest.approx(y0, abs=0.05)
    assert fw.state[0, Z] == pytest.approx(0.5, abs=0.05)


# ---------------------------------------------------------------------------- setpoint types
def _take_off(cf, drone, z=0.5):
    steps(cf, 300, lambda: cf.commander.send_hover_setpoint(0, 0, 0, z))
    assert drone.fw.state[0, Z] == pytest.approx(z, abs=0.03)


def test_velocity_world_setpoint_moves_in_the_world_frame_whatever_the_heading(flyer):
    cf, drone = flyer
    _take_off(cf, drone)
    steps(cf, 150, lambda: cf.commander.send_hover_setpoint(0, 0, 60.0, 0.5))     # turn left 90 deg
    assert drone.fw.state[0, YAW] == pytest.approx(math.pi / 2, abs=0.05)        # counter-clockwise
    x0, y0, z0 = drone.fw.state[0, X], drone.fw.state[0, Y], drone.fw.state[0, Z]
    steps(cf, 300, lambda: cf.commander.send_velocity_world_setpoint(0.3, 0.0, 0.1, 0.0))
    s = drone.fw.state[0]
    assert s[X] - x0 == pytest.approx(0.9, abs=0.12) and abs(s[Y] - y0) < 0.05   # +x world though facing +y
    assert s[Z] - z0 == pytest.approx(0.3, abs=0.06)


def test_position_and_full_state_setpoints_reach_the_position(flyer):
    cf, drone = flyer
    _take_off(cf, drone)
    steps(cf, 500, lambda: cf.commander.send_position_setpoint(0.8, -0.4, 0.9, 45.0))
    s = drone.fw.state[0]
    assert (s[X], s[Y], s[Z]) == pytest.approx((0.8, -0.4, 0.9), abs=0.05)
    assert s[YAW] == pytest.approx(math.radians(45), abs=0.05)
    q = (0.0, 0.0, math.sin(math.radians(-30) / 2), math.cos(math.radians(-30) / 2))
    steps(cf, 500, lambda: cf.commander.send_full_state_setpoint((0.0, 0.3, 0.6), (0, 0, 0), (0, 0, 0), q, 0, 0, 0))
    s = drone.fw.state[0]
    assert (s[X], s[Y], s[Z]) == pytest.approx((0.0, 0.3, 0.6), abs=0.05)
    assert s[YAW] == pytest.approx(math.radians(-30), abs=0.05)


def test_manual_setpoint_flies_by_attitude_and_thrust_percentage(flyer):
    cf, drone = flyer
    # Angle mode, pitch forward: like RPYT (cflib negates pitch for both), no thrust lock.
    steps(cf, 100, lambda: cf.commander.send_setpoint_manual(0.0, 0.0, 0.0, 70.0, False))
    assert drone.fw.state[0, Z] > 0.2
    x0 = drone.fw.state[0, X]
    steps(cf, 60, lambda: cf.commander.send_setpoint_manual(0.0, 5.0, 0.0, 60.0, False))
    assert drone.fw.state[0, X] - x0 > 0.05
    assert drone.fw.thrust_pwm == pytest.approx(10001 + 0.6 * (60000 - 10001), abs=1)


def test_hover_and_zdistance_yaw_rates_turn_as_motion_commander_expects(flyer):
    cf, drone = flyer
    _take_off(cf, drone)
    steps(cf, 100, lambda: cf.commander.send_zdistance_setpoint(0, 0, -45.0, 0.5))   # negative: clockwise
    assert drone.fw.state[0, YAW] == pytest.approx(-math.radians(45), abs=0.03)
    steps(cf, 100, lambda: cf.commander.send_setpoint(0, 0, 45.0, 0))               # RPYT: positive is clockwise
    # (thrust 0 stops the motors; the yaw command is ignored on the floor)


def test_assisted_altitude_hold_of_the_pc_client(flyer):
    cf, drone = flyer
    param_round_trip(cf, "flightmode.althold", 1)
    cf.commander.send_setpoint(0, 0, 0, 0)                                       # unlock thrust
    steps(cf, 200, lambda: cf.commander.send_setpoint(0, 0, 0, 32767 + 16000))   # climb ~0.5 m/s
    z1 = drone.fw.state[0, Z]
    assert z1 > 0.5
    steps(cf, 200, lambda: cf.commander.send_setpoint(0, 0, 0, 32767))            # centred stick: hold
    assert drone.fw.state[0, Z] == pytest.approx(z1, abs=0.15)
    assert abs(drone.fw.state[0, dynamics.VZ]) < 0.05


# ---------------------------------------------------------------------------- supervisor
def test_supervisor_info_and_emergency_stop_locks_until_reboot(flyer):
    cf, drone = flyer
    sup = cf.supervisor
    # cflib waits 0.2 s for each answer; on a loaded machine its thread can be later than that.
    ready = supervisor.INFO_CAN_FLY | supervisor.INFO_IS_ARMED | supervisor.INFO_AUTO_ARM
    wait_until(lambda: sup.read_bitfield() == ready, 5, "ready to fly")
    _take_off(cf, drone)
    wait_until(lambda: sup.read_bitfield() & supervisor.INFO_IS_FLYING, 5, "flying")
    assert "Is flying" in sup.read_state_list() and sup.is_flying and sup.can_fly
    sup.send_emergency_stop()
    cf.commander.send_hover_setpoint(0, 0, 0, 0.5)
    steps(cf, 4, lambda: cf.commander.send_hover_setpoint(0, 0, 0, 0.5))          # within one supervisor period
    assert drone.fw.thrust_pwm == 0.0 and drone.fw.supervisor.state == State.LOCKED
    steps(cf, 200, lambda: cf.commander.send_hover_setpoint(0, 0, 0, 0.5))
    assert drone.fw.thrust_pwm == 0.0 and drone.fw.state[0, Z] == 0.0
    wait_until(lambda: sup.is_locked, 5, "locked")
    cf.param.set_value("sim.reset", 1)                                            # reboot
    wait_until(lambda: drone.fw.supervisor.state == State.READY_TO_FLY, 5)
    _take_off(cf, drone)


def test_crash_knocks_the_drone_down_and_recovery_follows_the_state_machine(sim_link):
    uri = lockstep_uri("w22")
    scf = open_link(uri)
    cf, drone = scf.cf, sim_link.get_drone(uri)
    fw = drone.fw
    cyl = drone.scene.cylinders[0]
    responses = []
    cf.add_port_callback(9, lambda pk: responses.append(bytes(pk.data)) if pk.channel == 1 else None)
    try:
        wait_params(scf)
        rec = LogRecorder(cf, "est", [("stateEstimate.z", "float"), ("stateEstimate.roll", "float"),
                                      ("supervisor.info", "uint16_t")], period_ms=10)
        _take_off(cf, drone)
        for _ in range(600):                              # fly into the first cylinder
            roll = max(-10.0, min(10.0, -20.0 * (cyl.y_m - fw.state[0, Y])))
            cf.commander.send_zdistance_setpoint(roll, -8.0, 0, 0.5)
            if fw.crashed:
                break
        assert fw.crashed and fw.crash_code == 1
        steps(cf, 100, lambda: cf.commander.send_zdistance_setpoint(0, 0, 0, 0.5))
        s = fw.state[0]
        assert s[Z] == 0.0 and math.hypot(s[X] - cyl.x_m, s[Y] - cyl.y_m) > cyl.radius_m + fw.config.params.radius_m
        wait_until(lambda: rec.samples and rec.samples[-1][1]["supervisor.info"] & supervisor.INFO_IS_CRASHED, 5)
        est = rec.samples[-1][1]
        assert abs(est["stateEstimate.z"]) < 0.02 and abs(abs(est["stateEstimate.roll"]) - 180.0) < 2.0
        assert fw.supervisor.state == State.CRASHED and fw.thrust_pwm == 0.0
        cf.supervisor.send_crash_recovery_request()       # on its back: refused
        wait_until(lambda: responses, 5)
        assert responses[-1] == bytes([0x82, 0, 0])
        cf.param.set_value("sim.putUpright", 1)
        wait_until(lambda: not fw.crashed, 5)
        steps(cf, 10, lambda: cf.commander.send_stop_setpoint())
        cf.supervisor.send_crash_recovery_request()
        wait_until(lambda: len(responses) == 2, 5)
        assert responses[-1] == bytes([0x82, 1, 1])
        steps(cf, 20, lambda: cf.commander.send_stop_setpoint())
        assert fw.supervisor.can_fly
        steps(cf, 300, lambda: cf.commander.send_hover_setpoint(0, 0, 0, 0.5))  # flies again from where it lay
        assert fw.state[0, Z] == pytest.approx(0.5, abs=0.05) and not fw.crashed
    finally:
        scf.close_link()


def test_motion_commander_twice_in_a_row_flies_both_times(sim_link):
    """Real time, two scripts as the cflib examples write them: take off, land, close."""
    from cflib.positioning.motion_commander import MotionCommander

    uri = "sim://empty?noise=0"
    drone = sim_link.get_drone(uri)
    heights = []
    for _ in range(2):
        scf = open_link(uri)
        try:
            wait_params(scf)
            with MotionCommander(scf, default_height=0.25):
                time.sleep(0.8)                   # hover: the height hold catches up with the ramp
                heights.append(drone.fw.state[0, Z])
        finally:
            scf.close_link()
        wait_until(lambda: drone.fw.state[0, Z] == 0.0, 2, "down")   # the final stop drops it
        assert not drone.fw.crashed
    assert heights[0] > 0.2 and heights[1] > 0.2
    time.sleep(2.5)                                     # cflib's closing setpoint did not arm the watchdog
    assert drone.fw.supervisor.state != State.LOCKED


# ---------------------------------------------------------------------------- memories
def test_eeprom_flow_deck_and_deck_memories_read_back(flyer):
    from cflib.crazyflie.mem import DeckMemoryManager

    cf, drone = flyer
    i2c = cf.mem.get_mems(MemoryElement.TYPE_I2C)[0]
    got = threading.Event()
    i2c.update(lambda mem: got.set())
    assert got.wait(5) and i2c.valid
    assert i2c.elements["radio_channel"] == 80 and i2c.elements["radio_speed"] == 2
    assert i2c.elements["radio_address"] == 0xE7E7E7E7E7
    ow = cf.mem.get_mems(MemoryElement.TYPE_1W)
    assert len(ow) == 1 and ow[0].valid and (ow[0].vid, ow[0].pid) == (0xBC, 0x0F)
    assert ow[0].elements == {"Board name": "bcFlow2", "Board revision": "C"}
    deck_mem = cf.mem.get_mems(MemoryElement.TYPE_DECK_MEMORY)[0]
    assert isinstance(deck_mem, DeckMemoryManager)
    decks = []
    deck_mem.query_decks(lambda d: decks.append(d))
    wait_until(lambda: decks, 5)
    assert decks == [{}]                                # the Flow deck has no deck memory of its own
    # Writing the EEPROM config block sticks, as on the drone.
    i2c.elements["radio_channel"] = 42
    wrote = threading.Event()
    i2c.write_data(lambda mem, addr: wrote.set())
    assert wrote.wait(5)
    assert drone.services.memories[0].data[5] == 42


# ---------------------------------------------------------------------------- bad input
class _Errors(logging.Handler):
    def __init__(self):
        super().__init__(level=logging.ERROR)
        self.records = []

    def emit(self, record):
        self.records.append(record)


def _mutations(rng, good: list[bytes], n: int) -> list[bytes]:
    """n variants of well-formed payloads: truncated, oversized (up to 30 bytes), or with
    out-of-range values (random bytes in place, huge, negative, non-finite floats)."""
    specials = [struct.pack("<f", v) for v in (1e30, -1e30, 3.4e38, float("nan"), float("inf"), -0.0, 1e-38)]
    out = []
    for i in range(n):
        p = bytearray(good[i % len(good)])
        kind = i % 3
        if kind == 0 and len(p) > 1:
            p = p[:int(rng.integers(1, len(p)))]
        elif kind == 1:
            p += bytes(rng.integers(0, 256, int(rng.integers(1, 31 - min(len(p), 29))), dtype="uint8"))
            p = p[:30]
        else:
            for _ in range(int(rng.integers(1, 4))):
                if len(p) > 4 and rng.random() < 0.6:
                    at = int(rng.integers(1, len(p) - 3))
                    p[at:at + 4] = specials[int(rng.integers(len(specials)))]
                elif len(p) > 1:
                    p[int(rng.integers(1, len(p)))] = int(rng.integers(256))
        out.append(bytes(p))
    return out


def _good_packets():
    hl = [bytes([c]) + b"\0" + struct.pack(f, *vals) for c, f, vals in (
        (7, "<ff?f", (0.5, 0.0, True, 2.0)), (8, "<ff?f", (0.0, 0.0, True, 2.0)), (3, "", ()),
        (12, "<BBfffff", (0, 0, 1.0, 0.5, 0.5, 0.0, 2.0)), (4, "<Bfffff", (1, 0.1, 0.0, 0.0, 0.0, 1.0)),
        (13, "<BBBBf", (0, 0, 0, 1, 1.0)), (5, "<BBBf", (0, 0, 1, 1.0)), (6, "<BBIB", (1, 0, 0, 1)),
        (9, "<f?f?f", (0.5, False, 0.0, True, 0.5)), (10, "<f?f?f", (0.0, False, 0.0, True, 0.5)),
        (11, "<BBfffff", (0, 0, 1.0, 0.5, 0.5, 0.0, 2.0)), (1, "<ff", (0.5, 2.0)), (2, "<ff", (0.0, 2.0)),
        (0, "", ()))]
    hl = [b[:1] + b[2:] if b[0] in (6, 0) else b for b in hl]
    generic = [bytes([t]) + struct.pack(f, *v) for t, f, v in (
        (1, "<ffff", (0.1, 0, 0, 0)), (3, "<BHHHH", (0, 1500, 1500, 1500, 1200)), (4, "<ffff", (0, 0, 0, 0.1)),
        (5, "<ffff", (0, 0, 0, 0.5)), (6, "<hhhhhhhhhIhhh", (0, 0, 500) + (0,) * 6 + (0, 0, 0, 0)),
        (7, "<ffff", (0.0, 0.0, 0.5, 0.0)), (8, "<ffff", (0.1, 0, 0, 0)), (11, "<fffHB", (0, 0, 0, 30000, 0)),
        (2, "<ffff", (0, 0, 0, 0.5)), (9, "<ffff", (0, 0, 0, 0.5)), (10, "<ffff", (0, 0, 0, 0.5)))]
    supervisor_ = [bytes([c]) for c in range(1, 13)]
    commands = [b"\x01\x01", b"\x01\x00", b"\x02", b"\x04", b"\x07"]
    misc = [bytes([c]) + struct.pack("<H", i) for c in (2, 3, 4, 5, 6, 7, 8) for i in (0, 40, 120)]
    misc += [b"\x00flightmode\0althold\0\x08\x00", b"\x00kalman\0initialX\0\x06" + struct.pack("<f", 0.0)]
    mem = [b"\x01", b"\x02\x00", b"\x02\x04"]
    mem_rw = [bytes([m]) + struct.pack("<IB", a, 20) for m in range(5) for a in (0, 100, 4090)]
    mem_w = [bytes([m]) + struct.pack("<I", a) + bytes(8) for m in (2, 3) for a in (0, 200)]
    return {
        "high-level commander": [(8, 0, p) for p in hl],
        "generic setpoints": [(7, 0, p) for p in generic],
        "supervisor": [(9, 0, p) for p in supervisor_] + [(9, 1, p) for p in commands],
        "param misc": [(2, 3, p) for p in misc],
        "memory": [(4, 0, p) for p in mem] + [(4, 1, p) for p in mem_rw] + [(4, 2, p) for p in mem_w],
        "localization and platform": [(6, 1, b"\x03"), (6, 1, b"\x04"), (6, 0, struct.pack("<fff", 1, 2, 3)),
                                      (13, 1, b"\x02"), (13, 0, b"\x01\x01"), (13, 0, b"\x02"), (13, 0, b"\x03\x01")],
    }


def test_every_new_packet_type_mangled_10000_times_never_crashes_the_simulator_or_cflib(sim_link):
    uri = lockstep_uri("empty")
    handler = _Errors()
    logging.getLogger("cflib").addHandler(handler)
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    rng = np.random.default_rng(3)
    try:
        wait_params(scf)
        for group, packets in _good_packets().items():
            for port, channel, data in _mutations_by_packet(rng, packets, 10_000):
                pk = CRTPPacket()
                pk.set_header(port, channel)
                pk.data = data
                scf.cf.send_packet(pk)
            assert "internal error" not in drone.services.bad_packets, group
        wait_until(lambda: drone.outbox.qsize() == 0, 20)
        time.sleep(0.2)
        assert sum(drone.services.bad_packets.values()) > 10_000
    finally:
        scf.close_link()
        logging.getLogger("cflib").removeHandler(handler)
    assert handler.records == [], [r.getMessage() for r in handler.records[:3]]
    sim_link.forget(uri)
    scf = open_link(uri)                                 # a fresh drone flies
    try:
        wait_params(scf)
        _take_off(scf.cf, sim_link.get_drone(uri))
    finally:
        scf.close_link()


def _mutations_by_packet(rng, packets, n):
    payloads = _mutations(rng, [p for _, _, p in packets], n)
    return [(packets[i % len(packets)][0], packets[i % len(packets)][1], payloads[i]) for i in range(n)]
