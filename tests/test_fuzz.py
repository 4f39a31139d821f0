"""Property-based fuzzing of every loader: generated malformed input ends in a valid result or in the one-line
error (DeepterraError, whose message the CLI prints as one line with exit code 2) — never another exception.

The budget is small here (``make test``: the ``ci`` profile) and larger under ``make fuzz``
(``HYPOTHESIS_PROFILE=fuzz``); see conftest.py.
"""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from deepterra.errors import DeepterraError

pytestmark = pytest.mark.filterwarnings("ignore")
FUZZ = settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: Paths with spaces and non-ASCII letters: every loader must take them.
ODD_DIR = "dätä dir ü"

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.sampled_from(["", "nan", "inf", "-inf", "NaN", "1e400", "abc", "1,5", "  ", '"', "é", "0x10", "True"]),
    st.text(max_size=6),
)
COLUMNS = ["time", "torque", "accel_x", "gyro_y", "accel_z", "slip", "run", "current", "wheel_speed", "junk", ""]


@st.composite
def tables(draw, columns=COLUMNS, monotonic_time=True):
    """CSV text: a header drawn from ``columns`` (duplicates and gaps allowed), rows of mixed cells, a delimiter,
    sometimes cut short."""
    header = draw(st.lists(st.sampled_from(columns), min_size=0, max_size=8))
    delimiter = draw(st.sampled_from([",", ",", ";", "\t", "|"]))
    n = draw(st.integers(0, 40))
    rows = []
    for i in range(n):
        row = [draw(cells) for _ in header]
        if monotonic_time and "time" in header and draw(st.booleans()):
            row[header.index("time")] = repr(i * 0.01)
        rows.append(row)
    text = "\n".join(delimiter.join(r) for r in [header, *rows])
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


def _check(call):
    """The call gives a result or a DeepterraError with a one-line message; anything else fails the test."""
    try:
        return call()
    except DeepterraError as exc:
        assert str(exc) and "\n" not in str(exc), repr(str(exc))
        return None


def _write(path: Path, data: str | bytes, encoding: str = "utf-8") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode(encoding, errors="replace")
    path.write_bytes(data)
    return path


@FUZZ
@given(
    text=tables(),
    encoding=st.sampled_from(["utf-8", "latin-1", "utf-16"]),
    suffix=st.sampled_from([".csv", ".csv", ".parquet"]),
)
def test_signal_logs(text, encoding, suffix):
    from deepterra.data.sources import load_signal_dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = _write(Path(tmp) / ODD_DIR / f"log one{suffix}", text, encoding)
        _check(lambda: load_signal_dataset(path))


@FUZZ
@given(
    toml=st.one_of(
        st.text(max_size=200),
        st.sampled_from(
            [
                "log = 3",
                "channels = 'x'",
                "[log]\nwheel_radius = 'a'",
                "[log]\ntime_unit = 5",
                "[channels]\ntorque = 3",
                "[log]\ndelimiter = ''",
                "[log]\nrun = []",
                "[channels]\nnot_a_role = 'x'",
                "[log]\nslip_unit = 'percent'\n[channels]\ntorque = 'tau'",
                "\x00\xff",
            ]
        ),
    ),
    text=tables(),
)
def test_log_mappings(toml, text):
    from deepterra.data.mapping import LogMapping
    from deepterra.data.sources import load_signal_dataset

    with tempfile.TemporaryDirectory() as tmp:
        cfg = _write(Path(tmp) / ODD_DIR / "deepterra.toml", toml)
        mapping = _check(lambda: LogMapping.from_toml(cfg))
        if mapping is not None:
            log = _write(Path(tmp) / ODD_DIR / "log.csv", text)
            _check(lambda: load_signal_dataset(log, mapping))


@FUZZ
@given(
    scaled=st.floats(0, 1),
    factor=st.sampled_from([100.0, 1.0, -1.0]),
    twice=st.sampled_from([None, "accel_x", " Gyro_Y"]),
)
def test_percent_slip_and_repeated_names_are_refused_not_read(scaled, factor, twice):
    """A log whose slip is partly scaled to percent, or whose header repeats a name (also by case and spaces): read
    with the share dropped, or refused in one line that says why, exactly when most of the slip lies outside
    [0, 1] within [0, 100] or a name repeats."""
    from conftest import make_log
    from deepterra.data.sources import load_signal_dataset

    log = make_log(200)
    k = int(scaled * len(log))
    log.loc[: k - 1, "slip"] *= factor
    if twice:
        log = log.rename(columns={"torque": twice})
    outside = ((log.slip < 0) | (log.slip > 1)).sum()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ODD_DIR / "log.csv"
        path.parent.mkdir(parents=True)
        log.to_csv(path, index=False)
        try:
            ds = load_signal_dataset(path)
        except DeepterraError as exc:
            message = str(exc)
            assert "\n" not in message
            if twice:
                assert "in the header" in message
            elif factor == 100.0 and outside > 0.5 * len(log):
                assert 'slip_unit = "percent"' in message
            else:
                assert "no sample with valid slip" in message
            return
        assert not twice and not (factor == 100.0 and outside > 0.5 * len(log))
        assert ds.dropped["slip_outside_0_1"] == outside


