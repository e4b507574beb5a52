"""The simulated Crazyflie as unmodified cflib sees it, over sim:// (lockstep) and udp:// (real time)."""
from __future__ import annotations

import json
import logging
import math
import time

import pytest
from cflib.crazyflie.param import ParamTocElement
from cfutil import LogRecorder, open_link, wait_params

from crazy_safegil.sim import dynamics

STATE_VARS = [(f"stateEstimate.{v}", "float") for v in ("x", "y", "z", "vx", "vy", "vz")]
TRUTH_VARS = [("sim.x", "float"), ("sim.y", "float"), ("sim.z", "float"), ("sim.crashed", "uint8_t"),
              ("supervisor.info", "uint16_t")]


def lockstep_uri(scene="w22", seed=0, **extra):
    q = "&".join(f"{k}={v}" for k, v in {"seed": seed, "lockstep": 1, "noise": 0, **extra}.items())
    return f"sim://{scene}?{q}"


def hover(cf, seconds, z=0.5, roll=0.0, pitch=0.0, period_s=0.01, realtime=False):
    """zdistance setpoints at 100 Hz; in lockstep every packet advances the simulator 10 ms."""
    for _ in range(int(round(seconds / period_s))):
        cf.commander.send_zdistance_setpoint(roll, pitch, 0.0, z)
        if realtime:
            time.sleep(period_s)


# ---------------------------------------------------------------------------- connect and TOCs
def test_connect_downloads_tocs_and_reads_params(sim_link, tmp_path):
    uri = lockstep_uri()
    scf = open_link(uri, cache_dir=str(tmp_path))
    try:
        wait_params(scf)
        cf = scf.cf
        assert "stateEstimate" in cf.log.toc.toc and "tofrow" in cf.log.toc.toc
        assert set(cf.log.toc.toc["tofrow"]) == {f"d{i}" for i in range(8)}
        assert cf.log.toc.toc["tofrow"]["d0"].ctype == "uint16_t"
        assert cf.param.get_value("deck.bcFlow2") == "1"
        assert cf.param.get_value("deck.bcMultiranger") == "0"
        assert cf.platform.get_protocol_version() >= 9
    finally:
        scf.close_link()
    # The TOC cache: files keyed by CRC; the second connect asks for no TOC items.
    assert len(list(tmp_path.glob("*.json"))) == 2
    drone = sim_link.get_drone(uri)
    before = drone.services.toc_item_requests
    scf = open_link(uri, cache_dir=str(tmp_path))
    try:
        wait_params(scf)
        assert drone.services.toc_item_requests == before
        assert "stateEstimate" in scf.cf.log.toc.toc
    finally:
        scf.close_link()


def test_param_write_and_read_back(sim_link):
    scf = open_link(lockstep_uri())
    try:
        wait_params(scf)
        cf = scf.cf
        cf.param.set_value("sim.noiseScale", 0.25)
        deadline = time.monotonic() + 5
        while cf.param.get_value("sim.noiseScale") != "0.25" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert float(cf.param.get_value("sim.noiseScale")) == pytest.approx(0.25)
        assert sim_link.get_drone(lockstep_uri()).fw.noise_scale == pytest.approx(0.25)
        elem = cf.param.toc.get_element_by_complete_name("deck.bcFlow2")
        assert elem.access == ParamTocElement.RO_ACCESS
        with pytest.raises(AttributeError):
            cf.param.set_value("deck.bcFlow2", 0)
    finally:
        scf.close_link()


def test_bad_uri_and_unknown_scene_fail_with_one_clear_message(sim_link):
    with pytest.raises(Exception) as info:
        open_link("sim://atlantis?lockstep=1", timeout_s=5)
    assert "unknown scene 'atlantis'" in str(info.value)
    with pytest.raises(Exception) as info:
        open_link("sim://w22?sede=1", timeout_s=5)
    assert "unknown option 'sede'" in str(info.value)


