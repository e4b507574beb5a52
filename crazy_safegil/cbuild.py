"""C sources built with the host compiler (`cc -std=c99 -Wall -Wextra -Werror`) into a shared library
loaded with ctypes: how the onboard C that goes into the firmware (the exported policy, the guidance
network's on-board search) runs on the host, in checks and in the simulator.

Builds go through a content-addressed cache (`cache_dir()`): each translation unit becomes an object
keyed by the sha256 of its exact text, every header in its folder, the flags and the compiler's
identity (`cc --version`); objects are linked into a .so keyed by the object keys. An evaluation
that loads hundreds of exported policies (the same policy.c, each its own policy_weights.c) then
compiles policy.c once and each policy's weights once, ever. Entries are written to a temporary
name and renamed, so concurrent processes never see half a file; compile failures are not cached.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from crazy_safegil.errors import UserError

STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2")
# -funroll-loops: the policy's ToF-memory scans and forward pass run about a quarter faster on the
# host (an evaluation steps thousands of drones); unrolling reorders no float operation (and there
# is no -ffast-math), so the host computes what the plain -O2 build computes, bit for bit
OBJECT_FLAGS = (*STRICT_FLAGS, "-funroll-loops", "-fPIC", "-c")
LINK_FLAGS = ("-shared", "-fPIC")
CACHE_ENV = "SAFEGIL_CC_CACHE"
CACHE_MAX_MB_ENV = "SAFEGIL_CC_CACHE_MAX_MB"
DEFAULT_CACHE_MAX_MB = 512
_KEY_VERSION = b"safegil-cc-cache 1\0"   # bump when what a key covers changes

_compiler_ids: dict[str, str] = {}


def find_cc() -> str:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    raise UserError("no C compiler found (cc, gcc or clang); install one, e.g. `apt-get install gcc`")


def cache_dir() -> Path:
    """$SAFEGIL_CC_CACHE, else $XDG_CACHE_HOME/crazy_safegil/cc (default ~/.cache/crazy_safegil/cc). An
    unwritable cache is no error: the build then happens in a temporary folder, as before the cache."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = Path.home() / ".cache"
        except (RuntimeError, KeyError):            # no home directory: a cache per machine boot
            return Path(tempfile.gettempdir()) / f"crazy_safegil-cc-{os.getuid()}"
    return Path(base) / "crazy_safegil" / "cc"


def compiler_id(cc: str) -> str:
    """The compiler's path and `--version` text, asked once per process: a new compiler (or an
    upgraded one) gets new cache keys."""
    if cc not in _compiler_ids:
        path = shutil.which(cc) or cc
        try:
            r = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=60)
            version = r.stdout + r.stderr
        except (OSError, subprocess.TimeoutExpired) as e:
            version = f"unknown ({e})"
        _compiler_ids[cc] = f"{os.path.realpath(path)}\n{version}"
    return _compiler_ids[cc]


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256(_KEY_VERSION)
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    return h.hexdigest()


def _headers(c_dir: Path | None) -> bytes:
    """Every header in c_dir, names and texts: what a unit compiled with -I c_dir may include."""
    if c_dir is None:
        return b""
    out = []
    for h in sorted(c_dir.glob("*.h")):
        out += [h.name.encode(), b"\0", h.read_bytes(), b"\0"]
    return b"".join(out)


def _store_dir(kind: str) -> Path | None:
    d = cache_dir() / kind
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return d if os.access(d, os.W_OK) else None


class _Vanished(Exception):
    """A cache entry was removed (pruned by another process) while this one used it."""


def _compile_error(error: type[UserError], what, stderr: str, hint: str) -> UserError:
    first = "; ".join(stderr.strip().splitlines()[:3])
    return error(f"compiling {what} failed ({first}); {hint}")


def _touch(path: Path) -> bool:
    """Mark a cache entry used (the pruning drops the least recently used); False if it is gone."""
    try:
        os.utime(path)
        return True
    except OSError:
        return False


def _prune(root: Path, max_bytes: int) -> None:
    """Drop the least recently used entries until the cache holds at most max_bytes."""
    entries = []
    for kind in ("obj", "so"):
        for p in (root / kind).glob("*"):
            if p.name.startswith("."):        # another process's file being written
                continue
            try:
                st = p.stat()
            except OSError:
                continue
            entries.append((st.st_mtime, st.st_size, p))
    total = sum(e[1] for e in entries)
    for _, size, p in sorted(entries, key=lambda e: e[0]):
        if total <= max_bytes:
            break
        try:
            p.unlink()
            total -= size
        except OSError:
            pass