IMU, PRO = ["time", "wx", "wy", "wz", "ax", "ay", "az", "junk"], ["time", "curL", "curR", "velL", "velR", "junk"]


@FUZZ
@given(imu=tables(IMU), pro=tables(PRO), pair=st.booleans(), terrains=st.integers(1, 3))
def test_borealtc_layout(imu, pro, pair, terrains):
    from deepterra.data.borealtc import load_borealtc

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / ODD_DIR
        for k in range(terrains):
            _write(root / f"TERRAIN {k}" / "imu_00.csv", imu)
            if pair or k:
                _write(root / f"TERRAIN {k}" / "pro_00.csv", pro)
        _check(lambda: load_borealtc(root))


def _image_bytes(kind: str, size: tuple[int, int], rng) -> bytes:
    buf = io.BytesIO()
    if kind == "16-bit":
        Image.fromarray(rng.integers(0, 65535, size[::-1], dtype=np.uint16)).save(buf, "PNG")
    elif kind == "palette":
        Image.fromarray(rng.integers(0, 255, (*size[::-1], 3), dtype=np.uint8)).convert("P").save(buf, "PNG")
    elif kind == "rgba":
        Image.fromarray(rng.integers(0, 255, (*size[::-1], 4), dtype=np.uint8)).save(buf, "PNG")
    elif kind == "float":
        Image.fromarray(rng.standard_normal(size[::-1]).astype(np.float32)).save(buf, "TIFF")
    else:
        Image.fromarray(rng.integers(0, 255, size[::-1], dtype=np.uint8)).save(buf, kind)
    return buf.getvalue()


images = st.builds(
    lambda kind, w, h, cut, seed: (_image_bytes(kind, (w, h), np.random.default_rng(seed)), cut),
    st.sampled_from(["PNG", "JPEG", "BMP", "16-bit", "palette", "rgba", "float"]),
    st.integers(1, 80),
    st.integers(1, 80),
    st.one_of(st.none(), st.floats(0, 1)),
    st.integers(0, 2**16),
)


def _cut(data: bytes, cut: float | None) -> bytes:
    return data if cut is None else data[: int(len(data) * cut)]


@FUZZ
@given(
    files=st.lists(st.one_of(images, st.binary(max_size=200).map(lambda b: (b, None))), min_size=1, max_size=4),
    color=st.sampled_from(["gray", "rgb"]),
    skip_bad=st.booleans(),
    classes=st.integers(1, 3),
)
def test_image_folders(files, color, skip_bad, classes):
    from deepterra.data.images import load_image_folder

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / ODD_DIR
        for c in range(classes):
            for i, (data, cut) in enumerate(files):
                _write(root / f"class {c}" / f"img {i}.png", _cut(data, cut))
        ds = _check(lambda: load_image_folder(root, size=32, color=color, skip_bad=skip_bad))
        if ds is not None:
            assert ds.images.shape[1:3] == (32, 32) and np.isfinite(ds.images).all()


@FUZZ
@given(image=images, shape=st.sampled_from([(40, 40), (64, 32)]))
def test_masks(image, shape):
    from deepterra.data.ai4mars import read_mask

    with tempfile.TemporaryDirectory() as tmp:
        path = _write(Path(tmp) / ODD_DIR / "mask.png", _cut(*image))
        mask = _check(lambda: read_mask(path, shape))
        if mask is not None:
            assert mask.shape == shape


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    from deepterra.models import create
    from deepterra.models.persist import save_model

    rng = np.random.default_rng(0)
    folder = tmp_path_factory.mktemp("model") / "m"
    est = create("dnn", n_classes=2, epochs=1).fit(rng.standard_normal((40, 4)).astype(np.float32), np.arange(40) % 2)
    save_model(est, folder, {"study": "slip"})
    return folder


