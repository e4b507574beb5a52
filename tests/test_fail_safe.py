"""Issue 14: no command deletes data it did not make, one writer per dataset, corrupt data refused early."""
from __future__ import annotations

import subprocess
import sys

import pytest
from test_dataset import frame, record
from test_teleop import pad  # noqa: F401 - the virtual gamepad fixture

from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset import store
from crazy_safegil.dataset.check import validate
from crazy_safegil.dataset.lock import FolderBusy
from crazy_safegil.dataset.store import DatasetError, DatasetWriter
from crazy_safegil.errors import UserError


def snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_guidance_build_never_replaces_a_folder_it_did_not_make(tmp_path):
    # Item 1: --out pointing at a recorded dataset (or any other folder) is refused before any work.
    from crazy_safegil.guidance import build

    data = tmp_path / "data"
    record(data, episodes=1, frames=5)
    before = snapshot(data)
    with pytest.raises(UserError, match="holds a dataset; it is never replaced"):
        build.build(load_scene("w22"), data)
    assert snapshot(data) == before and validate(data) == []
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "guidance.json").write_text("{}")            # the user's own file, of the same name
    with pytest.raises(UserError, match="not something this command made"):
        build.build(load_scene("w22"), mine)
    assert (mine / "guidance.json").read_text() == "{}"
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file"):
        build.build(load_scene("w22"), tmp_path / "file")


def test_train_never_writes_over_its_own_data(tmp_path):
    # Item 10: --overwrite onto the input dataset (or a folder around it) is refused; so is
    # --overwrite onto a folder that is not a training run.
    from crazy_safegil.train.policy import TrainConfig, train_run

    data = tmp_path / "runs" / "data"
    record(data, episodes=2, frames=20)
    before = snapshot(data)
    for out in (data, tmp_path / "runs"):
        with pytest.raises(UserError, match="overlaps the input dataset"):
            train_run([data], out, TrainConfig(steps=2), overwrite=True)
    other = tmp_path / "other"
    record(other, episodes=1, frames=5)
    with pytest.raises(UserError, match="holds a dataset; it is never replaced"):
        train_run([data], other, TrainConfig(steps=2), overwrite=True)
    assert snapshot(data) == before


def test_one_writer_per_dataset_folder(tmp_path):
    # Item 5: a second writer (a second `fly --append`, in this process or another) is refused
    # with one line before it records anything, and the first one's episodes are all kept.
    root = tmp_path / "ds"
    record(root, episodes=1, frames=5)
    first = DatasetWriter(root, append=True)
    with pytest.raises(FolderBusy, match="being written by process"):
        DatasetWriter(root, append=True)
    with pytest.raises(FolderBusy, match="being written by process"):
        store.recover(root)                              # its journal is live: hands off
    holder = subprocess.run([sys.executable, "-c", (
        "import sys; from crazy_safegil.dataset.store import DatasetWriter\n"
        "try:\n    DatasetWriter(sys.argv[1], append=True)\n"
        "except Exception as e:\n    print(type(e).__name__, e)\n"), str(root)], capture_output=True, text=True,
        timeout=60)
    assert "FolderBusy" in holder.stdout and "being written" in holder.stdout
    first.begin_episode("w22", "scripted", 1, True, 0.3)
    first.add_frame(**frame(0))
    first.end_episode("goal")
    first.close()
    assert store.read_info(root)["total_episodes"] == 2 and validate(root) == []
    record(root, episodes=1, frames=5, append=True)      # released at close
    assert store.read_info(root)["total_episodes"] == 3


def test_append_refuses_a_corrupt_dataset_before_recording(tmp_path):
    # Item 8: --append into a dataset that fails its check is refused at once (before a drone
    # is flown), not after the first episode.
    root = tmp_path / "ds"
    record(root, episodes=2, frames=5)
    (root / store.DATA_PATH.format(chunk_index=0, file_index=1)).unlink()
    with pytest.raises(DatasetError, match="fails its check"):
        DatasetWriter(root, append=True)


def scene_dict(**change):
    d = load_scene("w22").to_dict()
    d.update(change)
    return d


def test_a_scene_the_pilot_cannot_fly_is_refused_at_load(tmp_path):
    # Item 3: a start inside (or touching) an obstacle, an arena of +-1e6 m, a goal walled off.
    from crazy_safegil.course.scene import Scene, SceneError
    from crazy_safegil.teleop.scripted import ScriptedPilot

    with pytest.raises(SceneError, match="start box .* of 'cylinders\\[0\\]'"):
        Scene.from_dict(scene_dict(cylinders=[{"x_m": 0.0, "y_m": 0.0, "radius_m": 0.2}]))
    with pytest.raises(SceneError, match="larger than 50 m"):
        Scene.from_dict(scene_dict(arena_lo_m=[-1e6, -1e6], arena_hi_m=[1e6, 1e6]))
    with pytest.raises(SceneError, match="plain name"):        # item 7: a name is never a path
        Scene.from_dict(scene_dict(name="../../.."))
    with pytest.raises(SceneError, match="arena wall"):
        Scene.from_dict(scene_dict(start_lo_m=[-0.5, -0.3]))
    wall = [{"x_m": 2.0, "y_m": -1.5 + 0.25 * k, "radius_m": 0.2} for k in range(13)]
    with pytest.raises(UserError, match="no route from the start"):
        ScriptedPilot(Scene.from_dict(scene_dict(cylinders=wall)))