def test_driver_leaves_other_uris_to_cflib(sim_link):
    import cflib.crtp
    from cflib.crtp.exceptions import WrongUriType

    sim_link.register()
    sim_link.register()
    assert cflib.crtp.CLASSES.count(sim_link.SimDriver) == 1
    for uri in ("radio://0/80/2M/E7E7E7E7E7", "udp://127.0.0.1:19850", "usb://0"):
        with pytest.raises(WrongUriType):
            sim_link.SimDriver().connect(uri, None, None)


# ---------------------------------------------------------------------------- log timing
def test_lockstep_log_rate_and_timestamps(sim_link):
    scf = open_link(lockstep_uri())
    try:
        rec = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
        hover(scf.cf, 1.0)
        samples = rec.wait_for(100, timeout_s=10)
        ts = [s[0] for s in samples[:100]]
        assert all(b - a == 10 for a, b in zip(ts, ts[1:]))
    finally:
        scf.close_link()


def test_udp_log_rate_in_real_time(udp_sim):
    scf = open_link(udp_sim.uri)
    try:
        rec = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
        rec.wait_for(1)
        time.sleep(1.0)
        samples = rec.samples
        ts = [s[0] for s in samples]
        assert 80 <= len(samples) <= 120
        assert all(b - a == 10 for a, b in zip(ts, ts[1:]))
    finally:
        scf.close_link()


# ---------------------------------------------------------------------------- flight
def test_take_off_and_hover_with_zdistance(sim_link):
    uri = lockstep_uri()
    scf = open_link(uri)
    try:
        rec = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
        hover(scf.cf, 4.0, z=0.5)
        rec.wait_for(400, timeout_s=10)
        z = sim_link.get_drone(uri).fw.state[0, dynamics.Z]
        assert z == pytest.approx(0.5, abs=0.03)
        assert rec.samples[-1][1]["stateEstimate.z"] == pytest.approx(0.5, abs=0.03)
    finally:
        scf.close_link()


def test_state_estimate_is_the_noisy_estimate_not_the_truth(sim_link):
    """With the sensors' noise on (the default), stateEstimate.* is the flow-deck estimate: z carries
    the down range's noise (3 mm), x/y the flow drift, v the velocity noise; sim.* is the truth."""
    uri = lockstep_uri(seed=3, noise=1)
    scf = open_link(uri)
    try:
        est = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
        true = LogRecorder(scf.cf, "truth", [("sim.x", "float"), ("sim.y", "float"), ("sim.z", "float"),
                                             ("sim.vx", "float"), ("sim.vy", "float")], period_ms=10)
        hover(scf.cf, 5.0, z=0.5)
        est.wait_for(500, timeout_s=10)
        true.wait_for(500, timeout_s=10)
    finally:
        scf.close_link()
    truth = {ts: d for ts, d, _ in true.samples}
    pairs = [(d, truth[ts]) for ts, d, _ in est.samples if ts in truth and ts >= est.samples[0][0] + 3000]
    assert len(pairs) >= 150
    dz = [e["stateEstimate.z"] - t["sim.z"] for e, t in pairs]
    dvx = [e["stateEstimate.vx"] - t["sim.vx"] for e, t in pairs]
    mean_dz = sum(dz) / len(dz)
    std_dz = math.sqrt(sum((v - mean_dz) ** 2 for v in dz) / len(dz))
    assert 0.002 < std_dz < 0.005 and abs(mean_dz) < 0.001          # SensorNoise: 3 mm on z
    assert 0.01 < math.sqrt(sum(v * v for v in dvx) / len(dvx)) < 0.03  # 2 cm/s on velocity
    assert any(e["stateEstimate.x"] != t["sim.x"] for e, t in pairs)   # the flow deck drifts


