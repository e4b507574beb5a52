"""Writing files and output folders so that a crash leaves the old one or the new one, never half of
one, and no command replaces anything it did not make.

The one set of rules for every output (train, guidance build, export, reach, plots, sim-eval, study,
fly's datasets, demo), checked before any work starts:

- An output folder a command makes carries a marker file (MARKER_FILE) naming the kind of output
  and the sha256 of every file the command put there. `--overwrite` (or a rebuild) replaces such a
  folder only when the marker's content says it is that kind and the folder holds nothing else:
  a notes file, a dataset, an edited config, a folder without a marker are all refused.
- An output file is replaced only when its content says this project wrote it (`made_here`).
- `.`, `..` (any folder the command runs in or under), the home folder and `/` are never an
  output folder; no output may be, hold or lie inside a dataset (a folder with meta/info.json).
- Nothing is written through a symbolic link: a link where an output, a lock or a journal goes is
  refused (O_NOFOLLOW where a file is opened in place).
- Every file is created 0666 & ~umask and every folder 0777 & ~umask, as `open` and `mkdir` do: the
  temporary files and folders an output is built in (mkstemp, mkdtemp: 0600 and 0700) are given
  those modes (make_temp_dir, atomic_write_bytes), so a lab's group or a web server can read them.
"""
from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

from crazy_safegil.errors import UserError
from crazy_safegil.validate import parse_json

MARKER_FILE = ".safegil-output.json"
MADE_BY = "crazy_safegil"
# What makes a folder a dataset (is_dataset, which dataset/store.py uses too): files.py sits upstream
# of the dataset layer, so the mark is named here.
DATASET_MARK = ("meta", "info.json")
# The headers of the generated C (export/cgen.py, cmlp.py, guidance_c.py) name their command.
GENERATED_C_MARKS = (b"`safegil export`", b"`safegil guidance export`")
SNIFF_BYTES = 65536          # how much of a file is read to see who wrote it
MAX_MARKER_BYTES = 1 << 20
FILE_MODE, DIR_MODE = 0o666, 0o777     # before the umask, as open() and mkdir() create them
_UMASK_LOCK = threading.Lock()


# ---------------------------------------------------------------------- modes
def current_umask() -> int:
    """The process's umask. Linux tells it in /proc/self/status; elsewhere os.umask is the only way,
    and it reads by setting, so it is set and put back under a lock (another thread of this module
    never sees the stand-in value)."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def make_temp_dir(parent: str | Path, prefix: str) -> Path:
    """A new folder in `parent` to build an output in before it is published (publish_dir): unique
    and made exclusively like tempfile.mkdtemp, but with the mode a plain mkdir gives."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, DIR_MODE & ~current_umask())
    return tmp


# ---------------------------------------------------------------------- no links
def refuse_link(path: str | Path, what: str = "output") -> Path:
    """`path`, unless it is a symbolic link (UserError): nothing is written through a link, whose
    target could be any file (as root: any file on the machine)."""
    path = Path(path)
    if path.is_symlink():
        raise UserError(f"{path} is a symbolic link; the {what} is never written through a link "
                        f"(it would change {os.readlink(path)!r}); remove the link or choose another path")
    return path


def open_nofollow(path: str | Path, flags: int, mode: int = FILE_MODE, what: str = "file") -> int:
    """os.open(path, flags | O_NOFOLLOW): a link at `path` is refused (UserError), not followed."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            refuse_link(path, what)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file beside `path`, fsync, then rename over it (atomic on POSIX). A link
    at `path` is refused; the temporary file is created exclusively (never through a link). A file
    written into a folder a command made is added to that folder's marker."""
    path = refuse_link(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE & ~current_umask())       # mkstemp's 0600 is for secrets, not outputs
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if path.name != MARKER_FILE and (path.parent / MARKER_FILE).is_file():
        record_output(path)


# ---------------------------------------------------------------------- where an output may go
def is_dataset(path: str | Path) -> bool:
    """Whether the folder `path` is a dataset (it holds meta/info.json)."""
    return Path(path).joinpath(*DATASET_MARK).is_file()


def dataset_at_or_above(path: str | Path) -> Path | None:
    """The dataset folder that is `path` or holds it, if any."""
    p = Path(os.path.abspath(path))
    return next((d for d in (p, *p.parents) if is_dataset(d)), None)


