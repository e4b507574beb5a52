"""What `safegil fly` prints while it flies (issue 32 item 1): one line per event when stdout is not
a terminal (each episode's line when it ends, a crash when it happens, with where), a live status
line on a terminal, and the same summary after Ctrl-C or SIGTERM as after a normal end."""
from __future__ import annotations

import io
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from crazy_safegil.cli import main
from crazy_safegil.course.scene import load_scene
from crazy_safegil.teleop import pilots
from crazy_safegil.teleop.app import FlyConfig
from crazy_safegil.teleop.sticks import Sticks

BIN = Path(sys.executable).parent


def fly_argv(out, *more, uri="sim://w22?lockstep=1"):
    return ["fly", "--uri", uri, "--pilot", "scripted", "--out", str(out), *more]


def event_lines(out: str) -> list[str]:
    """The lines printed as things happened ('  1.23 s  text' -> 'text'), in order."""
    return [m.group(1) for m in re.finditer(r"^ *\d+\.\d\d s  (.*)$", out, re.M)]


def test_each_episode_is_reported_when_it_ends(tmp_path, sim_link, capsys):
    assert main(fly_argv(tmp_path / "ds", "--episodes", "2", "--timeout", "0.5",
                         uri="sim://w22?lockstep=1&id=status-episodes")) == 0
    out = capsys.readouterr().out
    events = event_lines(out)
    first_end = next(i for i, e in enumerate(events) if e.startswith("episode 0: timeout, 50 steps"))
    second_start = events.index("episode 1: started (2 of 2, seed 1)")
    # the pilot is told when its input counts: a button pressed while cflib connected went nowhere
    assert events[0].startswith("ready: connected, telemetry flowing") and "takes off" in events[0]
    assert events.index("take-off (episode 1 of 2)") < events.index("episode 0: started (1 of 2, seed 0)") \
        < first_end < events.index("landing (timeout)") < events.index("landed") < second_start
    assert "battery" not in out                # not a terminal: no status line
    # The summary after the events: the same episode lines, then the loop's.
    summary = [ln for ln in out.splitlines() if ln not in {""} and not re.match(r" *\d+\.\d\d s  ", ln)]
    assert summary[0] == events[first_end] and summary[1].startswith("episode 1: timeout")
    assert summary[2].startswith("loop: ") and summary[3].startswith("dataset: ")


class StraightOn(pilots.ScriptedPilotDevice):
    """Full speed ahead, whatever is there: into the w22 cylinder at (2.9, -0.05) m or the far wall."""

    def poll(self, events, obs):
        return pilots.PilotFrame(Sticks(pitch_deg=12.0))


