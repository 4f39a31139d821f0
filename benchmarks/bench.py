"""deepterra benchmarks: each figure is a ratio against a baseline measured in the same run.

.venv/bin/python benchmarks/bench.py                 # one core: simulator, features, on-robot latency (Markdown)
.venv/bin/python benchmarks/bench.py train [--json]  # every core: training samples/s of the paper's nets,
                                                     # against Keras where '.[bench]' is installed
.venv/bin/python benchmarks/bench.py onnx [parity|latency] [--json]  # exported models on real data: parity,
                                                     # latency on one core in ONNX Runtime (export.py)
.venv/bin/python benchmarks/bench.py pretrained [embed|recipe|latency|openset|maps] [--runs N] [--json]
                                                     # [--recipes defaults,bn,... --folders terrain-11,...]
                                                     # [--encoders dtnet,lite0 --variants focal,...] ...
                                                     # the pretrained backbone's defaults on colour terrain-11,
                                                     # and maps on AI4Mars (pretrained.py)
.venv/bin/python benchmarks/bench.py proprio [--runs N] [--json]  # terrain from proprioception on unseen
                                                     # BorealTC drives: candidates and smoothing (proprio.py)
.venv/bin/python benchmarks/bench.py calibration [--runs N] [--studies slip,proprio,terrain] [--folds 3,5] [--json]
                                                     # none / temperature / isotonic on each study's leak-free
                                                     # split: the default calibration (calibration.py)
.venv/bin/python benchmarks/bench.py ros [start] [--seconds 60] [--models gbm,mlp,cnn1d,tcn] [--json]  # the ROS 2
                                                     # node on one core: samples lost, latency, answers/s; start:
                                                     # start to subscribed from a model folder (ros.py)
.venv/bin/python benchmarks/bench.py motion [protocols|terrain|curve|corrects|intervals|speed|budget|husky] [--json]  # slip ahead on DRIVE's
                                                     # windows: protocols, the terrain's worth, learning curve,
                                                     # fit and answer times (motion.py)
.venv/bin/python benchmarks/bench.py robot [wheels|levers|auto|label] [--runs N] [--json]  # a robot nobody
                                                     # tuned for: every wheel, levers on unseen drives, auto's
                                                     # cost, DRIVE's slip label (robot.py)
.venv/bin/python benchmarks/bench.py planning [--samples 1000] [--seeds 1] [--json]  # closed loop, simulated: MPPI with
                                                     # the naive, DRIVE's and deepterra's dynamics (planning.py)
.venv/bin/python benchmarks/bench.py fetch [--json]  # data fetch --subset team from a loopback mirror built
                                                     # from ../shared/data: wall time, and the sets it writes
                                                     # against the team's copies (fetch.py)
"""

from __future__ import annotations

import os
import sys
import time

TRAIN = sys.argv[1:2] == ["train"]
ONNX = sys.argv[1:2] == ["onnx"]
PRETRAINED = sys.argv[1:2] == ["pretrained"]
PROPRIO = sys.argv[1:2] == ["proprio"]
CALIBRATION = sys.argv[1:2] == ["calibration"]
FETCH = sys.argv[1:2] == ["fetch"]
ROS = sys.argv[1:2] == ["ros"]
MOTION = sys.argv[1:2] == ["motion"]
ROBOT = sys.argv[1:2] == ["robot"]
PLANNING = sys.argv[1:2] == ["planning"]
STUDY = (
    TRAIN or ONNX or PRETRAINED or PROPRIO or CALIBRATION or FETCH or ROS or MOTION or ROBOT or PLANNING
)  # every core, in a module of its own
if not STUDY:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the simulator's budget is stated

import numpy as np  # noqa: E402
import torch  # noqa: E402

from deepterra.features.signals import sliding_variance  # noqa: E402
from deepterra.models import create  # noqa: E402
from deepterra.sim.presets import SOILS, WHEELS  # noqa: E402
from deepterra.sim.terramechanics import WheelTable, solve_sinkage  # noqa: E402
from deepterra.sim.testbed import Testbed, simulate  # noqa: E402

