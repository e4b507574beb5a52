"""The simulator's console holds what it printed before a client connected and sends it to the first
client, as the firmware's CRTP transmit queue does: cflib's console example (examples/console/console.py:
a Crazyflie, `cf.console.receivedChar`, open the link) prints the boot text of a freshly started drone."""
from __future__ import annotations

import threading
import time

from cflib.crazyflie import Crazyflie

from crazy_safegil.course.scene import load_scene
from crazy_safegil.sim import crtp
from crazy_safegil.sim.drone import CONSOLE_HOLD_PACKETS, SimulatedCrazyflie

GREETING = "SYS: Crazyflie 2.1 (simulated)"


def console_example(uri: str, cache: str, *, until: str | None, wait_s: float = 10.0) -> str:
    """cflib's console example: what `receivedChar` delivers, until `until` is in it (or the link is
    fully connected and 0.3 s more went by, when `until` is None), at most `wait_s` seconds."""
    text: list[str] = []
    done = threading.Event()
    cf = Crazyflie(rw_cache=cache)

    def incoming(chunk: str) -> None:
        text.append(chunk)
        if until is not None and until in "".join(text):
            done.set()

    cf.console.receivedChar.add_callback(incoming)
    if until is None:
        cf.fully_connected.add_callback(lambda _uri: done.set())
    cf.open_link(uri)
    try:
        assert done.wait(wait_s), f"{uri}: nothing like {until!r} within {wait_s} s; got {''.join(text)!r}"
        if until is None:
            time.sleep(0.3)
    finally:
        cf.close_link()
    return "".join(text)


def test_the_first_sim_client_gets_the_boot_text_and_the_next_one_does_not(sim_link, tmp_path):
    uri = "sim://w22?seed=4&id=console"
    first = console_example(uri, str(tmp_path), until="seed 4\n")
    assert first.startswith(GREETING), first
    again = console_example(uri, str(tmp_path), until=None)
    assert GREETING not in again, again


def test_the_first_udp_client_gets_the_boot_text(udp_sim, tmp_path):
    text = console_example(udp_sim.uri, str(tmp_path), until="seed 1\n")
    assert text.startswith(GREETING + ", scene w22, seed 1\n"), text


def test_the_hold_is_bounded_like_the_transmit_queue_and_a_reboot_clears_it():
    drone = SimulatedCrazyflie(load_scene("w22"), seed=0, lockstep=True)
    drone.fw.console.extend(f"line {i:03d}\n" for i in range(300))
    drone.advance(0.01)
    assert len(drone.console_held) == CONSOLE_HOLD_PACKETS and drone.console_dropped > 0
    drone.client_connected()
    sent = [drone.outbox.get_nowait() for _ in range(drone.outbox.qsize())]
    assert len(sent) == CONSOLE_HOLD_PACKETS and all(p[0] == crtp.header(crtp.Port.CONSOLE, 0) for p in sent)
    assert sent[-1].endswith(b"<F>\n") and len(sent[-1]) <= crtp.MAX_PAYLOAD + 1
    drone.fw.console.append("printed to the client\n")
    drone.advance(0.01)
    assert drone.outbox.get_nowait()[1:] == b"printed to the client\n"

    drone.client_gone()
    drone.fw.console.append("held for no one\n")
    drone.advance(0.01)
    drone.reset()
    drone.client_connected()
    text = b"".join(drone.outbox.get_nowait()[1:] for _ in range(drone.outbox.qsize())).decode()
    assert text == f"{GREETING}, scene w22, seed 0\n"
