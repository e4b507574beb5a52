"""Every method runs end to end on a tiny configuration (dubins and taxi), and the
value cache is keyed by content."""
import numpy as np
import pytest
import torch

from crazy_safegil.collect.rollout import COLLISION, GOAL, RUNNING, rollout
from crazy_safegil.errors import UserError
from crazy_safegil.reach import io
from crazy_safegil.reach.compute import compute
from crazy_safegil.reach.solver import SolverSettings
from crazy_safegil.study import values
from crazy_safegil.study.camera import render
from crazy_safegil.study.methods import METHODS, parse_methods, train_method
from crazy_safegil.study.observe import standardise
from crazy_safegil.study.runner import StudyConfig, demo_set, make_context, run_task
from crazy_safegil.study.stats import summarise


@pytest.fixture(scope="module")
def value_files(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("values")
    dub = io.save(d / "dubins.npz", compute("dubins", "paper", grid=(21, 21, 16), dbar=[0.0, 0.3, 0.6],
                                           settings=SolverSettings(horizon=3.0)))
    taxi = io.save(d / "taxi.npz", compute("taxi", "runway", grid=(31, 5, 21), dbar=[0.0, 0.25, 0.5],
                                          settings=SolverSettings(horizon=3.0)))
    return {"dubins": str(dub), "taxi": str(taxi)}


def replayed_labels(expert, data):
    """The expert's own actions along the recorded states, replayed step by step from a reset
    (the taxi PID's integral depends on the episode so far), in `data.pairs()`'s order."""
    expert.reset(data.states.shape[1])
    acts = np.stack([expert.act(x) for x in data.states])
    t, b = np.nonzero(data.alive)
    return acts[t, b]


@pytest.mark.parametrize("system,dmax,obs", [("dubins", 0.6, "state"), ("taxi", 0.5, "camera")])
def test_every_method_end_to_end(value_files, system, dmax, obs):
    cfg = StudyConfig(system, list(METHODS), [3], 1, 5, dmax=dmax, bc_steps=30, rounds=2, observation=obs)
    res = run_task(value_files[system], cfg, 0, 3, 0, dmax, list(METHODS), keep=True)
    runs = res["runs"]
    assert [r["method"] for r in runs] == list(METHODS) and set(res["wall_s"]) == set(METHODS)
    vf = io.load(value_files[system])
    d_scale = float(vf.system.d_scale[0])
    expert = make_context(cfg, vf, dmax).expert
    for r in runs:
        ro, data = r["_rollouts"], r["_demos"]
        # The rates are those of the evaluation flights actually flown (5 of them).
        assert ro.outcome.shape == (5,)
        assert r["trials"] == 5 and r["task"] == system and r["observation"] == obs and r["seed_base"] == 0
        for k, code in (("collision_rate", COLLISION), ("goal_rate", GOAL), ("timeout_rate", RUNNING)):
            assert r[k] == pytest.approx(np.mean(ro.outcome == code)), (r["method"], k)
        assert r["filter_rate"] == pytest.approx((ro.filtered & ro.alive).sum() / ro.alive.sum())
        assert r["cost"] is None or np.isfinite(r["cost"])
        assert r["samples"] > 0 and sum(r["data_value_hist"]) == r["samples"]
        t, b = np.nonzero(data.alive)
        d, dbar = data.d[t, b], data.dbar[t, b]
        # Every visited state is labelled with the expert's own action there (DAgger's rounds too),
        # never with the applied, disturbed one.
        states, labels, *_ = data.pairs()
        np.testing.assert_allclose(labels, replayed_labels(expert, data), atol=1e-6, err_msg=r["method"])
        if "dagger" not in r["method"]:
            # Algorithm 1's bookkeeping: the label is the expert's action, the system executed label + d.
            # (DAgger's last round is flown by the learner: applied = learner + d.)
            np.testing.assert_allclose(data.applied[t, b] - data.labels[t, b], d, atol=1e-9)
        disturbed = r["method"] not in ("bc", "bc+filter", "dagger")
        assert bool(np.abs(d).max() > 0) == disturbed, r["method"]
        if r["method"].startswith("safegil"):
            assert ((dbar >= 0) & (dbar <= dmax)).all() and dbar.max() > 0.5 * dmax
            assert (np.abs(d) <= dbar[:, None] * d_scale + 1e-6).all()
        if r["method"] == "uniform":
            assert (np.abs(d) <= dmax * d_scale + 1e-9).all()
    by = {r["method"]: r for r in runs}
    # the filter variants reuse their base policy and data; only the test-time filter differs
    assert by["bc+filter"]["samples"] == by["bc"]["samples"]
    np.testing.assert_array_equal(by["bc+filter"]["_demos"].states, by["bc"]["_demos"].states)
    assert by["bc"]["filter_rate"] == 0.0 and not by["bc"]["_rollouts"].filtered.any()
    assert len(by["dart"]["dart_sigma"]) == 2 and by["dagger"]["betas"] == [1.0, 0.0]
    rows = summarise(runs)
    assert {r["method"] for r in rows} == set(METHODS)
    for row in rows:   # the area diagnostic reaches the summary (the taxi runway has no drawn area)
        assert (row["left_area_rate_mean"] is not None) == (system == "dubins")
        if system == "dubins":
            assert row["left_area_rate_mean"] == by[row["method"]]["left_area_rate"]


@pytest.mark.parametrize("system,obs", [("dubins", "state"), ("taxi", "camera")])
def test_labels_are_the_experts_action_at_the_recorded_state(value_files, system, obs):
    """Algorithm 1 stores (x, pi*(x)): the label is the expert's own command at the
    recorded state, never the applied pi* + d. Fails if the applied action is stored."""
    cfg = StudyConfig(system, ["safegil"], [3], 1, 4, dmax=0.5, bc_steps=10, observation=obs)
    vf = io.load(value_files[system])
    ctx = make_context(cfg, vf, 0.5)
    x0, cond = demo_set(cfg, ctx, 0, 3, 0)
    tr = train_method("safegil", ctx, x0, np.random.default_rng(0), 0, cond)
    S, U, g, dbar, d, v = tr.data.pairs()
    np.testing.assert_allclose(U, replayed_labels(ctx.expert, tr.data), atol=1e-6)
    t, b = np.nonzero(tr.data.alive)
    applied = tr.data.applied[t, b]
    np.testing.assert_allclose(applied - U, d, atol=1e-9)
    assert np.mean(np.abs(d) > 1e-6) > 0.3        # the disturbance did act


def test_training_images_follow_their_episode_look(value_files):
    """The camera policy is trained on what each episode's camera saw: sample i's
    features are the render of state i under its own episode's look."""
    cfg = StudyConfig("taxi", ["bc"], [2], 1, 4, dmax=0.5, bc_steps=10, observation="camera")
    ctx = make_context(cfg, io.load(value_files["taxi"]), 0.5)
    x0, cond = demo_set(cfg, ctx, 0, 2, 0)
    assert cond.brightness.shape == (2,) and cond.brightness[0] != cond.brightness[1]
    r = rollout(ctx.env, x0, np.random.default_rng(0), expert=ctx.expert)
    S, U, g, *_ = r.pairs()
    f = ctx.obs.features(S, ctx.obs.take(cond, g))
    i = int(np.flatnonzero(g == 1)[0])
    seen = standardise(render(S[i:i + 1], look=cond.take([1])).reshape(1, -1))[0]
    np.testing.assert_allclose(f[i], seen, atol=1e-5)
    assert not np.allclose(f[i], render(S[i:i + 1], look=cond.take([0]))[0].ravel(), atol=1e-3)


def test_same_seed_same_result(value_files):
    cfg = StudyConfig("taxi", ["bc", "safegil"], [2], 1, 4, dmax=0.5, bc_steps=20, observation="state")
    a = run_task(value_files["taxi"], cfg, 0, 2, 0, 0.5, ["bc", "safegil"])["runs"]
    b = run_task(value_files["taxi"], cfg, 0, 2, 0, 0.5, ["bc", "safegil"])["runs"]
    for x, y in zip(a, b):
        assert x["collision_rate"] == y["collision_rate"] and x["cost"] == y["cost"]
    c = run_task(value_files["taxi"], cfg, 1, 2, 0, 0.5, ["bc"])["runs"]
    assert c[0]["seed_base"] == 1


def test_parse_methods():
    assert parse_methods("bc, safegil,bc") == ["bc", "safegil"]
    with pytest.raises(UserError, match="unknown method 'foo'"):
        parse_methods("bc,foo")
    with pytest.raises(UserError):
        parse_methods("")


def test_value_cache_is_content_keyed(tmp_path, monkeypatch):
    s1 = values.spec("taxi", [0.5], grid=(11, 5, 9), horizon=0.5)
    s2 = values.spec("taxi", [0.5], grid=(13, 5, 9), horizon=0.5)
    assert values.key(s1) != values.key(s2)
    assert values.key(s1) == values.key(values.spec("taxi", [0.5], grid=(11, 5, 9), horizon=0.5))
    p = values.ensure_value(s1, tmp_path)
    mtime = p.stat().st_mtime_ns
    calls = []
    monkeypatch.setattr(values, "compute", lambda *a, **k: calls.append(1))
    assert values.ensure_value(s1, tmp_path) == p and p.stat().st_mtime_ns == mtime and not calls
    vf = io.load(p)
    assert vf.levels == tuple(values.levels_for("taxi", [0.5]))
