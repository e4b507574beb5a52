"""The generated forward pass (cmlp.FORWARD, four outputs on four accumulators) against the plain one
it replaced (one output at a time, one accumulator), both compiled with the host build's flags:
the outputs must be equal bit for bit, NaN/inf inputs and widths that are not multiples of 4 included."""
from __future__ import annotations

import ctypes
import subprocess

import numpy as np
import pytest

from crazy_safegil import cbuild
from crazy_safegil.export.cmlp import FORWARD, forward_source, header_block, weights_file
from crazy_safegil.export.fold import FoldedPolicy, Layer

# The forward pass as generated before the grouping (commit ac9b93d), kept as the reference.
REFERENCE_FORWARD = r"""void @P@_forward(const float *in, float *out)
{
    static float buf[2][@PU@_MAX_WIDTH];
    int i, o, l;
    for (i = 0; i < @PU@_INPUT_DIM; ++i) {
        float v = in[i];
        if (!@P@_finite(v)) {
            for (o = 0; o < @PU@_OUTPUT_DIM; ++o) {
                out[o] = @P@_nan();
            }
            return;
        }
        if (v < @P@_model.input_lo[i]) {
            v = @P@_model.input_lo[i];
        } else if (v > @P@_model.input_hi[i]) {
            v = @P@_model.input_hi[i];
        }
        buf[0][i] = v;
    }
    for (l = 0; l < @PU@_NUM_LAYERS; ++l) {
        const @P@_layer_t *layer = &@P@_model.layers[l];
        const float *x = buf[l & 1];
        float *y = (l == @PU@_NUM_LAYERS - 1) ? out : buf[(l + 1) & 1];
        const int n_in = (int)layer->in_dim;
        const int n_out = (int)layer->out_dim;
        for (o = 0; o < n_out; ++o) {
            const float *w = layer->weight + o * n_in;
            float acc = layer->bias[o];
            for (i = 0; i + 4 <= n_in; i += 4) {
                acc += w[i] * x[i];
                acc += w[i + 1] * x[i + 1];
                acc += w[i + 2] * x[i + 2];
                acc += w[i + 3] * x[i + 3];
            }
            for (; i < n_in; ++i) {
                acc += w[i] * x[i];
            }
            if (layer->activation == @PU@_ACT_TANH) {
                acc = @P@_tanh(acc);
            } else if (layer->activation == @PU@_ACT_RELU) {
                acc = acc > 0.0f ? acc : 0.0f;
            }
            y[o] = acc;
        }
    }
}
"""

SHIM = r"""#include "net.h"
void net_forward_batch(int n, const float *in, float *out);
void net_forward_batch(int n, const float *in, float *out)
{
    int k;
    for (k = 0; k < n; ++k) {
        net_forward(in + k * NET_INPUT_DIM, out + k * NET_OUTPUT_DIM);
    }
}
"""


def reference_source(prefix: str) -> str:
    """FORWARD's helpers (finite, nan, tanh) with the reference forward pass."""
    helpers = FORWARD[:FORWARD.index("void @P@_forward(")]
    return (helpers + REFERENCE_FORWARD).replace("@P@", prefix).replace("@PU@", prefix.upper())


def random_net(n_in, hidden, n_out, acts, seed) -> FoldedPolicy:
    rng = np.random.default_rng(seed)
    widths = [n_in, *hidden, n_out]
    layers = []
    for k, (i, o) in enumerate(zip(widths[:-1], widths[1:])):
        w = (rng.standard_normal((o, i)) * 1.5 / np.sqrt(i)).astype(np.float32)
        b = (rng.standard_normal(o) * 0.3).astype(np.float32)
        layers.append(Layer(w, b, acts[k % len(acts)] if k < len(widths) - 2 else "none"))
    lo = (-1.0 - rng.random(n_in)).astype(np.float32)
    hi = (1.0 + 3.0 * rng.random(n_in)).astype(np.float32)
    return FoldedPolicy(tuple(f"f{k}" for k in range(n_in)), layers, lo, hi)


def build(tmp, m: FoldedPolicy, forward: str):
    """net.c (= `forward`), net_weights.c and the shim with the host's object flags -> a ctypes lib."""
    tmp.mkdir()
    (tmp / "net.h").write_text("#ifndef NET_H\n#define NET_H\n#include <stdint.h>\n" + header_block("net", m)
                               + "#endif\n")
    (tmp / "net_weights.c").write_text(weights_file("net", m, "test network"))
    (tmp / "net.c").write_text('#include "net.h"\n\n' + forward)
    (tmp / "shim.c").write_text(SHIM)
    cc = cbuild.find_cc()
    objs = []
    for src in ("net.c", "net_weights.c", "shim.c"):
        obj = tmp / src.replace(".c", ".o")
        r = subprocess.run([cc, *cbuild.OBJECT_FLAGS, "-I", str(tmp), str(tmp / src), "-o", str(obj)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        objs.append(str(obj))
    so = tmp / "libnet.so"
    subprocess.run([cc, *cbuild.LINK_FLAGS, *objs, "-o", str(so)], check=True, timeout=120)
    lib = ctypes.CDLL(str(so))
    f32p = np.ctypeslib.ndpointer(np.float32, flags="C_CONTIGUOUS")
    lib.net_forward_batch.argtypes = [ctypes.c_int, f32p, f32p]
    lib.net_forward_batch.restype = None

    def forward_batch(x):
        out = np.empty((x.shape[0], m.n_out), np.float32)
        lib.net_forward_batch(x.shape[0], np.ascontiguousarray(x, np.float32), out)
        return out
    return forward_batch


def inputs(m: FoldedPolicy, n: int, seed: int) -> np.ndarray:
    """Inside and beyond the clamp range, huge, tiny, signed zeros, and in about a tenth of the rows
    one NaN or +-inf."""
    rng = np.random.default_rng(seed)
    lo, hi = m.in_lo.astype(np.float64), m.in_hi.astype(np.float64)
    x = lo - 0.5 * (hi - lo) + 2.0 * (hi - lo) * rng.random((n, m.n_in))
    special = np.array([np.nan, np.inf, -np.inf, 3e38, -3e38, 1e-40, -0.0, 0.0])
    pick = rng.random((n, m.n_in)) < 0.02
    x[pick] = rng.choice(special, pick.sum())
    return x.astype(np.float32)


@pytest.mark.parametrize("n_in, hidden, n_out, acts", [
    (14, (32, 32, 32), 2, ("tanh",)),           # the default policy
    (5, (5, 7), 2, ("tanh", "relu")),
    (7, (7, 5, 9), 1, ("relu", "none", "tanh")),
    (6, (64, 64, 64), 1, ("tanh",)),            # the guidance network's shape
    (3, (4, 8), 5, ("tanh",)),
    (9, (13,), 11, ("relu",)),
])
def test_grouped_forward_is_bit_identical_to_the_plain_one(tmp_path, n_in, hidden, n_out, acts):
    m = random_net(n_in, hidden, n_out, acts, seed=n_in * 100 + n_out)
    new = build(tmp_path / "new", m, forward_source("net"))
    ref = build(tmp_path / "ref", m, reference_source("net"))
    x = inputs(m, 20_000, seed=1)
    got, want = new(x), ref(x)
    finite_rows = np.isfinite(x).all(axis=1)
    assert (~finite_rows).sum() > 100 and np.isnan(got[~finite_rows]).all()
    assert np.isfinite(got[finite_rows]).all() and np.abs(got[finite_rows]).max() > 0.1   # a real signal
    np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))
