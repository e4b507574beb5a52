"""The generated policy C on the host: compiled with `cc -std=c99 -Wall -Wextra -Werror` into a shared
library (plus a small batch shim, crazy_safegil.cbuild, whose cache builds policy.c once for every
run of an architecture) and called through ctypes. The same policy.c and policy_weights.c go into
the firmware, so the simulator flies the very code the drone runs.

`CPolicy` is one policy's library; `PolicySet` steps many of them (each its own drones) with one
ctypes call per control step, through a tiny dispatcher library that calls each library's
policy_command_batch: the batched evaluation of many policies on one course.
"""
from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np

from crazy_safegil.cbuild import load_shared
from crazy_safegil.course.frames import STATE_DIM, TOF_ZONES
from crazy_safegil.export import ExportError

C_FILES = ("policy.h", "policy_weights.c", "policy.c")

# Host-only: loops over many drones so that one ctypes call serves a whole batch.
SHIM = r"""#include "policy.h"

#ifndef POLICY_INPUT_LAYOUT
#define POLICY_INPUT_LAYOUT 0u          /* exported before the layout id: matches no drone's safegil.layout */
#endif

uint32_t policy_input_layout(void);
void policy_forward_batch(int n, const float *in, float *out);
int policy_memory_bytes(void);
void policy_memory_reset_batch(int n, policy_memory_t *mem);
void policy_command_batch(int n, const float *state_log, const uint16_t *tof_mm, float max_angle_deg,
                          policy_memory_t *mem, float *cmd, int32_t *valid, float *outputs);

void policy_forward_batch(int n, const float *in, float *out)
{
    int k;
    for (k = 0; k < n; ++k) {
        policy_forward(in + k * POLICY_INPUT_DIM, out + k * POLICY_OUTPUT_DIM);
    }
}

/* what the firmware app exposes as safegil.layout */
uint32_t policy_input_layout(void)
{
    return POLICY_INPUT_LAYOUT;
}

int policy_memory_bytes(void)
{
    return (int)sizeof(policy_memory_t);
}

void policy_memory_reset_batch(int n, policy_memory_t *mem)
{
    int k;
    for (k = 0; k < n; ++k) {
        policy_memory_reset(mem + k);
    }
}

void policy_command_batch(int n, const float *state_log, const uint16_t *tof_mm, float max_angle_deg,
                          policy_memory_t *mem, float *cmd, int32_t *valid, float *outputs)
{
    policy_io_t io;
    int k, o;
    for (k = 0; k < n; ++k) {
        valid[k] = policy_command(state_log + POLICY_STATE_DIM * k, tof_mm + POLICY_TOF_ZONES * k, max_angle_deg,
                                  mem + k, &io);
        cmd[2 * k] = io.roll_deg;
        cmd[2 * k + 1] = io.wire_pitch_deg;
        for (o = 0; o < POLICY_OUTPUT_DIM; ++o) {
            outputs[k * POLICY_OUTPUT_DIM + o] = io.out[o];
        }
    }
}
"""


def check_c_dir(c_dir) -> Path:
    c_dir = Path(c_dir)
    missing = [f for f in C_FILES if not (c_dir / f).is_file()]
    if missing:
        raise ExportError(f"{c_dir} lacks {', '.join(missing)}; write it with `safegil export RUN --c {c_dir}`")
    return c_dir


def header_dims(c_dir) -> tuple[int, int]:
    text = (Path(c_dir) / "policy.h").read_text()
    dims = []
    for key in ("POLICY_INPUT_DIM", "POLICY_OUTPUT_DIM"):
        m = re.search(rf"#define {key} (\d+)", text)
        if not m:
            raise ExportError(f"{c_dir}/policy.h has no {key}; regenerate it with `safegil export`")
        dims.append(int(m.group(1)))
    return dims[0], dims[1]


