"""train_runs: several run folders trained in one batched call, each what train_run alone writes."""
from __future__ import annotations

import json

import pytest
import torch
from test_policy_train import record_scripted

from crazy_safegil.train import policy as P


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "w11"
    record_scripted(root, "w11", episodes=4, seed=3)
    return root


def _same_run(a, b):
    sa, sb = (torch.load(d / "model.pt", weights_only=True) for d in (a, b))
    assert sa.keys() == sb.keys()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], atol=1e-6, rtol=0)
    ca, cb = (json.loads((d / "config.json").read_text()) for d in (a, b))
    for c in (ca, cb):
        for k in ("seconds", "batch_models"):
            c["history"].pop(k)
        c.pop("model_sha256")
        c["curves"] = None
    ha, hb = ca.pop("history"), cb.pop("history")
    assert ca == cb and ha.keys() == hb.keys() and ha["step"] == hb["step"]
    assert ha["train_mse_norm"] == pytest.approx(hb["train_mse_norm"], abs=1e-6)


def test_train_runs_writes_what_train_run_writes(demos, tmp_path):
    jobs = [P.TrainJob([demos], tmp_path / "b0", P.TrainConfig(epochs=2, hidden=(8, 8), seed=0)),
            ([demos], tmp_path / "b1", P.TrainConfig(epochs=3, hidden=(8, 8), seed=5, weight_decay=0.0), 3),
            P.TrainJob([demos], tmp_path / "b2", P.TrainConfig(epochs=2, hidden=(4,), seed=1))]
    configs = P.train_runs(jobs, progress=None, plot=False)
    assert [c["history"]["batch_models"] for c in configs] == [3, 3, 3]
    assert len(configs[1]["data"]["episodes"]) == 3 and len(configs[0]["data"]["episodes"]) == 4
    for j, job in enumerate(jobs):
        job = P.TrainJob(*job)
        assert not (job.out_dir / "curves.png").exists() and configs[j]["curves"] is None
        alone = tmp_path / f"alone{j}"
        c = P.train_run(job.dirs, alone, job.cfg, progress=None, max_episodes=job.max_episodes)
        assert (alone / "curves.png").is_file() and c["curves"] == "curves.png"
        _same_run(job.out_dir, alone)
        P.load_run(job.out_dir)
    # every RUN_DIR is checked before anything trains
    with pytest.raises(P.TrainError, match="same RUN_DIR"):
        P.train_runs([jobs[0], P.TrainJob([demos], tmp_path / "b0" / ".." / "b0", jobs[0].cfg)], overwrite=True,
                     progress=None)
