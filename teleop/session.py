"""One recording session: connect, fly the episodes, record them. `safegil fly` and the demo's
collection both go through `fly()`, so a demonstration recorded by the demo is one `safegil fly`
would have recorded with the same settings.
"""
from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from crazy_safegil.errors import Terminated, UserError
from crazy_safegil.teleop.app import EpisodeSummary, FlightObserver, FlyConfig, LoopStats
from crazy_safegil.teleop.flight import TOC_CACHE_DIR


@dataclass
class Session:
    """What a session flew: the episodes, the loop's timing, and why it ended early (None: it did not)."""
    episodes: list[EpisodeSummary]
    stats: LoopStats
    ending: str | None = None


def guidance_model(directory, scene, safe_angle_deg: float | None = None):
    """The guidance network of `directory` as Algorithm 1's value model, its safe control leaning
    safe_angle_deg (GuidanceError when it was built for another scene or cannot be loaded)."""
    from crazy_safegil.guidance.runtime import GuidanceRuntime
    from crazy_safegil.teleop.guidance_model import RuntimeValueModel

    return RuntimeValueModel(GuidanceRuntime(directory, scene), safe_angle_deg)


def fly(uri: str, cfg: FlyConfig, pilot, out, *, guidance=None, guidance_onboard=None, append: bool = False,
        seed_from_dataset: bool = False, view: bool = False, hud: bool = False, rrd_path=None,
        toc_cache=TOC_CACHE_DIR, forget_sim: bool = False, observer: FlightObserver | None = None) -> Session:
    """Fly `cfg.episodes` episodes of `pilot` over cflib at `uri` and record them in the dataset `out`.

    guidance: a guidance directory (`safegil guidance build`): SAFE-GIL's disturbance with dbar ~
    U(0, cfg.dmax), V recorded (cfg.dmax = 0: V recorded, nothing injected); None flies unguided.
    guidance_onboard: instead, a guidance C folder (`safegil guidance export DIR --c C_DIR`): the drone
    computes d* itself (a sim:// drone gets this C as its controller stage; a real one must carry the
    same guidance, checked over its parameters) and the d, dbar and V it logs are recorded.
    Episode k flies seed cfg.seed + k; seed_from_dataset (an appending `fly` without --seed)
    starts instead after the largest seed the dataset holds, and a seed it already holds is refused:
    no two episodes share a seed by accident.
    The rerun recording goes to `rrd_path` (default out/rerun/flight-TIME.rrd); `view` also streams
    it to a viewer, `hud` shows the pygame HUD. forget_sim powers off an in-process sim:// drone
    afterwards (a later session on the same URI then starts from a fresh one).
    observer (teleop.status_line.FlightDisplay for `safegil fly`) is told each event as it happens;
    None flies quiet (the demo's collection).
    Bad input raises UserError before anything is written. Ended by SIGINT/SIGTERM, it raises
    Terminated (after the landing and the closing of the dataset) with the Session as its `done`.
    """
    import cflib.crtp

    from crazy_safegil.collect.safegil import check_dmax
    from crazy_safegil.dataset.store import DatasetWriter
    from crazy_safegil.guidance.onboard import attach, check_guidance_c
    from crazy_safegil.sim import link
    from crazy_safegil.teleop.app import TeleopApp
    from crazy_safegil.teleop.flight import LinkError, connect
    from crazy_safegil.teleop.onboard_guidance import DroneGuidance
    from crazy_safegil.teleop.rerun_view import FlightView

    if guidance is not None and guidance_onboard is not None:
        raise UserError("give --guidance (the host computes the disturbance) or --guidance-onboard (the drone does), "
                        "not both")
    model = guidance_model(guidance, cfg.scene, cfg.max_angle_deg) if guidance is not None else None
    header = check_guidance_c(guidance_onboard, cfg.scene) if guidance_onboard is not None else None
    check_dmax(cfg.dmax, model.levels if model else [header["dbar_max"]] if header else None)
    # Host flights use Algorithm 1's d* (the gradient mode of the runtime); the drone's own guidance
    # runs the published on-board scheme, the 4-corner search (guidance/runtime.py's search mode).
    source = guidance if guidance is not None else guidance_onboard
    fresh = not Path(out).exists()
    # The writer (and its folder lock) before the drone: a second app on this folder is refused
    # before it connects.
    writer = DatasetWriter(out, append=append, provenance={"guidance": {
        "d_scale_deg": model.runtime.d_scale_deg if model else header["d_scale_deg"] if header else None,
        "model": str(Path(source).resolve()) if source is not None else None,
        "mode": "onboard-search" if header else "gradient"}})
    try:
        cfg = _with_free_seeds(cfg, writer.seeds, seed_from_dataset, out)
    except UserError:
        writer.abandon()
        raise
    cflib.crtp.init_drivers()
    link.register()
    if header is not None and uri.startswith("sim://"):
        attach(link.get_drone(uri), guidance_onboard, cfg.scene)       # the simulated drone's firmware
    scf = view_ = hud_ = app = None
    try:
        try:
            scf = connect(uri, cache_dir=toc_cache)
        except LinkError as exc:     # inside: the folder made for it and its lock go too
            raise UserError(str(exc)) from None
        # The drone's guidance is checked over the link, before anything is recorded.
        onboard = DroneGuidance(scf.cf, cfg.scene, cfg.dmax, header["dbar_max"], seed=cfg.seed + 1) \
            if header is not None else None
        if rrd_path is None:
            rrd_path = Path(out) / "rerun" / f"flight-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
        view_ = FlightView(cfg.scene, rrd_path, spawn=view)
        if view_.live_note is not None:
            print(view_.live_note, file=sys.stderr, flush=True)
        if hud:
            from crazy_safegil.teleop.hud import Hud

            hud_ = Hud()
        lockstep = _asks_lockstep(uri) or _is_lockstep(scf.cf)
        app = TeleopApp(scf.cf, cfg, pilot, writer, model, view_, hud_, lockstep=lockstep, onboard=onboard,
                        observer=observer)
        try:
            episodes = app.run()
        except LinkError as exc:
            raise UserError(f"{uri}: {exc} in {out}") from None
        except Terminated as exc:        # the summary of what was flown goes with it
            exc.done = Session(app.episodes, app.stats, app.ending)
            raise
    finally:
        if app is not None:
            writer.close()
        else:                        # a refusal before flying leaves no dataset behind
            writer.abandon()
            if fresh:
                shutil.rmtree(out, ignore_errors=True)
        if view_ is not None:
            view_.close()
        if scf is not None:
            scf.close_link()
        if forget_sim and uri.startswith("sim://"):
            link.forget(uri)
    return Session(episodes, app.stats, app.ending)


