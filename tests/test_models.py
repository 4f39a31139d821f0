import numpy as np
import pytest
import torch
from sklearn.base import clone, is_classifier, is_regressor
from sklearn.exceptions import NotFittedError
from sklearn.metrics import r2_score
from torch import nn

from deepterra.models import create, registered, training
from deepterra.models.calibration import fit_temperature
from deepterra.models.layers import Dropout, largest_activation, multiply_adds
from deepterra.models.persist import load_model, save_model
from deepterra.models.registry import REGRESSORS
from deepterra.models.training import WEIGHTS_FILE


def _blobs(n=300, shape=(4,), seed=0):
    """Three well-separated classes: every model must learn them."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    X = rng.standard_normal((n, *shape)).astype(np.float32) + 3 * y.reshape(-1, *[1] * len(shape))
    if shape == WINDOW:  # windows for spectral models: each class also vibrates at its own frequency
        t = np.arange(shape[0])[None, :, None]
        X += 3 * np.sin(2 * np.pi * (0.05 + 0.15 * y[:, None, None]) * t + rng.uniform(0, 6, (n, 1, 1)))
    return X.astype(np.float32), y


FAST = {"epochs": 8}


def _make(name, task="classify", **kw):
    takes = create(name).get_params()
    fast = {"epochs": 4, "batch_size": 20} if name in IMAGE_MODELS else FAST
    return create(name, task=task, **{k: v for k, v in {**fast, "n_classes": 3, **kw}.items() if k in takes})


IMAGE_MODELS = {"cnn1", "cnn2", "dtnet", "lite0"}
IMAGE = (20, 20)
SPECTRAL_MODELS = {"mcs_cnn"}  # short-time spectra need windows longer than one frame (40 samples)
WINDOW = (64, 3)
#: Every model that gives one class per sample (dtseg classifies pixels: tests/test_terrain_map.py; auto chooses among
#: models on photos: tests/test_auto.py).
#: Motion models answer paths, not classes (tests/test_motion.py)
MOTION = {name for name, cls in registered().items() if cls.task == "motion"}
CLASSIFIERS = sorted(set(registered()) - {"dtseg", "auto"} - MOTION)
#: lite0 reads pixels in [0, 1] as ImageNet's photos, not blobs of any level: it learns real textures in
#: tests/test_pretrained.py instead.
CASES = [
    (n, s)
    for n in sorted(set(CLASSIFIERS) - {"lite0"})
    for s in ([IMAGE] if n in IMAGE_MODELS else [WINDOW] if n in SPECTRAL_MODELS else [(4,), (12, 4)])
]


def _shape(name):
    return IMAGE if name in IMAGE_MODELS else WINDOW if name in SPECTRAL_MODELS else (4,)


@pytest.mark.parametrize("name, shape", CASES)
def test_every_model_learns_separable_classes(name, shape):
    n = 400 if name in IMAGE_MODELS else 1500  # enough batches for Adadelta in a few epochs
    X, y = _blobs(n=n, shape=shape)
    cut = n * 2 // 3
    est = _make(name).fit(X[:cut], y[:cut])
    proba = est.predict_proba(X[cut:])
    assert proba.shape == (n - cut, 3)
    np.testing.assert_allclose(proba.sum(1), 1, atol=1e-5)
    assert (est.predict(X[cut:]) == y[cut:]).mean() > 0.9


@pytest.mark.parametrize("name", CLASSIFIERS)
def test_same_seed_same_model_and_saved_model_predicts_the_same(name, tmp_path):
    X, y = _blobs(n=150 if name in IMAGE_MODELS else 300, shape=_shape(name))
    a = _make(name, random_state=5).fit(X, y)
    b = _make(name, random_state=5).fit(X, y)
    np.testing.assert_allclose(a.predict_proba(X), b.predict_proba(X), atol=1e-6)
    save_model(a, tmp_path / "m", {"note": "test"})
    assert not list((tmp_path / "m").glob("*.pkl"))
    loaded, meta = load_model(tmp_path / "m")
    assert meta == {"note": "test"}
    np.testing.assert_allclose(loaded.predict_proba(X), a.predict_proba(X), atol=1e-6)


def test_class_missing_from_training_still_gets_a_column():
    for name in CLASSIFIERS:
        X, y = _blobs(n=150 if name in IMAGE_MODELS else 300, shape=_shape(name))
        keep = y != 1
        proba = _make(name).fit(X[keep], y[keep]).predict_proba(X)
        assert proba.shape[1] == 3


def test_nets_record_accuracy_per_epoch():
    X, y = _blobs()
    est = _make("dnn", epochs=5).fit(X[:200], y[:200], eval_set=(X[200:], y[200:]))
    assert est.history_["epoch"] == [1, 2, 3, 4, 5]
    assert len(est.history_["test_accuracy"]) == 5


@pytest.mark.parametrize("name", CLASSIFIERS)
def test_every_model_regresses_and_round_trips(name, tmp_path):
    """task="regress": one continuous output fitted to the target, saved and loaded as the classifier is."""
    X, y = _blobs(n=150 if name in IMAGE_MODELS else 450, shape=_shape(name))
    target = y / 2 + 0.05 * np.random.default_rng(1).standard_normal(len(y))  # 0, 0.5, 1 by class
    est = _make(name, task="regress").fit(X, target)
    pred = est.predict(X)
    assert pred.shape == (len(y),) and np.corrcoef(pred, target)[0, 1] > 0.5
    # a regressor of scikit-learn's kind: its score is R², and it is no classifier
    assert is_regressor(est) and not is_classifier(est) and not is_classifier(clone(est))
    assert est.score(X, target) == pytest.approx(r2_score(target, pred))
    with pytest.raises(Exception, match="no class probabilities"):
        est.predict_proba(X)
    save_model(est, tmp_path / "m", {})
    loaded = load_model(tmp_path / "m")[0]
    assert is_regressor(loaded) and type(loaded) is type(est)
    np.testing.assert_allclose(loaded.predict(X), pred, atol=1e-5)


@pytest.mark.parametrize("task", ["classify", "regress"])
def test_a_model_asked_before_it_is_fitted_says_so_in_one_line(task):
    X, _ = _blobs(n=6, shape=(4,))
    for name in sorted(REGRESSORS if task == "regress" else set(registered()) - MOTION):
        est = create(name, task=task)
        assert is_classifier(est) == (task == "classify"), name
        for answer in (est.predict,) if task == "regress" else (est.predict, est.predict_proba):
            with pytest.raises(NotFittedError, match=f"^{est.registry_name}: not fitted yet; call fit"):
                answer(X)


@pytest.mark.parametrize("p", [0.1, 0.35])
def test_dropout_drops_a_share_p_scales_the_rest_and_is_seeded(p):
    x = torch.ones(40, 16, 30, 30).to(memory_format=torch.channels_last)
    drop = Dropout(p).train()
    torch.manual_seed(3)
    out = drop(x)
    assert out.shape == x.shape and out.is_contiguous(memory_format=torch.channels_last)
    kept = out != 0
    assert abs(1 - kept.float().mean().item() - p) < 0.005  # 576,000 values
    torch.testing.assert_close(out[kept], torch.full_like(out[kept], 1 / (1 - p)))
    torch.manual_seed(3)
    assert torch.equal(drop(x), out) and not torch.equal(drop(x), out)  # seeded; a new mask each call
    assert torch.equal(drop.eval()(x), x)
    (grad,) = torch.autograd.grad(Dropout(p).train()(x.requires_grad_()).sum(), x)
    values = grad.unique()
    assert len(values) == 2 and values[0] == 0 and values[1] == pytest.approx(1 / (1 - p))


@pytest.mark.parametrize("name, shape", [("cnn1", (20, 20)), ("cnn2", (24, 24, 3))])
def test_paper_cnn_weights_saved_channel_first_load_and_answer_the_same(name, shape, tmp_path):
    """Weights saved before the paper CNNs flattened channels-last (no "flatten" in the file) are reordered."""
    from safetensors.torch import load_file, save_file

    rng = np.random.default_rng(0)
    X, y = rng.standard_normal((60, *shape)).astype(np.float32), np.arange(60) % 3
    est = _make(name, epochs=1).fit(X, y)
    est.save_files(tmp_path)
    tensors = load_file(str(tmp_path / WEIGHTS_FILE))
    body = est.net_[:-3]  # up to the flatten
    _, c, h, w = body[:-1](torch.zeros(1, *shape)).shape
    key = f"net.{len(body)}.weight"
    tensors[key] = tensors[key].reshape(-1, h, w, c).permute(0, 3, 1, 2).reshape(-1, c * h * w).contiguous()
    save_file(tensors, str(tmp_path / WEIGHTS_FILE), metadata={"input_shape": ",".join(map(str, shape))})
    old = _make(name)
    old.load_files(tmp_path)
    np.testing.assert_allclose(old.predict_proba(X), est.predict_proba(X), atol=1e-6)


def test_slip_cnn_weights_saved_with_1d_kernels_load_and_answer_the_same(tmp_path):
    """Weights saved when the slip CNN's convolutions were 1-D (no "conv" in the file) get their row axis."""
    from safetensors.torch import load_file, save_file

    X, y = _blobs(60, WINDOW)
    est = _make("cnn1d", epochs=1).fit(X, y)
    est.save_files(tmp_path)
    tensors = {k: v.squeeze(2) if v.ndim == 4 else v for k, v in load_file(str(tmp_path / WEIGHTS_FILE)).items()}
    save_file(tensors, str(tmp_path / WEIGHTS_FILE), metadata={"input_shape": ",".join(map(str, WINDOW))})
    old = _make("cnn1d")
    old.load_files(tmp_path)
    np.testing.assert_allclose(old.predict_proba(X), est.predict_proba(X), atol=1e-6)


