"""Streaming inputs and the on-robot estimator give the batch pipeline's answers, sample by sample."""

import numpy as np
import pandas as pd
import pytest

from cli_helpers import heavy_imports_opening, run_cli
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


def test_a_folder_compiled_answers_as_the_folder_and_falls_back_with_one_line(log_folder, tmp_path, monkeypatch):
    """compile=True: the graph fit saved in the folder (checked when written), taken where it is the folder's own;
    missing, stale (another model.json's) or edited, the graph is built in memory and checked on a probe batch, said
    in one line; where it answers otherwise, the folder itself with one warning. Bursts (update_many) answer as one
    sample at a time."""
    import shutil

    from deepterra.errors import DeepterraWarning
    from deepterra.studies import export
    from deepterra.studies.slip import SlipStudy

    folder = SlipStudy().fit(log_folder, tmp_path / "m", model="gbm", input="proprio", show_progress=False)
    assert (folder / export.COMPILED).is_file()
    compiled, plain = OnlineSlipEstimator(folder, compile=True), OnlineSlipEstimator(folder)
    assert compiled.runtime == "ONNX Runtime (the folder's saved graph)" and plain.runtime == "the model folder"
    log = make_log(60, seed=12)
    samples = [
        (row.time, {k: getattr(row, k) for k in ("torque", "accel_x", "gyro_y", "accel_z")}) for row in log.itertuples()
    ]
    one = [compiled.update(t, s) for t, s in samples]
    compiled.reset()
    burst = compiled.update_many(samples)
    folder_answers = [plain.update(t, s) for t, s in samples]
    assert [a[0] for a in one] == [a[0] for a in burst] == [a[0] for a in folder_answers]
    np.testing.assert_allclose([a[1] for a in burst], [a[1] for a in one], atol=1e-6)
    np.testing.assert_allclose([a[1] for a in one], [a[1] for a in folder_answers], atol=1e-4)

    assert heavy_imports_opening(folder) == []  # the robot's node starts without them

    other = SlipStudy().fit(log_folder, tmp_path / "o", model="gbm", input="filtered", show_progress=False)
    saved = (folder / export.COMPILED).read_bytes()
    for damage, says in (
        (lambda p: shutil.copy(other / export.COMPILED, p), "its saved ONNX graph is stale"),
        (lambda p: p.write_bytes(saved[:-40] + b"x" * 40), "its saved ONNX graph is refused"),
        (lambda p: p.unlink(), "no saved ONNX graph"),
    ):
        damage(folder / export.COMPILED)
        with pytest.warns(DeepterraWarning, match=says):
            rebuilt = OnlineSlipEstimator(folder, compile=True)
        assert rebuilt.runtime == "ONNX Runtime (the folder's graph, built in memory)"
        assert [rebuilt.update(t, s)[0] for t, s in samples] == [a[0] for a in folder_answers]
    monkeypatch.setattr(export, "PARITY", -1.0)  # no graph is that close
    with pytest.warns(DeepterraWarning, match="answers from the folder, at its own speed: its ONNX graph answers"):
        fallback = OnlineSlipEstimator(folder, compile=True)
    assert fallback.runtime == "the model folder"