def _mutations():
    values = st.one_of(
        st.none(),
        st.integers(),
        st.text(max_size=5),
        st.lists(st.integers(), max_size=2),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    )
    return st.one_of(
        st.tuples(
            st.just("set"), st.sampled_from(["format", "model", "params", "meta", "files", "sha256", "x"]), values
        ),
        st.tuples(st.just("truncate"), st.floats(0, 1), st.none()),
        st.tuples(st.just("bytes"), st.binary(max_size=50), st.none()),
        st.tuples(st.just("weights"), st.floats(0, 1), st.none()),
    )


@FUZZ
@given(mutation=_mutations())
def test_model_folders(saved_model, mutation):
    import shutil

    from deepterra.models.persist import load_model

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / ODD_DIR
        shutil.copytree(saved_model, folder)
        doc_path = folder / "model.json"
        kind, a, b = mutation
        if kind == "set":
            doc = json.loads(doc_path.read_text())
            doc[a] = b
            doc_path.write_text(json.dumps(doc))
        elif kind == "truncate":
            text = doc_path.read_bytes()
            doc_path.write_bytes(text[: int(len(text) * a)])
        elif kind == "bytes":
            doc_path.write_bytes(a)
        else:
            weights = next(p for p in folder.iterdir() if p.name != "model.json")
            weights.write_bytes(weights.read_bytes()[: int(weights.stat().st_size * a)])
        _check(lambda: load_model(folder))


@FUZZ
@given(
    toml=st.one_of(
        st.text(max_size=120),
        st.sampled_from(
            [
                "soil = 1",
                "[soil]\nphi_deg = 'steep'",
                "[soil]\nphi_deg = -400",
                "[wheel]\nradius = 0",
                "[wheel]\npreset = 3",
                "[testbed]\nseconds = 'x'",
                "[testbed]\nnot_a_setting = 1",
                "[soil]\npreset = 'nowhere'",
                "[moon]\nx = 1",
                "[soil]\nn = 1e400",
                "[soil]\nk_phi = nan",
            ]
        ),
    )
)
def test_simulator_configs(toml):
    from deepterra.sim.presets import configured, read_config
    from deepterra.sim.testbed import Testbed

    with tempfile.TemporaryDirectory() as tmp:
        path = _write(Path(tmp) / ODD_DIR / "sim.toml", toml)

        def build():
            cfg = read_config(path)
            configured("mars-drift", "msl", cfg)
            try:
                return Testbed(**cfg.get("testbed", {}))
            except TypeError as exc:  # what the CLI turns into its one line
                raise DeepterraError(f"{path}: [testbed] {exc}") from None

        _check(build)


@FUZZ
@given(
    manifest=st.one_of(
        tables(["id", "image", "mask", "split", "x"], monotonic_time=False),
        st.sampled_from(
            [
                "id,image,mask\nA,../../outside.png,m.png",
                "id,image,mask\n,f.png,m.png",
                "id,image,mask\nA,f.png,link.png",
                "id,image,mask,split\nA,f.png,m.png,train\nB,g.png,m.png,train",
                "\xff\xfe",
            ]
        ),
    ),
    frame=images,
    mask=images,
)
def test_ai4mars_layout(manifest, frame, mask):
    from deepterra.data.ai4mars import load_ai4mars

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / ODD_DIR
        _write(root / "manifest.csv", manifest)
        _write(root / "f.png", _cut(*frame))
        _write(root / "g.png", _image_bytes("PNG", (50, 40), np.random.default_rng(1)))
        _write(root / "m.png", _cut(*mask))
        _write(Path(tmp) / "outside.png", _cut(*mask))
        (root / "link.png").symlink_to(Path(tmp) / "outside.png")  # a link out of the data folder
        frames = _check(lambda: load_ai4mars(root, split=None))
        if frames is not None:
            assert frames.images.shape[:3] == frames.masks.shape


DRIVE_BASES = (
    "idd_vel_x",
    "icp_vel_x",
    "imu_acceleration_x",
    "imu_acceleration_y",
    "imu_acceleration_z",
    "imu_yaw",
    "idd_vel_yaw",
    "left_wheel_vel",
    "right_wheel_vel",
    "cmd_left",
    "cmd_right",
)


