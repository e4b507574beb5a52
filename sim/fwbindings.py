"""crazyflie-firmware's own Python bindings (`cffirmware`, SWIG), built from a checkout into a cache.

`load(checkout)` returns a fresh copy of the `cffirmware` module of that checkout. The build is the
one of the firmware's `make bindings_python` (bindings/cffirmware.i through swig, then the C sources
and include folders that bindings/setup.py lists, compiled with its flags), but every output goes to
the cache, never into the checkout: the Kconfig header (`make KBUILD_OUTPUT=... cf2_defconfig
silentoldconfig`), the SWIG wrapper, the objects and the extension. The cache entry is keyed by the
checkout's commit (`git rev-parse HEAD`, plus a hash of `git diff HEAD` when the tree is dirty), under
$XDG_CACHE_HOME/crazy_safegil/cffirmware/<key>/ (default ~/.cache/...; $SAFEGIL_FW_CACHE overrides the
folder); a build happens in a temporary folder renamed into place, so a half-built entry is never seen.

Why a copy per call: the firmware's controllers keep their state in C statics (controller_pid.c's
attitudeDesired, the PID structs), so two simulated drones sharing one loaded library would share one
controller. Each `load` dlopens its own copy of the extension (the cached file copied to a temporary
name), with statics of its own.
"""
from __future__ import annotations

import ast
import hashlib
import importlib
import itertools
import os
import shutil
import subprocess
import sys
import tempfile
import types
from pathlib import Path

from .errors import SimError

_REQUIRED = ("bindings/cffirmware.i", "bindings/setup.py", "src/modules/src/controller/controller_pid.c",
             "src/modules/src/kalman_core/kalman_core.c", "configs/cf2_defconfig", "Makefile")
_CMSIS = "vendor/CMSIS/CMSIS/DSP/Source/BasicMathFunctions/arm_add_f32.c"
_copies = itertools.count()