@pytest.mark.parametrize("kind", ["zdistance", "rpyt"])
def test_roll_pitch_sign_conventions(sim_link, kind):
    """cflib user pitch > 0 moves +x; roll > 0 moves -y; zdistance takes the negated pitch."""
    uri = lockstep_uri("empty")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    cf = scf.cf
    try:
        hover(cf, 2.0, z=0.5)
        x0, y0 = drone.fw.state[0, dynamics.X], drone.fw.state[0, dynamics.Y]
        if kind == "zdistance":
            hover(cf, 0.5, z=0.5, roll=5.0, pitch=-5.0)
        else:
            thrust = int(drone.fw.thrust_pwm)
            cf.commander.send_setpoint(0, 0, 0, 0)            # unlock thrust
            for _ in range(50):
                cf.commander.send_setpoint(5.0, 5.0, 0, thrust)
        dx = drone.fw.state[0, dynamics.X] - x0
        dy = drone.fw.state[0, dynamics.Y] - y0
        assert dx > 0.05 and dy < -0.05
        assert drone.fw.state[0, dynamics.PITCH] > 0 and drone.fw.state[0, dynamics.ROLL] > 0
    finally:
        scf.close_link()


def test_rpyt_thrust_is_locked_until_a_zero_thrust_setpoint(sim_link):
    uri = lockstep_uri("empty")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    try:
        for _ in range(100):
            scf.cf.commander.send_setpoint(0, 0, 0, 50000)
        assert drone.fw.state[0, dynamics.Z] == 0.0 and drone.fw.thrust_pwm == 0
        scf.cf.commander.send_setpoint(0, 0, 0, 0)
        for _ in range(100):
            scf.cf.commander.send_setpoint(0, 0, 0, 50000)
        assert drone.fw.state[0, dynamics.Z] > 0.2
    finally:
        scf.close_link()


def test_watchdog_levels_out_then_stops_and_locks(sim_link):
    uri = lockstep_uri("empty")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    try:
        hover(scf.cf, 2.0, z=0.8)
        hover(scf.cf, 0.3, z=0.8, roll=4.0)
        assert drone.fw.state[0, dynamics.ROLL] > math.radians(3)
        drone.advance(0.45)          # no setpoint for 0.45 s: still obeying the last one
        assert drone.fw.state[0, dynamics.ROLL] > math.radians(3)
        drone.advance(0.4)           # 0.85 s: levelled out, still flying
        assert abs(drone.fw.state[0, dynamics.ROLL]) < math.radians(1)
        assert drone.fw.state[0, dynamics.Z] > 0.6 and drone.fw.thrust_pwm > 0
        drone.advance(1.3)           # 2.15 s: motors stopped, supervisor locked
        assert drone.fw.thrust_pwm == 0 and drone.fw.supervisor_locked
        hover(scf.cf, 1.0, z=0.8)    # ignored until reboot
        assert drone.fw.thrust_pwm == 0
        scf.cf.param.set_value("sim.reset", 1)
        deadline = time.monotonic() + 5
        while drone.fw.supervisor_locked and time.monotonic() < deadline:
            time.sleep(0.01)
        hover(scf.cf, 2.0, z=0.5)
        assert drone.fw.state[0, dynamics.Z] == pytest.approx(0.5, abs=0.05)
    finally:
        scf.close_link()


def test_notify_setpoint_stop_hands_over_to_the_high_level_commander(sim_link):
    uri = lockstep_uri("empty")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    try:
        hover(scf.cf, 2.0, z=0.8)
        scf.cf.commander.send_stop_setpoint()
        scf.cf.commander.send_notify_setpoint_stop()
        drone.advance(0.05)          # the idle planner sends the null setpoint: motors off
        assert drone.fw.thrust_pwm == 0
        drone.advance(5.0)           # fresh setpoints from the planner: no watchdog lock
        assert not drone.fw.supervisor_locked and drone.fw.state[0, dynamics.Z] == 0.0
        hover(scf.cf, 2.0, z=0.5)    # low-level setpoints take over again
        assert drone.fw.state[0, dynamics.Z] == pytest.approx(0.5, abs=0.05)
    finally:
        scf.close_link()


