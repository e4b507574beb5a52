"""Where a study's tasks run: in this process, in a local process pool, or on a Ray
cluster (a local one started for the study, or an existing one at an address).

Every backend runs the same pure function `task(value_path, *args)` and hands each
result to `done` as it finishes (the progress bar); the runner sorts the results, so
results.json does not depend on the backend or on the finishing order.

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
from pathlib import Path
from typing import Callable
from urllib.parse import urlparse

from crazy_safegil.errors import UserError
from crazy_safegil.files import atomic_write_bytes

LOCAL = "local"
CONNECT_TIMEOUT_S = 5.0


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


def map_pool(fn: Callable, calls: list, jobs: int) -> list:
    """[fn(*args) for args in calls], in that order, on `jobs` worker processes (one torch
    thread each); jobs <= 1 runs them here, with the thread count left as it is."""
    if jobs <= 1 or len(calls) <= 1:
        return [fn(*args) for args in calls]
    with _pool(min(jobs, len(calls))) as pool:
        return [f.result() for f in [pool.submit(fn, *args) for args in calls]]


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


def run_ray(task: Callable, value_path: str, tasks: list, done: Callable, address: str, jobs: int,
            note: Callable = lambda s: None) -> dict:
    """Run on Ray; `address` LOCAL starts a local cluster of `jobs` CPUs for this study and
    shuts it down afterwards. Returns what ran where (for results.json's execution)."""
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
        blob = Path(value_path).read_bytes()
        ref = ray.put(blob)
        digest = hashlib.sha256(blob).hexdigest()[:20]
        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_task)
        pending = [remote.remote(task, ref, digest, *t) for t in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done(ray.get(ready[0]))
        return info
    finally:
        if started:
            ray.shutdown()
