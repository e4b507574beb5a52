"""A tiny study on a local Ray cluster gives exactly the serial result, and leaves no Ray
process behind."""
import json
import os
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="the ray extra (make install installs it)")

from crazy_safegil.study.runner import StudyConfig, comparable, run_study  # noqa: E402

RAY_DAEMONS = ("raylet", "gcs_server", "ray::", "default_worker.py", "dashboard", "log_monitor")


def _ray_descendants() -> list[tuple[int, str]]:
    """(pid, command line) of the Ray processes below this one (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
        except (OSError, IndexError, ValueError):
            pass
    out, todo = [], list(children.get(os.getpid(), []))
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if any(d in cmd for d in RAY_DAEMONS):
            out.append((pid, cmd))
    return out


def test_local_ray_cluster_matches_serial(tmp_path):
    kw = dict(system="taxi", methods=["bc", "safegil"], demos=[2], seeds=2, eval_states=3, seed_bases=[5],
              bc_steps=10, grid=[21, 5, 16], horizon=1.0, cache_dir=str(tmp_path), observation="state")
    serial = run_study(StudyConfig(**kw, jobs=1), quiet=True)
    on_ray = run_study(StudyConfig(**kw, jobs=2, ray="local"), quiet=True)
    assert on_ray["execution"]["backend"] == "ray" and on_ray["execution"]["cluster_cpus"] == 2
    assert serial["execution"]["backend"] == "serial"
    a, b = (json.dumps(comparable(r), sort_keys=True) for r in (serial, on_ray))
    assert a == b
    assert len(on_ray["runs"]) == 4
    # the study started the cluster, so it stopped it
    assert not ray.is_initialized()
    deadline = time.monotonic() + 30
    while _ray_descendants() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not _ray_descendants()


def test_local_cluster_that_will_not_start_is_one_error_line(monkeypatch):
    """Ray raises a bare Exception when its raylet misses the 30 s start window (seen at
    load 14 on 2 cores): retried once, then a UserError, not a traceback."""
    from crazy_safegil.errors import UserError
    from crazy_safegil.study import backends

    class FakeRay:
        tries = 0

        def is_initialized(self):
            return False

        def init(self, **kw):
            FakeRay.tries += 1
            raise Exception("The current node timed out during startup.")

        def shutdown(self):
            pass

    monkeypatch.setattr(backends, "_import_ray", lambda: FakeRay())
    with pytest.raises(UserError, match="could not start a local Ray cluster"):
        backends.run_ray(lambda *a: None, "unused.npz", [], lambda r: None, backends.LOCAL, 1)
    assert FakeRay.tries == 2


def test_map_tasks_on_local_ray_gives_the_pools_results_in_order(tmp_path):
    """The demo's fan-out (backends.map_tasks): the same list on Ray as on the process pool,
    in call order; a task's UserError is one line; the cluster check of a shared folder passes
    on the local node. One cluster for all of it (as `safegil demo --ray` holds one)."""
    from crazy_safegil import validate
    from crazy_safegil.errors import UserError
    from crazy_safegil.study import backends

    calls = [(b, e) for b in range(2, 6) for e in (3, 1, 2)]
    on_pool = backends.map_tasks(pow, calls, 2)
    assert on_pool == [pow(*c) for c in calls]
    with backends.ray_cluster(backends.LOCAL, 2) as info:
        assert info["cluster_cpus"] == 2
        assert backends.map_tasks(pow, calls, 2, ray=backends.LOCAL) == on_pool
        assert ray.is_initialized()         # the outer block's cluster, not one per call
        assert backends.execution(2, backends.LOCAL)["cluster_cpus"] == 2
        backends.check_shared_folder(tmp_path, "--cache")
        assert list(tmp_path.iterdir()) == []
        with pytest.raises(UserError) as err:
            backends.map_tasks(validate.integer, [(5, "--x", 1, 10), (50, "--x", 1, 10)], 2, ray=backends.LOCAL)
        assert "--x" in str(err.value) and "\n" not in str(err.value)
    assert not ray.is_initialized()
    assert backends.execution(2) == {"backend": "process pool", "jobs": 2}


@pytest.mark.parametrize("address", ["127.0.0.1:1", "nonsense"])
def test_demo_with_a_bad_ray_address_fails_in_one_line_before_any_work(tmp_path, capsys, address):
    from crazy_safegil.cli import main

    t0 = time.monotonic()
    rc = main(["demo", "--tiny", "--ray", address, "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("safegil demo: error: Ray address") and "\n" not in err
    assert list(tmp_path.iterdir()) == []
    assert time.monotonic() - t0 < 10