def test_flying_into_a_cylinder_crashes_until_reset(sim_link):
    uri = lockstep_uri("w22")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    cyl = drone.scene.cylinders[0]
    try:
        rec = LogRecorder(scf.cf, "truth", TRUTH_VARS, period_ms=10)
        hover(scf.cf, 2.0, z=0.5)
        for _ in range(600):
            y = drone.fw.state[0, dynamics.Y]
            # Aim at the first cylinder: pitch forward, roll towards its y (+y needs negative roll).
            roll = max(-10.0, min(10.0, -20.0 * (cyl.y_m - y)))
            scf.cf.commander.send_zdistance_setpoint(roll, -8.0, 0, 0.5)
            if drone.fw.crashed:
                break
        assert drone.fw.crashed and drone.fw.crash_code == 1
        hover(scf.cf, 1.0)            # knocked down: it falls, and setpoints do not lift it
        rec.wait_for(1)               # cflib may still be delivering the connection's parameter answers
        deadline = time.monotonic() + 5
        while not rec.samples[-1][1]["supervisor.info"] & (1 << 7) and time.monotonic() < deadline:
            time.sleep(0.01)
        last = rec.samples[-1][1]
        assert last["sim.crashed"] == 1 and last["supervisor.info"] & (1 << 7) and last["sim.z"] == 0.0
        scf.cf.param.set_value("sim.reset", 1)
        deadline = time.monotonic() + 5
        while drone.fw.crashed and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not drone.fw.crashed and drone.fw.state[0, dynamics.X] < 0.5
    finally:
        scf.close_link()


# ---------------------------------------------------------------------------- ToF row
def test_tof_row_against_hand_computed_geometry(sim_link, tmp_path):
    scene = {
        "name": "tof-check", "description": "one cylinder straight ahead",
        "arena_lo_m": [-1.0, -3.0], "arena_hi_m": [6.0, 3.0], "ceiling_m": 2.0, "flight_height_m": 0.5,
        "start_lo_m": [0.0, 0.0], "start_hi_m": [0.0, 0.0], "goal_lo_m": [4.0, -1.0], "goal_hi_m": [5.0, 1.0],
        "cylinders": [{"x_m": 1.0, "y_m": 0.0, "radius_m": 0.2}, {"x_m": 2.0, "y_m": 2.0, "radius_m": 0.2}],
    }
    path = tmp_path / "tof.json"
    path.write_text(json.dumps(scene))
    uri = f"sim://{path}?lockstep=1&noise=0"
    scf = open_link(uri)
    try:
        rec = LogRecorder(scf.cf, "tof", [(f"tofrow.d{i}", "uint16_t") for i in range(8)], period_ms=100)
        sim_link.get_drone(uri).advance(0.3)
        # On the floor the frame's row 4 (0 to -5.6 deg) sees the floor at once: every zone is short.
        assert max(rec.wait_for(1)[-1][1][f"tofrow.d{i}"] for i in range(8)) < 100
        hover(scf.cf, 2.5, z=0.5)        # at 0.5 m the floor is 5.1 m away along row 4: out of range
        n = len(rec.samples)
        row = [rec.wait_for(n + 1)[-1][1][f"tofrow.d{i}"] for i in range(8)]
        # Facing +x from the origin: the two middle zones see the cylinder's front at 1.0 - 0.2 m.
        assert row[3] == pytest.approx(800, abs=5) and row[4] == pytest.approx(800, abs=5)
        # The outermost zones (+-22.5 deg) miss it (it subtends +-11.5 deg) and reach no wall within 4 m.
        assert row[0] == 4000 and row[7] == 4000
    finally:
        scf.close_link()


# ---------------------------------------------------------------------------- both transports fly
def test_udp_takeoff_hover_and_reconnect(udp_sim):
    for attempt in range(2):         # the server takes repeated connects without a restart
        scf = open_link(udp_sim.uri)
        try:
            wait_params(scf)
            rec = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
            hover(scf.cf, 3.0, z=0.5, realtime=True)
            assert rec.latest()["stateEstimate.z"] == pytest.approx(0.5, abs=0.08)
            scf.cf.commander.send_stop_setpoint()
        finally:
            scf.close_link()
        udp_sim.drone.reset()
    assert udp_sim.peers_seen == 2


