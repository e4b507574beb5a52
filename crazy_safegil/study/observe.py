"""What the imitator sees: the state (navigation; state-based taxiing) or the nose
camera's image of the runway (the paper's taxiing).

The expert, the disturbance, the value function and the safety filter always act on the
true state; only the learned policy goes through an observation. An observation model
turns the states x [B, n] of B episodes into policy inputs [B, f]. What stays fixed over
an episode (a camera's look: time of day, contrast, haze, noise level) is drawn once per
episode by `conditions`; per-step sensor noise comes from the generator the caller passes,
so collection, training and evaluation each draw from their own seeded stream.

The camera policy sees each image standardised on its own (zero mean, unit standard
deviation over its pixels), the usual per-image normalisation of image classifiers. Why:
a look is fixed per episode, so 2-5 demonstrations show 2-5 looks, and a policy fed raw
pixels learned the look (brightness, contrast) instead of the runway. Measured on
development base 901 (4 seeds, 200 starts, 5 demonstrations, with the PD expert of then):
BC's excursion rate 0.48 on raw pixels, 0.09 on standardised ones, 0.07 with one clear
look everywhere. Brightness and contrast leave a standardised image unchanged (up to
clipping); haze and noise still act.
"""
from __future__ import annotations

import numpy as np

from crazy_safegil.study.camera import Camera, Look, View, sample_looks

STD_FLOOR = 1e-3     # image units: a flat image is not blown up into noise


def standardise(images: np.ndarray) -> np.ndarray:
    """Each row of `images` [N, pixels] shifted to zero mean and scaled to unit standard deviation."""
    images = np.asarray(images, np.float32)
    mean = images.mean(1, keepdims=True)
    std = np.maximum(images.std(1, keepdims=True), np.float32(STD_FLOOR))
    return (images - mean) / std


class StateObservation:
    """The policy sees the state itself."""

    name = "state"

    def config(self) -> dict:
        return {"observation": self.name}

    def conditions(self, n: int, rng: np.random.Generator):
        return None

    @staticmethod
    def take(cond, idx):
        return None

    def features(self, x: np.ndarray, cond=None, rng=None) -> np.ndarray:
        return np.asarray(x, np.float64)

    def actor(self, policy, cond, rng):
        return policy.act


class CameraObservation:
    """The policy sees the camera image (rows x cols grey pixels, flattened), standardised per image."""

    name = "camera"

    def __init__(self, cam: Camera = Camera()):
        self.cam = cam

    def config(self) -> dict:
        return {"observation": self.name, **self.cam.config()}

    def conditions(self, n: int, rng: np.random.Generator) -> Look:
        return sample_looks(n, rng)

    @staticmethod
    def take(cond: Look, idx) -> Look:
        return cond.take(idx)

    def features(self, x: np.ndarray, cond: Look, rng=None) -> np.ndarray:
        """Standardised images of states x [N, 3] under per-row looks `cond` ([N] arrays): [N, rows * cols]."""
        x = np.asarray(x).reshape(-1, 3)
        return _seen(View(self.cam, cond, x.shape[0]), x, rng)

    def actor(self, policy, cond: Look, rng):
        """A rollout actor for the episodes of `cond`: renders each step's states, then acts.
        Episodes whose state did not move since the last call (the rollout holds finished
        ones still) keep their last action, so only running episodes are rendered."""
        view, last_x, last_u = None, None, None

        def act(x):
            nonlocal view, last_x, last_u
            x = np.asarray(x)
            if view is None:
                view = View(self.cam, cond, x.shape[0])
                moved = np.arange(x.shape[0])
                last_u = np.zeros((x.shape[0], policy.n_out))
            else:
                moved = np.flatnonzero((x != last_x).any(1))
            if len(moved):
                last_u[moved] = policy.act(_seen(view, x[moved], rng, moved))
            last_x = x.copy()
            return last_u.copy()
        return act


def _seen(view: View, x: np.ndarray, rng, episodes=None) -> np.ndarray:
    """What the camera policy is fed, in training and in rollouts alike: the view's images of
    states x [N, 3], flattened and standardised per image, [N, rows * cols]."""
    return standardise(view.render(x, rng, episodes).reshape(len(x), -1))


OBSERVATIONS = {"state": StateObservation, "camera": CameraObservation}
