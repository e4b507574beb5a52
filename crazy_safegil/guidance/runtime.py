"""The guidance runtime the teleop loop calls at 100 Hz: onnxruntime on the distilled value net.

`GuidanceRuntime.query(state, dbar, command)` returns the roll and pitch
disturbance in degrees (cflib `send_setpoint` sense), bounded by construction:
each axis is exactly 0 or +-dbar x d_scale_deg, with dbar clamped to
[0, dbar_max]. Two ways to pick the signs:

- `gradient`: d* = -dbar x scale x sign((dV/dv + LOOKAHEAD_S/2 dV/dp) . G_d),
  from the network's exact input gradient: eq. 5 of the paper, with the
  position gradient added that a held acceleration reaches within
  LOOKAHEAD_S (dp = a h^2/2 beside dv = a h). Eq. 5 alone picks the sign from
  dV/dv, which is zero or tiny wherever the worst case is not yet decided by
  speed (slow flight near a cylinder): there d* pointed anywhere, about one
  frame in four away from the nearest obstacle (docs/guidance.md).
- `search`: the published on-board scheme: step the state over LOOKAHEAD_S
  under the pilot's command plus each of the 4 corner disturbances (held
  acceleration) and apply the one with the lowest V.

Bad input never becomes a bad command: a non-finite state or dbar gives zero
disturbance (counted in `invalid_inputs`, warned once); a state outside the
model's domain is clamped to it (`GuidanceOutput.clamped`, counted).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crazy_safegil import validate
from crazy_safegil.course import frames
from crazy_safegil.course.body import MAX_TILT_DEG
from crazy_safegil.course.scene import Scene
from crazy_safegil.errors import UserError

log = logging.getLogger(__name__)

MODEL_FILE = "value_net.onnx"
META_FILE = "guidance.json"
GRID_FILE = "values.npz"
# One lookahead for both modes: long enough that the position term matters (at 0.01 s, one loop
# period, it is 200 times weaker than the velocity term), short against the attitude and braking
# time scales (~0.5 s) so the first-order expansion still holds.
LOOKAHEAD_S = 0.2
# The largest roll/pitch a guidance model may command or inject (deg): the firmware's tilt limit.
MAX_ANGLE_DEG = MAX_TILT_DEG
# The search's 4 corner disturbances, as (roll, pitch) signs of +-dbar x d_scale, in the order tried
# (the first of equal V wins): the exported on-board C uses this table too.
CORNERS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))


class GuidanceError(UserError):
    """A guidance directory that cannot be used as asked."""


@dataclass(frozen=True)
class GuidanceOutput:
    d_roll_deg: float
    d_pitch_deg: float
    value_m: float          # V(x; dbar) of the (clamped) state; NaN when the input was invalid
    dbar: float             # the level actually used (clamped)
    clamped: bool
    valid: bool


def load_meta(directory: str | Path) -> dict:
    d = Path(directory)
    path = d / META_FILE
    if not path.is_file():
        raise GuidanceError(f"{d} holds no guidance model ({META_FILE} missing); "
                            f"build one with `safegil guidance build --scene NAME --out {d}`")
    try:
        meta = validate.load_json(path)
    except UserError as exc:
        raise GuidanceError(f"{exc}; rebuild the guidance model") from None
    for key in ("scene", "scene_hash", "config", "lo", "hi", "dbar_max"):
        if key not in meta:
            raise GuidanceError(f"{path} lacks '{key}'; rebuild the guidance model")
    # The numbers the runtime flies with, checked once here (the one reader of guidance.json).
    try:
        cfg = meta["config"]
        if not isinstance(cfg, dict):
            raise UserError("'config' must be an object")
        for key in ("d_scale_deg", "u_max_deg"):
            validate.number(cfg.get(key), f"config.{key}", 0.0, MAX_ANGLE_DEG, lo_open=True, unit="deg")
        validate.number(cfg.get("gravity_m_s2"), "config.gravity_m_s2", 0.0, 20.0, lo_open=True)
        validate.number(meta["dbar_max"], "dbar_max", 0.0, 1.0, lo_open=True)
        lo, hi = meta["lo"], meta["hi"]
        if not (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) == 5):
            raise UserError("'lo' and 'hi' must list the 5 inputs' bounds")
        for i, (a, b) in enumerate(zip(lo, hi)):
            validate.number(a, f"lo[{i}]")
            if not validate.number(b, f"hi[{i}]") > a:
                raise UserError(f"hi[{i}] must exceed lo[{i}]")
        if not isinstance(meta["scene"], dict) or not isinstance(meta["scene_hash"], str):
            raise UserError("'scene' must be an object and 'scene_hash' a string")
    except UserError as exc:
        raise GuidanceError(f"{path}: {exc}; rebuild the guidance model") from None
    return meta


class GuidanceRuntime:
    def __init__(self, directory: str | Path, scene: Scene | None = None, mode: str = "gradient", threads: int = 1):
        import onnxruntime as ort

        if mode not in ("gradient", "search"):
            raise GuidanceError(f"unknown guidance mode {mode!r}; use gradient or search")
        self.directory = Path(directory)
        self.meta = load_meta(self.directory)
        if scene is not None and scene.content_hash() != self.meta["scene_hash"]:
            raise GuidanceError(
                f"guidance in {self.directory} was built for scene '{self.meta['scene']['name']}' "
                f"(hash {self.meta['scene_hash'][:12]}), not for '{scene.name}' ({scene.content_hash()[:12]}); "
                f"rebuild it with `safegil guidance build --scene {scene.name} --out DIR`")
        model = self.directory / MODEL_FILE
        if not model.is_file():
            raise GuidanceError(f"{model} is missing; rebuild the guidance model")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(model), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own types
            raise GuidanceError(f"{model} is not a loadable ONNX model ({str(exc).splitlines()[0]})") from None
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if [i.name for i in ins] != ["inputs"] or list(ins[0].shape[1:]) != [5] or len(outs) != 2:
            raise GuidanceError(f"{model} is not a guidance network (it takes {[(i.name, i.shape) for i in ins]} "
                                f"and gives {len(outs)} outputs; expected inputs [N, 5] -> value, gradient); "
                                f"rebuild it with `safegil guidance build`")
        self.mode = mode
        cfg = self.meta["config"]
        self.d_scale_deg = float(cfg["d_scale_deg"])
        self.dbar_max = float(self.meta["dbar_max"])
        self.g = float(cfg["gravity_m_s2"])
        self.lo = np.array(self.meta["lo"][:4], dtype=np.float32)
        self.hi = np.array(self.meta["hi"][:4], dtype=np.float32)
        self.lo_list, self.hi_list = self.lo.tolist(), self.hi.tolist()     # for the one-state path
        self._one = np.zeros((1, 5), dtype=np.float32)
        self._four = np.zeros((4, 5), dtype=np.float32)
        self.invalid_inputs = 0
        self.clamped_inputs = 0
        self._probe()
        self._bind_one(model, opts)

    def _bind_one(self, model: Path, opts) -> None:
        """disturbance_one's evaluation: the session's input and outputs bound once to fixed arrays
        (io_binding), so a run allocates nothing and touches less cold memory after the loop's 10 ms
        sleep (about 50 us a call less on the benchmark machine). The same graph and kernels as
        evaluate(), so the same numbers bit for bit. (A second session with the batch fixed at 1
        saves 15 us more, but onnxruntime then folds and fuses the graph differently: with a last
        hidden layer of width 1 its gradient differed in the last bit.)

        The graph is evaluate()'s less its batch-size bookkeeping (_without_batch_expand), in a
        session of its own, when that session gives evaluate()'s outputs bit for bit on the probe
        states, each alone and all at once; else evaluate()'s own session (so with a last hidden
        layer of width 1, whose trimmed graph onnxruntime optimizes otherwise: the last bit differs)."""
        session = self.session
        trimmed = _without_batch_expand(model)
        if trimmed is not None:
            import onnxruntime as ort

            candidate = ort.InferenceSession(trimmed, opts, providers=["CPUExecutionProvider"])
            x = self._probe_inputs()
            ref = self.evaluate(x)
            same = all(np.array_equal(a, b) and a.dtype == b.dtype
                       for a, b in zip(ref, candidate.run(None, {"inputs": x})))
            for k in range(0, len(x), 16):
                one_ref, one = self.evaluate(x[k:k + 1]), candidate.run(None, {"inputs": x[k:k + 1]})
                same = same and all(a.tobytes() == b.tobytes() for a, b in zip(one_ref, one))
            if same:
                session = candidate
        v, g = session.run(None, {"inputs": self._one})          # the output shapes of one state
        self._v_one, self._g_one = np.zeros_like(v), np.zeros_like(g)
        bind = session.io_binding()
        bind.bind_cpu_input("inputs", self._one)                 # by reference: disturbance_one fills _one
        for out, arr in zip(session.get_outputs(), (self._v_one, self._g_one)):
            bind.bind_output(out.name, "cpu", 0, arr.dtype, list(arr.shape), arr.ctypes.data)
        self._session_one, self._binding_one = session, bind

    def _probe_inputs(self) -> np.ndarray:
        """256 states and dbar levels spread over the model's domain [256, 5] (float32, seeded)."""
        rng = np.random.default_rng(0)
        lo = np.append(self.lo, 0.0)
        hi = np.append(self.hi, self.dbar_max)
        return (lo + (hi - lo) * rng.random((256, 5))).astype(np.float32)

    def _probe(self) -> None:
        """A model that gives NaN or inf on its own domain is refused at load, not flown."""
        x = self._probe_inputs()
        try:
            v, g = self.evaluate(x)
        except Exception as exc:  # noqa: BLE001 - onnxruntime's own errors
            raise GuidanceError(f"{self.directory / MODEL_FILE} fails on its inputs "
                                f"({str(exc).splitlines()[0]}); rebuild it") from None
        if np.shape(v) not in ((256,), (256, 1)) or np.shape(g) != (256, 5):
            raise GuidanceError(f"{self.directory / MODEL_FILE} gives outputs of shape {np.shape(v)}, "
                                f"{np.shape(g)}; expected [N] and [N, 5]: rebuild it")
        if not (np.isfinite(v).all() and np.isfinite(g).all()):
            raise GuidanceError(f"{self.directory / MODEL_FILE} outputs NaN or inf on its own domain; "
                                f"rebuild it with `safegil guidance build --force`")

    # ------------------------------------------------------------------ batched core
    def evaluate(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """inputs [B, 5] (x, y, vx, vy in m, m/s; dbar) -> (V [B] m, dV/dinputs [B, 5])."""
        v, g = self.session.run(None, {"inputs": np.ascontiguousarray(inputs, dtype=np.float32)})
        return v, g

    def disturbance_batch(self, states: np.ndarray, dbar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradient-mode d* for many states: ([B, 2] (roll, pitch) deg, V [B]). Inputs must be finite."""
        b = np.clip(dbar, 0.0, self.dbar_max).astype(np.float32)
        x = np.clip(states, self.lo, self.hi)
        v, g = self.evaluate(np.concatenate([x, b[:, None]], 1))
        push = push_gradient(g)
        d_roll, d_pitch = frames.lean_towards(-np.sign(push[:, 0]), -np.sign(push[:, 1]), b * self.d_scale_deg)
        return np.stack([d_roll, d_pitch], 1), v

    def disturbance_one(self, x: float, y: float, vx: float, vy: float, dbar: float) -> tuple[float, float, float]:
        """disturbance_batch for one finite state, in Python floats: (d_roll deg, d_pitch deg, V m).
        The 100 Hz loop's path: numpy's per-call cost on [1, n] arrays is several times the
        network's 35 us."""
        one = self._one
        for i, (val, lo, hi) in enumerate(zip((x, y, vx, vy), self.lo_list, self.hi_list)):
            one[0, i] = min(max(val, lo), hi)
        b = min(max(dbar, 0.0), self.dbar_max)
        one[0, 4] = b
        self._session_one.run_with_iobinding(self._binding_one)
        g = self._g_one[0].tolist()
        # push_gradient's rule, in floats
        d_roll, d_pitch = frames.lean_towards(-_sign(g[2] + 0.5 * LOOKAHEAD_S * g[0]),
                                              -_sign(g[3] + 0.5 * LOOKAHEAD_S * g[1]), b * self.d_scale_deg)
        return d_roll, d_pitch, self._v_one.item()

    # ------------------------------------------------------------------ one query (the 100 Hz loop)
    def query(self, state, dbar: float, command_deg=(0.0, 0.0)) -> GuidanceOutput:
        """state: (x, y, vx, vy) in m, m/s; dbar: level; command_deg: the pilot's (roll, pitch)."""
        x, y, vx, vy = (float(s) for s in state[:4])
        if not all(math.isfinite(v) for v in (x, y, vx, vy, dbar, *command_deg)):
            self.invalid_inputs += 1
            if self.invalid_inputs == 1:
                log.warning("guidance: non-finite state or dbar; injecting nothing (counted in invalid_inputs)")
            return GuidanceOutput(0.0, 0.0, math.nan, 0.0, False, False)
        raw = np.array([x, y, vx, vy], dtype=np.float32)
        xs = np.clip(raw, self.lo, self.hi)
        clamped = bool((xs != raw).any())
        self.clamped_inputs += clamped
        b = min(max(float(dbar), 0.0), self.dbar_max)
        mag = b * self.d_scale_deg
        if self.mode == "gradient" or mag == 0.0:
            d_roll, d_pitch, v = self.disturbance_one(x, y, vx, vy, b)
            return GuidanceOutput(d_roll, d_pitch, v, b, clamped, True)
        one = self._one
        one[0, :4] = xs
        one[0, 4] = b
        v0, _ = self.evaluate(one)
        v4, _ = self.evaluate(lookahead_inputs(xs, b, mag, command_deg, self.g, out=self._four))
        best = int(np.argmin(v4))
        return GuidanceOutput(CORNERS[best][0] * mag, CORNERS[best][1] * mag, float(v0[0]), b, clamped, True)


def lookahead_inputs(xs, dbar: float, mag_deg: float, command_deg, g: float, corners=CORNERS, out=None) -> np.ndarray:
    """The search's network inputs [len(corners), 5] (float32): the state xs = (x, y, vx, vy) stepped
    over LOOKAHEAD_S h with the acceleration of the pilot's command plus each corner disturbance
    (+-mag_deg on roll and pitch) held: p + v h + a h^2/2, v + a h, with ax = g tan(pitch),
    ay = -g tan(roll) (the planar model; course/frames.py); then dbar."""
    out = np.empty((len(corners), 5), np.float32) if out is None else out
    h = LOOKAHEAD_S
    for k, (sr, sp) in enumerate(corners):
        ax = g * math.tan(math.radians(command_deg[1] + sp * mag_deg))
        ay = -g * math.tan(math.radians(command_deg[0] + sr * mag_deg))
        out[k] = (xs[0] + xs[2] * h + 0.5 * ax * h * h, xs[1] + xs[3] * h + 0.5 * ay * h * h,
                  xs[2] + ax * h, xs[3] + ay * h, dbar)
    return out


def push_gradient(grad: np.ndarray, lookahead_s: float = LOOKAHEAD_S) -> np.ndarray:
    """[B, 2] (x, y) gradient of V with respect to a held acceleration over `lookahead_s`, up to the
    factor h: dV/dv + h/2 dV/dp, from grad [B, >=4] = dV/d(x, y, vx, vy). The disturbance accelerates
    against it (the safe control along it)."""
    g = np.asarray(grad)
    return g[:, 2:4] + 0.5 * lookahead_s * g[:, 0:2]


def _without_batch_expand(model: Path) -> bytes | None:
    """The network's ONNX graph without the nodes that expand the output layer's weight [1, H] to
    [B, H] for the gradient's backward pass (Shape, Gather, Unsqueeze, Concat, Reshape, Equal,
    Where, Expand: 8 of its 30 nodes after onnxruntime's fusions, about 30 us of the 100 Hz loop's
    cold call): the weight goes to the elementwise ops that read the expanded one, which broadcast it
    to the same products. None when the graph has no such Expand (or reads it otherwise)."""
    import onnx

    proto = onnx.load(str(model))
    graph = proto.graph
    weights = {init.name: init for init in graph.initializer}
    expands = [n for n in graph.node if n.op_type == "Expand" and n.input[0] in weights
               and len(weights[n.input[0]].dims) == 2 and weights[n.input[0]].dims[0] == 1]
    if len(expands) != 1:
        return None
    expand = expands[0]
    readers = [n for n in graph.node if expand.output[0] in n.input]
    # Only elementwise ops broadcast [1, H] as they did [B, H]; a graph output must keep its shape.
    if not readers or any(n.op_type not in ("Mul", "Add", "Sub", "Div") for n in readers) \
            or expand.output[0] in {o.name for o in graph.output}:
        return None
    for n in readers:
        n.input[:] = [expand.input[0] if name == expand.output[0] else name for name in n.input]
    graph.node.remove(expand)
    while True:                      # then the shape computation that only fed the Expand
        read = {name for n in graph.node for name in n.input} | {o.name for o in graph.output}
        dead = [n for n in graph.node if not any(out in read for out in n.output)]
        if not dead:
            break
        for n in dead:
            graph.node.remove(n)
    return proto.SerializeToString()


def _sign(v: float) -> float:
    return 1.0 if v > 0 else -1.0 if v < 0 else 0.0