def test_udp_client_keeps_its_link_against_a_flooding_sender(udp_sim):
    """Issue 30: 600 one-byte datagrams at 200 Hz from another local socket, during a real-time
    hover, switched the peer 639 times and lost the pilot's link. Now the client keeps it: the
    flooder gets no telemetry and moves nothing, and the client's own malformed datagrams are
    ignored as bad packets."""
    import socket
    import threading

    scf = open_link(udp_sim.uri)
    flood_done = threading.Event()
    try:
        wait_params(scf)
        rec = LogRecorder(scf.cf, "state", STATE_VARS, period_ms=10)
        hover(scf.cf, 1.5, z=0.5, realtime=True)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as flooder:
            flooder.bind(("127.0.0.1", 0))
            flooder.settimeout(0.001)

            def flood():
                try:
                    for i in range(600):          # bounded: 3 s at 200 Hz
                        flooder.sendto(bytes([i % 0xFF]), udp_sim.address)    # never the 0xFF scan probe
                        time.sleep(0.005)
                finally:
                    flood_done.set()

            sender = threading.Thread(target=flood, name="flooder", daemon=True)
            n_before = len(rec.samples)
            sender.start()
            deadline = time.monotonic() + 10.0
            while not flood_done.is_set() and time.monotonic() < deadline:
                hover(scf.cf, 0.1, z=0.5, realtime=True)
            sender.join(timeout=5.0)
            assert flood_done.is_set(), "the flood did not finish"
            stolen = 0
            try:
                while True:
                    flooder.recv(64)
                    stolen += 1
            except (socket.timeout, BlockingIOError, ConnectionRefusedError):
                pass
        arrivals = [s[2] for s in rec.samples[n_before:]]
        assert udp_sim.peers_seen == 1, f"{udp_sim.peers_seen} peer switches"
        assert stolen == 0, f"the flooder received {stolen} datagrams"
        assert len(arrivals) > 100 and max(b - a for a, b in zip(arrivals, arrivals[1:])) < 0.5
        assert rec.latest()["stateEstimate.z"] == pytest.approx(0.5, abs=0.08)
        # Malformed one-byte datagrams from the client itself: bad packets, nothing more. (0xFD, the
        # link source request, is well formed with any payload: cflib answers its reply with a new
        # connection setup, as with a real Crazyflie.)
        for h in (0x0C, 0x2C, 0x2D, 0x30, 0x3C, 0x4C, 0x5C, 0x5D, 0x7C, 0x8C, 0x9C, 0xDC, 0xFC):
            scf.cf.link.socket.send(bytes([h]))
        n = len(rec.samples)
        hover(scf.cf, 0.5, z=0.5, realtime=True)
        assert rec.wait_for(n + 20)[-1][1]["stateEstimate.z"] == pytest.approx(0.5, abs=0.08)
        assert "internal error" not in udp_sim.drone.services.bad_packets
        assert not udp_sim.drone.fw.crashed and udp_sim.drone.fw.is_flying
        assert udp_sim.peers_seen == 1
        scf.cf.commander.send_stop_setpoint()
    finally:
        flood_done.set()
        scf.close_link()