@FUZZ
@given(
    rows=st.integers(0, 6),
    bad=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 445), cells), max_size=3),
    drop=st.one_of(st.none(), st.sampled_from(["calib_step", "steady_state_mask", "cmd_left_7"])),
    manifest=st.one_of(st.none(), tables(["session", "terrain", "x"], monotonic_time=False)),
    cut=st.one_of(st.none(), st.floats(0, 1)),
    seed=st.integers(0, 2**16),
)
def test_drive_layout(rows, bad, drop, manifest, cut, seed):
    import pandas as pd

    from deepterra.data.drive import SAMPLES_PER_WINDOW, SLIP_SUFFIX, load_drive

    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"calib_step": np.arange(rows) // 3, "steady_state_mask": (np.arange(rows) % 3 > 0) * 1.0})
    for base in DRIVE_BASES:
        scale = 1.0 if base != "icp_vel_x" else 0.8
        for k in range(SAMPLES_PER_WINDOW):
            df[f"{base}_{k}"] = scale * (1 + 0.1 * rng.standard_normal(rows))
    df = df.astype(object)
    for r, c, value in bad:
        if r < rows:
            df.iat[r, c % df.shape[1]] = value
    if drop:
        df = df.drop(columns=drop)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / ODD_DIR
        root.mkdir()
        path = root / f"warthog_wheels_asphalt_1{SLIP_SUFFIX}"
        df.to_csv(path, index=False)
        if cut is not None:
            path.write_bytes(path.read_bytes()[: int(path.stat().st_size * cut)])
        if manifest is not None:
            _write(root / "manifest.csv", manifest)
        _check(lambda: load_drive(root))


@pytest.fixture(scope="module")
def exported_model(saved_model, tmp_path_factory):
    from deepterra.app.export import export_model

    return export_model(saved_model, tmp_path_factory.mktemp("onnx") / "m.onnx")


@FUZZ
@given(
    cut=st.floats(0, 1),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=4),
    junk=st.one_of(st.none(), st.binary(max_size=80)),
)
def test_onnx_files(exported_model, cut, flips, junk):
    from deepterra.models.persist import load_model

    data = bytearray(exported_model.read_bytes() if junk is None else junk)
    for where, value in flips:
        if data:
            data[int(where * (len(data) - 1))] = value
    with tempfile.TemporaryDirectory() as tmp:
        path = _write(Path(tmp) / ODD_DIR / "m.onnx", bytes(data[: max(1, int(len(data) * cut))] if cut < 1 else data))
        _check(lambda: load_model(path)[0].predict_proba(np.zeros((2, 4), np.float32)))


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from rosbags.rosbag2 import StoragePlugin

    from test_bags import drive, write_bag

    root = tmp_path_factory.mktemp("bag")
    return {
        "sqlite3": write_bag(root / "sqlite", drive(seconds=1.0)),
        "mcap": write_bag(root / "mcap", drive(seconds=1.0), StoragePlugin.MCAP),
    }


FIELDS = [
    "/imu/data:linear_acceleration.x",
    "/imu/data:angular_velocity.y",
    "/wheel/state:effort[0]",
    "/wheel/state:velocity[9]",
    "/wheel/state:name[0]",
    "/odom:twist.twist.linear.x",
    "/odom:pose",
    "/imu/data:header.stamp.sec",
    "/nope:x",
    "/imu/data:",
    "imu:data",
    "/imu/data:a..b",
    "/imu/data:x[-1]",
]


@FUZZ
@given(
    storage=st.sampled_from(["sqlite3", "mcap"]),
    channels=st.dictionaries(
        st.sampled_from(["torque", "accel_x", "gyro_y", "wheel_speed", "ground_speed"]),
        st.one_of(st.sampled_from(FIELDS), st.text(max_size=20)),
        max_size=5,
    ),
    time=st.sampled_from(["header", "receive", "time", "x"]),
    clock=st.one_of(st.none(), st.sampled_from(FIELDS)),
    cut=st.one_of(st.none(), st.floats(0, 1)),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=3),
)
def test_ros2_bags(small_bag, storage, channels, time, clock, cut, flips):
    import shutil

    from deepterra.data.sources import load_signal_dataset

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / ODD_DIR / "bag"
        shutil.copytree(small_bag[storage], folder)
        body = next(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))
        data = bytearray(body.read_bytes())
        for where, value in flips:
            data[int(where * (len(data) - 1))] = value
        body.write_bytes(bytes(data[: int(len(data) * cut)] if cut is not None else data))
        lines = [f"time = {json.dumps(time)}", "wheel_radius = 0.25"]
        if clock is not None:
            lines.append(f"clock = {json.dumps(clock.split(':')[0])}")
        table = "\n".join(f"{role} = {json.dumps(spec)}" for role, spec in channels.items())
        (folder / "deepterra.toml").write_text("[log]\n" + "\n".join(lines) + "\n[channels]\n" + table + "\n")
        _check(lambda: load_signal_dataset(folder, require_slip=False))
