"""The nose-camera renderer of the taxi study: known geometry gives known pixels."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crazy_safegil.study import camera
from crazy_safegil.study.camera import CLEAR, Camera, Look, View, render, sample_looks

ON_DASH = 10.0     # py (m) with a centre-line dash from 0 to 36.6 m ahead of the default camera's view of it


def test_centre_line_at_image_centre_on_the_centre_line():
    img = render(np.array([[0.0, ON_DASH, 0.0]]))[0]
    rows, cols = img.shape
    bottom = img[-3:]
    # the two middle columns carry the centre line, brighter than every other column
    order = np.argsort(bottom.mean(0))[::-1]
    assert set(order[:2]) == {cols // 2 - 1, cols // 2}
    np.testing.assert_allclose(img, img[:, ::-1], atol=1e-6)


@pytest.mark.parametrize("px", [1.5, 2.0])
def test_centre_line_on_the_left_when_right_of_it(px):
    """px > 0 is to the right of the centre line, so the line appears left of the image
    centre (in the lower third, 4-8 m ahead, where the edge stripes are out of view)."""
    cam = Camera(rows=24, cols=48, supersample=2)
    img = render(np.array([[px, ON_DASH, 0.0], [-px, ON_DASH, 0.0]]), cam)
    rows, cols = np.nonzero(img[0, 16:] > 0.6)
    assert len(cols) >= 8 and cols.max() < 24
    rows_m, cols_m = np.nonzero(img[1, 16:] > 0.6)
    assert sorted(zip(rows_m, cols_m)) == sorted(zip(rows, 47 - cols))


@settings(max_examples=25, deadline=None)
@given(px=st.floats(-12, 12), py=st.floats(-20, 300), th=st.floats(-0.6, 0.6))
def test_mirrored_states_give_mirrored_images(px, py, th):
    looks = Look(np.float32(0.8), np.float32(0.7), np.float32(400.0), np.float32(0.0))
    a = render(np.array([[px, py, th]]), look=looks)[0]
    b = render(np.array([[-px, py, -th]]), look=looks)[0]
    np.testing.assert_allclose(b, a[:, ::-1], atol=1e-6)


def test_known_pixel_values_on_the_optical_axis():
    """An odd 9 x 9 camera, one ray per pixel, pitched 45 deg down from 2 m: the centre
    pixel's ray meets the ground 2 m ahead, on the aircraft's centre line."""
    cam = Camera(rows=9, cols=9, supersample=1, hfov_deg=60.0, pitch_deg=45.0, height_m=2.0)
    x = np.array([[0.0, 5.0, 0.0],      # ground point (0, 7): on a centre-line dash
                  [2.0, 5.0, 0.0],      # (2, 7): asphalt
                  [15.0, 5.0, 0.0],     # (15, 7): grass
                  [0.0, 50.0, 0.0]])    # (0, 52): the gap between dashes
    c = render(x, cam)[:, 4, 4]
    assert c[0] == pytest.approx(camera.PAINT, abs=1e-5)
    assert abs(c[1] - camera.ASPHALT) <= 0.021 and abs(c[3] - camera.ASPHALT) <= 0.021
    assert abs(c[2] - camera.GRASS) <= 0.111 and c[2] != pytest.approx(camera.ASPHALT, abs=0.05)
    # the ray itself: straight ahead, 2 m out
    rays = camera._Rays(cam)
    centre = np.flatnonzero(rays.ground.ravel()) == 4 * 9 + 4
    assert rays.f[centre][0] == pytest.approx(2.0, rel=1e-5) and rays.r[centre][0] == pytest.approx(0.0, abs=1e-6)


def test_heading_turns_the_view():
    """Heading right of the runway (theta > 0) moves the far centre line to the left."""
    cam = Camera(rows=24, cols=48, supersample=2)
    a = render(np.array([[0.0, ON_DASH, 0.0], [0.0, ON_DASH, 0.2]]), cam)
    far = 9   # a row just below the horizon
    centre_col = [int(np.argmax(a[i, far])) for i in range(2)]
    assert centre_col[1] < centre_col[0]


def test_sky_rows_do_not_depend_on_the_state():
    cam = Camera()
    x = np.array([[0.0, 0.0, 0.0], [7.0, 120.0, 0.4], [-9.0, 300.0, -0.5]])
    img = render(x, cam)
    tb = math.tan(math.radians(cam.hfov_deg) / 2) * cam.rows / cam.cols
    # rows whose lowest ray still points above the horizon
    n_sky = sum(1 for i in range(cam.rows)
                if math.atan((1 - (i + 1) / cam.rows * 2) * tb) > math.radians(cam.pitch_deg))
    assert n_sky >= 1
    np.testing.assert_array_equal(img[0, :n_sky], img[1, :n_sky])
    assert img[:, :n_sky].mean() > img[:, -2:].mean()


def test_looks_brightness_scales_noise_is_seeded():
    x = np.array([[1.0, 30.0, 0.1]] * 2)
    dim = Look(np.float32(0.5), np.float32(1.0), np.float32(1e9), np.float32(0.0))
    np.testing.assert_allclose(render(x, look=dim), 0.5 * render(x, look=CLEAR), atol=1e-6)
    noisy = Look(np.float32(0.7), np.float32(1.0), np.float32(1e9), np.float32(0.05))
    a = render(x, look=noisy, rng=np.random.default_rng(3))
    b = render(x, look=noisy, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    clean = render(x, look=noisy)
    resid = (a - clean)[(clean > 0.1) & (clean < 0.9)]
    assert 0.03 < resid.std() < 0.07
    lo_contrast = Look(np.float32(1.0), np.float32(0.0), np.float32(1e9), np.float32(0.0))
    np.testing.assert_allclose(render(x, look=lo_contrast), 0.5, atol=1e-6)


def test_batch_matches_one_by_one_and_range():
    rng = np.random.default_rng(0)
    x = rng.uniform([-12, -10, -0.6], [12, 250, 0.6], (7, 3))
    looks = sample_looks(7, rng)
    batch = View(Camera(), looks, 7).render(x)
    assert batch.shape == (7, 8, 16) and batch.dtype == np.float32
    assert batch.min() >= 0 and batch.max() <= 1
    for i in range(7):
        np.testing.assert_allclose(render(x[i:i + 1], look=looks.take([i]))[0], batch[i], atol=1e-6)
    with pytest.raises(ValueError):
        View(Camera(), looks, 7).render(x[:3])


def test_camera_actor_renders_only_moving_episodes():
    from crazy_safegil.study.observe import CameraObservation

    class Mean:
        n_out = 1
        seen: list = []

        def act(self, f):
            self.seen.append(len(f))
            return f.mean(1, keepdims=True).astype(np.float64)

    obs, pol = CameraObservation(), Mean()
    looks = sample_looks(3, np.random.default_rng(0))
    act = obs.actor(pol, looks, None)
    x = np.array([[0.0, 0.0, 0.0], [3.0, 10.0, 0.1], [-2.0, 50.0, -0.2]])
    u1 = act(x)
    x2 = x.copy(); x2[1, 1] += 1.0
    u2 = act(x2)
    assert pol.seen == [3, 1]
    np.testing.assert_array_equal(u2[[0, 2]], u1[[0, 2]])
    np.testing.assert_allclose(u2[1], obs.features(x2[1:2], looks.take([1])).mean(), atol=1e-6)


def test_standardised_images_do_not_depend_on_brightness_or_contrast():
    """The camera policy's input: per-image standardisation removes the time of day and the
    contrast (without haze, noise or clipping a look is an affine map of the clear image),
    so two episodes' looks cannot tell their images apart; haze still changes them."""
    from crazy_safegil.study.observe import standardise
    x = np.array([[3.0, 40.0, 0.1], [-7.0, 120.0, -0.2]])
    flat = lambda look: standardise(render(x, look=look).reshape(len(x), -1))  # noqa: E731
    clear = flat(CLEAR)
    dim = Look(np.float32(0.5), np.float32(0.6), np.float32(1e9), np.float32(0.0))
    np.testing.assert_allclose(flat(dim), clear, atol=2e-4)
    np.testing.assert_allclose(clear.mean(1), 0.0, atol=1e-5)
    np.testing.assert_allclose(clear.std(1), 1.0, atol=1e-4)
    hazy = Look(np.float32(1.0), np.float32(1.0), np.float32(150.0), np.float32(0.0))
    assert np.abs(flat(hazy) - clear).max() > 0.05
    # a flat image stays finite
    assert np.isfinite(standardise(np.full((1, 128), 0.4))).all()