def test_udp_link_passes_to_the_next_sender_once_the_client_is_silent(caplog):
    """The second sender's packets wait (one warning) and are replayed in order when the client
    has been silent for the link timeout: a connect begun meanwhile completes without resends."""
    import socket
    import struct

    from cfutil import free_udp_port

    from crazy_safegil.course.scene import load_scene
    from crazy_safegil.sim.drone import SimulatedCrazyflie
    from crazy_safegil.sim.udp import UdpServer

    def echo(i):            # the link echo cflib's latency ping uses (<Bd): answered to the client
        return bytes([0xFC]) + struct.pack("<Bd", i, 0.0)

    def replies(s):
        got = []
        try:
            while True:
                got.append(s.recv(64))
        except socket.timeout:
            return [r for r in got if r[0] == 0xFC]       # the echoes, not the console or log

    drone = SimulatedCrazyflie(load_scene("w22"), seed=1, noise_scale=0.0)
    server = UdpServer(drone, "127.0.0.1", free_udp_port(), link_timeout_s=0.3).start()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        try:
            for s in (a, b):
                s.bind(("127.0.0.1", 0))
                s.settimeout(0.1)
            a.sendto(echo(1), server.address)
            assert replies(a) == [echo(1)]
            with caplog.at_level(logging.WARNING, logger="crazy_safegil.sim.udp"):
                for i in range(5):
                    b.sendto(echo(10 + i), server.address)
                    a.sendto(echo(2 + i), server.address)       # the client is still talking
                assert replies(b) == []
                assert len(replies(a)) == 5
            held_back = [r for r in caplog.records if "held back" in r.getMessage()]
            assert len(held_back) == 1 and server.peers_seen == 1
            for i in range(8):          # the client talks on past the link timeout: b's 5 go stale
                a.sendto(echo(40 + i), server.address)
                time.sleep(0.05)
            assert len(replies(a)) == 8
            b.sendto(echo(20), server.address)
            # a falls silent: 0.3 s later b's fresh waiting packet is replayed to it.
            b.settimeout(1.0)
            assert b.recv(64) == echo(20)
            assert server.peers_seen == 2 and server.foreign_dropped == 5   # the older ones, stale
            a.sendto(echo(30), server.address)
            assert replies(a) == []
        finally:
            server.stop()


def test_udp_scan_finds_the_server(udp_sim, monkeypatch):
    import cflib.crtp.udpdriver as udpdriver
    from cflib.crtp.udpdriver import UdpDriver
    monkeypatch.setattr(udpdriver, "_BASE_PORT", udp_sim.address[1])
    monkeypatch.setattr(udpdriver, "_NR_OF_PORTS_TO_SCAN", 1)
    assert [udp_sim.uri, ""] in UdpDriver().scan_interface()


# ---------------------------------------------------------------------------- bad input
class _ErrorCounter(logging.Handler):
    def __init__(self):
        super().__init__(level=logging.ERROR)
        self.records = []

    def emit(self, record):
        self.records.append(record)


def _random_packets(rng, n):
    """Random, truncated, oversized-by-field and unknown packets, biased to the ports that parse."""
    ports = [0, 2, 3, 4, 5, 7, 8, 9, 13, 15, 1, 6, 10, 11, 12, 14]
    out = []
    for i in range(n):
        port = ports[rng.integers(len(ports))] if rng.random() < 0.9 else int(rng.integers(16))
        channel = int(rng.integers(4))
        size = int(rng.integers(0, 31))
        data = bytes(rng.integers(0, 256, size, dtype="uint8"))
        if port == 5 and channel == 1 and rng.random() < 0.5:
            data = bytes([int(rng.integers(0, 9))]) + data[1:]       # real log command codes
        if port == 2 and channel == 2 and rng.random() < 0.3:
            data = bytes([0, 0x08]) + data[2:]                       # writes to sim.* params
        out.append((port, channel, data))
    return out


def test_random_packets_never_crash_the_simulator_or_cflib(sim_link):
    import numpy as np
    from cflib.crtp.crtpstack import CRTPPacket

    handler = _ErrorCounter()
    logging.getLogger("cflib").addHandler(handler)
    uri = lockstep_uri("w22")
    scf = open_link(uri)
    drone = sim_link.get_drone(uri)
    try:
        wait_params(scf)
        rng = np.random.default_rng(7)
        n = 10_000
        for port, channel, data in _random_packets(rng, n):
            pk = CRTPPacket()
            pk.set_header(port, channel)
            pk.data = data
            scf.cf.send_packet(pk)
        deadline = time.monotonic() + 10
        while drone.outbox.qsize() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sum(drone.services.bad_packets.values()) > 1000
        assert "internal error" not in drone.services.bad_packets
        # Still a working drone: a fresh connection flies.
    finally:
        scf.close_link()
        logging.getLogger("cflib").removeHandler(handler)
    assert handler.records == []
    sim_link.forget(uri)
    scf = open_link(uri)
    try:
        hover(scf.cf, 3.0)
        assert sim_link.get_drone(uri).fw.state[0, dynamics.Z] == pytest.approx(0.5, abs=0.05)
    finally:
        scf.close_link()


