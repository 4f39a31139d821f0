"""Training speed of the paper's nets on the paper's shapes, deepterra against the paper's own stack (Keras on
TensorFlow), measured side by side in one run: ``python benchmarks/bench.py train [--json]``.

Each figure is samples per second over one whole epoch at batch 100, after a first (warm-up) epoch, through
the public ``fit`` (deepterra) and ``model.fit`` (Keras): standardisation, shuffling, optimizer steps and all.
Keras is timed where ``pip install -e '.[bench]'`` put it; it is never a runtime dependency.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

#: (net, input shape, classes, training samples per epoch): the paper's shapes; enough samples for a
#: second-long epoch on two cores.
NETS = (
    ("cnn1", (128, 128), 11, 300),
    ("cnn2", (128, 128), 11, 600),
    ("dnn", (16384,), 11, 4000),
    ("cnn1d", (100, 4), 3, 20000),
)
BATCH = 100


def _data(shape, classes, n, seed=0):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, classes, n)
    return rng.standard_normal((n, *shape)).astype(np.float32), y


def deepterra_rate(net: str, shape, classes: int, n: int, precision: str) -> float:
    from deepterra.models import create

    X, y = _data(shape, classes, n)
    stamps = []
    est = create(net, n_classes=classes, epochs=2, batch_size=BATCH, precision=precision)
    est.on_epoch = lambda e, total: stamps.append(time.perf_counter())
    est.fit(X, y)
    return n / (stamps[1] - stamps[0])


def keras_rate(net: str, shape, classes: int, n: int, precision: str) -> float:
    import keras
    from keras import layers

    keras.mixed_precision.set_global_policy("mixed_bfloat16" if precision == "bf16" else "float32")
    conv = lambda f: layers.Conv2D(f, 3, activation="relu")  # noqa: E731  (Keras' 'valid' default, as the paper)
    body = {
        "cnn1": lambda: [
            layers.Reshape((*shape, 1)),
            conv(32),
            conv(32),
            conv(64),
            conv(64),
            layers.MaxPooling2D(2),
            layers.Dropout(0.25),
            layers.Flatten(),
            layers.Dense(100, activation="relu"),
        ],
        "cnn2": lambda: [
            layers.Reshape((*shape, 1)),
            conv(32),
            conv(32),
            layers.MaxPooling2D(2),
            conv(64),
            conv(64),
            layers.MaxPooling2D(2),
            layers.Dropout(0.35),
            layers.Flatten(),
            layers.Dense(100, activation="relu"),
        ],
        "dnn": lambda: [layers.Dense(100, activation="sigmoid")],
        "cnn1d": lambda: [
            layers.Conv1D(128, 3, padding="same", activation="relu"),
            layers.Conv1D(64, 3, padding="same", activation="relu"),
            layers.Conv1D(32, 3, padding="same", activation="relu"),
            layers.MaxPooling1D(2),
            layers.Dropout(0.1),
            layers.Flatten(),
            layers.Dense(100, activation="relu"),
        ],
    }[net]()
    model = keras.Sequential([keras.Input(shape), *body, layers.Dense(classes, activation="softmax", dtype="float32")])
    model.compile(
        optimizer=keras.optimizers.Adadelta(learning_rate=1.0, rho=0.95, epsilon=1e-7),
        loss="sparse_categorical_crossentropy",
        metrics=["accuracy"],
    )
    X, y = _data(shape, classes, n)
    stamps = []
    timer = keras.callbacks.LambdaCallback(on_epoch_end=lambda e, logs: stamps.append(time.perf_counter()))
    model.fit(X, y, batch_size=BATCH, epochs=2, verbose=0, callbacks=[timer])
    keras.mixed_precision.set_global_policy("float32")
    return n / (stamps[1] - stamps[0])


def have_keras() -> bool:
    try:
        import keras  # noqa: F401
        import tensorflow  # noqa: F401
    except ImportError:
        return False
    return True


def run(as_json: bool) -> dict:
    import torch

    from deepterra.models.compute import cpu_bf16

    torch.set_num_threads(os.cpu_count() or 1)
    precisions = ["fp32", "bf16"] if cpu_bf16() else ["fp32"]
    keras_ok = have_keras()
    rows = []
    for net, shape, classes, n in NETS:
        for p in precisions:
            row = {"model": net, "precision": p, "samples_per_s": round(deepterra_rate(net, shape, classes, n, p), 1)}
            if keras_ok and (p == "fp32" or net.startswith("cnn")):  # mixed_bfloat16 for the CNNs, as measured
                row["keras_samples_per_s"] = round(keras_rate(net, shape, classes, n, p), 1)
                row["ratio"] = round(row["samples_per_s"] / row["keras_samples_per_s"], 2)
            rows.append(row)
            if not as_json:
                print(row, flush=True)
    doc = {
        "train": rows,
        "batch": BATCH,
        "cpu_bf16": cpu_bf16(),
        "threads": torch.get_num_threads(),
        "keras": _versions() if keras_ok else None,
    }
    if as_json:
        print(json.dumps(doc))
    else:
        _table(doc)
    return doc


def _versions() -> dict:
    import keras
    import tensorflow as tf

    return {"keras": keras.__version__, "tensorflow": tf.__version__}


def _table(doc: dict) -> None:
    print("\n| net | precision | deepterra samples/s | Keras samples/s | deepterra / Keras |\n|---|---|---|---|---|")
    for r in doc["train"]:
        print(
            f"| {r['model']} | {r['precision']} | {r['samples_per_s']:,.1f} | "
            f"{r.get('keras_samples_per_s', '—')} | {r.get('ratio', '—')} |"
        )