def check_output_place(path: str | Path, flag: str = "--out") -> Path:
    """Refuse (UserError) an output at a place no command may write: the folder the command runs
    in or any above it (`.`, `..`), the home folder, `/`, a symbolic link, or anywhere inside a
    dataset. Returns `path` with `.` and `..` resolved (so it has a name)."""
    given = Path(path)
    refuse_link(given)
    p = Path(os.path.abspath(given))
    cwd = Path.cwd()
    if p == cwd or p in cwd.parents:
        raise UserError(f"{flag} {given} is the folder this command runs in (or one above it); "
                        f"give a new folder's name, e.g. {flag} out/run")
    if p == Path.home() or p == Path(p.anchor):
        raise UserError(f"{flag} {given} is {'the home folder' if p == Path.home() else 'the root folder'}; "
                        f"give a new folder's name inside it")
    ds = dataset_at_or_above(p.parent)
    if ds is not None:
        raise UserError(f"{flag} {given} is inside the dataset {ds}; nothing but the dataset's own writer "
                        f"writes there: choose a path outside it")
    return p


# ---------------------------------------------------------------------- output folders
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    fd = open_nofollow(path, os.O_RDONLY)
    with os.fdopen(fd, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _entries(folder: Path) -> dict[str, Path]:
    """Every file and link under `folder` by its relative path (folders themselves left out)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in filenames + [d for d in dirnames if os.path.islink(os.path.join(dirpath, d))]:
            p = Path(dirpath) / name
            out[p.relative_to(folder).as_posix()] = p
    return out


def read_marker(folder: str | Path) -> dict | None:
    """The marker of `folder` ({"made_by", "kind", "files": {relative path: sha256}}), or None when
    it has none or the file is not one."""
    path = Path(folder) / MARKER_FILE
    if path.is_symlink() or not path.is_file() or path.stat().st_size > MAX_MARKER_BYTES:
        return None
    try:
        m = parse_json(path.read_bytes(), str(path))
    except (OSError, UserError):
        return None
    if not (m.get("made_by") == MADE_BY and isinstance(m.get("kind"), str)
            and isinstance(m.get("files"), dict) and all(isinstance(v, str) for v in m["files"].values())):
        return None
    return m


def _write_marker(folder: Path, kind: str, files: dict[str, str]) -> None:
    body = {"made_by": MADE_BY, "kind": kind, "files": dict(sorted(files.items())),
            "note": "written by crazy_safegil: the files this command made here; with this marker, and "
                    "nothing else in the folder, the command may replace the folder"}
    atomic_write_bytes(folder / MARKER_FILE, (json.dumps(body, indent=1) + "\n").encode())


def check_output_dir(out: str | Path, kind: str, overwrite: bool = True, flag: str = "--out") -> Path:
    """Where a command may make (or replace) the output folder `out` of kind `kind` (e.g. "training
    run"): new, empty, or (with `overwrite`) a folder this kind of command made holding nothing
    else. Anything else is refused (UserError), before the work starts. Returns the folder's path."""
    p = check_output_place(out, flag)
    given = Path(out)
    if not p.exists():
        return p
    if not p.is_dir():
        raise UserError(f"{flag} {given} is a file, not a {kind} folder; choose another {flag}")
    entries = _entries(p)
    if not entries:
        return p
    if is_dataset(p):
        raise UserError(f"{flag} {given} holds a dataset; it is never replaced: choose another {flag}")
    if not overwrite:
        raise UserError(f"{flag} {given} exists and is not empty; choose another {flag} or pass --overwrite")
    marker = read_marker(p)
    if marker is None or marker["kind"] != kind:
        what = f"a {marker['kind']}" if marker else "not something this command made (no output marker)"
        raise UserError(f"{flag} {given} exists and is {what}, not a {kind}; it is left alone: choose "
                        f"another {flag} or remove it yourself")
    for rel, path in sorted(entries.items()):
        if rel == MARKER_FILE:
            continue
        if rel not in marker["files"] or path.is_symlink() or _sha256(path) != marker["files"][rel]:
            reason = "added after" if rel not in marker["files"] else "changed since"
            raise UserError(f"{flag} {given} holds {rel}, {reason} the {kind} was made; nothing there is "
                            f"replaced: move your files out, choose another {flag}, or remove it yourself")
    return p


def check_replaceable(out: str | Path, kind: str, flag: str = "--out") -> Path:
    """check_output_dir for a command that always replaces its own output (a rebuild)."""
    return check_output_dir(out, kind, overwrite=True, flag=flag)


def publish_dir(tmp: str | Path, out: str | Path, kind: str) -> None:
    """Put the finished folder `tmp` at `out` with its marker (the kind and every file's sha256).
    An existing `out` (checked with check_output_dir) is renamed aside first and deleted only once
    the new one is in place."""
    tmp, out = Path(tmp), Path(os.path.abspath(out))
    _write_marker(tmp, kind, {rel: _sha256(p) for rel, p in _entries(tmp).items() if rel != MARKER_FILE})
    if not out.exists():
        os.replace(tmp, out)
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


def record_output(path: str | Path) -> None:
    """Add the file (or every file of the folder) `path`, just written by a command, to the marker
    of the output folder it lies in, so that replacing that folder later knows it as made there."""
    p = Path(os.path.abspath(path))
    for d in p.parents:
        marker = read_marker(d)
        if marker is not None:
            files = dict(marker["files"])
            items = _entries(p).items() if p.is_dir() else [(p.name, p)]
            base = p.relative_to(d)
            for rel, f in items:
                key = base.as_posix() if not p.is_dir() else (base / rel).as_posix()
                files[key] = _sha256(f)
            _write_marker(d, marker["kind"], files)
            return
        if (d / MARKER_FILE).exists() or is_dataset(d):
            return


# ---------------------------------------------------------------------- output files
def made_here(path: str | Path) -> bool:
    """Whether the file's content says this project wrote it: a JSON object with "made_by":
    "crazy_safegil"; a value file of `safegil reach` (an .npz with values and meta); or, in its
    first 64 KiB, the project's name (figures' Software/Creator metadata, ONNX producer_name) or
    the generated-C header (`safegil export`, `safegil guidance export`)."""
    path = Path(path)
    try:
        fd = open_nofollow(path, os.O_RDONLY)
    except (OSError, UserError):
        return False
    with os.fdopen(fd, "rb") as f:
        head = f.read(SNIFF_BYTES)
        if head.startswith(b"PK"):
            try:
                f.seek(0)
                names = set(zipfile.ZipFile(f).namelist())
                return {"values.npy", "meta.npy", "dbar.npy"} <= names
            except (zipfile.BadZipFile, OSError, ValueError):
                return False
    if head.lstrip().startswith(b"{"):             # JSON: only with its "made_by" key (written first)
        return f'"made_by": "{MADE_BY}"'.encode() in head
    return MADE_BY.encode() in head or any(t in head for t in GENERATED_C_MARKS)


def check_output_file(path: str | Path, overwrite: bool = True, flag: str = "--out",
                      kind: str = "output file") -> Path:
    """Where a command may write (or replace) the output file `path`: a new file, or (with
    `overwrite`; commands without the flag pass True) one this project wrote (`made_here`), at a
    place check_output_place allows. Call it before the work starts."""
    given = Path(path)
    check_output_place(given, flag)
    if given.is_dir():
        raise UserError(f"{flag} {given} is a folder; give a file name")
    if given.exists():
        if not overwrite:
            raise UserError(f"{flag} {given} exists; pass --overwrite to replace it, or choose another name")
        if not made_here(given):
            raise UserError(f"{flag} {given} exists and is not a {kind} this project wrote; it is left alone: "
                            f"choose another name or remove it yourself")
    return given


def check_new_file(path: str | Path, overwrite: bool, flag: str = "--out") -> Path:
    """check_output_file for a command with an --overwrite flag."""
    return check_output_file(path, overwrite, flag)


def figure_path(path: str | Path, flag: str = "--out") -> Path:
    """Where save_figure writes `path` (a path without a suffix gets .png, as savefig would do
    silently), checked as an output file (check_output_file): call it before drawing."""
    path = Path(path)
    if not path.suffix:
        path = path.with_name(path.name + ".png")
    return check_output_file(path, True, flag, "figure")


def save_figure(fig, path: str | Path) -> Path:
    """Save a matplotlib figure atomically, at figure_path(path). Its metadata names this project
    (made_here). Returns the path actually written, so what is printed is what is on disk."""
    path = figure_path(path)
    fmt = path.suffix[1:].lower()
    meta = {"png": {"Software": MADE_BY}, "pdf": {"Creator": MADE_BY}, "svg": {"Creator": MADE_BY}}.get(fmt)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=fig.dpi if fig.dpi else 110, bbox_inches="tight", metadata=meta)
    atomic_write_bytes(path, buf.getvalue())
    return path