def test_a_drone_that_crashes_on_every_takeoff_ends_the_session(sim_link, tmp_path):
    # Item 3, the app's side: however the start came to be blocked (a drone put down inside an
    # obstacle), the scripted pilot's session stops relaunching it after 3 crashed take-offs.
    from dataclasses import replace

    from crazy_safegil.course.scene import Cylinder
    from crazy_safegil.sim.drone import SimulatedCrazyflie
    from crazy_safegil.teleop.app import FlyConfig, TeleopApp
    from crazy_safegil.teleop.flight import connect
    from crazy_safegil.teleop.pilots import ScriptedPilotDevice

    w22 = load_scene("w22")
    blocked = replace(w22, cylinders=(Cylinder(0.0, 0.0, 0.3),))     # not through the loader
    uri = "sim://w22?lockstep=1&id=blocked-start"
    sim_link._drones[uri] = (SimulatedCrazyflie(blocked, lockstep=True), None)
    writer = DatasetWriter(tmp_path / "ds")
    scf = connect(uri, cache_dir=None)
    try:
        app = TeleopApp(scf.cf, FlyConfig(scene=w22, episodes=5), ScriptedPilotDevice(w22), writer, lockstep=True)
        with pytest.raises(UserError, match="3 take-offs in a row crashed"):
            app.run()
    finally:
        writer.close()
        scf.close_link()


DOCUMENTED_CAP_DEG = 25.0      # docs/teleop.md, README: the app never commands more roll or pitch


def test_the_roll_pitch_cap_holds_at_full_stick_with_guidance_and_filter(sim_link, tmp_path, coarse_guidance,
                                                                        pad):  # noqa: F811 - the fixture
    # Item 6: full stick deflection of a pad mapped beyond the cap (45 deg), guidance pushing on
    # top, the filter taking over with its safe control: nothing past 25 deg, neither in the
    # dataset nor at the simulated firmware's attitude setpoint, with the app's defaults.
    import math

    import numpy as np
    from test_teleop import PLUG, Timeline, press, release, stick

    from crazy_safegil.teleop.app import FlyConfig
    from crazy_safegil.teleop.pilots import GamepadPilot
    from crazy_safegil.teleop.session import fly
    from crazy_safegil.teleop.sticks import Mapping

    full = [stick(3, 1.0), stick(4, -1.0)]         # roll right and pitch forward, full deflection
    back = [stick(3, -1.0), stick(4, 1.0)]
    pilot = Timeline(pad, {1: [PLUG], 3: [press(0)], 5: [release(0)], 160: [press(3), *full], 162: [release(3)],
                           260: back, 360: full, 460: back, 560: [press(3)], 562: [release(3)]})
    pilot.pilot = GamepadPilot(Mapping(max_angle_deg=45.0))
    uri = "sim://w22?seed=7&lockstep=1"
    drone = sim_link.get_drone(uri)
    tilt = []
    original = drone.fw._tick

    def tick():
        original()
        roll, pitch, _ = drone.fw.commanded_attitude_rad
        tilt.append(max(abs(math.degrees(roll)), abs(math.degrees(pitch))))
    drone.fw._tick = tick
    cfg = FlyConfig(scene=load_scene("w22"), dmax=0.5, filter_takeover=True, filter_margin_m=0.3)
    assert cfg.max_angle_deg == DOCUMENTED_CAP_DEG
    fly(uri, cfg, pilot, tmp_path / "ds", guidance=coarse_guidance, toc_cache=None, rrd_path=tmp_path / "f.rrd")
    t = store.read_frames(tmp_path / "ds")
    applied, action = store.column(t, "command.applied"), store.column(t, "action")
    assert np.abs(action).max() == pytest.approx(DOCUMENTED_CAP_DEG)      # the sticks were at the cap
    assert np.abs(store.column(t, "guidance.d")).max() > 1.0               # guidance pushed on top
    assert store.column(t, "flag.filter").any()                             # and the filter took over
    assert np.abs(applied).max() <= DOCUMENTED_CAP_DEG + 1e-4
    assert max(tilt) <= DOCUMENTED_CAP_DEG + 1e-3, max(tilt)
    assert max(tilt) > DOCUMENTED_CAP_DEG - 1.0                             # the cap was reached