def _max_bytes() -> int:
    try:
        return int(float(os.environ.get(CACHE_MAX_MB_ENV, DEFAULT_CACHE_MAX_MB)) * 2 ** 20)
    except ValueError:
        raise UserError(f"{CACHE_MAX_MB_ENV}={os.environ[CACHE_MAX_MB_ENV]!r} is not a number; give the C "
                        f"compile cache's size limit in MiB, e.g. {DEFAULT_CACHE_MAX_MB}") from None


def build_shared(c_dir, sources, shim: str, name: str, error: type[UserError], hint: str,
                 cc: str | None = None, tmp: Path | None = None) -> Path:
    """The cached shared library of `sources` (file names in c_dir) and the C text `shim` (compiled
    with -I c_dir; c_dir may be None when there are no sources): its path in the cache, built if
    missing. Without a writable cache the library is built under `tmp` (which must then be given
    and outlive the use). A failure raises `error` with the compiler's first lines and `hint`."""
    c_dir = None if c_dir is None else Path(c_dir)
    cc = cc or find_cc()
    ident = compiler_id(cc).encode()
    headers = _headers(c_dir)
    flags = "\0".join(OBJECT_FLAGS).encode()
    inc = ["-I", str(c_dir)] if c_dir is not None else []
    texts = [(c_dir / s).read_bytes() for s in sources] + [shim.encode()]
    keys = [_digest(b"obj", ident, flags, headers, t) for t in texts]
    so_key = _digest(b"so", ident, "\0".join(LINK_FLAGS).encode(), *(k.encode() for k in keys))
    obj_dir, so_dir = _store_dir("obj"), _store_dir("so")
    if obj_dir is None or so_dir is None:
        if tmp is None:
            raise ValueError("build_shared needs tmp when the cache is not writable")
        obj_dir = so_dir = Path(tmp)
    so = so_dir / f"{so_key}-lib{name}.so"
    if so.is_file() and _touch(so):
        return so
    work = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=obj_dir))
    try:
        objs, jobs = [], []
        for i, (text, key) in enumerate(zip(texts, keys)):
            obj = obj_dir / f"{key}.o"
            objs.append(obj)
            if obj.is_file() and _touch(obj):
                continue
            # the text hashed is the text compiled, even if the file changes meanwhile
            shown = c_dir / sources[i] if i < len(sources) else Path("host_shim.c")
            src = work / f"{i}-{shown.name}"
            src.write_bytes(text)
            out = work / f"{key}.o"
            # side by side: on 2 cores a cold policy builds in about one unit's time
            jobs.append((subprocess.Popen([cc, *OBJECT_FLAGS, *inc, str(src), "-o", str(out)], stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True), src, shown, out, obj))
        failed = None
        for proc, src, shown, out, obj in jobs:
            _, stderr = proc.communicate()
            if proc.returncode != 0:
                failed = failed or stderr.replace(str(src), str(shown))
            else:
                os.replace(out, obj)
        if failed is not None:
            raise _compile_error(error, c_dir if c_dir is not None else name, failed, hint)
        tmp_so = work / so.name
        r = subprocess.run([cc, *LINK_FLAGS, *(str(o) for o in objs), "-o", str(tmp_so)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            if not all(o.is_file() for o in objs):
                raise _Vanished(so.name)           # pruned by another process: build again
            raise _compile_error(error, c_dir if c_dir is not None else name, r.stderr, hint)
        os.replace(tmp_so, so)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if so_dir != tmp:
        _prune(cache_dir(), _max_bytes())
    return so


def load_shared(c_dir, sources, shim: str, name: str, error: type[UserError], hint: str,
                cc: str | None = None) -> ctypes.CDLL:
    """Compile `sources` (file names in c_dir) and the C text `shim` with strict flags into a shared
    library (through the cache, see build_shared) and load it. Each call loads its own copy (its
    own static data, as a fresh build would). A failure raises `error` with the compiler's first
    lines and `hint`."""
    with tempfile.TemporaryDirectory(prefix=f"safegil-{name}-") as tmp:
        for _ in range(3):
            # a private copy: dlopen hands back the already-loaded library for the same file, and
            # two policies sharing one library would share its static buffers
            mine = Path(tmp) / f"lib{name}.so"
            try:
                so = build_shared(c_dir, sources, shim, name, error, hint, cc, Path(tmp))
                if so != mine:
                    shutil.copyfile(so, mine)
            except (_Vanished, FileNotFoundError):     # pruned by another process just now: build again
                continue
            return ctypes.CDLL(str(mine))    # stays mapped after the file is removed
        raise error(f"the C compile cache {cache_dir()} lost lib{name} three times; {hint}")
