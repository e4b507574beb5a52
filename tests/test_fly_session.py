"""A `fly` session as a pilot meets it (issue 32): it never hangs, its episodes are real and their seeds
unique, and each expected failure is one line saying what to do."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from crazy_safegil.cli import main
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import store
from crazy_safegil.errors import UserError
from crazy_safegil.teleop import app, flight, pilots, rerun_view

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


def fly_argv(out, *more, uri="sim://w22?lockstep=1"):
    return ["fly", "--uri", uri, "--pilot", "scripted", "--timeout", "0.5", "--out", str(out), *more]


def test_episode_without_frames_is_not_kept_nor_counted(tmp_path, sim_link, monkeypatch, capsys):
    class FirstEmpty(app.TeleopApp):        # the first episode ends before its first frame
        def _open_episode(self):
            super()._open_episode()
            if not getattr(self, "emptied", False):
                self.emptied = True
                self._handle_actions({"land"})

    monkeypatch.setattr(app, "TeleopApp", FirstEmpty)
    assert main(fly_argv(tmp_path / "ds", uri="sim://w22?lockstep=1&id=empty-episode")) == 0
    assert ", 0 steps" not in capsys.readouterr().out
    kept = store.read_episodes(tmp_path / "ds")
    assert [(e["seed"], e["length"] > 0) for e in kept] == [(1, True)]      # seed 0 went with the empty one


def test_append_continues_the_seeds_and_refuses_a_held_one(tmp_path, sim_link, capsys):
    argv = fly_argv(tmp_path / "ds", uri="sim://w22?lockstep=1&id=append-seeds")
    assert main(argv) == 0
    assert main([*argv, "--append"]) == 0
    assert [e["seed"] for e in store.read_episodes(tmp_path / "ds")] == [0, 1]
    capsys.readouterr()
    assert main([*argv, "--append", "--seed", "1"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"safegil fly: error: {tmp_path / 'ds'} already holds an episode of seed 1: leave out --seed to go on "
        "from seed 2, or give --seed 2 or more"]
    assert len(store.read_episodes(tmp_path / "ds")) == 2


def one_line(argv) -> str:
    """Run `safegil ARGV` (a subprocess: cflib's logging too) and return its one line of error."""
    proc = subprocess.run([str(BIN / "safegil"), *argv], capture_output=True, text=True, timeout=60)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    return err[0]


def test_connection_errors_say_what_to_do(tmp_path):
    from cfutil import free_udp_port
    from test_export_flash import crazyradio_present, stm32_image

    port = free_udp_port()
    fly = ["fly", "--scene", "w22", "--pilot", "scripted", "--out", str(tmp_path / "ds"), "--uri"]
    assert one_line([*fly, f"udp://127.0.0.1:{port}"]).endswith(f"start one with `safegil sim --udp {port}`")
    (tmp_path / "cf2.bin").write_bytes(stm32_image())
    assert "cflib reaches the bootloader over a Crazyradio only" in one_line(
        ["flash", str(tmp_path / "cf2.bin"), "--uri", "usb://0"])
    if crazyradio_present():
        pytest.skip("a Crazyradio is plugged in")
    no_radio = one_line([*fly, "radio://0/80/2M/E7E7E7E7E7"])        # what cflib says when none is present
    assert no_radio.endswith(flight.NO_CRAZYRADIO) and "udev" in no_radio
    assert one_line(["flash", str(tmp_path / "cf2.bin"), "--uri", "radio://0/80/2M/E7E7E7E7E7"]).endswith(
        flight.NO_CRAZYRADIO)
    assert "no Crazyflie on usb://0: connect it with a USB cable" in one_line([*fly, "usb://0"])
    assert not (tmp_path / "ds").exists()


def test_keyboard_pilot_without_a_display_is_refused(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(UserError, match="--pilot keyboard reads its keys from a window, and there is no display"):
        pilots.make_pilot("keyboard", load_scene("w22"), 0, None)


# A drone that fails inside a packet's send from the 150th setpoint on (1.5 s into the session,
# airborne): as fwloop's diverging Kalman did in the firmware demo's collection before edead94.
FAILING_DRONE = """
import sys
from crazy_safegil.cli import main
from crazy_safegil.sim.drone import SimulatedCrazyflie
step = SimulatedCrazyflie._advance_locked
sent = [0]
def failing(self, seconds):
    sent[0] += 1
    if sent[0] > 150:
        raise SystemError("the simulated firmware failed")
    step(self, seconds)
SimulatedCrazyflie._advance_locked = failing
sys.exit(main(sys.argv[1:]))
"""


def test_a_drone_failing_inside_a_send_ends_the_session(tmp_path):
    # cflib's Crazyflie.send_packet left its send lock held when the link's send raised: the landing's
    # next setpoint then waited on it for ever, deaf to SIGTERM (the demo's workers hung at 1 % CPU).
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    try:
        proc = subprocess.run([sys.executable, "-c", FAILING_DRONE, *fly_argv(tmp_path / "ds", "--timeout", "5")],
                              env=env, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("fly hung after the drone failed inside a send")
    assert proc.returncode != 0
    assert "the simulated firmware failed" in proc.stderr, proc.stderr[-2000:]