def test_multiply_adds_counts_convolutions_and_linear_layers():
    net = nn.Sequential(nn.Conv2d(1, 2, 3), nn.ReLU(), nn.Flatten(), nn.Linear(18, 4))
    assert multiply_adds(net, (1, 5, 5)) == 3 * 3 * 2 * 9 + 18 * 4
    depthwise = nn.Conv2d(8, 8, 3, padding=1, groups=8)
    assert multiply_adds(depthwise, (8, 4, 4)) == 4 * 4 * 8 * 9


def test_largest_activation_is_the_largest_layer_output_of_one_sample():
    net = nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 2))
    assert largest_activation(net, (5,)) == 7
    # CNN1 on 32 px: 'valid' 3 x 3 convolutions of 32, 32, 64, 64 channels; the third's 64 x 26 x 26 map is largest
    assert largest_activation(create("cnn1")._network((32, 32)), (32, 32)) == 64 * 26 * 26


def test_prediction_runs_in_chunks_within_the_activation_budget_and_answers_the_same(monkeypatch):
    X, y = _blobs(60, (32, 32))
    est = _make("cnn1").fit(X, y)
    whole = est.predict_proba(X)
    chunks = []
    est.net_.register_forward_pre_hook(lambda m, args: chunks.append(len(args[0])))
    per_sample = est.activation_size_ * 4  # fp32
    monkeypatch.setattr(training, "PREDICT_ACTIVATION_BYTES", 7 * per_sample + 1)
    np.testing.assert_allclose(est.predict_proba(X), whole, atol=1e-5)
    assert chunks == [7] * 8 + [4]
    monkeypatch.setattr(training, "PREDICT_ACTIVATION_BYTES", 1)  # less than one sample: still one at a time
    chunks.clear()
    est.predict(X[:3])
    assert chunks == [1, 1, 1]


