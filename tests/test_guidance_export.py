"""`safegil guidance export`: the guidance network and the on-board search as C, checked against
onnxruntime and the host's search, cross-compiled, and refused with one line on bad input."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from crazy_safegil.cli import main
from crazy_safegil.course.scene import load_scene
from crazy_safegil.export.cross import cross_compile
from crazy_safegil.export.guidance_c import compare_search, export_guidance, sample_states
from crazy_safegil.guidance.onboard import C_FILES, CGuidance, check_guidance_c, read_header, scene_id
from crazy_safegil.guidance.runtime import GuidanceError, GuidanceRuntime


@pytest.fixture(scope="module")
def guidance_c(coarse_guidance, tmp_path_factory):
    out = tmp_path_factory.mktemp("guidance_c") / "c"
    summary = export_guidance(coarse_guidance, out, check=2000)
    return out, summary


def test_c_matches_onnxruntime_and_the_host_search(coarse_guidance, guidance_c):
    out, summary = guidance_c
    assert sorted(p.name for p in out.iterdir()) == sorted(C_FILES)
    assert summary["checked"] == 2000 and summary["c_vs_onnxruntime_max_abs_m"] < 1e-4
    rt = GuidanceRuntime(coarse_guidance)
    x = sample_states(rt.meta, 3000, seed=9)
    v_onnx, _ = rt.evaluate(np.clip(x, np.append(rt.lo, 0), np.append(rt.hi, rt.dbar_max)))
    np.testing.assert_allclose(CGuidance(out).value(np.clip(x, np.append(rt.lo, 0), np.append(rt.hi, rt.dbar_max))),
                               v_onnx, atol=1e-4)
    a = compare_search(coarse_guidance, out, 2000)
    assert a["same_share"] >= 0.99 and a["near_ties"] == a["differ"], a    # differences only at float ties
    assert a["value_max_abs_m"] < 1e-4 and a["same_as_gradient_mode_share"] > 0.5


def test_search_and_step_semantics(coarse_guidance, guidance_c):
    g = CGuidance(guidance_c[0])
    rt = GuidanceRuntime(coarse_guidance, mode="search")
    x4 = np.array([[1.0, 0.2, 0.5, 0.0], [1.0, 0.2, 0.5, 0.0], [math.nan, 0, 0, 0], [9.0, 9.0, 5.0, -5.0]], np.float32)
    out = g.search(x4, [0.4, 0.0, 0.3, 0.3], [[0, 0], [0, 0], [0, 0], [5, -5]])
    assert set(np.abs(out[0, :2])) == {np.float32(0.4 * 25)} and out[0, 4] == 1     # a corner: +-dbar x 25 deg
    assert out[1, :2].tolist() == [0, 0] and out[1, 4] == 1                         # dbar 0: no disturbance
    assert out[2, :2].tolist() == [0, 0] and out[2, 4] == 0 and math.isnan(out[2, 2])   # non-finite: nothing
    host = rt.query(x4[3], 0.3, (5, -5))                                             # outside: clamped as the host
    assert (out[3, 0], out[3, 1]) == pytest.approx((host.d_roll_deg, host.d_pitch_deg)) and host.clamped
    # guidance_step: state_log in the firmware's order (x, y, z, vx, vy, vz, ...), dbar ~ U(0, dmax), resampled.
    rng = np.zeros(1, np.uint32)
    log = [1.0, 0.2, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    steps = [g.step(log, 0.3, (0.0, 0.0), rng) for _ in range(400)]
    dbars = np.array([s[3] for s in steps])
    assert 0.0 <= dbars.min() < 0.02 and 0.28 < dbars.max() <= 0.3 and abs(dbars.mean() - 0.15) < 0.02
    for d_roll, d_pitch, v, b, ok in steps[:20]:
        ref = g.search([[1.0, 0.2, 0.5, 0.0]], [b], [[0.0, 0.0]])[0]
        assert ok and (d_roll, d_pitch, v) == pytest.approx((ref[0], ref[1], ref[2]))
    rng2 = np.zeros(1, np.uint32)
    assert [g.step(log, 0.3, (0, 0), rng2)[3] for _ in range(5)] == [s[3] for s in steps[:5]]   # seeded stream
    assert g.step(log, float("nan"), (0, 0), rng)[3] == 0.0                         # NaN dmax: no disturbance


def test_header_identity_and_refusals(coarse_guidance, guidance_c, tmp_path):
    out = guidance_c[0]
    h = check_guidance_c(out, load_scene("w22"))
    assert h["scene"] == "w22" and h["scene_id"] == scene_id(load_scene("w22").content_hash())
    with pytest.raises(GuidanceError, match="built for scene 'w22'.*not for 'w11'"):
        check_guidance_c(out, load_scene("w11"))
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "guidance.h").write_text((bad / "guidance.h").read_text().replace(
        f"GUIDANCE_STATE_LAYOUT 0x{h['layout']:08x}u", "GUIDANCE_STATE_LAYOUT 0x00000001u"))
    with pytest.raises(GuidanceError, match="another input layout"):
        check_guidance_c(bad, load_scene("w22"))
    (bad / "guidance_weights.c").unlink()
    with pytest.raises(GuidanceError, match="lacks guidance_weights.c"):
        read_header(bad)


def test_cross_compiles_freestanding(guidance_c, tmp_path, arm_gcc):
    r = cross_compile(guidance_c[0], tmp_path / "arm", prefix="guidance")
    assert r["undefined_symbols"] == [] and r["ram_bytes"] <= 2 * 64 * 4 + 64
    assert 4 * 64 * 64 * 2 < r["flash_bytes"] < 48 * 1024        # 3 x 64 floats in flash, no more


def test_cli_export_and_bad_input(coarse_guidance, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["guidance", "export", str(coarse_guidance), "--c", str(out), "--check", "500"]) == 0
    text = capsys.readouterr().out
    assert "vs onnxruntime on 500 inputs" in text and "d* of the C search vs the host search" in text
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def refused(argv, match):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err

    refused(["guidance", "export", str(coarse_guidance), "--c", str(tmp_path / "c2"), "--scene", "w11"],
            "was built for scene 'w22'")
    refused(["guidance", "export", str(tmp_path / "nope"), "--c", str(tmp_path / "c2")], "is not a folder")
    broken = tmp_path / "broken"
    shutil.copytree(coarse_guidance, broken)
    (broken / "value_net.pt").write_bytes(b"not a state dict")
    refused(["guidance", "export", str(broken), "--c", str(tmp_path / "c2")], "is not the weights")
    (broken / "guidance.json").write_text("{")
    refused(["guidance", "export", str(broken), "--c", str(out), "--overwrite"], "is not valid JSON")
    refused(["guidance", "export", str(coarse_guidance), "--c", str(out)], "guidance.h exists; pass --overwrite")
    json.loads((coarse_guidance / "guidance.json").read_text())      # the source build is untouched
    assert not (tmp_path / "c2").exists() and {p.name: p.read_bytes() for p in out.iterdir()} == before