def test_a_crash_is_reported_when_it_happens_with_where(tmp_path, sim_link, monkeypatch, capsys):
    monkeypatch.setattr(pilots, "make_pilot", lambda kind, scene, seed, mapping, **kw: StraightOn(scene, seed))
    assert main(fly_argv(tmp_path / "ds", "--timeout", "20", uri="sim://w22?lockstep=1&noise=0&id=status-crash")) == 0
    events = event_lines(capsys.readouterr().out)
    crash = next(i for i, e in enumerate(events) if e.startswith("CRASH at"))
    assert events[crash + 1].startswith("episode 0: crashed"), events
    x, y, z = (float(v) for v in re.match(r"CRASH at \((.*)\) m, episode 0$", events[crash]).group(1).split(", "))
    # Beside the cylinder it hit, or at the far wall (x = 5 m), at about flight height.
    assert abs(x - 2.9) < 0.3 or x > 4.8, events[crash]
    assert 0.0 <= z < 1.0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_with_the_summary(tmp_path, sig):
    proc = subprocess.Popen([str(BIN / "safegil"), *fly_argv(tmp_path / "ds", "--episodes", "1000", "--timeout",
                                                             "0.3")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"})
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True)
    reader.start()
    seen, deadline = [], time.monotonic() + 60
    try:
        # Two episodes done (each line printed as it ended), then the signal, mid-session.
        while not any(re.match(r" *\d+\.\d\d s  episode 1: timeout", ln) for ln in seen):
            try:
                seen.append(lines.get(timeout=max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                break
        proc.send_signal(sig)
        rc = proc.wait(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    reader.join(timeout=5)
    while not lines.empty():
        seen.append(lines.get())
    err = proc.stderr.read()
    assert rc == 128 + sig, err[-2000:]
    events = [ln for ln in seen if re.match(r" *\d+\.\d\d s  ", ln)]
    summary = [ln.rstrip("\n") for ln in seen if ln not in events]
    kept = [ln for ln in summary if ln.startswith("episode ")]
    # Every episode of the session in the summary, as printed when each ended.
    ended = [e for e in event_lines("".join(events)) if re.match(r"episode \d+: (?!started)", e)]
    assert len(kept) >= 2 and ended == kept
    assert next(ln for ln in summary if ln.startswith("loop: ")).endswith(tuple("0123456789"))
    assert f"ended early ({sig.name}): {len(kept)} of 1000 episodes flown" in summary
    assert f"stopped by {sig.name}: landed, {len(kept)} episode(s) kept" in err


def status(**kw):
    from crazy_safegil.teleop.app import FlightStatus

    base = dict(state="flying", episode=2, episodes=5, vbat_v=3.951, link_quality=87.0, link_lost=False,
                telemetry_missed=3, height_m=0.503, guided=True, value_m=0.4213, d_deg=3.14, filtered=True)
    return FlightStatus(**{**base, **kw})


def test_status_line_on_a_terminal():
    from rich.console import Console

    from crazy_safegil.teleop import status_line

    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=160)
    console.print(status_line.render(status()))
    console.print(status_line.render(status(state="takeoff", guided=False, link_quality=None, link_lost=True,
                                            filtered=False, vbat_v=float("nan"))))
    raw = buf.getvalue()
    assert "\x1b[" in raw                                   # coloured: a terminal's form
    guided, unguided = re.sub(r"\x1b\[[0-9;]*m", "", raw).splitlines()
    assert guided.split() == ["flying", "episode", "2", "of", "5", "battery", "3.95", "V", "link", "87", "%", "missed",
                              "3", "height", "0.50", "m", "V", "+0.42", "m", "|d|", "3.1", "deg", "filter", "ON"]
    assert unguided.split() == ["take-off", "episode", "2", "of", "5", "battery", "-", "V", "link", "LOST", "missed",
                                "3", "height", "0.50", "m", "unguided", "filter", "off"]
    # Guided but landing: no V, d* nor filter of an earlier flying step; a narrow terminal: still one line.
    narrow = io.StringIO()
    Console(file=narrow, force_terminal=True, width=60).print(status_line.render(status(state="landing"), 60))
    line = re.sub(r"\x1b\[[0-9;]*m", "", narrow.getvalue()).rstrip("\n")
    assert "\n" not in line and len(line) <= 60 and line.startswith("landing   episode 2 of 5"), line
    wide = io.StringIO()
    Console(file=wide, force_terminal=True, width=160).print(status_line.render(status(state="landing")))
    assert re.sub(r"\x1b\[[0-9;]*m", "", wide.getvalue()).split()[-6:] == ["V", "-", "|d|", "-", "filter", "off"]


def test_live_line_over_a_flight(tmp_path, sim_link):
    from rich.console import Console

    from crazy_safegil.teleop import session, status_line

    buf = io.StringIO()
    scene = load_scene("w22")
    display = status_line.FlightDisplay(Console(file=buf, force_terminal=True, width=160))
    with display:
        done = session.fly("sim://w22?lockstep=1&id=status-live", FlyConfig(scene=scene, episode_timeout_s=1.0),
                           pilots.ScriptedPilotDevice(scene), tmp_path / "ds", observer=display)
    assert [e.outcome for e in done.episodes] == ["timeout"]
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", buf.getvalue())
    # The line drawn from the drone's own telemetry while it flew, the events above it.
    assert re.search(r"flying +episode 1 of 1 +battery [34]\.\d\d V +link ok +missed \d+ +height 0\.[3-6]\d m "
                     r"+unguided +filter off", text), text[-1500:]
    assert "episode 0: timeout, 100 steps" in text and "landed" in text


def test_an_episode_without_v_says_nothing_of_v():
    from crazy_safegil.teleop.app import EpisodeSummary
    from crazy_safegil.teleop.status_line import episode_line

    unguided = episode_line(EpisodeSummary(0, "goal", 884, 0.299, float("nan")))
    assert unguided == "episode 0: goal, 884 steps, closest approach 0.299 m"        # was "mean V nan m"
    assert episode_line(EpisodeSummary(1, "crash", 12, 0.0, 0.25)).endswith("mean V 0.250 m")
