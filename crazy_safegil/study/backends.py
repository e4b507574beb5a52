"""Where a study's (and the demo's) tasks run: in this process, in a local process pool, or
on a Ray cluster (a local one started for the run, or an existing one at an address).

Every backend runs the same pure function `task(value_path, *args)` and hands each
result to `done` as it finishes (the progress bar); the runner sorts the results, so
results.json does not depend on the backend or on the finishing order. The demo's
`map_tasks` is the generic form: [fn(*args) for args in calls], in order, on the pool or Ray.

Ray: the value-function file goes into the object store once; each worker writes it
to its own temporary folder (by content hash) and loads it from there, so a worker on
another machine needs nothing from this one's disk. Every node needs this package
installed at the same version (`pip install 'crazy_safegil[ray]'`).
"""
from __future__ import annotations

import hashlib
import socket
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from pathlib import Path
from typing import Callable
from urllib.parse import urlparse

from crazy_safegil.errors import UserError
from crazy_safegil.files import atomic_write_bytes

LOCAL = "local"
CONNECT_TIMEOUT_S = 5.0
SHARED_CHECK_TIMEOUT_S = 60.0


def init_worker(threads: int = 1) -> None:
    """One torch thread per worker: the tensors are small, and the machine may be shared
    (two threads per BC training ran 25-50 x slower on the 2-core machine)."""
    import torch
    torch.set_num_threads(threads)


def run_serial(task: Callable, value_path: str, tasks: list, done: Callable) -> None:
    init_worker(1)
    for t in tasks:
        done(task(value_path, *t))


def _pool(jobs: int) -> ProcessPoolExecutor:
    import multiprocessing as mp
    # spawn, not fork: a forked child of a process that already ran OpenMP (torch)
    # can deadlock in its thread pool
    return ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=init_worker, initargs=(1,))


def run_pool(task: Callable, value_path: str, tasks: list, done: Callable, jobs: int) -> None:
    with _pool(jobs) as pool:
        futs = [pool.submit(task, value_path, *t) for t in tasks]
        for f in as_completed(futs):
            done(f.result())


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs Ray: install the extra with `pip install 'crazy_safegil[ray]'` "
                        "(make install does)") from None
    return ray


def check_ray(address: str) -> None:
    """Before any work: Ray is installed, and an address (not LOCAL) answers. Fails fast,
    in one line (ray.init would retry for about a minute); 'auto' is left to Ray, which
    looks up the cluster started on this machine."""
    _import_ray()
    if address in (LOCAL, "auto"):
        return
    url = urlparse(address if "://" in address else f"ray://{address}")
    try:
        host, port = url.hostname, url.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise UserError(f"Ray address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379, or ray://HOST:10001); "
                        "give --ray alone for a local cluster")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UserError(f"Ray address {address} does not answer ({exc.strerror or exc}); start the head with "
                        f"`ray start --head --port {port}` there, or give --ray alone for a local cluster") from None


def _value_on_worker(blob: bytes, digest: str) -> str:
    """The value file on this worker's disk (written once per content hash, atomically)."""
    d = Path(tempfile.gettempdir()) / "crazy_safegil-study-values"
    path = d / f"{digest}.npz"
    if not path.is_file():
        atomic_write_bytes(path, blob)
    return str(path)


def _ray_task(task: Callable, blob: bytes, digest: str, *args):
    init_worker(1)
    return task(_value_on_worker(blob, digest), *args)


def _start_local(ray, jobs: int, level) -> None:
    """A local cluster of `jobs` CPUs. Ray gives its raylet 30 s to register, which an
    overloaded machine can miss: one retry, then one error line."""
    for attempt in (1, 2):
        try:
            ray.init(num_cpus=jobs, include_dashboard=False, logging_level=level, log_to_driver=False)
            return
        except Exception as exc:  # Ray raises a bare Exception for a start-up time-out
            ray.shutdown()
            if attempt == 2:
                raise UserError(f"could not start a local Ray cluster ({str(exc).splitlines()[0]}); "
                                "retry when the machine is less busy, or leave out --ray to use "
                                "the process pool (--jobs)") from None


@contextmanager
def ray_cluster(address: str, jobs: int, note: Callable = lambda s: None):
    """Ray, joined for a `with` block; yields what runs where (for results.json's execution).
    `address` LOCAL starts a local cluster of `jobs` CPUs and shuts it down afterwards; a
    cluster already joined in this process (an outer block) is used as it is."""
    ray = _import_ray()
    import logging
    started = False
    if not ray.is_initialized():
        if address == LOCAL:
            _start_local(ray, jobs, logging.WARNING)
        else:
            check_ray(address)
            try:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            except (ConnectionError, RuntimeError) as exc:
                raise UserError(f"could not join the Ray cluster at {address}: {str(exc).splitlines()[0]}") from None
        started = True
    try:
        info = {"ray_version": ray.__version__, "address": address,
                "cluster_cpus": float(ray.cluster_resources().get("CPU", 0)), "nodes": len(ray.nodes())}
        note(f"Ray: {info['nodes']} node(s), {info['cluster_cpus']:g} CPUs ({address})")
        yield info
    finally:
        if started:
            ray.shutdown()


