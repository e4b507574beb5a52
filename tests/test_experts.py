"""The experts: the Dubins MPC reaches the goal without collisions and compensates
SAFE-GIL's disturbance; the taxi PID keeps the aircraft on the runway and returns to
the centre line."""
import numpy as np
import pytest
import torch

from crazy_safegil.collect import GaussianSource, SafeGILSource
from crazy_safegil.collect.rollout import COLLISION, GOAL, rollout
from crazy_safegil.reach.compute import compute
from crazy_safegil.reach.solver import SolverSettings
from crazy_safegil.study.envs import DubinsCourse, TaxiRunway
from crazy_safegil.study.experts import DubinsMPC, TaxiPID
from crazy_safegil.study.experts.taxi_pid import placed_gains


def test_mpc_reaches_goal_and_is_deterministic():
    torch.set_num_threads(1)
    env = DubinsCourse()
    ex = DubinsMPC(env)
    x0 = env.sample_initial(16, np.random.default_rng(0))
    r = rollout(env, x0, np.random.default_rng(0), expert=ex)
    assert np.all(r.outcome == GOAL)
    a = ex.act(x0)
    assert a.shape == (16, 1) and np.all(np.abs(a) <= 1.0)
    np.testing.assert_array_equal(a, ex.act(x0))
    # one state at a time gives the same action as the batch
    np.testing.assert_allclose(ex.act(x0[3:4]), a[3:4], atol=1e-6)


def test_mpc_compensates_disturbance():
    torch.set_num_threads(1)
    env = DubinsCourse()
    ex = DubinsMPC(env)
    vf = compute("dubins", "paper", grid=(21, 21, 16), dbar=[0.0, 0.3, 0.6], settings=SolverSettings(horizon=3.0))
    x0 = env.sample_initial(12, np.random.default_rng(1))
    for src in (SafeGILSource(vf, 0.6), GaussianSource([[0.35 ** 2]])):
        r = rollout(env, x0, np.random.default_rng(2), expert=ex, source=src)
        assert not np.any(r.outcome == COLLISION)
        assert np.mean(r.outcome == GOAL) >= 0.9


def test_taxi_pid_stays_on_runway_and_centres():
    env = TaxiRunway()
    ex = TaxiPID(dt=env.dt)
    x0 = env.sample_initial(32, np.random.default_rng(0))
    r = rollout(env, x0, np.random.default_rng(0), expert=ex)
    assert np.all(r.outcome == GOAL)
    assert np.abs(r.final[:, 0]).max() < 0.5     # back on the centre line by the end
    r = rollout(env, x0, np.random.default_rng(0), expert=ex, source=GaussianSource([[0.3 ** 2]]))
    assert not np.any(r.outcome == COLLISION)


def test_taxi_pid_gains_place_the_closed_loop_poles():
    """s^3 + c kd s^2 + c kp s + c ki (c = v^2 / h) has the stated roots."""
    v, h, wn, zeta, a = 5.0, 5.0, 0.4, 0.8, 0.2
    kp, kd, ki = placed_gains(v, h, wn, zeta, a)
    c = v * v / h
    got = np.sort_complex(np.roots([1.0, c * kd, c * kp, c * ki]))
    wd = wn * np.sqrt(1 - zeta ** 2)
    want = np.sort_complex(np.array([-a, -zeta * wn - 1j * wd, -zeta * wn + 1j * wd]))
    np.testing.assert_allclose(got, want, atol=1e-9)
    ex = TaxiPID(v=v, h=h)
    assert (ex.kp, ex.kd, ex.ki) == (kp, kd, ki) and ex.i_limit == pytest.approx(1.0 / ki)


class _Push:
    """A constant steering disturbance (rad) toward +px, SAFE-GIL's push near the right edge."""
    name = "push"

    def __init__(self, d):
        self.d = d

    def sample(self, x, action, rng):
        n, m = action.shape
        return np.full((n, m), self.d), np.full(n, self.d), None


def test_taxi_pid_integral_rejects_a_steady_push_where_pd_holds_off_centre():
    """Under a steady push d the PD law settles at px = d / kp; the integral brings the
    aircraft back to the centre line (the recoveries SAFE-GIL's guided demonstrations show)."""
    env = TaxiRunway(length=1e4, max_steps=600)
    x0 = np.array([[0.0, 0.0, 0.0]])
    pid = TaxiPID(v=env.v, h=env.h, dt=env.dt)
    pd = TaxiPID(v=env.v, h=env.h, dt=env.dt, ki=0.0)
    d = 0.1
    held = rollout(env, x0, np.random.default_rng(0), expert=pd, source=_Push(d))
    back = rollout(env, x0, np.random.default_rng(0), expert=pid, source=_Push(d))
    assert held.final[0, 0] == pytest.approx(d / pd.kp, rel=0.02)
    assert back.final[0, 0] == pytest.approx(0.0, abs=0.05)
    assert back.states[:, 0, 0].max() < d / pd.kp      # it turned back before the PD law's hold


def test_taxi_pid_with_integral_term_resets():
    ex = TaxiPID(ki=0.01)
    x = np.array([[3.0, 0.0, 0.0]])
    a1 = ex.act(x)
    a2 = ex.act(x)
    assert a2[0, 0] < a1[0, 0]      # the integral grows on a constant offset
    ex.reset(1)
    np.testing.assert_allclose(ex.act(x), a1)