def _with_free_seeds(cfg: FlyConfig, held: set[int], from_dataset: bool, out) -> FlyConfig:
    """cfg with a first seed after the dataset's largest (from_dataset), refused if the session's
    seeds meet one the dataset holds."""
    from dataclasses import replace

    after = max(held) + 1 if held else 0
    if from_dataset and held:
        cfg = replace(cfg, seed=after)
    clash = sorted(held & set(range(cfg.seed, cfg.seed + cfg.episodes)))
    if clash:
        raise UserError(f"{out} already holds an episode of seed {clash[0]}: leave out --seed to go on from "
                        f"seed {after}, or give --seed {after} or more")
    return cfg


def _asks_lockstep(uri: str) -> bool:
    """A sim:// or udp:// URI that asks for lockstep (`lockstep=1`): known without asking the drone,
    whose parameter read can time out on a loaded machine and would then leave a virtual-time
    drone judged by wall-clock link timeouts."""
    from urllib.parse import parse_qs, urlsplit

    return parse_qs(urlsplit(uri).query).get("lockstep", ["0"])[0] == "1"


def _is_lockstep(cf) -> bool:
    toc = cf.param.toc.toc
    if "sim" in toc and "lockstep" in toc["sim"]:
        try:
            return cf.param.get_value("sim.lockstep", timeout=5) == "1"
        except Exception:  # noqa: BLE001 - an unanswered read: assume real time
            return False
    return False