def _ray_results(ray, refs: list, done: Callable | None = None) -> list:
    """The results of `refs`, in their order (`done` gets each as it finishes). A task's
    UserError is one line here too, not Ray's traceback of the worker."""
    out: dict = {}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            out[ready[0]] = ray.get(ready[0])
            if done is not None:
                done(out[ready[0]])
    except ray.exceptions.RayTaskError as exc:
        for r in pending:     # on an existing cluster they would run on for nothing
            ray.cancel(r)
        if isinstance(exc.cause, UserError):
            raise UserError(str(exc.cause)) from None
        raise
    return [out[r] for r in refs]


def run_ray(task: Callable, value_path: str, tasks: list, done: Callable, address: str, jobs: int,
            note: Callable = lambda s: None) -> dict:
    """Run on Ray (a cluster as `ray_cluster` joins it). Returns what ran where."""
    with ray_cluster(address, jobs, note) as info:
        ray = _import_ray()
        blob = Path(value_path).read_bytes()
        ref = ray.put(blob)
        digest = hashlib.sha256(blob).hexdigest()[:20]
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_task)
        _ray_results(ray, [remote.remote(task, ref, digest, *t) for t in tasks], done)
        return info


def _ray_call(fn: Callable, *args):
    init_worker(1)
    return fn(*args)


def map_tasks(fn: Callable, calls: list, jobs: int, ray: str | None = None) -> list:
    """[fn(*args) for args in calls], in that order: on Ray when `ray` is an address (or LOCAL:
    a local cluster of `jobs` CPUs, unless a `ray_cluster` block already joined one), else on
    `jobs` worker processes (one torch thread each); jobs <= 1 runs them here, with the thread
    count left as it is. `fn` reads and writes only what its arguments name: paths in them must
    mean the same folder on every node (a shared file system; `check_shared_folder`)."""
    if ray is not None:
        with ray_cluster(ray, jobs):
            r = _import_ray()
            remote = r.remote(num_cpus=1, max_retries=1)(_ray_call)
            return _ray_results(r, [remote.remote(fn, *args) for args in calls])
    if jobs <= 1 or len(calls) <= 1:
        return [fn(*args) for args in calls]
    with _pool(min(jobs, len(calls))) as pool:
        return [f.result() for f in [pool.submit(fn, *args) for args in calls]]


def execution(jobs: int, ray: str | None = None) -> dict:
    """Which backend `map_tasks(..., jobs, ray)` uses, and (inside a `ray_cluster` block) the
    cluster: for results.json."""
    if ray is None:
        return {"backend": "process pool" if jobs > 1 else "serial", "jobs": jobs}
    out = {"backend": "ray", "jobs": jobs, "address": ray}
    r = _import_ray()
    if r.is_initialized():
        out.update(ray_version=r.__version__, cluster_cpus=float(r.cluster_resources().get("CPU", 0)),
                   nodes=len(r.nodes()))
    return out


def _sees(path: str, token: str) -> bool:
    try:
        return (Path(path) / token).read_text() == token
    except OSError:
        return False


def check_shared_folder(folder: Path, flag: str) -> None:
    """Inside a `ray_cluster` block: every node of the cluster sees `folder` (by a file written
    here and read there), since the tasks read and write it. One error line if one does not."""
    import os
    import uuid

    ray = _import_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    folder.mkdir(parents=True, exist_ok=True)
    token = f".ray-shared-check-{uuid.uuid4().hex}"
    (folder / token).write_text(token)
    try:
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        probe = ray.remote(num_cpus=0)(_sees)
        refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                .remote(str(folder), token) for n in nodes]
        try:
            seen = ray.get(refs, timeout=SHARED_CHECK_TIMEOUT_S)
        except ray.exceptions.GetTimeoutError:
            raise UserError(f"the Ray nodes did not answer within {SHARED_CHECK_TIMEOUT_S:g} s whether they see "
                            f"{flag} {folder}; check the cluster (`ray status`)") from None
        blind = [n.get("NodeManagerAddress", "?") for n, ok in zip(nodes, seen) if not ok]
    finally:
        os.unlink(folder / token)
    if blind:
        raise UserError(f"{flag} {folder} is not the same folder on the Ray node(s) {', '.join(blind)}: the tasks "
                        f"read and write it there; put it on a file system every node mounts at that path")
