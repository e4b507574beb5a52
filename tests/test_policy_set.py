"""The exported C policies at evaluation scale: the compile cache (crazy_safegil.cbuild) builds
policy.c once for all runs of an architecture, and many policies fly one batch with one C call per
step (host.PolicySet through evaluate.SideBySide), each getting bit for bit what it gets alone."""
import ctypes
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from crazy_safegil import cbuild
from crazy_safegil.course.scene import load_scene
from crazy_safegil.dataset.observation import DEFAULT_FEATURES, TOF_MAX_M
from crazy_safegil.export import ExportError, host
from crazy_safegil.export.cgen import generate_c
from crazy_safegil.export.evaluate import SideBySide, fly_batch, fly_batch_many
from crazy_safegil.export.fold import FoldedPolicy, Layer
from crazy_safegil.export.host import CPolicy, PolicySet
from crazy_safegil.export.onboard import OnboardPolicyApp
from crazy_safegil.sim.onboard import AppCommand


def folded(seed: int) -> FoldedPolicy:
    """A random 14 -> 16 -> 2 tanh policy of the default inputs (its ToF memory included) that
    flies forward and weaves: each seed its own flight."""
    rng = np.random.default_rng(seed)
    n = len(DEFAULT_FEATURES)
    w0 = rng.normal(0, 0.6, (16, n)).astype(np.float32)
    w1 = rng.normal(0, 1.0, (2, 16)).astype(np.float32)
    b1 = np.array([rng.normal(0, 1), 3.0 + rng.random()], np.float32)     # pitch forward (user sense, deg)
    lo = np.array([-1.5 if f in ("y", "vx", "vy") else 0.0 for f in DEFAULT_FEATURES], np.float32)
    hi = np.array([1.5 if f in ("y", "vx", "vy") else TOF_MAX_M for f in DEFAULT_FEATURES], np.float32)
    lo[[DEFAULT_FEATURES.index(f) for f in ("seen_ux", "seen_uy")]] = -1.0
    hi[[DEFAULT_FEATURES.index(f) for f in ("seen_ux", "seen_uy")]] = 1.0
    return FoldedPolicy(tuple(DEFAULT_FEATURES), [Layer(w0, rng.normal(0, 0.3, 16).astype(np.float32), "tanh"),
                                                  Layer(w1, b1, "none")], lo, hi)


def write(dirs, seed: int, name: str = None):
    d = dirs / (name or f"p{seed}")
    d.mkdir()
    for f, text in generate_c(folded(seed), {"run": f"seed-{seed}"}).items():
        (d / f).write_text(text)
    return d


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(cbuild.CACHE_ENV, str(tmp_path / "cc"))
    return tmp_path / "cc"


def test_runs_of_one_architecture_share_policy_h_and_c_and_compile_them_once(tmp_path, cache):
    a, b = write(tmp_path, 1), write(tmp_path, 2)
    for f in ("policy.h", "policy.c"):
        assert (a / f).read_bytes() == (b / f).read_bytes()
    assert (a / "policy_weights.c").read_bytes() != (b / "policy_weights.c").read_bytes()
    weights = (a / "policy_weights.c").read_text()
    assert "run: seed-1" in weights and f"arrays sha256: {folded(1).digest()}" in weights
    assert "seed-1" not in (a / "policy.h").read_text()

    objects = lambda: sorted(p.name for p in (cache / "obj").glob("*.o"))    # noqa: E731
    CPolicy(a)
    first = objects()
    assert len(first) == 3 and len(list((cache / "so").glob("*.so"))) == 1     # policy.c, weights, shim
    CPolicy(b)
    assert len(objects()) == 4 and set(first) < set(objects())               # only b's weights were new
    again = CPolicy(a)                                                         # all cached: no compiler run
    assert len(objects()) == 4 and len(list((cache / "so").glob("*.so"))) == 2
    state = np.zeros((3, 9), np.float32)
    state[:, 2] = 0.5
    tof = np.full((3, 8), 2000, np.uint16)
    np.testing.assert_array_equal(again.forward(np.ones((2, again.n_in))), CPolicy(a).forward(np.ones((2, again.n_in))))
    assert not np.array_equal(again.command(state, tof, 15.0)[3], CPolicy(b).command(state, tof, 15.0)[3])

    bad = write(tmp_path, 3)
    (bad / "policy_weights.c").write_text((bad / "policy_weights.c").read_text().replace("};", "}", 1))
    with pytest.raises(ExportError) as e:
        CPolicy(bad)
    assert "\n" not in str(e.value) and str(e.value).startswith(f"compiling {bad} failed (")
    assert "policy_weights.c" in str(e.value)
    assert len(objects()) == 4                   # nothing of the failed build was kept
    with pytest.raises(ExportError):
        CPolicy(bad)