@pytest.mark.parametrize("shape", [(128, 128), (128, 128, 3)])
def test_dtnet_costs_at_most_a_twentieth_of_cnn1(shape):
    cost = {name: multiply_adds(create(name, n_classes=11)._network(shape), shape) for name in ("cnn1", "dtnet")}
    assert 20 * cost["dtnet"] <= cost["cnn1"]


def test_temperature_scaling_cools_an_overconfident_net():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 4, 2000)
    guess = np.where(rng.random(2000) < 0.6, y, rng.integers(0, 4, 2000))  # right 70 % of the time
    logits = torch.from_numpy(8.0 * np.eye(4)[guess])  # ... but sure every time
    t = fit_temperature(logits, torch.from_numpy(y))
    assert t > 2
    nll = lambda temp: float(nn.functional.cross_entropy(logits / temp, torch.from_numpy(y)))  # noqa: E731
    assert nll(t) < nll(1.0) and nll(t) <= min(nll(t * 1.2), nll(t / 1.2)) + 1e-6


def test_dtnet_validates_inside_the_training_side_keeping_groups_apart():
    X, y = _blobs(n=240, shape=IMAGE)
    groups = np.arange(240) // 4  # four images per source
    est = _make("dtnet", epochs=3)
    train, val = est._validation_split(y, groups)
    assert len(val) and not set(groups[train]) & set(groups[val])
    est.fit(X, y, groups=groups)
    assert len(est.history_["val_accuracy"]) == 3 and est.temperature_ > 0
    assert _make("dnn")._validation_split(y, groups)[1].size == 0  # the paper's nets train on everything


