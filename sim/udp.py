"""The simulated Crazyflie served over UDP: one CRTP packet per datagram.

This is the wire protocol of cflib's own `udp://HOST:PORT` driver, so
unmodified cflib scripts and the Crazyflie PC client fly it. The server runs
in real time and takes any number of connects and disconnects, one client at a
time: the first sender of a CRTP packet owns the link, and datagrams from any
other address wait (a few, briefly) or are dropped until the client has gone:
silent for the link timeout, or closed (cflib's closing zero setpoint with
nothing after it for HOLD_S). The waiting packets of the next client are then
replayed, so a connect that began during the wait completes (cflib's UDP driver
never resends). cflib opens a fresh socket per connect and begins with a log
reset, so old log blocks never reach a new client; the console text printed while no client had the
link (the boot greeting) goes to the next one. The scan probe, a lone 0xFF
byte, is answered to any sender so that `cflib.crtp.scan_interfaces()` lists
the server.
"""
from __future__ import annotations

import logging
import socket
import threading
import time
from collections import deque

from crazy_safegil.sim.crtp import Port, header, is_zero_rpyt
from crazy_safegil.sim.drone import RealTimeClock, SimulatedCrazyflie

log = logging.getLogger(__name__)

MAX_DATAGRAM = 31
HOLD_S = 0.25                 # how long cflib's closing zero setpoint waits for a sign of life
# The firmware's radio link counts as connected while packets came within the last second
# (crazyflie-firmware radiolink.c, RADIO_ACTIVITY_TIMEOUT_MS).
LINK_TIMEOUT_S = 1.0
WAITING_MAX = 64              # packets of other senders kept for when the client goes
_LINK_SOURCE_HEADER = header(Port.LINK, 1)


class UdpServer:
    def __init__(self, drone: SimulatedCrazyflie, host: str = "127.0.0.1", port: int = 19850,
                 link_timeout_s: float = LINK_TIMEOUT_S):
        if drone.lockstep:
            raise ValueError("the UDP server runs in real time; make the drone with lockstep=False")
        if not 0.0 < link_timeout_s <= 60.0:
            raise ValueError(f"link_timeout_s {link_timeout_s} is not in (0, 60] s")
        self.drone = drone
        self.link_timeout_s = link_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)    # also the period of the silence check when nothing arrives
        self.address = self.sock.getsockname()
        self.peer: tuple[str, int] | None = None
        self._peer_heard_s = 0.0      # time.monotonic() of the client's latest packet
        self.bad_datagrams = 0
        self.peers_seen = 0
        self.dropped_on_close = 0
        self.foreign_dropped = 0      # datagrams of other senders never delivered
        self._foreign_logged = False
        self._waiting: deque[tuple[float, tuple[str, int], bytes]] = deque()
        self._held: tuple[bytes, float] | None = None   # crtp.is_zero_rpyt: held until the link shows life
        self._closed = False          # the held closing setpoint expired: the client closed its link
        self._stop = threading.Event()
        self._clock = RealTimeClock(drone)
        self._thread = threading.Thread(target=self._rx, name="sim-udp-rx", daemon=True)
        drone.sink = self._to_peer

    @property
    def uri(self) -> str:
        return f"udp://{self.address[0]}:{self.address[1]}"

    def start(self) -> "UdpServer":
        self._clock.start()
        self._thread.start()
        log.info("simulated Crazyflie on %s (scene %s)", self.uri, self.drone.scene.name)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._clock.stop()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except socket.timeout:
                self._check_client(time.monotonic())
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            now = time.monotonic()
            self._check_client(now)
            if not data or len(data) > MAX_DATAGRAM:
                self.bad_datagrams += 1
                continue
            if data == b"\xff":
                # Scan probe: answer this sender only; it does not become the client.
                self._sendto(b"\xff", addr)
                continue
            if self.peer is None:
                self._new_client(addr)
            if addr == self.peer:
                self._peer_heard_s = now
                self._deliver(data)
            else:
                self._wait(now, addr, data)

    def _check_client(self, now: float) -> None:
        """Frees the link of a client that has gone, and hands it to the next one waiting."""
        self._expire_held()
        if self.peer is None or (now - self._peer_heard_s <= self.link_timeout_s and not self._closed):
            return
        log.info("client %s:%d gone (%s)", *self.peer, "closed" if self._closed else
                 f"silent for {self.link_timeout_s:g} s")
        self.peer, self._closed = None, False
        self.drone.client_gone()
        # The first sender still waiting becomes the client, with its packets in their order.
        fresh = [w for w in self._waiting if now - w[0] <= self.link_timeout_s]
        mine = [w for w in fresh if w[1] == fresh[0][1]] if fresh else []
        self.foreign_dropped += len(self._waiting) - len(mine)
        self._waiting.clear()
        if mine:
            self._new_client(mine[0][1])
            for t, _, data in mine:
                self._peer_heard_s = t
                self._deliver(data)

    def _new_client(self, addr) -> None:
        self.peer = addr
        self.peers_seen += 1
        self._foreign_logged = False
        log.info("client %s:%d", *addr)
        # The console text held since boot (or since the last client) goes out before the first reply.
        self.drone.client_connected()

    def _wait(self, now: float, addr, data: bytes) -> None:
        # Another sender while the link is held (a second cflib client connecting, or any local
        # process): its packets reach the drone only if the client goes within the link timeout.
        if not self._foreign_logged:
            self._foreign_logged = True
            log.warning("datagrams from %s:%d held back: %s:%d has the link until it is silent for %g s",
                        *addr, *self.peer, self.link_timeout_s)
        if len(self._waiting) >= WAITING_MAX:
            self._waiting.popleft()
            self.foreign_dropped += 1
        self._waiting.append((now, addr, data))

    def _deliver(self, data: bytes) -> None:
        """One packet of the client, to the drone (cflib's closing zero setpoint held first)."""
        if self._held is not None:
            # A link source request opens a new link: the old one closed with the packet held.
            if data[0] != _LINK_SOURCE_HEADER:
                self.drone.receive(self._held[0])
            else:
                self.dropped_on_close += 1
            self._held = None
        if is_zero_rpyt(data):
            self._held = (data, time.monotonic())
        else:
            self.drone.receive(data)

    def _expire_held(self) -> None:
        # A client that closed right after its last zero RPYT setpoint (cflib's close_link) sends
        # nothing more; a live cflib client pings every 0.1 s. Past that, the packet is dropped.
        if self._held is not None and time.monotonic() - self._held[1] > HOLD_S:
            self._held = None
            self.dropped_on_close += 1
            self._closed = True

    def _to_peer(self, raw: bytes) -> None:
        if self.peer is not None:
            self._sendto(raw, self.peer)

    def _sendto(self, raw: bytes, addr) -> None:
        try:
            self.sock.sendto(raw, addr)
        except OSError as exc:
            # A vanished client (ICMP port unreachable) is normal between connects.
            log.debug("send to %s failed: %s", addr, exc)