if not STUDY:
    torch.set_num_threads(1)


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    rows = []
    soil, wheel = SOILS["mars-drift"], WHEELS["msl"]

    # 1. Simulator: ten 130 s runs at 100 Hz, against solving the terramechanics directly per sample.
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        t_sim = best_of(lambda: simulate(f"{tmp}/s", soil, wheel, Testbed(), runs=10, seed=0), 2)
        steered = Testbed(skid=True, slip_angles=(0, 15, 30, 45, 60, 75, 90))
        t_steered = best_of(lambda: simulate(f"{tmp}/b", soil, wheel, steered, runs=10, seed=0), 2)
    rng = np.random.default_rng(0)
    n = 2000
    s, load = rng.uniform(0, 0.95, n), rng.uniform(300, 900, n)
    t_direct = best_of(lambda: solve_sinkage(load, s, soil, wheel), 2) / n  # per sample
    table = WheelTable.build(soil, wheel, load=(110, 1650), slip=(-0.05, 0.99))
    t_table = best_of(lambda: table(np.tile(s, 500), np.tile(load, 500))) / (500 * n)
    rows.append(
        (
            "simulate 10 runs x 130 s at 100 Hz (1 kHz inside), one core",
            f"{t_sim:.2f} s",
            f"{1300 / t_sim:.0f}x real time",
        )
    )
    rows.append(
        (
            "the same, braked and driven (--skid), steered at 0-90 deg (seven slip angles, a table each)",
            f"{t_steered:.2f} s",
            f"{1300 / t_steered:.0f}x real time",
        )
    )
    rows.append(
        (
            "terramechanics look-up per sample: table vs direct solve",
            f"{t_table * 1e9:.0f} ns vs {t_direct * 1e6:.0f} us",
            f"{t_direct / t_table:.0f}x faster",
        )
    )
    z, dp, _, tq, _ = solve_sinkage(load, s, soil, wheel)
    zt, dpt, _, tt, _ = table(s, load)
    rows.append(
        (
            "table error (2,000 random slip/load points), max abs. error / range",
            f"torque {np.abs(tt - tq).max() / np.ptp(tq):.1e}, DP {np.abs(dpt - dp).max() / np.ptp(dp):.1e}, "
            f"sinkage {np.abs(zt - z).max() / np.ptp(z):.1e}",
            "—",
        )
    )

    # 2. Sliding variance: O(n) running sums vs a per-sample window loop.
    x = rng.standard_normal(20000)
    t_fast = best_of(lambda: sliding_variance(x, 50))
    t_naive = best_of(lambda: np.array([x[max(0, i - 49) : i + 1].var() for i in range(len(x))]), 1)
    rows.append(
        (
            "sliding variance, 20,000 samples, N_w = 50: running sums vs loop",
            f"{t_fast * 1e3:.2f} ms vs {t_naive * 1e3:.0f} ms",
            f"{t_naive / t_fast:.0f}x faster",
        )
    )

    # 3. On-robot latency: one sample through a trained model, against the 10 ms period of a 100 Hz log.
    y = rng.integers(0, 3, 3000)
    for name, shape in (("svm", (4,)), ("mlp", (4,)), ("dnn", (4,)), ("cnn1d", (32, 4))):
        X = (rng.standard_normal((3000, *shape)) + y.reshape(-1, *[1] * len(shape))).astype(np.float32)
        params = {"epochs": 3} if name in ("dnn", "cnn1d") else {}
        est = create(name, **params).fit(X, y)
        one = X[:1]
        lat = np.median([best_of(lambda: est.predict_proba(one), 1) for _ in range(200)])
        rows.append(
            (
                f"latency, one sample, {name} ({'window 32 x 4' if len(shape) > 1 else '4 features'})",
                f"{lat * 1e3:.2f} ms",
                f"{0.010 / lat:.0f}x inside a 10 ms (100 Hz) budget",
            )
        )

    # 4. Terrain from images: one 128 px colour frame through dtnet against the paper's CNN1, and a whole 256 x 256
    #    AI4Mars-sized frame mapped by dtseg (weights do not change the cost; each net is fitted for one epoch).
    frames = rng.random((24, 128, 128, 3)).astype(np.float32)
    labels = np.arange(24) % 11
    one = frames[:1]
    lat = {}
    for name in ("cnn1", "dtnet"):
        est = create(name, n_classes=11, epochs=1, batch_size=8).fit(frames, labels)
        est.predict_proba(one)
        lat[name] = np.median([best_of(lambda: est.predict_proba(one), 1) for _ in range(30)])
    rows.append(
        (
            "latency, one 128 px colour frame, dtnet vs the paper's CNN1, one core",
            f"{lat['dtnet'] * 1e3:.2f} ms vs {lat['cnn1'] * 1e3:.1f} ms",
            f"{lat['cnn1'] / lat['dtnet']:.0f}x faster",
        )
    )
    seg = create("dtseg", epochs=1, batch_size=4).fit(
        rng.random((8, 256, 256)).astype(np.float32), rng.integers(0, 4, (8, 256, 256)).astype(np.uint8)
    )
    frame = rng.random((1, 256, 256)).astype(np.float32)
    seg.predict(frame)
    t_map = np.median([best_of(lambda: seg.predict(frame), 1) for _ in range(20)])
    rows.append(
        (
            "latency, one 256 x 256 frame mapped by dtseg (every pixel), one core",
            f"{t_map * 1e3:.1f} ms",
            f"{0.100 / t_map:.1f}x inside a 100 ms budget",
        )
    )

    print("| what | measured | ratio |\n|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    if STUDY:
        sys.path.insert(0, os.path.dirname(__file__))
        from importlib import import_module

        runs = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 3
        if TRAIN:
            import_module("train").run(as_json="--json" in sys.argv)
        elif FETCH:
            import_module("fetch").run(as_json="--json" in sys.argv)
        elif ROS:
            seconds = float(sys.argv[sys.argv.index("--seconds") + 1]) if "--seconds" in sys.argv else 60.0
            chosen = sys.argv[sys.argv.index("--models") + 1].split(",") if "--models" in sys.argv else None
            ros = import_module("ros")
            if "start" in sys.argv[2:]:
                ros.start(as_json="--json" in sys.argv, **({"models": tuple(chosen)} if chosen else {}))
            else:
                ros.run(as_json="--json" in sys.argv, seconds=seconds, **({"models": tuple(chosen)} if chosen else {}))
        elif PROPRIO:
            import_module("proprio").run(as_json="--json" in sys.argv, runs=runs)
        elif PLANNING:
            samples = int(sys.argv[sys.argv.index("--samples") + 1]) if "--samples" in sys.argv else 1000
            seeds = int(sys.argv[sys.argv.index("--seeds") + 1]) if "--seeds" in sys.argv else 1
            import_module("planning").run(as_json="--json" in sys.argv, samples=samples, seeds=seeds)
        elif ROBOT:
            robot = import_module("robot")
            stages = tuple(a for a in sys.argv[2:] if a in robot.STAGES) or robot.STAGES
            robot.run(as_json="--json" in sys.argv, stages=stages, runs=runs)
        elif MOTION:
            motion = import_module("motion")
            stages = tuple(a for a in sys.argv[2:] if a in motion.STAGES) or motion.STAGES
            motion.run(as_json="--json" in sys.argv, stages=stages)
        elif CALIBRATION:
            studies = sys.argv[sys.argv.index("--studies") + 1].split(",") if "--studies" in sys.argv else None
            folds = sys.argv[sys.argv.index("--folds") + 1].split(",") if "--folds" in sys.argv else ["3", "5"]
            import_module("calibration").run(
                as_json="--json" in sys.argv,
                runs=runs,
                folds=tuple(int(k) for k in folds),
                **({"studies": tuple(studies)} if studies else {}),
            )
        elif PRETRAINED:
            stages = tuple(a for a in sys.argv[2:] if a in ("embed", "recipe", "latency", "openset", "maps")) or (
                "embed",
                "recipe",
                "latency",
            )
            encoders = (
                sys.argv[sys.argv.index("--encoders") + 1].split(",")
                if "--encoders" in sys.argv
                else ("dtnet", "lite0")
            )
            epochs = int(sys.argv[sys.argv.index("--epochs") + 1]) if "--epochs" in sys.argv else None
            pretrained = import_module("pretrained")
            listed = {
                k: sys.argv[sys.argv.index(k) + 1].split(",")
                for k in ("--recipes", "--folders", "--variants")
                if k in sys.argv
            }
            pretrained.run(
                as_json="--json" in sys.argv,
                stages=stages,
                runs=runs,
                encoders=encoders,
                epochs=epochs,
                recipes=tuple(listed.get("--recipes", pretrained.DEFAULT_RECIPES)),
                folders=tuple(listed.get("--folders", pretrained.FOLDERS)),
                variants=tuple(listed.get("--variants", ("cross-entropy",))),
            )
        else:
            stages = tuple(a for a in sys.argv[2:] if a in ("parity", "latency")) or ("parity", "latency")
            import_module("export").run(as_json="--json" in sys.argv, stages=stages)
    else:
        main()