def test_random_datagrams_never_crash_the_udp_server(udp_sim):
    import socket

    import numpy as np

    rng = np.random.default_rng(11)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.001)
        for port, channel, data in _random_packets(rng, 10_000):
            raw = bytes([(port << 4) | 0x0C | channel]) + data
            if rng.random() < 0.05:
                raw = bytes(rng.integers(0, 256, int(rng.integers(32, 100)), dtype="uint8"))   # oversized
            elif rng.random() < 0.02:
                raw = b""
            s.sendto(raw, udp_sim.address)
        time.sleep(0.3)
    assert sum(udp_sim.drone.services.bad_packets.values()) + udp_sim.bad_datagrams > 1000
    assert "internal error" not in udp_sim.drone.services.bad_packets
    udp_sim.drone.reset()
    scf = open_link(udp_sim.uri)
    try:
        wait_params(scf)
        assert scf.cf.param.get_value("deck.bcFlow2") == "1"
    finally:
        scf.close_link()


def test_udp_synclogger_and_param_write(udp_sim):
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncLogger import SyncLogger

    scf = open_link(udp_sim.uri)
    try:
        wait_params(scf)
        conf = LogConfig(name="tof", period_in_ms=10)
        for i in range(8):
            conf.add_variable(f"tofrow.d{i}", "uint16_t")
        stamps = []
        with SyncLogger(scf, conf) as logger:      # real time: samples keep coming
            for ts, data, _ in logger:
                stamps.append(ts)
                # On the floor the lower middle row of the frame sees the floor: short, but in range.
                assert all(0 <= data[f"tofrow.d{i}"] <= 4000 for i in range(8))
                if len(stamps) == 20:
                    break
        assert all(b - a == 10 for a, b in zip(stamps, stamps[1:]))
        scf.cf.param.set_value("sim.autoResetS", 1.5)
        deadline = time.monotonic() + 5
        while udp_sim.drone.fw.config.auto_reset_s != 1.5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert udp_sim.drone.fw.config.auto_reset_s == 1.5
    finally:
        scf.close_link()


def test_onboard_app_takes_over_and_fails_safe_on_nan(sim_link):
    from crazy_safegil.sim.onboard import OnboardApp

    class Forward(OnboardApp):
        def __init__(self):
            self.out = (0.0, -5.0, 0.5)          # wire pitch -5 deg = user pitch +5: forward
            self.seen = []

        def step(self, inputs):
            self.seen.append(inputs)
            return self.out

    uri = lockstep_uri("empty")
    drone = sim_link.get_drone(uri)
    app = Forward()
    drone.fw.set_app(app)
    drone.advance(2.0)
    assert drone.fw.state[0, dynamics.X] > drone.fw.scene.start_hi_m[0] + 0.3
    assert len(app.seen) == 200 and app.seen[-1].tof_mm.shape == (1, 8) and app.seen[-1].state.shape == (1, 9)
    app.out = (float("nan"), 0.0, 0.5)
    drone.advance(1.0)
    assert drone.fw.commanded_attitude_rad[:2] == (0.0, 0.0)            # the fail-safe: level
    assert abs(drone.fw.state[0, dynamics.PITCH]) < math.radians(0.5)   # levelled, hovering
    assert drone.fw.state[0, dynamics.Z] == pytest.approx(0.5, abs=0.1)
