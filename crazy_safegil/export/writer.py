"""`safegil export`: a training run -> ONNX file and C directory, checked, then written atomically.

Everything is generated and checked in memory first (fold, ONNX checker, onnxruntime against the
torch model on seeded inputs); only then are files written, each to a temporary name renamed into
place (a new C directory is built as a temporary sibling and renamed whole). A failure leaves no
partial output.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import torch

from crazy_safegil.export import ExportError
from crazy_safegil.export.cgen import generate_c
from crazy_safegil.export.fold import FoldedPolicy, fold
from crazy_safegil.export.onnx_io import to_onnx_bytes
from crazy_safegil.files import (
    atomic_write_bytes,
    check_output_file,
    check_output_place,
    make_temp_dir,
    record_output,
)
from crazy_safegil.train.policy import load_run

C_FILES = ("policy.h", "policy_weights.c", "policy.c")


def sample_inputs(policy: FoldedPolicy, n: int, seed: int = 0) -> np.ndarray:
    """Seeded float32 inputs covering the clamp range and 20 % beyond it on each side."""
    rng = np.random.default_rng(seed)
    lo, hi = policy.in_lo.astype(np.float64), policy.in_hi.astype(np.float64)
    span = hi - lo
    return (lo - 0.2 * span + 1.4 * span * rng.random((n, policy.n_in))).astype(np.float32)


def onnx_outputs(onnx_bytes: bytes, x: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_bytes, opts, providers=["CPUExecutionProvider"])
    return sess.run(None, {"input": np.asarray(x, np.float32)})[0]


def check_onnx(model, policy: FoldedPolicy, onnx_bytes: bytes, n: int = 2000) -> float:
    """Max abs difference ONNX vs torch on seeded inputs; ExportError when above tolerance."""
    x = sample_inputs(policy, n, seed=1)
    with torch.no_grad():
        ref = model(torch.from_numpy(x)).numpy()
    got = onnx_outputs(onnx_bytes, x)
    if not np.allclose(got, ref, rtol=1e-4, atol=1e-5):
        raise ExportError(f"ONNX and torch disagree (max |diff| {np.abs(got - ref).max():.3g} deg); "
                          f"this is a bug in the exporter, please report it")
    return float(np.abs(got - ref).max())


def check_c_dir(c_dir, names, flag: str = "--c", overwrite: bool = True) -> Path:
    """Where the C files `names` may go (before any work): a new folder, or an existing one (e.g.
    firmware_policy/src) whose files of those names, if any, were generated here (and, without
    `overwrite`, are not there at all); never a file, a link, nor a place crazy_safegil/files.py
    refuses (inside a dataset, `.`, home)."""
    c_dir = Path(c_dir)
    check_output_place(c_dir, flag)
    if c_dir.exists() and not c_dir.is_dir():
        raise ExportError(f"{flag} {c_dir} is a file; give a directory")
    for name in names:
        if (c_dir / name).exists() or (c_dir / name).is_symlink():
            check_output_file(c_dir / name, overwrite, flag, "generated C file")
    return c_dir


def write_c_dir(c_dir: Path, files: dict[str, str]) -> None:
    c_dir = check_c_dir(c_dir, list(files))
    if not c_dir.exists():
        c_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp = make_temp_dir(c_dir.parent, f".{c_dir.name}.")
        try:
            for name, text in files.items():
                (tmp / name).write_text(text)
            os.replace(tmp, c_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        record_output(c_dir)              # a C folder inside another output is part of it
        return
    for name, text in files.items():          # an existing folder (e.g. firmware_policy/src): file by file
        atomic_write_bytes(c_dir / name, text.encode())


def export_model(model, features, onnx_path=None, c_dir=None, meta: dict | None = None) -> dict:
    """Export a PolicyMLP; returns a summary (paths, digest, max ONNX-vs-torch error)."""
    if onnx_path is None and c_dir is None:
        raise ExportError("nothing to write: give --onnx FILE.onnx and/or --c DIR")
    if onnx_path is not None and Path(onnx_path).is_dir():
        raise ExportError(f"--onnx {onnx_path} is a directory; give a file name like out/policy.onnx")
    if onnx_path is not None:
        check_output_file(onnx_path, True, "--onnx", "ONNX model")
    if c_dir is not None:
        check_c_dir(c_dir, C_FILES)
    policy = fold(model, features)
    files = generate_c(policy, meta)
    onnx_bytes = to_onnx_bytes(policy)
    err = check_onnx(model, policy, onnx_bytes)
    if onnx_path is not None:
        atomic_write_bytes(Path(onnx_path), onnx_bytes)
    if c_dir is not None:
        write_c_dir(Path(c_dir), files)
    return {"onnx": str(onnx_path) if onnx_path else None, "c_dir": str(c_dir) if c_dir else None,
            "digest": policy.digest(), "onnx_vs_torch_max_abs_deg": err, "n_in": policy.n_in,
            "features": list(policy.features), "macs": sum(la.weight.size for la in policy.layers)}


def export_run(run_dir, onnx_path=None, c_dir=None) -> dict:
    model, config = load_run(run_dir)
    meta = {"run": Path(run_dir).resolve().name, "model sha256": config.get("model_sha256", "?"),
            "features": ", ".join(config["features"])}
    return export_model(model, config["features"], onnx_path, c_dir, meta)
