"""A `fly` session as a pilot meets it (issue 32): it never hangs, its episodes are real and their seeds
unique, and each expected failure is one line saying what to do."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from crazy_safegil.teleop import rerun_view

BIN = Path(sys.executable).parent


def test_view_without_display_records_to_file_and_exits(tmp_path):
    # The rerun viewer reachable on PATH, as after `make install`: the old code spawned it and hung.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    episode_s, landing_s, startup_s = 1.0, 5.0, 30.0
    t0 = time.monotonic()
    proc = subprocess.run([str(BIN / "safegil"), "fly", "--uri", "sim://w22?lockstep=1", "--pilot", "scripted",
                           "--episodes", "1", "--timeout", str(episode_s), "--view", "--out", str(tmp_path / "ds")],
                          env=env, capture_output=True, text=True, timeout=episode_s + landing_s + startup_s)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert time.monotonic() - t0 < episode_s + landing_s + startup_s
    assert "episode 0: timeout" in proc.stdout and "dataset:" in proc.stdout
    rrd = next((tmp_path / "ds" / "rerun").glob("*.rrd"))
    assert f"no display: recording to {rrd}, open it with `rerun {rrd}`" in proc.stderr


def test_viewer_listens_on_loopback_only():
    port = 19000 + os.getpid() % 1000
    url, proc = rerun_view.spawn_viewer(port, window=False)   # the same command, a server without a window
    try:
        assert url == f"rerun+http://127.0.0.1:{port}/proxy"
        ss = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True, timeout=10).stdout
        addresses = {line.split()[3].rsplit(":", 1)[0] for line in ss.splitlines()}
        assert addresses == {"127.0.0.1"}, ss
    finally:
        rerun_view.stop_viewer(proc)
