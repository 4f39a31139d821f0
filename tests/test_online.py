"""Streaming inputs and the on-robot estimator give the batch pipeline's answers, sample by sample."""

import numpy as np
import pandas as pd
import pytest

from cli_helpers import run_cli
from conftest import make_log
from deepterra.data.signals import Run, SignalDataset
from deepterra.features.signals import build_inputs, choose_signals
from deepterra.features.streaming import StreamingInputs
from deepterra.online import OnlineSlipEstimator


@pytest.mark.parametrize("kind", ["filtered", "raw", "window"])
@pytest.mark.parametrize(
    "roles",
    [
        ("torque", "accel_x", "gyro_y", "accel_z"),
        ("current", "accel_x", "pitch", "accel_z"),
        ("cmd_speed", "wheel_speed", "accel_x", "pitch", "accel_z"),
    ],
)
def test_streaming_equals_batch(kind, roles):
    rng = np.random.default_rng(0)
    n = 120
    t = np.cumsum(rng.uniform(0.009, 0.011, n))
    ch = {r: rng.standard_normal(n) + 5 for r in roles}
    ds = SignalDataset("t", [Run("r", t, ch, np.full(n, 0.5))])
    batch = build_inputs(ds, kind, n_w=7, width=9)
    stream = StreamingInputs(kind, choose_signals(set(roles)), n_w=7, width=9)
    online = np.stack([stream.push(t[i], {r: ch[r][i] for r in roles}) for i in range(n)])
    np.testing.assert_allclose(online, batch.X, rtol=1e-4, atol=1e-5)


def test_online_estimator_matches_slip_predict(log_folder, tmp_path, capsys, monkeypatch):
    model = tmp_path / "m"
    code, _, err = run_cli(
        ["slip", "fit", "--data", log_folder, "--model", "mlp", "--input", "filtered", "--out", model, "--quiet"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    log = make_log(150, seed=11)
    log.to_csv(tmp_path / "new.csv", index=False)
    code, _, err = run_cli(
        ["slip", "predict", "--model", model, "--data", tmp_path / "new.csv", "--out", tmp_path / "p.csv"],
        capsys,
        monkeypatch,
    )
    assert code == 0, err
    batch = pd.read_csv(tmp_path / "p.csv")
    est = OnlineSlipEstimator(model)
    online = [
        est.update(row.time, {k: getattr(row, k) for k in ("torque", "accel_x", "gyro_y", "accel_z")})
        for row in log.itertuples()
    ]
    assert [c for c, _ in online] == batch["class"].tolist()
    np.testing.assert_allclose([p[0] for _, p in online], batch["p_low"], atol=1e-3)
