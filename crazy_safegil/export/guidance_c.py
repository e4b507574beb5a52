"""`safegil guidance export DIR --c OUT`: the distilled guidance network and the published on-board
4-corner search as C99 for the Crazyflie app (guidance.h, guidance_weights.c, guidance.c).

The network goes through the policy's exporter: folded to plain float32 layers (`FoldedPolicy`,
normalisation and V scale folded in), C from `cmlp`, the same ONNX builder, the same host build
and the same check (host-built C against onnxruntime on 10,000 seeded inputs), and files written
only after every check passed, each folder whole or not at all.

What the C does per call of `guidance_step` (the app calls it every 10 ms):
- dbar ~ U(0, dmax) from the app's own xorshift32 stream (resampled every step, as published);
- `guidance_search`: the state (x, y, vx, vy) is clamped to the guidance domain; V(x; dbar) is
  evaluated, then the state is stepped over the host's lookahead (guidance.runtime.LOOKAHEAD_S)
  with the acceleration of the pilot's command plus each of the 4 corner disturbances
  (+-dbar x d_scale on roll and pitch) held, p + v h + a h^2/2, v + a h, under the planar model
  (ax = g tan(pitch), ay = -g tan(roll)), and the corner of lowest V is the d*. The lookahead, the
  corner table and its order (the first minimum wins) are generated from the host runtime's
  (`GuidanceRuntime`, mode "search": `lookahead_inputs`, `CORNERS`), so both pick the same d*
  except where two corners' V agree to float rounding;
- non-finite input: no disturbance, valid = 0.
The network's clamp box is the guidance domain widened by the reach of one lookahead (`search_box`),
so the stepped states (which leave the domain by up to that) are evaluated as the host evaluates
them, unclamped; the clamp only guards against a command beyond GUIDANCE_ANGLE_LIMIT_DEG.

The header carries what a user can get wrong: the scene it was built for (name, content hash and
a 32-bit id the firmware exposes as a read-only parameter) and the input layout (the policy
header's POLICY_STATE_LAYOUT); `guidance.onboard.check_guidance_c` refuses a folder that does not
match.
"""
from __future__ import annotations

import hashlib
import math
import tempfile
from pathlib import Path

import numpy as np
import torch

from crazy_safegil.export import ExportError
from crazy_safegil.export.cmlp import c_float, describe, forward_source, header_block, macs, weights_file
from crazy_safegil.export.fold import FoldedPolicy, Layer
from crazy_safegil.export.onnx_io import to_onnx_bytes
from crazy_safegil.export.writer import check_c_dir, onnx_outputs, write_c_dir
from crazy_safegil.guidance.network import INPUT_NAMES, ValueNet
from crazy_safegil.guidance.onboard import LOG_LAYOUT, CGuidance, scene_id, state_layout_id
from crazy_safegil.guidance.runtime import CORNERS, LOOKAHEAD_S, GuidanceError, load_meta, lookahead_inputs

WEIGHTS_FILE = "value_net.pt"
ANGLE_LIMIT_DEG = 60.0           # command + disturbance are clamped to this before tan (|tan| <= 1.74)
CHECK_TOL = dict(rtol=1e-4, atol=1e-4)     # V in m


def load_value_net(directory) -> tuple[ValueNet, dict]:
    """The distilled network of a `safegil guidance build` folder and its guidance.json."""
    d = Path(directory)
    if not d.is_dir():
        raise GuidanceError(f"{d} is not a folder; build a guidance model with `safegil guidance build "
                            f"--scene NAME --out {d}`")
    meta = load_meta(d)
    path = d / WEIGHTS_FILE
    if not path.is_file():
        raise GuidanceError(f"{path} is missing; rebuild the guidance model with `safegil guidance build`")
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
        net = ValueNet(meta["lo"], meta["hi"], tuple(meta["hidden"]))
        net.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise GuidanceError(f"{path} is not the weights of this guidance model ({str(exc).splitlines()[0][:80]}); "
                            f"rebuild it with `safegil guidance build`") from None
    return net.eval(), meta


