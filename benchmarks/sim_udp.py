"""UDP simulator: cflib connect time and 100 Hz log period jitter (goal p99 <= 2 ms).

Starts `safegil sim --udp PORT` as its own process (as a user would), connects
cflib's stock udp:// driver, and
- times 5 full connects (TOCs from the cache after the first; connect = link open
  until every parameter value has arrived), median;
- logs one 10 ms block (stateEstimate x..vz) for 30 s and reports the arrival
  periods measured on the client: p50, p99 and max of |period - 10 ms|.

Run: .venv/bin/python benchmarks/sim_udp.py [--seconds 30]
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time

import cflib.crtp
import numpy as np

from crazy_safegil.teleop.flight import connect
from crazy_safegil.teleop.telemetry import Telemetry


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "crazy_safegil.cli", "sim", "--scene", "w22",
                               "--udp", str(port)], stdout=subprocess.PIPE, text=True)
    try:
        server.stdout.readline()          # "simulated Crazyflie ... on udp://..." once bound
        cflib.crtp.init_drivers()
        uri = f"udp://127.0.0.1:{port}"
        cache = tempfile.mkdtemp()
        times = []
        for i in range(5):
            t0 = time.perf_counter()
            scf = connect(uri, cache_dir=cache)
            if not scf._params_updated_event.wait(15):
                raise RuntimeError("parameters did not arrive")
            times.append(time.perf_counter() - t0)
            if i < 4:
                scf.close_link()
        print(f"cflib connect over UDP (TOC + all params): first {times[0] * 1000:.0f} ms, "
              f"cached median {np.median(times[1:]) * 1000:.0f} ms")
        tel = Telemetry(scf.cf, with_truth=False)
        arrivals = []
        tel._configs[0].data_received_cb.add_callback(lambda ts, d, c: arrivals.append((time.perf_counter(), ts)))
        tel.start()
        time.sleep(args.seconds)
        tel.stop()
        scf.close_link()
        t = np.array([a[0] for a in arrivals])
        ts = np.array([a[1] for a in arrivals])
        period_ms = np.diff(t) * 1000.0
        jitter = np.abs(period_ms - 10.0)
        print(f"100 Hz log block over {args.seconds:.0f} s: {len(t)} samples "
              f"(expected {int(args.seconds * 100)}), firmware timestamps step "
              f"{np.median(np.diff(ts)):.0f} ms")
        print(f"arrival period: p50 {np.median(period_ms):.2f} ms; |period - 10 ms| "
              f"p50 {np.percentile(jitter, 50):.3f} ms, p99 {np.percentile(jitter, 99):.3f} ms, "
              f"max {jitter.max():.2f} ms (goal p99 <= 2 ms)")
        print(f"machine: {os.cpu_count()} cores")
    finally:
        server.terminate()
        server.wait(5)


if __name__ == "__main__":
    main()