@pytest.mark.parametrize("n, groups", [(24, None), (24, "pairs"), (40, "pairs")])
def test_dtnet_validates_even_a_tiny_training_side(n, groups):
    """Fewer validation samples than classes, or classes rarer than the folds: the split falls back, never fails."""
    X = np.random.default_rng(0).random((n, 16, 16, 3)).astype(np.float32)
    y = np.arange(n) % 11
    est = create("dtnet", n_classes=11, epochs=1, batch_size=8)
    est.fit(X, y, groups=None if groups is None else np.arange(n) // 2)
    assert len(est.history_["val_loss"]) == 1


def test_dtnet_stops_after_patience_epochs_without_a_gain():
    X, y = _blobs(n=200, shape=IMAGE)
    y = np.random.default_rng(0).permutation(y)  # nothing to learn: validation accuracy stalls
    est = _make("dtnet", epochs=30, patience=2).fit(X, y)
    assert 3 <= len(est.history_["epoch"]) < 30


def test_dtnet_augmentation_is_seeded_and_crops_to_size():
    est = _make("dtnet", crop_size=12)
    x = torch.from_numpy(_blobs(n=8, shape=(20, 20, 3))[0])
    y = torch.arange(8)
    a, ya = est._augment(x, y, torch.Generator().manual_seed(1))
    b, _ = est._augment(x, y, torch.Generator().manual_seed(1))
    assert a.shape == (8, 12, 12, 3) and torch.equal(a, b) and torch.equal(ya, y)
    assert not torch.equal(a, est._augment(x, y, torch.Generator().manual_seed(2))[0])
    assert _make("dtnet")._augment(x[..., 0], y, torch.Generator())[0].shape == (8, 20, 20)  # grey images


def test_a_tampered_model_folder_is_refused(tmp_path):
    X, y = _blobs()
    for name, seed in (("a", 0), ("b", 1)):
        save_model(_make("dnn", random_state=seed).fit(X, y), tmp_path / name, {"note": name})
    load_model(tmp_path / "a")  # as saved: loads
    weights = tmp_path / "a" / "weights.safetensors"
    original = weights.read_bytes()

    weights.write_bytes((tmp_path / "b" / "weights.safetensors").read_bytes())  # swapped for another model's
    with pytest.raises(Exception, match="weights.safetensors: content differs"):
        load_model(tmp_path / "a")
    weights.write_bytes(original[:-100])  # truncated
    with pytest.raises(Exception, match="content differs"):
        load_model(tmp_path / "a")
    weights.write_bytes(original)
    doc = tmp_path / "a" / "model.json"
    doc.write_text(doc.read_text().replace('"note": "a"', '"note": "x"'))  # the description edited
    with pytest.raises(Exception, match="model.json: edited after saving"):
        load_model(tmp_path / "a")


def test_a_folder_saved_when_the_task_was_a_parameter_loads_as_its_regressor(tmp_path):
    import json

    from deepterra.models.persist import MODEL_JSON, _doc_hash

    X, y = _blobs(n=90, shape=(4,))
    est = _make("gbm", task="regress").fit(X, y / 2.0)
    save_model(est, tmp_path / "m", {})
    doc = json.loads((tmp_path / "m" / MODEL_JSON).read_text())
    doc["params"]["task"] = doc.pop("task")  # as the folders of earlier versions hold it
    doc["sha256"] = _doc_hash(doc)
    (tmp_path / "m" / MODEL_JSON).write_text(json.dumps(doc))
    loaded = load_model(tmp_path / "m")[0]
    assert is_regressor(loaded) and "task" not in loaded.get_params()
    np.testing.assert_array_equal(loaded.predict(X), est.predict(X))