def search_box(lo, hi, gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """The box (x, y, vx, vy) of every state the search evaluates: the domain [lo, hi] (m, m/s) widened
    by what one lookahead h with a held acceleration of at most g tan(ANGLE_LIMIT_DEG) can add:
    |v|max h + a h^2/2 in position, a h in velocity, plus 0.1 % for float rounding."""
    lo, hi = np.asarray(lo[:4], np.float64), np.asarray(hi[:4], np.float64)
    h, a = LOOKAHEAD_S, gravity_m_s2 * math.tan(math.radians(ANGLE_LIMIT_DEG))
    v_abs = np.maximum(np.abs(lo[2:]), np.abs(hi[2:]))
    reach = np.concatenate([v_abs * h + 0.5 * a * h * h, np.full(2, a * h)])
    reach += 1e-3 * (hi - lo + reach)
    return lo - reach, hi + reach


def fold_value_net(net: ValueNet, dbar_max: float, gravity_m_s2: float) -> FoldedPolicy:
    """ValueNet -> FoldedPolicy (inputs x, y, vx, vy, dbar in raw units, output V in m); its input box is
    search_box's, dbar in [0, dbar_max]."""
    c = net.center.detach().double().numpy()
    h = net.half_range.detach().double().numpy()
    s = float(net.v_scale)
    raw = [[la.weight.detach().double().numpy(), la.bias.detach().double().numpy(), "tanh"] for la in net.hidden]
    raw.append([net.out.weight.detach().double().numpy(), net.out.bias.detach().double().numpy(), "none"])
    for w, b, _ in raw:
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise ExportError("the guidance network has non-finite weights; rebuild it with `safegil guidance build`")
    w0 = raw[0][0] / h[None, :]
    raw[0][1] = raw[0][1] - w0 @ c
    raw[0][0] = w0
    raw[-1][0] = raw[-1][0] * s
    raw[-1][1] = raw[-1][1] * s
    layers = [Layer(np.ascontiguousarray(w.astype(np.float32)), b.astype(np.float32), a) for w, b, a in raw]
    for la in layers:
        if not (np.isfinite(la.weight).all() and np.isfinite(la.bias).all()):
            raise ExportError("folding the guidance network overflowed float32; rebuild it")
    box_lo, box_hi = search_box(c - h, c + h, gravity_m_s2)
    return FoldedPolicy(INPUT_NAMES, layers, np.append(box_lo, 0.0).astype(np.float32),
                        np.append(box_hi, dbar_max).astype(np.float32))


def _header(m: FoldedPolicy, meta: dict, prov: dict) -> str:
    cfg = meta["config"]
    lo, hi = meta["lo"], meta["hi"]
    src = {f"GUIDANCE_SRC_{n.upper()}": LOG_LAYOUT.index(f"stateEstimate.{n}") for n in ("x", "y", "vx", "vy")}
    domain = "\n".join(f"#define GUIDANCE_{n.upper()}_LO {c_float(lo[i])}\n#define GUIDANCE_{n.upper()}_HI "
                       f"{c_float(hi[i])}" for i, n in enumerate(INPUT_NAMES[:4]))
    lines = "\n".join(f" * {k}: {v}" for k, v in prov.items())
    return f"""/* guidance.h - the SAFE-GIL guidance network and the on-board 4-corner search for the Crazyflie.
 * Generated by `safegil guidance export`: do not edit; regenerate from the guidance build instead.
{lines}
 * arrays sha256: {m.digest()}
 *
 * Network: {describe(m)}.
 * V(x, y, vx, vy, dbar) in m, "metres to failure under the worst disturbance of level dbar".
 * Inputs in m, m/s and the dimensionless dbar; clamped to the domain widened by the reach of one
 * lookahead (every state the search evaluates lies inside).
 *
 * guidance_search(x4, dbar, cmd_deg, io): x4 = (x, y, vx, vy) (m, m/s; clamped to the domain
 * below), dbar clamped to [0, GUIDANCE_DBAR_MAX], cmd_deg = the pilot's (roll, pitch) in the cflib
 * send_setpoint sense (deg). V(x4; dbar) -> io->value_m; each corner disturbance
 * (+-dbar GUIDANCE_D_SCALE_DEG on roll and on pitch, signs and order: guidance_corner) steps the
 * state over h = GUIDANCE_LOOKAHEAD_S with the acceleration held (p + v h + a h^2/2, v + a h) under
 * the planar model (ax = g tan(pitch + d_pitch), ay = -g tan(roll + d_roll), the angle clamped to
 * +-GUIDANCE_ANGLE_LIMIT_DEG); the corner with the lowest V (the first on a tie) is d*:
 * io->d_roll_deg, io->d_pitch_deg, same sense as cmd_deg (the firmware's setpoint.attitude.pitch
 * is nose-up positive: add -d_pitch_deg to it). dbar = 0: no disturbance. 5 evaluations.
 * guidance_step(state_log, dmax, cmd_deg, rng, io): dbar = U(0, dmax) from *rng (xorshift32, never
 * 0), then guidance_search on stateEstimate x, y, vx, vy of state_log (the layout of
 * GUIDANCE_STATE_LAYOUT, the policy's POLICY_STATE_LAYOUT). Both return 0 with no disturbance on a
 * non-finite input.
 *
 * C99, float only, no C library, no malloc, no recursion; static buffers: call from one task.
 */
#ifndef SAFEGIL_GUIDANCE_H
#define SAFEGIL_GUIDANCE_H

#include <stdint.h>

{header_block("guidance", m)}
#define GUIDANCE_SCENE_NAME "{meta['scene']['name']}"
#define GUIDANCE_SCENE_HASH "{meta['scene_hash'][:16]}"
#define GUIDANCE_SCENE_ID 0x{scene_id(meta['scene_hash']):08x}u
#define GUIDANCE_STATE_LAYOUT 0x{state_layout_id():08x}u
#define GUIDANCE_DBAR_MAX {c_float(meta['dbar_max'])}
#define GUIDANCE_D_SCALE_DEG {c_float(cfg['d_scale_deg'])}
#define GUIDANCE_GRAVITY_M_S2 {c_float(cfg['gravity_m_s2'])}
#define GUIDANCE_LOOKAHEAD_S {c_float(LOOKAHEAD_S)}
#define GUIDANCE_NUM_CORNERS {len(CORNERS)}
#define GUIDANCE_ANGLE_LIMIT_DEG {c_float(ANGLE_LIMIT_DEG)}
{chr(10).join(f"#define {k} {v}" for k, v in src.items())}

/* The guidance domain (the grid's box), m and m/s. */
{domain}

typedef struct {{
    float in[GUIDANCE_INPUT_DIM];     /* (x, y, vx, vy, dbar) evaluated for value_m */
    float value_m;                    /* V(x; dbar), m; NaN when the input was not finite */
    float dbar;                       /* the level used */
    float d_roll_deg;                 /* d*, cflib send_setpoint sense */
    float d_pitch_deg;
    uint8_t valid;                    /* 0: non-finite input, no disturbance */
}} guidance_io_t;

/* (roll, pitch) signs of the corner disturbances, in the order searched */
extern const float guidance_corner[GUIDANCE_NUM_CORNERS][2];

int guidance_search(const float *x4, float dbar, const float *cmd_deg, guidance_io_t *io);
int guidance_step(const float *state_log, float dmax, const float *cmd_deg, uint32_t *rng, guidance_io_t *io);
uint32_t guidance_rng_seed(uint32_t seed);

#endif /* SAFEGIL_GUIDANCE_H */
"""


SEARCH = r"""
static float guidance_clamp(float v, float lo, float hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* tan on [-GUIDANCE_ANGLE_LIMIT_DEG, +GUIDANCE_ANGLE_LIMIT_DEG] without libm: sin and cos as
 * Taylor polynomials to x^11 and x^12 (|x| <= pi/3: relative error below 1e-8), one division. */
static float guidance_tan_deg(float deg)
{
    const float x = guidance_clamp(deg, -GUIDANCE_ANGLE_LIMIT_DEG, GUIDANCE_ANGLE_LIMIT_DEG) * 0.0174532925f;
    const float x2 = x * x;
    float s = x2 * (1.0f / 39916800.0f);
    float c = x2 * (1.0f / 479001600.0f);
    s = (s - 1.0f / 362880.0f) * x2;
    s = (s + 1.0f / 5040.0f) * x2;
    s = (s - 1.0f / 120.0f) * x2;
    s = (s + 1.0f / 6.0f) * x2;
    s = x - x * s;
    c = (c - 1.0f / 3628800.0f) * x2;
    c = (c + 1.0f / 40320.0f) * x2;
    c = (c - 1.0f / 720.0f) * x2;
    c = (c + 1.0f / 24.0f) * x2;
    c = (c - 0.5f) * x2;
    c = 1.0f + c;
    return s / c;
}

int guidance_search(const float *x4, float dbar, const float *cmd_deg, guidance_io_t *io)
{
    const float h = GUIDANCE_LOOKAHEAD_S;
    const float half_h2 = 0.5f * GUIDANCE_LOOKAHEAD_S * GUIDANCE_LOOKAHEAD_S;
    float in[GUIDANCE_INPUT_DIM], v;
    float mag, best = 0.0f;
    int k, best_k = -1;
    io->d_roll_deg = 0.0f;
    io->d_pitch_deg = 0.0f;
    io->valid = 0;
    for (k = 0; k < 4; ++k) {
        if (!guidance_finite(x4[k])) {
            io->value_m = guidance_nan();
            io->dbar = 0.0f;
            return 0;
        }
    }
    if (!guidance_finite(dbar) || !guidance_finite(cmd_deg[0]) || !guidance_finite(cmd_deg[1])) {
        io->value_m = guidance_nan();
        io->dbar = 0.0f;
        return 0;
    }
    io->in[0] = guidance_clamp(x4[0], GUIDANCE_X_LO, GUIDANCE_X_HI);
    io->in[1] = guidance_clamp(x4[1], GUIDANCE_Y_LO, GUIDANCE_Y_HI);
    io->in[2] = guidance_clamp(x4[2], GUIDANCE_VX_LO, GUIDANCE_VX_HI);
    io->in[3] = guidance_clamp(x4[3], GUIDANCE_VY_LO, GUIDANCE_VY_HI);
    io->in[4] = guidance_clamp(dbar, 0.0f, GUIDANCE_DBAR_MAX);
    io->dbar = io->in[4];
    guidance_forward(io->in, &io->value_m);
    io->valid = 1;
    mag = io->dbar * GUIDANCE_D_SCALE_DEG;
    if (!(mag > 0.0f)) {
        return 1;
    }
    in[4] = io->dbar;
    for (k = 0; k < GUIDANCE_NUM_CORNERS; ++k) {
        const float ax = GUIDANCE_GRAVITY_M_S2 * guidance_tan_deg(cmd_deg[1] + guidance_corner[k][1] * mag);
        const float ay = -GUIDANCE_GRAVITY_M_S2 * guidance_tan_deg(cmd_deg[0] + guidance_corner[k][0] * mag);
        in[0] = io->in[0] + io->in[2] * h + ax * half_h2;      /* held acceleration over h */
        in[1] = io->in[1] + io->in[3] * h + ay * half_h2;
        in[2] = io->in[2] + ax * h;
        in[3] = io->in[3] + ay * h;
        guidance_forward(in, &v);
        if (best_k < 0 || v < best) {
            best = v;
            best_k = k;
        }
    }
    io->d_roll_deg = guidance_corner[best_k][0] * mag;
    io->d_pitch_deg = guidance_corner[best_k][1] * mag;
    return 1;
}

uint32_t guidance_rng_seed(uint32_t seed)
{
    return seed ? seed : 0x9e3779b9u;       /* xorshift32 must not start at 0 */
}

int guidance_step(const float *state_log, float dmax, const float *cmd_deg, uint32_t *rng, guidance_io_t *io)
{
    float x4[4];
    uint32_t r = guidance_rng_seed(*rng);
    r ^= r << 13;
    r ^= r >> 17;
    r ^= r << 5;
    *rng = r;
    x4[0] = state_log[GUIDANCE_SRC_X];
    x4[1] = state_log[GUIDANCE_SRC_Y];
    x4[2] = state_log[GUIDANCE_SRC_VX];
    x4[3] = state_log[GUIDANCE_SRC_VY];
    if (!guidance_finite(dmax)) {
        dmax = 0.0f;
    }
    /* the top 24 bits: a uniform float in [0, 1) */
    return guidance_search(x4, guidance_clamp(dmax, 0.0f, GUIDANCE_DBAR_MAX) * (float)(r >> 8) * (1.0f / 16777216.0f),
                           cmd_deg, io);
}
"""

GUIDANCE_C = ("/* guidance.c - the guidance network and the on-board 4-corner search (generated by\n"
              " * `safegil guidance export`; do not edit). C99, float only, no C library. See guidance.h. */\n"
              '#include "guidance.h"\n\n' + forward_source("guidance") + SEARCH)


def _corner_table() -> str:
    rows = ", ".join("{" + ", ".join(c_float(s) for s in corner) + "}" for corner in CORNERS)
    return f"const float guidance_corner[GUIDANCE_NUM_CORNERS][2] = {{{rows}}};\n"


GUIDANCE_C_FILES = ("guidance.h", "guidance_weights.c", "guidance.c")


def generate_c(m: FoldedPolicy, meta: dict, prov: dict | None = None) -> dict[str, str]:
    if m.n_in != len(INPUT_NAMES) or m.n_out != 1:
        raise ExportError(f"the guidance network must map {len(INPUT_NAMES)} inputs to V; this one maps "
                          f"{m.n_in} to {m.n_out}")
    return {"guidance.h": _header(m, meta, dict(prov or {})),
            "guidance_weights.c": weights_file("guidance", m, "weights of the SAFE-GIL guidance network",
                                               extra=_corner_table()),
            "guidance.c": GUIDANCE_C}


def sample_states(meta: dict, n: int, seed: int = 0) -> np.ndarray:
    """Seeded (x, y, vx, vy, dbar) over the domain and 10 % beyond it (the clamp), float32 [n, 5]."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(meta["lo"], np.float64), np.array(meta["hi"], np.float64)
    span = hi - lo
    return (lo - 0.1 * span + 1.2 * span * rng.random((n, 5))).astype(np.float32)


def export_guidance(directory, c_dir, check: int = 10_000) -> dict:
    """Fold, generate, check (ONNX vs torch; host C vs onnxruntime on `check` inputs), then write."""
    check_c_dir(c_dir, GUIDANCE_C_FILES)          # refused before the work, not after
    net, meta = load_value_net(directory)
    folded = fold_value_net(net, float(meta["dbar_max"]), float(meta["config"]["gravity_m_s2"]))
    prov = {"guidance build": Path(directory).resolve().name, "scene": meta["scene"]["name"],
            "scene sha256": meta["scene_hash"], "build key sha256": hashlib.sha256(
                str(meta.get("build_key", "")).encode()).hexdigest()[:16]}
    files = generate_c(folded, meta, prov)
    onnx_bytes = to_onnx_bytes(folded, doc="inputs: x, y, vx, vy (m, m/s), dbar; output: V (m)")
    x = sample_states(meta, max(check, 1), seed=1)
    with torch.no_grad():
        ref = net(torch.from_numpy(np.clip(x, folded.in_lo, folded.in_hi))).numpy()
    got_onnx = onnx_outputs(onnx_bytes, x)[:, 0]
    if not np.allclose(got_onnx, ref, **CHECK_TOL):
        raise ExportError(f"folded ONNX and torch disagree (max |diff| {np.abs(got_onnx - ref).max():.3g} m); "
                          "this is a bug in the exporter, please report it")
    summary = {"c_dir": str(c_dir), "digest": folded.digest(), "macs": macs(folded), "scene": meta["scene"]["name"],
               "onnx_vs_torch_max_abs_m": float(np.abs(got_onnx - ref).max()), "checked": 0}
    if check > 0:
        with tempfile.TemporaryDirectory(prefix="safegil-guidance-c-") as tmp:
            write_c_dir(Path(tmp) / "c", files)
            got_c = CGuidance(Path(tmp) / "c").value(x)
        err = float(np.abs(got_c - got_onnx).max())
        if not np.allclose(got_c, got_onnx, **CHECK_TOL):
            raise ExportError(f"the host-built guidance C and onnxruntime disagree (max |diff| {err:.3g} m); "
                              "this is a bug in the exporter, please report it")
        summary.update(checked=int(check), c_vs_onnxruntime_max_abs_m=err)
    write_c_dir(Path(c_dir), files)
    return summary


def search_reference(runtime, x4: np.ndarray, dbar: np.ndarray, cmd: np.ndarray) -> np.ndarray:
    """The host's d* (GuidanceRuntime in search mode) on many states: [N, 2] deg."""
    out = np.empty((len(x4), 2))
    for i in range(len(x4)):
        r = runtime.query(x4[i], float(dbar[i]), (float(cmd[i, 0]), float(cmd[i, 1])))
        out[i] = r.d_roll_deg, r.d_pitch_deg
    return out



TIE_M = 1e-4      # two corners whose V differ by less than this are a tie up to float rounding


def compare_search(directory, c_dir, n: int = 10_000, seed: int = 5) -> dict:
    """d* of the exported C search against the host's search (GuidanceRuntime, mode "search",
    onnxruntime on value_net.onnx) on n seeded states inside the domain, random dbar in
    (0, dbar_max] and pilot commands within +-25 deg. Where the two differ, the host's own
    values of the two chosen corners say whether it was a tie up to float rounding."""
    from crazy_safegil.guidance.runtime import GuidanceRuntime

    rt = GuidanceRuntime(directory, mode="search")
    meta = rt.meta
    rng = np.random.default_rng(seed)
    lo, hi = np.array(meta["lo"][:4]), np.array(meta["hi"][:4])
    vl = float(meta["config"]["v_trust_m_s"])
    lo[2:], hi[2:] = np.maximum(lo[2:], -vl), np.minimum(hi[2:], vl)
    x4 = (lo + (hi - lo) * rng.random((n, 4))).astype(np.float32)
    dbar = (rt.dbar_max * (0.05 + 0.95 * rng.random(n))).astype(np.float32)
    cmd = rng.uniform(-25.0, 25.0, (n, 2)).astype(np.float32)
    host_d = search_reference(rt, x4, dbar, cmd)
    host_v, _ = rt.evaluate(np.concatenate([np.clip(x4, rt.lo, rt.hi), dbar[:, None]], 1))
    c = CGuidance(c_dir).search(x4, dbar, cmd)
    same = np.all(np.abs(c[:, :2] - host_d) < 1e-3, axis=1)
    ties = 0
    for i in np.nonzero(~same)[0]:
        mag = float(dbar[i]) * rt.d_scale_deg
        picks = [tuple(math.copysign(1.0, d) for d in pick) for pick in (host_d[i], c[i, :2])]
        v2, _ = rt.evaluate(lookahead_inputs(np.clip(x4[i], rt.lo, rt.hi), float(dbar[i]), mag,
                                             (float(cmd[i, 0]), float(cmd[i, 1])), rt.g, corners=picks))
        ties += abs(float(v2[0]) - float(v2[1])) < TIE_M
    grad_d, _ = GuidanceRuntime(directory, mode="gradient").disturbance_batch(x4, dbar)
    same_grad = np.all(np.abs(c[:, :2] - grad_d) < 1e-3, axis=1)
    return {"states": n, "same": int(same.sum()), "same_share": float(same.mean()), "differ": int((~same).sum()),
            "near_ties": int(ties), "tie_m": TIE_M, "value_max_abs_m": float(np.abs(c[:, 2] - host_v).max()),
            "same_as_gradient_mode_share": float(same_grad.mean())}