def test_cache_is_bounded(tmp_path, cache, monkeypatch):
    monkeypatch.setenv(cbuild.CACHE_MAX_MB_ENV, "0.05")       # about two policies' libraries and objects
    for seed in range(4):
        CPolicy(write(tmp_path, seed))
    size = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file())
    assert size <= 0.05 * 2 ** 20 and 1 <= len(list((cache / "so").glob("*.so"))) < 4     # the oldest went
    CPolicy(tmp_path / "p3")                                  # the newest still loads


def test_an_unusable_cache_builds_as_before(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("not a folder")
    monkeypatch.setenv(cbuild.CACHE_ENV, str(tmp_path / "file"))
    assert CPolicy(write(tmp_path, 1)).forward(np.zeros((1, 14))).shape == (1, 2)
    assert (tmp_path / "file").read_text() == "not a folder"


def test_two_processes_fill_one_cache_at_once(tmp_path, cache):
    dirs = [write(tmp_path, s) for s in range(3)]
    code = ("import sys; from crazy_safegil.export.host import CPolicy; "
            "[CPolicy(d).forward([[0.0] * 14]) for d in sys.argv[1:]]")
    procs = [subprocess.Popen([sys.executable, "-c", code, *map(str, dirs[::step])], stderr=subprocess.PIPE,
                              text=True) for step in (1, -1)]
    for proc in procs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    assert len(list((cache / "so").glob("*.so"))) == 3 and len(list((cache / "obj").glob("*.o"))) == 5
    assert not [p for p in cache.rglob(".*")]                  # no temporary left behind


class Other(OnboardPolicyApp):
    """Not a plain app (its own step): flown by itself beside the grouped ones."""

    def step(self, inputs):
        return super().step(inputs)


class Wrapper:
    """A FilteredApp-like app over a SideBySide of plain apps (as the demo's BC + filter)."""

    def __init__(self, base):
        self.base = base

    def step(self, inputs):
        roll, pitch, z, valid = self.base.step(inputs)
        return AppCommand(np.asarray(roll) * 0.9, pitch, z, valid)


def test_policies_flown_together_get_what_each_gets_alone(tmp_path, cache, monkeypatch):
    scene = load_scene("w11")
    z, trials, seed_base, max_time = scene.flight_height_m, 5, 3, 6.0
    dirs = [write(tmp_path, s) for s in range(6)]
    calls = {"set": 0, "one": 0}
    set_command, one_command = PolicySet.command, CPolicy.command

    def count_set(self, *a, **k):
        calls["set"] += 1
        return set_command(self, *a, **k)

    def count_one(self, *a, **k):
        calls["one"] += 1
        return one_command(self, *a, **k)

    monkeypatch.setattr(PolicySet, "command", count_set)
    monkeypatch.setattr(CPolicy, "command", count_one)

    def apps():
        return [OnboardPolicyApp(dirs[0], z), OnboardPolicyApp(dirs[1], z, 8.0), Other(dirs[2], z),
                Wrapper(SideBySide([OnboardPolicyApp(dirs[3], z), OnboardPolicyApp(dirs[4], z)], trials, z)),
                OnboardPolicyApp(dirs[5], z + 0.05)]

    together = apps()
    flown = fly_batch_many(together, scene, trials, seed_base, max_time, widths=[1, 1, 1, 2, 1])
    steps = max(int(round(float(r.time_s.max()) / 0.01)) for r in flown)
    assert calls["one"] == together[2].steps                   # only the subclass stepped by itself
    assert 0 < calls["set"] <= 2 * steps                       # the outer set and the wrapper's, once a step
    assert len({tuple(r.time_s) for r in flown}) == len(flown)  # the policies fly differently
    assert len({a.steps for a in together if isinstance(a, OnboardPolicyApp)}) > 1   # some ended first

    alone_apps = apps()
    alone = [fly_batch(alone_apps[0], scene, trials, seed_base, max_time),
             fly_batch(alone_apps[1], scene, trials, seed_base, max_time),
             fly_batch(alone_apps[2], scene, trials, seed_base, max_time),
             *fly_batch_many([alone_apps[3]], scene, trials, seed_base, max_time, widths=[2]),
             fly_batch(alone_apps[4], scene, trials, seed_base, max_time)]
    for got, want in zip(flown, alone):
        assert got.outcome == want.outcome and got.crash_kind == want.crash_kind
        np.testing.assert_array_equal(got.closest_m, want.closest_m)
        np.testing.assert_array_equal(got.time_s, want.time_s)
        assert got.fallbacks == want.fallbacks
    for a, b in zip(together, alone_apps):
        if isinstance(a, OnboardPolicyApp):
            assert (a.steps, a.fallbacks) == (b.steps, b.fallbacks)

    SideBySide.one_call = False                                # the old path: every app by itself
    try:
        old = fly_batch_many(apps(), scene, trials, seed_base, max_time, widths=[1, 1, 1, 2, 1])
    finally:
        SideBySide.one_call = True
    for got, want in zip(flown, old):
        assert got.outcome == want.outcome
        np.testing.assert_array_equal(got.closest_m, want.closest_m)


def plain_build(c_dir, sources, shim, name, error, hint, cc=None):
    """The build before the cache: one `cc -O2` call for every unit, no other flag."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        (out / "shim.c").write_text(shim)
        subprocess.run([cc or cbuild.find_cc(), *cbuild.STRICT_FLAGS, "-fPIC", "-shared", "-I", str(c_dir),
                        *(str(Path(c_dir) / s) for s in sources), str(out / "shim.c"), "-o", str(out / "lib.so")],
                       check=True)
        return ctypes.CDLL(str(out / "lib.so"))


def test_policy_set_answers_rows_as_each_policy_alone_and_skips_the_unasked(tmp_path, cache, monkeypatch):
    pols = [CPolicy(write(tmp_path, s)) for s in range(3)]
    rng = np.random.default_rng(0)
    n_rows, rows, counts = 11, [0, 4, 7], [3, 2, 4]            # rows 3 and 6 belong to no policy
    ps = PolicySet(pols, rows, counts, n_rows)
    with monkeypatch.context() as m:                            # the reference: the plain -O2 build
        m.setattr(host, "load_shared", plain_build)
        ref = [CPolicy(write(tmp_path, s, f"ref{s}")) for s in range(3)]
    for step in range(12):
        state = np.column_stack([rng.uniform(0, 3, n_rows), rng.uniform(-1, 1, n_rows), np.full(n_rows, 0.5),
                                 rng.uniform(-0.5, 0.5, (n_rows, 3)), rng.uniform(-5, 5, (n_rows, 3))])
        if step == 5:
            state[1, 1] = np.nan                               # a fallback of policy 0
        tof = rng.integers(0, 4000, (n_rows, 8))
        asked = [True, step % 3 != 1, True]
        cmd, valid, outputs = ps.command(state, tof, [15.0, 6.0, 15.0], asked)
        for k in range(3):
            if not asked[k]:
                continue
            sl = slice(rows[k], rows[k] + counts[k])
            roll, pitch, ok, out = ref[k].command(state[sl], tof[sl], [15.0, 6.0, 15.0][k])
            np.testing.assert_array_equal(cmd[sl, 0], roll)
            np.testing.assert_array_equal(cmd[sl, 1], pitch)
            np.testing.assert_array_equal(valid[sl] != 0, ok)
            np.testing.assert_array_equal(outputs[sl], out)
    pols[1].forget()                                           # as CPolicy.command: empty memories again
    ref[1].forget()
    cmd, _, _ = ps.command(state, tof, 15.0)
    np.testing.assert_array_equal(cmd[4:6, 0], ref[1].command(state[4:6], tof[4:6], 15.0)[0])
    with pytest.raises(ValueError):
        PolicySet([pols[0], pols[0]], [0, 3], [3, 3], 6)
    with pytest.raises(ValueError):
        PolicySet(pols[:1], [9], [3], 11)