def cache_root() -> Path:
    """$SAFEGIL_FW_CACHE, else $XDG_CACHE_HOME/crazy_safegil/cffirmware (default ~/.cache/...)."""
    env = os.environ.get("SAFEGIL_FW_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "crazy_safegil" / "cffirmware"


def _git(checkout: Path, *args: str) -> str:
    try:
        out = subprocess.run(["git", "-C", str(checkout), *args], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SimError(f"cannot run git on the firmware checkout {checkout} ({exc}); install git") from None
    if out.returncode != 0:
        why = (out.stderr.strip().splitlines() or ["git failed"])[-1]
        raise SimError(f"{checkout} is not a git checkout of crazyflie-firmware ({why}); "
                       "clone github.com/bitcraze/crazyflie-firmware with --recursive") from None
    return out.stdout


def check_checkout(checkout: str | os.PathLike) -> Path:
    """The checkout as an absolute path, or a one-line SimError saying what is missing and what to do."""
    path = Path(checkout).expanduser()
    if not path.is_dir():
        raise SimError(f"firmware checkout {path} not found; give the folder of a crazyflie-firmware clone "
                       "(git clone --recursive https://github.com/bitcraze/crazyflie-firmware)")
    missing = [f for f in _REQUIRED if not (path / f).is_file()]
    if missing:
        raise SimError(f"{path} is not a crazyflie-firmware checkout with Python bindings (no {missing[0]}); "
                       "give the root folder of a crazyflie-firmware clone")
    if not (path / _CMSIS).is_file():
        raise SimError(f"{path} has no vendor submodules (no {_CMSIS}); run "
                       f"`git -C {path} submodule update --init --recursive`")
    return path.resolve()


def checkout_key(checkout: Path) -> str:
    """The cache key of a checkout: its commit, plus a hash of its uncommitted changes if any."""
    commit = _git(checkout, "rev-parse", "HEAD").strip()
    diff = _git(checkout, "diff", "HEAD", "--no-ext-diff", "--ignore-submodules=dirty")
    return commit if not diff else f"{commit}-dirty-{hashlib.sha256(diff.encode()).hexdigest()[:12]}"


def _setup_lists(checkout: Path) -> tuple[list[str], list[str], list[str]]:
    """include, fw_sources and extra_compile_args as bindings/setup.py has them (read, not run)."""
    tree = ast.parse((checkout / "bindings/setup.py").read_text())
    found: dict[str, list[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id in ("include", "fw_sources"):
                found[node.targets[0].id] = ast.literal_eval(node.value)
        if isinstance(node, ast.keyword) and node.arg == "extra_compile_args":
            found["flags"] = ast.literal_eval(node.value)
    if not all(k in found for k in ("include", "fw_sources", "flags")):
        raise SimError(f"{checkout}/bindings/setup.py lists no include/fw_sources/extra_compile_args; "
                       "this firmware version's bindings are not supported (use a 2024 or later checkout)")
    return found["include"], found["fw_sources"], found["flags"]


def _swig() -> str:
    here = Path(sys.executable).parent / "swig"     # a virtual environment's swig, not on PATH
    found = shutil.which("swig") or (str(here) if here.is_file() else None)
    if found is None:
        raise SimError("swig not found (needed to build the firmware's Python bindings); "
                       "run `pip install 'crazy_safegil[firmware]'` (or `pip install swig`)")
    return found


def _run(cmd: list[str], cwd: Path, what: str, log: Path) -> None:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    try:
        out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=900, env=env)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SimError(f"building the firmware bindings failed at {what} ({exc}); install make and a C compiler")
    with log.open("a") as f:
        f.write(f"$ {' '.join(cmd)}\n{out.stdout}{out.stderr}\n")
    if out.returncode != 0:
        last = (out.stderr.strip() or out.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise SimError(f"building the firmware bindings failed at {what}: {last[0][:200]} (full log: {log})")


def build(checkout: str | os.PathLike) -> Path:
    """The cache folder holding cffirmware.py and _cffirmware*.so for this checkout, built if missing."""
    src = check_checkout(checkout)
    key = checkout_key(src)
    final = cache_root() / key
    if (final / "cffirmware.py").is_file():
        return final
    swig = _swig()
    include, sources, flags = _setup_lists(src)
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key[:12]}-", dir=root))
    except OSError as exc:
        raise SimError(f"cannot write the firmware bindings cache {root} ({exc.strerror}); "
                       "set SAFEGIL_FW_CACHE to a writable folder") from None
    log = tmp / "build.log"
    try:
        kb = tmp / "kbuild"
        _run(["make", "-s", f"KBUILD_OUTPUT={kb}", "cf2_defconfig", "silentoldconfig"], src, "make cf2_defconfig", log)
        inc = [str(kb / "include/generated") if i == "build/include/generated" else str(src / i) for i in include]
        _run([swig, "-python", *[f"-I{i}" for i in inc], "-outdir", str(tmp), "-o", str(tmp / "cffirmware_wrap.c"),
              str(src / "bindings/cffirmware.i")], tmp, "swig", log)
        all_sources = [str(src / s) for s in sources] + [str(tmp / "cffirmware_wrap.c")]
        setup = (
            "from setuptools import setup, Extension\n"
            f"setup(name='cffirmware', script_args=['build_ext', '-q', '-j', '2', '--build-lib', {str(tmp)!r},"
            f" '--build-temp', {str(tmp / 'obj')!r}],\n"
            f"      ext_modules=[Extension('_cffirmware', include_dirs={inc!r},\n"
            f"                             sources={all_sources!r},"
            f"\n                             extra_compile_args={flags!r})])\n")
        (tmp / "build_ext.py").write_text(setup)
        _run([sys.executable, str(tmp / "build_ext.py")], tmp, "compiling", log)
        shutil.rmtree(tmp / "obj", ignore_errors=True)
        shutil.rmtree(kb, ignore_errors=True)
        try:
            os.rename(tmp, final)
        except OSError:                  # another process finished the same build first
            if not (final / "cffirmware.py").is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def load(checkout: str | os.PathLike) -> types.ModuleType:
    """A fresh `cffirmware` module of the checkout (its own controller statics), built through the cache."""
    folder = build(checkout)
    so = next(folder.glob("_cffirmware*.so"), None)
    if so is None:
        raise SimError(f"the firmware bindings cache {folder} is incomplete; delete that folder and run again")
    pkg_name = f"_crazy_safegil_fw{next(_copies)}"
    with tempfile.TemporaryDirectory(prefix="cffirmware-") as tmp:
        shutil.copy(so, Path(tmp) / so.name)       # a new path: dlopen gives it statics of its own
        shutil.copy(folder / "cffirmware.py", Path(tmp) / "cffirmware.py")
        pkg = types.ModuleType(pkg_name)
        pkg.__path__ = [tmp]
        sys.modules[pkg_name] = pkg
        try:
            mod = importlib.import_module(f"{pkg_name}.cffirmware")
        except ImportError as exc:
            raise SimError(f"the firmware bindings in {folder} do not load ({exc}); delete that folder and run again") \
                from None
    return mod