class CPolicy:
    """The exported C policy, loaded in this process."""

    def __init__(self, c_dir, cc: str | None = None):
        self.c_dir = check_c_dir(c_dir)
        self.n_in, self.n_out = header_dims(self.c_dir)
        if "policy_memory_t" not in (self.c_dir / "policy.h").read_text():
            raise ExportError(f"{self.c_dir} was exported before the policy's ToF memory input; regenerate it "
                              f"with `safegil export RUN --c {self.c_dir}`")
        self.lib = load_shared(self.c_dir, ("policy.c", "policy_weights.c"), SHIM, "policy", ExportError,
                               "regenerate it with `safegil export`", cc)
        f32p = np.ctypeslib.ndpointer(np.float32, flags="C_CONTIGUOUS")
        u16p = np.ctypeslib.ndpointer(np.uint16, flags="C_CONTIGUOUS")
        i32p = np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")
        self.lib.policy_forward_batch.argtypes = [ctypes.c_int, f32p, f32p]
        self.lib.policy_forward_batch.restype = None
        u8p = np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS")
        self.lib.policy_command_batch.argtypes = [ctypes.c_int, f32p, u16p, ctypes.c_float, u8p, f32p, i32p, f32p]
        self.lib.policy_command_batch.restype = None
        self.lib.policy_memory_bytes.argtypes = []
        self.lib.policy_memory_bytes.restype = ctypes.c_int
        self.lib.policy_memory_reset_batch.argtypes = [ctypes.c_int, u8p]
        self.lib.policy_memory_reset_batch.restype = None
        self._memory_bytes = int(self.lib.policy_memory_bytes())
        self.lib.policy_input_layout.argtypes = []
        self.lib.policy_input_layout.restype = ctypes.c_uint32
        self.layout = int(self.lib.policy_input_layout())   # POLICY_INPUT_LAYOUT, as compiled (0: an older export)
        # for PolicySet's dispatcher: the batch entry point as a plain C function pointer
        self.command_batch_ptr = ctypes.cast(self.lib.policy_command_batch, ctypes.c_void_p).value
        self.memory, self._n = None, 0  # the ToF memory of each drone (policy_memory_t), set by reset()

    def reset(self, n: int) -> None:
        """Empty ToF memories for n drones: the start of their flights."""
        # 8-byte aligned (the struct holds floats and a uint32)
        words = np.zeros(-(-n * self._memory_bytes // 8), np.uint64)
        self.memory = words.view(np.uint8)[:n * self._memory_bytes]
        self.lib.policy_memory_reset_batch(n, self.memory)
        self._n = n

    def forget(self) -> None:
        """The flights ended: the next `command` starts empty memories (for as many drones as it gets)."""
        self.memory = None

    def forward(self, x) -> np.ndarray:
        """policy_forward on each row of x [N, n_in] (float32) -> [N, n_out]."""
        x = np.ascontiguousarray(np.asarray(x, np.float32).reshape(-1, self.n_in))
        out = np.empty((x.shape[0], self.n_out), np.float32)
        self.lib.policy_forward_batch(x.shape[0], x, out)
        return out

    def command(self, state_log, tof_mm, max_angle_deg: float):
        """policy_command on rows: state_log [N, 9] (firmware log convention), tof_mm [N, 8] ->
        (roll_deg [N], wire_pitch_deg [N], valid [N] bool, raw outputs [N, 2]). Each call is one
        10 ms step of N drones and advances their ToF memories; the first call, or one with another
        N, starts them empty (`reset`)."""
        s = np.ascontiguousarray(np.asarray(state_log, np.float32).reshape(-1, STATE_DIM))
        t = np.ascontiguousarray(np.clip(np.asarray(tof_mm), 0, 65535).astype(np.uint16).reshape(-1, TOF_ZONES))
        n = s.shape[0]
        if t.shape[0] != n:
            raise ValueError(f"state_log has {n} rows, tof_mm {t.shape[0]}")
        if self.memory is None or self._n != n:
            self.reset(n)
        cmd = np.empty((n, 2), np.float32)
        valid = np.empty(n, np.int32)
        outs = np.empty((n, self.n_out), np.float32)
        self.lib.policy_command_batch(n, s, t, float(max_angle_deg), self.memory, cmd, valid, outs)
        return cmd[:, 0], cmd[:, 1], valid.astype(bool), outs


DISPATCH_C = r"""#include <stdint.h>

typedef void (*policy_command_batch_fn)(int n, const float *state_log, const uint16_t *tof_mm, float max_angle_deg,
                                        void *mem, float *cmd, int32_t *valid, float *outputs);

void policy_set_command(int n_policies, const policy_command_batch_fn *fns, const int32_t *rows,
                        const int32_t *counts, const float *max_angle_deg, void *const *mems,
                        const float *state_log, const uint16_t *tof_mm, int n_state, int n_tof, float *cmd,
                        int32_t *valid, float *outputs, int n_out);

/* Policy p steps counts[p] drones from row rows[p] of the batch (counts[p] = 0: not asked). */
void policy_set_command(int n_policies, const policy_command_batch_fn *fns, const int32_t *rows,
                        const int32_t *counts, const float *max_angle_deg, void *const *mems,
                        const float *state_log, const uint16_t *tof_mm, int n_state, int n_tof, float *cmd,
                        int32_t *valid, float *outputs, int n_out)
{
    int p;
    for (p = 0; p < n_policies; ++p) {
        const int r = rows[p];
        if (counts[p] > 0) {
            fns[p](counts[p], state_log + r * n_state, tof_mm + r * n_tof, max_angle_deg[p], mems[p], cmd + 2 * r,
                   valid + r, outputs + r * n_out);
        }
    }
}
"""

_dispatch_libs: dict = {}


def _dispatcher(cc: str | None):
    """The dispatcher library, loaded once per process and compiler (it holds no state)."""
    if cc not in _dispatch_libs:
        lib = load_shared(None, (), DISPATCH_C, "policyset", ExportError, "this is a bug, please report it", cc)
        vp, i = ctypes.c_void_p, ctypes.c_int
        lib.policy_set_command.argtypes = [i, vp, vp, vp, vp, vp, vp, vp, i, i, vp, vp, vp, i]
        lib.policy_set_command.restype = None
        _dispatch_libs[cc] = lib
    return _dispatch_libs[cc]


class PolicySet:
    """Many C policies stepped together: policy p answers for counts[p] drones from row rows[p] of
    one batch of n_rows drones (rows of no policy are left alone), all with one C call per step.
    Each drone gets bit for bit what `policies[p].command` gives it alone: the same library
    function on the same float32 inputs, and each policy's own ToF memories (`CPolicy.memory`,
    started empty on the first call or after its `forget()`, as `CPolicy.command` does)."""

    def __init__(self, policies: list[CPolicy], rows, counts, n_rows: int, cc: str | None = None):
        self.policies = list(policies)
        if len({id(p) for p in self.policies}) != len(self.policies):
            raise ValueError("a CPolicy may appear once in a PolicySet (each holds its drones' memories)")
        self.rows = np.asarray(rows, np.int32).reshape(-1)
        self.counts = np.asarray(counts, np.int32).reshape(-1)
        self.rows.flags.writeable = self.counts.flags.writeable = False     # the C reads them by address
        if not (len(self.rows) == len(self.counts) == len(self.policies)):
            raise ValueError(f"{len(self.policies)} policies, {len(self.rows)} rows, {len(self.counts)} counts")
        self.n_rows = int(n_rows)
        if (self.counts < 0).any() or (self.rows < 0).any() or (self.rows + self.counts > self.n_rows).any():
            raise ValueError(f"policy rows outside a batch of {self.n_rows} drones")
        outs = {p.n_out for p in self.policies}
        if len(outs) > 1:
            raise ValueError(f"the policies of a PolicySet must have one output width, got {sorted(outs)}")
        self.n_out = outs.pop() if outs else 2
        self._lib = _dispatcher(cc)
        self._fns = np.array([p.command_batch_ptr for p in self.policies], np.uintp)
        self._mems = np.zeros(len(self.policies), np.uintp)
        self._mem_of: list = [None] * len(self.policies)       # the arrays behind _mems (kept alive)
        self._asked = np.empty(len(self.policies), np.int32)
        self._everyone = np.ones(len(self.policies), bool)      # asked=None, without a new array a step
        self._angles = np.empty(len(self.policies), np.float32)
        # preallocated: the inputs as the C reads them, and its answers
        self.state = np.zeros((self.n_rows, STATE_DIM), np.float32)
        self.tof = np.zeros((self.n_rows, TOF_ZONES), np.uint16)
        self.cmd = np.zeros((self.n_rows, 2), np.float32)
        self.valid = np.zeros(self.n_rows, np.int32)
        self.outputs = np.zeros((self.n_rows, self.n_out), np.float32)
        # the call's arguments but the memories' pointers, fixed: the buffers above never move
        self._args = (len(self.policies), self._fns.ctypes.data, self.rows.ctypes.data, self._asked.ctypes.data,
                      self._angles.ctypes.data, self._mems.ctypes.data, self.state.ctypes.data,
                      self.tof.ctypes.data, STATE_DIM, TOF_ZONES, self.cmd.ctypes.data, self.valid.ctypes.data,
                      self.outputs.ctypes.data, self.n_out)

    def _memories(self, asked) -> None:
        for i, (p, n) in enumerate(zip(self.policies, self.counts)):
            if asked[i] and (p.memory is None or p._n != n):
                p.reset(int(n))
            if p.memory is not self._mem_of[i]:
                self._mem_of[i] = p.memory
                self._mems[i] = 0 if p.memory is None else p.memory.ctypes.data

    def command(self, state_log, tof_mm, max_angle_deg, asked=None):
        """One 10 ms step: state_log [n_rows, 9] (firmware log convention) and tof_mm [n_rows, 8] of
        the whole batch; max_angle_deg a float or one per policy; asked [P] bool (default all):
        the policies that step (the others' memories stay as they are and their rows' answers are
        unspecified). -> (cmd [n_rows, 2] float32 roll_deg, wire_pitch_deg; valid [n_rows] int32;
        outputs [n_rows, n_out] float32), the set's own buffers: overwritten by the next call."""
        s, t = np.asarray(state_log), np.asarray(tof_mm)
        if s.shape != (self.n_rows, STATE_DIM) or t.shape != (self.n_rows, TOF_ZONES):
            raise ValueError(f"expected state_log [{self.n_rows}, {STATE_DIM}] and tof_mm [{self.n_rows}, "
                             f"{TOF_ZONES}], got {s.shape} and {t.shape}")
        np.copyto(self.state, s, casting="unsafe")      # the float32 rounding CPolicy.command's astype does
        np.copyto(self.tof, t if t.dtype == np.uint16 else np.clip(t, 0, 65535), casting="unsafe")
        asked = self._everyone if asked is None else np.asarray(asked, bool)
        np.multiply(self.counts, asked, out=self._asked, casting="unsafe")
        self._angles[:] = max_angle_deg
        self._memories(asked)
        self._lib.policy_set_command(*self._args)
        return self.cmd, self.valid, self.outputs
