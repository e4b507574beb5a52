"""Value-function files (.npz, no pickle).

Arrays:
    values    float32 [n_dbar, *shape]   V*(x; dbar) on the grid
    lo, hi    float64 [n]                grid bounds (state units)
    shape     int64   [n]                points per axis
    periodic  bool    [n]                periodic axes (their end point excluded)
    dbar      float64 [n_dbar]           the levels, strictly increasing, >= 0
    meta      0-d unicode string         JSON object: system, parameters, scene,
                                         scheme, horizon, converged, max_change,
                                         wall_time, version (and more, optional)
Loading checks every one of these and raises UserError saying what is wrong.
"""
from __future__ import annotations

import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import torch

from crazy_safegil import __version__, validate
from crazy_safegil.errors import UserError
from crazy_safegil.files import atomic_write_bytes
from crazy_safegil.reach.grid import Grid
from crazy_safegil.reach.query import ValueFunction
from crazy_safegil.reach.systems import make_system

KEYS = ("values", "lo", "hi", "shape", "periodic", "dbar", "meta")
META_KEYS = ("system", "parameters", "scene", "scheme", "horizon", "converged", "max_change",
             "wall_time", "version")


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def npz_path(path: str | Path) -> Path:
    """Where save() writes for `path`: .npz added if missing."""
    path = Path(path)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def save(path: str | Path, vf: ValueFunction) -> Path:
    """Write vf (values, grid, levels, meta) to path (.npz added if missing)."""
    path = npz_path(path)
    meta = {"version": __version__, "system": vf.system.name, "parameters": vf.system.params()}
    meta.update(vf.meta)
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise UserError(f"cannot save: meta lacks {', '.join(missing)}")
    g = vf.grid
    arrays = {
        "values": vf.values.detach().to("cpu", torch.float32).numpy(),
        "lo": np.asarray(g.lo, dtype=np.float64),
        "hi": np.asarray(g.hi, dtype=np.float64),
        "shape": np.asarray(g.shape, dtype=np.int64),
        "periodic": np.asarray(g.periodic, dtype=bool),
        "dbar": np.asarray(vf.levels, dtype=np.float64),
        "meta": np.asarray(json.dumps(_json_safe(meta), sort_keys=True)),
    }
    buf = io.BytesIO()            # a file handle, so numpy does not append another .npz
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())        # never through a link, never half a file
    return path


def _bad(path, what):
    return UserError(f"{path}: {what}")


def _check_sizes(path: Path) -> None:
    """Every array's header must claim no more bytes than its member holds: a forged header (a
    shape of terabytes) would otherwise be allocated before anything is read."""
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                continue
            try:
                with zf.open(info) as fh:
                    fmt = np.lib.format
                    version = fmt.read_magic(fh)
                    read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                    shape, _, dtype = read(fh)
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
                raise _bad(path, f"array {info.filename[:-4]!r} has no readable header ({exc})") from None
            nbytes = math.prod(shape) * dtype.itemsize
            if nbytes > info.file_size:
                raise _bad(path, f"array {info.filename[:-4]!r} claims shape {shape} ({nbytes} bytes) but holds "
                                 f"{info.file_size} bytes: a corrupt or forged file")


def load(path: str | Path, device: str | torch.device = "cpu") -> ValueFunction:
    """Read and check a value-function file; rebuild the system from its meta."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such file; make one with `safegil reach ... --out {path}`")
    with open(path, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":  # an .npz is a zip archive; anything else is not ours
            raise _bad(path, "not a readable .npz file (no zip header); make one with `safegil reach`")
    try:
        _check_sizes(path)
        with np.load(path, allow_pickle=False) as npz:
            present = set(npz.files)
            missing = [k for k in KEYS if k not in present]
            if missing:
                raise _bad(path, f"not a value-function file: missing {', '.join(missing)} "
                                 f"(has {', '.join(sorted(present)) or 'nothing'})")
            arr = {k: npz[k] for k in KEYS}
    except UserError:
        raise
    except ValueError as exc:
        # an object array, which would need pickle to load
        raise _bad(path, f"holds data that needs pickle ({exc}); only plain arrays are accepted") from None
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise _bad(path, f"not a readable .npz file ({exc})") from None

    values, lo, hi, shape, periodic, dbar = (arr[k] for k in KEYS[:-1])
    if values.dtype != np.float32:
        raise _bad(path, f"values must be float32, got {values.dtype}")
    n = values.ndim - 1
    if n < 1:
        raise _bad(path, f"values must have shape [n_dbar, *grid], got {values.shape}")
    for name, a, kinds in (("lo", lo, "f"), ("hi", hi, "f"), ("shape", shape, "iu"), ("periodic", periodic, "b"),
                           ("dbar", dbar, "f")):
        if a.dtype.kind not in kinds:
            expected = {"f": "float", "iu": "integer"}.get(kinds, "bool")
            raise _bad(path, f"{name} has dtype {a.dtype}; expected {expected}")
        if a.ndim != 1:
            raise _bad(path, f"{name} must be 1-D, got shape {a.shape}")
    for name, a in (("lo", lo), ("hi", hi), ("shape", shape), ("periodic", periodic)):
        if a.shape[0] != n:
            raise _bad(path, f"{name} has {a.shape[0]} entries but values have {n} grid axes")
    if tuple(int(s) for s in shape) != tuple(values.shape[1:]):
        raise _bad(path, f"shape {tuple(int(s) for s in shape)} does not match values {values.shape[1:]}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo < hi).all()):
        raise _bad(path, f"grid bounds must be finite with lo < hi (lo={lo.tolist()}, hi={hi.tolist()})")
    if dbar.shape[0] != values.shape[0]:
        raise _bad(path, f"{dbar.shape[0]} dbar levels but {values.shape[0]} value slices")
    if not np.isfinite(dbar).all() or (dbar < 0).any() or (np.diff(dbar) <= 0).any():
        raise _bad(path, f"dbar levels must be finite, >= 0 and strictly increasing, got {dbar.tolist()}")
    if not np.isfinite(values).all():
        raise _bad(path, f"values hold {int((~np.isfinite(values)).sum())} non-finite entries")

    meta_arr = arr["meta"]
    if meta_arr.dtype.kind != "U" or meta_arr.ndim != 0:
        raise _bad(path, f"meta must be a JSON string (0-d unicode array), got dtype {meta_arr.dtype} "
                         f"shape {meta_arr.shape}")
    try:
        meta = validate.parse_json(str(meta_arr), "meta")
    except UserError as exc:
        raise _bad(path, str(exc)) from None
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise _bad(path, f"meta lacks {', '.join(missing)}")
    if not isinstance(meta["parameters"], dict):
        raise _bad(path, "meta.parameters must be an object")
    try:
        system = make_system(str(meta["system"]), **meta["parameters"])
    except UserError as exc:
        raise _bad(path, f"meta describes a system this version cannot rebuild: {exc}") from None
    if system.state_dim != n:
        raise _bad(path, f"system {system.name!r} has {system.state_dim} state axes, the file {n}")
    try:
        grid = Grid.make(lo.tolist(), hi.tolist(), [int(s) for s in shape], periodic.tolist())
    except UserError as exc:
        raise _bad(path, f"bad grid: {exc}") from None
    return ValueFunction(torch.from_numpy(values).to(device), grid, dbar.tolist(), system, meta)
