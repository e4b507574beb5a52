"""The generated policy C on the host: compiled with `cc -std=c99 -Wall -Wextra -Werror` into a shared
library (plus a small batch shim, crazy_safegil.cbuild) and called through ctypes. The same policy.c
and policy_weights.c go into the firmware, so the simulator flies the very code the drone runs.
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
