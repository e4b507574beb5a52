"""Noise-injection baselines as disturbance sources for the same Algorithm-1 step.

Magnitudes are matched to SAFE-GIL's by default (see `matched_sigma`): with
dbar ~ U(0, dmax) and |d*| = dbar * d_scale, SAFE-GIL's disturbance has RMS
dmax * d_scale / sqrt(3) per input. Uniform noise U(-dmax, dmax) * d_scale has the
same RMS (and the same bound); Gaussian noise uses sigma = dmax * d_scale / sqrt(3);
DART starts from that covariance and re-estimates it every round (Laskey et al. 2017).
"""
from __future__ import annotations

import math

import numpy as np


def matched_sigma(dmax: float, d_scale: float = 1.0) -> float:
    """The std (control units) with the same RMS as SAFE-GIL's |d*| = dbar d_scale, dbar ~ U(0, dmax)."""
    return dmax * d_scale / math.sqrt(3.0)


class ZeroSource:
    """No disturbance (plain BC demonstrations, DAgger)."""
    name = "none"

    def sample(self, x, action, rng):
        n, m = action.shape
        return np.zeros((n, m)), np.zeros(n), None

    def sample_one(self, x, action, rng):
        """sample() of one state in Python floats (collect.safegil.guided_action_one)."""
        return [0.0] * len(action), 0.0, None


class UniformSource:
    """d ~ U(-half_width, half_width) per input (control units); dbar records half_width."""
    name = "uniform"

    def __init__(self, half_width):
        self.half_width = np.atleast_1d(np.asarray(half_width, dtype=np.float64))

    def sample(self, x, action, rng):
        n, m = action.shape
        hw = np.broadcast_to(self.half_width, (m,))
        d = rng.uniform(-1.0, 1.0, size=(n, m)) * hw
        return d, np.full(n, float(hw.max())), None


class GaussianSource:
    """d ~ N(0, cov) (control units^2); DART is this source with a covariance
    re-estimated every round (`dart_covariance`). dbar records the largest std."""
    name = "gaussian"

    def __init__(self, cov):
        self.set_cov(cov)

    def set_cov(self, cov) -> None:
        cov = np.atleast_2d(np.asarray(cov, dtype=np.float64))
        if cov.shape == (1, 1):
            cov = cov.reshape(1, 1)
        # a tiny jitter keeps the Cholesky factor defined for an (estimated) singular covariance
        self.cov = 0.5 * (cov + cov.T)
        self._chol = np.linalg.cholesky(self.cov + 1e-12 * np.eye(self.cov.shape[0]))

    def sample(self, x, action, rng):
        n, m = action.shape
        z = rng.standard_normal((n, self.cov.shape[0]))
        d = z @ self._chol.T
        return d[:, :m], np.full(n, float(np.sqrt(np.diag(self.cov)).max())), None


def dart_covariance(expert_actions: np.ndarray, learner_actions: np.ndarray) -> np.ndarray:
    """DART's noise: Sigma = mean over held-out states of (pi*(x) - pi_hat(x)) (.)^T, [m, m]."""
    e = np.asarray(expert_actions, np.float64) - np.asarray(learner_actions, np.float64)
    e = e.reshape(e.shape[0], -1)
    return (e.T @ e) / max(1, e.shape[0])
