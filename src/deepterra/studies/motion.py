"""Slip ahead: for a window of wheel commands, where the robot will go on the terrain it drives, and how sure that
is — the question a planner asks before it acts. On DRIVE's 2 s command windows (Baril et al., ICRA 2024; the
shared ``drive/`` tables), three models side by side (:mod:`deepterra.models.motion`): DRIVE's naive ideal
differential drive of the commands, DRIVE's own slip model re-implemented, and deepterra's, one for every terrain
with the terrain as an input.

Protocols (``protocol``):

- ``drive``: DRIVE's own: in every session the first half of its windows trains, the second half validates;
- ``session``: leak-free by session: each session (of a terrain with another session) held out in turn, the
  models trained on all the others (unseen drives on a terrain the model has seen);
- ``terrain``: each terrain held out in turn (a terrain never seen).

DRIVE's metric: per window, the mean position error [m] and mean |yaw error| [rad] over the horizon, the prediction
started from the true pose; the median over windows, and its reduction against the naive model. The interval:
the share of true end poses inside each model's 90 % interval (``coverage_90``). The truth is DRIVE's smoothed ICP
path of the window (lidar localisation): the label only, never an input.
"""

from __future__ import annotations

import csv
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np

from ..data.mapping import LogMapping
from ..data.motion import MotionWindows
from ..documents import MotionResults
from ..errors import DataError, DeepterraError
from ..models import create
from ..models.kinematics import MotionInputs, body_velocity, end_errors, idd, path_errors
from ..models.persist import save_model
from ..paths import atomic_open, claim, sha256_file, staged_dir, write_json_atomic
from ..progress import progress_bar
from .base import Section, Study, check_names, register_study
from .choice import AUTO
from .common import one_thread
from .options import EVALUATE, Opt, RunOptions, run_options
from .profiles import Profile
from .signal_logs import LogMappingOption

#: The study's models, by the registry entry behind each, with its settings: DRIVE's one model per session (as in
#: DRIVE's protocol) or per terrain (``drive``), or one for all (``drive_pooled``); deepterra's with the terrain
#: (``gbm``) and without it (``gbm_no_terrain``).
MODELS = {
    "idd": ("motion-idd", {}),
    "drive": ("motion-drive", {"per": "terrain"}),
    "drive_pooled": ("motion-drive", {"per": None}),
    "gbm": ("motion-gbm", {}),
    "gbm_no_terrain": ("motion-gbm", {"terrain": False}),
    "gbm_drive": ("motion-gbm", {"corrects": "drive"}),
}
NAIVE = "idd"
#: The protocols, and what each holds out, as the report says it.
PROTOCOLS = {
    "drive": "DRIVE's protocol (each session's first half trains, its second half validates)",
    "session": "each session held out in turn (unseen drives on a terrain the models have seen)",
    "terrain": "each terrain held out in turn (a terrain the models have never seen)",
}
#: A held-out session (protocol ``session``) needs this many windows; smaller ones always train.
MIN_SESSION_WINDOWS = 20
#: Windows a block of DRIVE's protocol's interval folds (one minute of driving): neighbours stay on one side.
INTERVAL_BLOCK = 30


def motion_inputs(w: MotionWindows) -> MotionInputs:
    """What the models read of the windows: commands and the measured start state, never the ICP path."""
    b = w.blocks
    return MotionInputs(
        cmd_left=b["cmd_left"],
        cmd_right=b["cmd_right"],
        wheel_left=b["wheel_left"][:, 0],
        wheel_right=b["wheel_right"][:, 0],
        gyro_z=b["gyro_z"][:, 0],
        accel_x=b["accel_x"][:, 0],
        terrain=w.terrain,
        dt=w.dt,
        wheel_radius=w.wheel_radius,
        track=w.track,
        groups=w.session,
    )


def protocol_folds(w: MotionWindows, protocol: str) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, train rows, test rows, interval groups) of each fold: the groups the models' interval folds keep
    apart, as the protocol keeps its test side apart (blocks of a session for DRIVE's, sessions, terrains)."""
    idx = np.arange(len(w))
    if protocol == "drive":
        size = {s: int((w.session == s).sum()) for s in np.unique(w.session)}
        first = np.array([o < size[s] / 2 for s, o in zip(w.session, w.order)])
        blocks = np.array([f"{s}/{o // INTERVAL_BLOCK}" for s, o in zip(w.session, w.order)])
        return [("first half / second half", idx[first], idx[~first], blocks[first])]
    if protocol == "session":
        folds = []
        for s in np.unique(w.session):
            test = w.session == s
            terrain = w.terrain[test][0]
            if test.sum() >= MIN_SESSION_WINDOWS and ((w.terrain == terrain) & ~test).any():
                folds.append((s, idx[~test], idx[test], w.session[~test]))
        if not folds:
            raise DeepterraError(
                f"{w.source}: no session of {MIN_SESSION_WINDOWS} windows or more whose terrain another session has; "
                "protocol session needs one"
            )
        return folds
    if protocol == "terrain":
        terrains = np.unique(w.terrain)
        if len(terrains) < 2:
            raise DeepterraError(f"{w.source}: one terrain ({terrains[0]}); protocol terrain needs two or more")
        return [(t, idx[w.terrain != t], idx[w.terrain == t], w.terrain[w.terrain != t]) for t in terrains]
    raise DeepterraError(f"protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}", parameter="protocol")


#: Where a protocol fits a model otherwise than :data:`MODELS` says: DRIVE's own protocol fits DRIVE's model per
#: session, as DRIVE does.
PROTOCOL_MODELS = {("drive", "drive"): ("motion-drive", {"per": "group"})}


def make_model(name: str, protocol: str | None = None):
    """A fresh model ``name``, as ``protocol`` fits it (as :meth:`MotionStudy.fit` does where None)."""
    entry, params = PROTOCOL_MODELS.get((name, protocol), MODELS[name])
    return create(entry, task="motion", **params)


def fit_model(model, w: MotionWindows, rows: np.ndarray, groups: np.ndarray | None = None):
    """``model`` fitted on the windows ``rows``: its inputs, the true body velocities, the measured wheel speeds and
    the steady-state flags; ``groups`` its interval folds keep apart (the sessions unless given)."""
    sub = w.take(rows)
    model.fit(
        motion_inputs(sub),
        body_velocity(sub.path, sub.dt),
        wheels=(sub.blocks["wheel_left"], sub.blocks["wheel_right"]),
        steady=sub.steady,
        groups=sub.session if groups is None else groups,
    )
    return model


#: Where a robot's logs hold fewer sessions than the inner folds, blocks of this many consecutive windows (a minute
#: of driving at DRIVE's horizon) are the groups ``auto`` keeps apart.
AUTO_BLOCK = 30


def auto_candidates(w: MotionWindows) -> list[str]:
    """What ``fit --model auto`` compares: deepterra's GBM correcting the powertrain and correcting DRIVE's slip
    regression, DRIVE's model per terrain, and DRIVE's model pooled where there are terrains to pool (on one terrain it
    is the per-terrain one)."""
    return ["gbm", "gbm_drive", "drive", *(["drive_pooled"] if len(set(w.terrain)) > 1 else [])]


def plain(name: str, protocol: str | None = None):
    """A fresh model without its interval (the inner comparisons score paths; the interval's folds would cost three
    more fits)."""
    model = make_model(name, protocol)
    model.intervals = False
    return model


def choose_model(w: MotionWindows, seed: int = 0, show_progress: bool = False) -> tuple[str, dict]:
    """(the model ``auto`` chose, the report saved with it): each candidate's DRIVE metric pooled over
    :data:`deepterra.studies.choice.INNER_FOLDS` grouped inner folds of ``w`` (sessions, else blocks of
    :data:`AUTO_BLOCK` windows), against the naive model on the same windows; the choice the largest mean of the
    translation and rotation reductions."""
    from ..models.splits import grouped_folds
    from .choice import INNER_FOLDS

    t0 = time.perf_counter()
    groups, where = inner_groups(w)
    candidates = auto_candidates(w)
    folds = grouped_folds(np.zeros(len(w), int), groups, INNER_FOLDS, seed)
    paths = {m: np.zeros((len(w), w.path.shape[1], 3)) for m in [NAIVE, *candidates]}
    with progress_bar(show_progress) as bar:
        task = bar.add_task("auto: comparing motion models on grouped inner folds", total=len(folds) * len(candidates))
        for train, valid in folds:
            sub = w.take(valid)
            X = motion_inputs(sub)
            paths[NAIVE][valid] = make_model(NAIVE).paths(X, sub.path[:, 0])
            for m in candidates:
                bar.update(task, description=f"auto: {m}")
                model = fit_model(plain(m), w, train, groups[train])
                paths[m][valid] = model.paths(X, sub.path[:, 0])
                bar.advance(task)
    errors = {m: path_errors(p, w.path) for m, p in paths.items()}
    rows = [r for r in error_table(errors, NAIVE, w.terrain, {}) if r["terrain"] == "pooled" and r["model"] != NAIVE]
    for r in rows:
        r["score"] = (r["translation_reduction"] + r["rotation_reduction"]) / 2
    best = max(rows, key=lambda r: r["score"])
    report = {
        "choice": {"model": best["model"], "name": best["model"]},
        "table": rows,
        "expected": {k: best[k] for k in best if k not in ("model", "terrain", "score")},
        "folds": INNER_FOLDS,
        "groups": where,
        "seconds": time.perf_counter() - t0,
    }
    return best["model"], report


def inner_groups(w: MotionWindows) -> tuple[np.ndarray, str]:
    """The groups the inner folds and the learning curve keep whole: sessions where there are three or more, else
    blocks of :data:`AUTO_BLOCK` consecutive windows of each session."""
    if len(set(w.session)) >= 3:
        return w.session, "sessions"
    blocks = np.array([f"{s}#{o // AUTO_BLOCK}" for s, o in zip(w.session, w.order)], dtype=object)
    return blocks, f"blocks of {AUTO_BLOCK} windows ({AUTO_BLOCK * (w.path.shape[1] - 1) * w.dt:g} s) of each session"


def motion_curve(w: MotionWindows, model: str = "gbm", seed: int = 0) -> dict:
    """What more driving buys: ``model``'s median errors on held-out groups against the minutes of windows it
    trains on (:func:`deepterra.evaluation.curve.shares`, terrains alternating), the naive model's beside."""
    from ..evaluation.curve import shares, summarise

    groups, unit = inner_groups(w)
    strata = np.unique(w.terrain, return_inverse=True)[1]
    horizon = (w.path.shape[1] - 1) * w.dt
    per: dict[float, list[dict]] = {}
    for f, rows, valid, _ in shares(groups, strata, seed):
        sub = w.take(valid)
        X = motion_inputs(sub)
        pred = fit_model(plain(model), w, rows, groups[rows]).paths(X, sub.path[:, 0])
        (pos, yaw), (n_pos, n_yaw) = (
            path_errors(pred, sub.path),
            path_errors(make_model(NAIVE).paths(X, sub.path[:, 0]), sub.path),
        )
        per.setdefault(f, []).append(
            {
                "translation_error_median": float(np.median(pos)),
                "rotation_error_median": float(np.median(yaw)),
                "naive_translation_error_median": float(np.median(n_pos)),
                "naive_rotation_error_median": float(np.median(n_yaw)),
                "minutes": len(rows) * horizon / 60,
                "groups": len(set(groups[rows])),
            }
        )
    return {"model": model, "unit": unit, **summarise(per, 3)}


def motion_report_lines(report: dict) -> list[str]:
    """``auto``'s table and choice, as ``fit`` prints them."""
    lines = [f"auto: {len(report['table'])} models on {report['folds']} inner folds by {report['groups']}:"]
    for r in sorted(report["table"], key=lambda r: -r["score"]):
        lines.append(
            f"  {r['model']:<14} translation {r['translation_error_median']:.3f} m "
            f"({100 * r['translation_reduction']:+.1f} %), rotation {r['rotation_error_median']:.3f} rad "
            f"({100 * r['rotation_reduction']:+.1f} %) against the naive model"
        )
    e = report["expected"]
    lines.append(
        f"auto chose {report['choice']['name']}: expect about {e['translation_error_median']:.3f} m and "
        f"{e['rotation_error_median']:.3f} rad median errors over the horizon on new drives like these (inner "
        f"validation), against {e['naive_translation_error_median']:.3f} m and {e['naive_rotation_error_median']:.3f} "
        f"rad for the naive model ({report['seconds']:.0f} s)"
    )
    return lines


def example_windows(terrain: np.ndarray, true: np.ndarray, k: int = 6) -> np.ndarray:
    """Up to ``k`` of the tested windows for the paths figure: each terrain's of median travel first, so every terrain
    shows, then the longest of the others."""
    travel = np.hypot(*true[:, -1, :2].T)
    picks = []
    for t in sorted(set(terrain)):
        rows = np.flatnonzero(terrain == t)
        picks.append(int(rows[np.argsort(travel[rows])[len(rows) // 2]]))
    picks += [int(i) for i in np.argsort(-travel) if i not in picks]
    return np.array(picks[:k])


def error_table(errors: dict, naive: str | None, terrain: np.ndarray, inside: dict) -> list[dict]:
    """Per model, pooled and per terrain: n, the medians of DRIVE's two errors, their reduction against the naive
    model's and the 90 % interval's coverage."""
    rows = []
    for model, (pos, yaw) in errors.items():
        for where in ["pooled", *sorted(set(terrain))]:
            keep = np.ones(len(pos), bool) if where == "pooled" else terrain == where
            row = {
                "model": model,
                "terrain": where,
                "n": int(keep.sum()),
                "translation_error_median": float(np.median(pos[keep])),
                "rotation_error_median": float(np.median(yaw[keep])),
            }
            if naive is not None:
                n_pos, n_yaw = (float(np.median(e[keep])) for e in errors[naive])
                row["naive_translation_error_median"], row["naive_rotation_error_median"] = n_pos, n_yaw
                row["translation_reduction"] = 1 - row["translation_error_median"] / n_pos
                row["rotation_reduction"] = 1 - row["rotation_error_median"] / n_yaw
            if model in inside:
                row["coverage_90"] = float(inside[model][keep].mean())
            rows.append(row)
    return rows


@register_study
class MotionStudy(Study):
    """Where the robot goes for a command window, with a 90 % interval, on DRIVE's protocol and beyond it."""

    name, kind = "motion", "motion"
    summary = "Slip ahead: the path a command window drives on a terrain, with a 90 % interval (DRIVE's windows)."
    models, inputs = tuple(MODELS), ("commands",)
    default_models, default_inputs = tuple(m for m in MODELS if m != "gbm_drive"), ("commands",)
    about_models = (
        "idd: DRIVE's naive model (ideal differential drive of the commands); drive: DRIVE's slip model per "
        "terrain (per session in DRIVE's protocol), drive_pooled: one for all; gbm: deepterra's, with the terrain "
        "as an input, gbm_no_terrain: without it, gbm_drive: correcting DRIVE's slip regression instead of the "
        "powertrain alone"
    )
    about_inputs = "commands: a window's wheel commands and the measured wheel speeds and IMU at its start"
    default_fit = (AUTO, "commands")
    data_help = (
        "'drive' (DRIVE's windows under $DEEPTERRA_DATA), a DRIVE folder (*__slip_dataset_all.csv.gz), or your logs "
        "(a folder per terrain; cmd_speed_left/right, wheel_speed_left/right, pose_x/y/yaw mapped, see docs/motion.md)"
    )
    sample_unit = "windows"
    answers_classes = False
    score_json = (
        "{n, translation_error_median, rotation_error_median, naive_translation_error_median, "
        "naive_rotation_error_median, translation_reduction, rotation_reduction, coverage_90, per_terrain}"
    )
    command_help = {
        "evaluate": "Compare motion models under a protocol: median path errors against the naive model, pooled and per "
        "terrain, the 90 % interval's coverage; writes OUT/results.json and figures.",
        "fit": "Fit one motion model (auto: chosen on grouped inner folds of your windows) on every window and save it.",
        "score": "Median translation and rotation errors of a saved motion model on windows with a true path, the naive "
        "model's beside, and the 90 % interval's coverage.",
        "predict": "Per window: the predicted end pose, its 90 % half-widths, the naive and the true end pose.",
    }
    predict_columns = (
        "CSV file: session, window, terrain, the predicted end pose (x, y, yaw) and its 90 % half-widths (forward, "
        "lateral, yaw), the naive end pose, the true end pose where the data hold it"
    )
    input_builder = (
        "deepterra.studies.motion.motion_inputs(deepterra.data.drive.load_drive_windows(folder)): a window's "
        "commands (40 steps at 20 Hz) and the measured start state"
    )
    reads = "commands"
    run_options = ("show_progress", "learning_curve")  # no runs to repeat, no nets, no probabilities to calibrate
    title = "Slip ahead: paths of command windows"

    def __init__(
        self,
        protocol: Annotated[
            str,
            Opt("; ".join(f"{name}: {text}" for name, text in PROTOCOLS.items()), commands=(EVALUATE,)),
        ] = "drive",
        mapping: LogMappingOption = None,
    ):
        if protocol not in PROTOCOLS:
            raise DeepterraError(f"protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}", parameter="protocol")
        self.protocol_name, self.mapping = protocol, mapping

    @classmethod
    def registry_names(cls) -> tuple[str, ...]:
        return tuple(entry for entry, _ in MODELS.values())

    def load(self, data) -> MotionWindows:
        """DRIVE's windows (a DRIVE folder, or ``drive``), or any robot's logs cut into windows of DRIVE's horizon:
        a folder per terrain or a label column, the commands, wheel speeds and true pose mapped as for the other
        studies, the wheel radius and track from the mapping's ``[log] wheel_radius`` and ``track_width``."""
        from ..data.drive import is_drive_folder, load_drive_windows
        from ..data.motion import cut_windows
        from ..data.sources import load_terrain_dataset, resolve
        from ..data.tabular import CONFIG_NAME, find_config

        path = resolve(str(data))
        if self.mapping is None and is_drive_folder(path):
            return load_drive_windows(path)
        mapping, config = self.mapping, None
        if mapping is None and (config := find_config(path)) is not None:
            mapping = LogMapping.from_toml(config)
        if mapping is None or mapping.wheel_radius is None or mapping.track_width is None:
            raise DataError(
                config or (path if path.is_dir() else path.parent) / CONFIG_NAME,
                "expected [log] wheel_radius and track_width (m): the commands' ideal drive needs the robot's geometry",
            )
        ds = load_terrain_dataset(path, mapping, require_label=False)
        return cut_windows(ds, mapping.wheel_radius, mapping.track_width)

    # -- reproduce and the report ---------------------------------------------------------------------------------

    @classmethod
    def sections(cls, profile: Profile, data: Path | None, out: Path) -> list[Section]:
        """Beyond the paper, where the data folder holds DRIVE: every model under each of the profile's protocols."""
        if data is None or not (Path(data) / "drive").exists():
            return []
        drive = Path(data) / "drive"
        where = {"drive": {"source": str(drive), "sha256": sha256_file(drive / "manifest.csv")}}
        return [
            Section(
                f"motion-{p}",
                data=drive,
                models=cls.default_models,
                inputs=None,
                runs=1,
                config={"protocol": p},
                provenance=where,
            )
            for p in profile.motion_protocols
        ]

    def caption(self, doc: MotionResults) -> str:
        ds = doc.dataset
        terrains = ", ".join(f"{t} {n}" for t, n in ds["terrains"].items())
        return (
            f"Slip ahead on {ds['name']}: {ds['n_windows']} command windows of {ds['horizon_s']:g} s from "
            f"{ds['n_sessions']} sessions ({terrains}), {PROTOCOLS[doc.protocol['name']]}; "
            f"{doc.protocol['n_tested']} windows tested. DRIVE's metric: per window the mean position and |yaw| "
            "error over the horizon, then the median; its change against the naive model (the ideal differential "
            "drive of the commands). The models: DRIVE's slip model re-implemented (drive: per terrain, or per "
            "session under DRIVE's protocol; drive_pooled: one for all) and deepterra's GBM with and without the "
            "terrain as an input. The interval's coverage: the share of true end poses inside the model's 90 % "
            "interval."
        )

    def report_figures(self, doc: MotionResults, paths: dict[str, Path]) -> list[tuple[str, Path]]:
        where = f"{doc.dataset['name']}, protocol {doc.protocol['name']}"
        return [
            (f"{self.title}: median errors per terrain and model — {where}", paths["errors.png"]),
            (f"{self.title}: predicted against true paths of six windows — {where}", paths["paths.png"]),
            *(
                [(f"{self.title}: what more driving buys — {where}", paths["learning_curve.png"])]
                if "learning_curve.png" in paths
                else []
            ),
        ]

    # -- evaluate --------------------------------------------------------------------------------------------------

    def run(self, data, models=None, inputs=None, options: RunOptions | None = None, **settings) -> MotionResults:
        opts = run_options(options, settings)
        models = list(self.default_models if models is None else models)
        check_names("models", models, self.models)
        if NAIVE not in models:
            models.insert(0, NAIVE)  # every reduction is against it
        t0 = time.perf_counter()
        w = self.load(data)
        folds = protocol_folds(w, self.protocol_name)
        paths = {m: np.zeros((len(w), w.path.shape[1], 3)) for m in models}
        inside = {m: np.zeros(len(w), bool) for m in models if m != NAIVE}
        tested = np.zeros(len(w), bool)
        fit_seconds = {m: 0.0 for m in models}
        with progress_bar(opts.show_progress) as bar:
            task = bar.add_task("fitting motion models", total=len(folds) * len(models))
            for name, train, test, groups in folds:
                tested[test] = True
                sub = w.take(test)
                X = motion_inputs(sub)
                for m in models:
                    bar.update(task, description=f"{m} · {self.protocol_name} · {name}")
                    model = make_model(m, self.protocol_name)  # (the first loads the registry: not a fit)
                    t = time.perf_counter()
                    fit_model(model, w, train, groups)
                    fit_seconds[m] += time.perf_counter() - t
                    paths[m][test] = model.paths(X, sub.path[:, 0])
                    if m in inside:
                        inside[m][test] = model.end_inside(paths[m][test], sub.path, sub.terrain)
                    bar.advance(task)
            if opts.learning_curve:
                bar.update(task, description="learning curve of gbm")
                curve = motion_curve(w)
        keep = np.flatnonzero(tested)
        true = w.path[keep]
        errors = {m: path_errors(paths[m][keep], true) for m in models}
        results = error_table(errors, NAIVE, w.terrain[keep], {m: v[keep] for m, v in inside.items()})
        pick = example_windows(w.terrain[keep], true)
        return MotionResults(
            dataset={
                "name": Path(w.source).name,
                "source": w.source,
                "n_windows": len(w),
                "n_sessions": int(len(np.unique(w.session))),
                "terrains": {t: int((w.terrain == t).sum()) for t in sorted(set(w.terrain))},
                "horizon_s": round((w.path.shape[1] - 1) * w.dt, 3),
                "wheel_radius_m": w.wheel_radius,
                "track_m": w.track,
            },
            protocol={
                "name": self.protocol_name,
                "folds": [f[0] for f in folds],
                "n_tested": int(tested.sum()),
                "naive": NAIVE,
            },
            results=results,
            timings={m: {"fit_seconds": s / len(folds)} for m, s in fit_seconds.items()},
            wall_seconds=time.perf_counter() - t0,
            learning_curve=curve if opts.learning_curve else {},
            examples={
                "true": true[pick],
                "terrain": list(w.terrain[keep][pick]),
                **{m: paths[m][keep][pick] for m in models},
            },
        )

    def evaluate(self, data, out, models=None, inputs=None, options: RunOptions | None = None, **settings):
        """Claim ``out``, run, then write results.json and the figures (errors per terrain and model; paths)."""
        from ..report.figures import motion_figures

        with claim(Path(out)):
            doc = self.run(data, models, inputs, options, **settings)
            with staged_dir(Path(out)) as stage:
                motion_figures(doc, stage)
                write_json_atomic(stage / "results.json", doc.to_json())
        return doc

    def result_lines(self, doc: MotionResults) -> list[str]:
        lines = [
            f"motion · {doc.dataset['name']} · {doc.protocol['n_tested']} windows tested · protocol "
            f"{doc.protocol['name']} ({len(doc.protocol['folds'])} folds); median errors over the "
            f"{doc.dataset['horizon_s']:g} s horizon, reduction against {NAIVE}"
        ]
        for r in doc.results:
            cover = f", 90 % interval holds {100 * r['coverage_90']:.1f} %" if "coverage_90" in r else ""
            lines.append(
                f"  {r['model']:>14} {r['terrain']:>8} (n {r['n']:>4}): {r['translation_error_median']:.3f} m "
                f"({100 * r['translation_reduction']:+.1f} %), {r['rotation_error_median']:.3f} rad "
                f"({100 * r['rotation_reduction']:+.1f} %){cover}"
            )
        if doc.learning_curve:
            cells = [
                f"{p['minutes_mean']:.1f} min {p['translation_error_median_mean']:.3f} m / "
                f"{p['rotation_error_median_mean']:.3f} rad"
                for p in doc.learning_curve["points"]
            ]
            lines.append(
                f"learning curve of {doc.learning_curve['model']}, 3 folds by {doc.learning_curve['unit']}: "
                + ", ".join(cells)
                + "; see learning_curve.png"
            )
        return lines

    # -- fit, score, predict ---------------------------------------------------------------------------------------

    auto_help = (
        "auto: gbm, gbm_drive, drive and drive_pooled compared on 3 grouped inner folds of your windows (sessions; else "
        f"blocks of {AUTO_BLOCK} windows of each session), without their intervals, the best by the mean of its two "
        "reductions against the naive model, trained on all: about 2x one gbm fit"
    )

    @classmethod
    def fit_choices(cls) -> tuple[str, ...]:
        return (*cls.models, AUTO)

    def auto_lines(self, report: dict) -> list[str]:
        return motion_report_lines(report)

    def fit_input(self, model: str) -> str:
        return "commands"

    def fit(self, data, out, model: str = AUTO, input: str = "commands", options: RunOptions | None = None, **settings):
        """One model on every window, saved with the robot's geometry and the terrains it knows; ``auto``: the
        candidates compared first on grouped inner folds of the same windows (:func:`choose_model`)."""
        opts = run_options(options, settings)
        check_names("model", [model], self.fit_choices())
        check_names("input", [input], self.inputs)
        w = self.load(data)
        report = None
        if model == AUTO:
            model, report = choose_model(w, show_progress=opts.show_progress)
        with progress_bar(opts.show_progress) as bar:
            bar.add_task(f"fitting {model} on {len(w)} windows", total=None)
            est = fit_model(make_model(model), w, np.arange(len(w)))
        meta = {
            "study": self.name,
            "input": input,
            "model": model,
            "dt": w.dt,
            "horizon": int(w.path.shape[1]),
            "wheel_radius": w.wheel_radius,
            "track": w.track,
            "terrains": sorted(set(w.terrain)),
            "trained_on": {"source": w.source, "n_windows": len(w), "sessions": sorted(set(w.session))},
            **({"auto": report} if report else {}),
        }
        save_model(est, Path(out), meta)
        return Path(out)

    @classmethod
    def onnx_document(cls, est, meta: dict, model_dir: Path) -> tuple[object, dict]:
        """The motion model as the graph of :mod:`deepterra.models.onnx_motion` (K candidate windows on terrain
        slots in; paths, half-widths and slip out), checked against the folder on a probe batch."""
        from ..models.onnx_motion import INPUTS, OUTPUTS, checked_motion_graph

        try:
            graph = checked_motion_graph(est, meta)
        except DeepterraError as exc:
            raise DeepterraError(f"{model_dir}: {exc}") from None
        doc = {
            "inputs": list(INPUTS),
            "outputs": list(OUTPUTS),
            "intervals": est.intervals,
            "dead_steps": est.dead_steps,
            "input_builder": "deepterra.models.onnx_motion (the graph's inputs: the commands, start state and pose, "
            "the terrain slots and each candidate's shares of them)",
        }
        return graph, doc

    def _answers(self, model_dir, data):
        est, meta = self.load_model(model_dir)
        w = self.load(data)
        if w.path.shape[1] != meta["horizon"]:
            raise DeepterraError(f"{data}: windows of {w.path.shape[1]} steps; the model answers {meta['horizon']}")
        X = motion_inputs(w)
        mix = {t: w.terrain == t for t in set(w.terrain)}  # each window on its own terrain
        _, pred, half = est.answer(X, mix, w.path[:, 0])
        return est, w, pred, half, make_model(NAIVE).paths(X, w.path[:, 0])

    def score(self, model_dir, data) -> dict:
        """DRIVE's median errors of the model and of the naive model on every window, the 90 % interval's coverage,
        pooled and per terrain (the manifest's)."""
        est, w, pred, half, naive = self._answers(model_dir, data)
        inside = {"model": (np.abs(end_errors(pred, w.path)) <= half).all(axis=1)} if est.intervals else {}
        rows = error_table(
            {"model": path_errors(pred, w.path), NAIVE: path_errors(naive, w.path)}, NAIVE, w.terrain, inside
        )
        pooled, *per_terrain = [r for r in rows if r["model"] == "model"]
        return {
            **{k: v for k, v in pooled.items() if k not in ("model", "terrain")},
            "per_terrain": {
                r["terrain"]: {k: v for k, v in r.items() if k not in ("model", "terrain")} for r in per_terrain
            },
        }

    def score_lines(self, res: dict) -> list[str]:
        head = (
            f"{res['n']} windows: translation {res['translation_error_median']:.3f} m (naive "
            f"{res['naive_translation_error_median']:.3f}), rotation {res['rotation_error_median']:.3f} rad (naive "
            f"{res['naive_rotation_error_median']:.3f})"
        )
        cover = (
            [f"90 % interval holds {100 * res['coverage_90']:.1f} % of the end poses"] if "coverage_90" in res else []
        )
        return [head, *cover]

    def predict(self, model_dir, data, out, min_confidence: float | None = None) -> Path:
        """Per window: the predicted end pose and its 90 % half-widths, the naive end pose, the true one."""
        if min_confidence is not None:
            raise DeepterraError(
                "min_confidence: a motion model answers poses, not classes", parameter="min_confidence"
            )
        est, w, pred, half, naive = self._answers(model_dir, data)
        end = w.path[:, -1]
        out = Path(out)
        with atomic_open(out, newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(
                ["session", "window", "terrain", "x", "y", "yaw", "half_forward", "half_lateral", "half_yaw"]
                + ["naive_x", "naive_y", "naive_yaw", "true_x", "true_y", "true_yaw"]
            )
            for i in range(len(w)):
                cells = [*pred[i, -1], *half[i], *naive[i, -1], *end[i]]
                wr.writerow([w.session[i], int(w.order[i]), w.terrain[i], *(f"{v:.4f}" for v in cells)])
        return out


@dataclass
class MotionAnswer:
    """What a planner reads for one command window: the path (T, 3: x, y [m], yaw [rad]) from the start pose, its
    end, the 90 % interval's half-widths about the end (forward, lateral [m], yaw [rad]; NaN for the naive model)
    and the mean slip of each body axis over the horizon (the ideal differential drive's velocity minus the
    predicted one: vx [m/s], vy [m/s], yaw rate [rad/s])."""

    path: np.ndarray
    end: np.ndarray
    half_widths: np.ndarray
    slip: np.ndarray


@dataclass
class MotionRollout:
    """K candidates' answers at once (:meth:`OnlineMotionEstimator.rollout`): their paths (K, T, 3), ends (K, 3), the
    90 % half-widths about each end (K, 3; NaN for the naive model) and each one's mean slip per body axis (K, 3)."""

    paths: np.ndarray
    ends: np.ndarray
    half_widths: np.ndarray
    slip: np.ndarray


class OnlineMotionEstimator:
    """A saved motion model answering one command window at a time, as ``motion predict`` answers a whole folder:
    ``answer(cmd_left, cmd_right, wheel_left, wheel_right, gyro_z, accel_x, terrain, start)``; the commands are the
    wheel speeds [rad/s] of each step of the horizon (``twist_to_wheels`` turns a body-velocity command into them)."""

    study = MotionStudy

    def __init__(self, model_dir: Path, compile: bool = False):
        """``compile``: a model of trees answers on their ONNX graph, the folder's saved one (checked against them
        when written), else built in memory and checked now (``runtime`` says which answers, ``compile_note`` why
        not the saved graph where it was asked)."""
        self.model, self.meta = MotionStudy().load_model(Path(model_dir), threads=1)
        self.compile_note, saved = None, False
        if compile and hasattr(self.model, "compile"):
            saved = getattr(self.model, "graph_", None) is not None
            why = self.model.compile()
            self.compile_note = why or (None if saved else "no saved graph (a folder fitted before): built at start")
        self.runtime = "onnxruntime (the exported file)" if getattr(self.model, "threads_set", False) else "folder"
        if getattr(self.model, "session_", None) is not None:
            self.runtime = "onnxruntime (the folder's saved graph)" if saved else "onnxruntime (built at start)"
        self.steps, self.dt = int(self.meta["horizon"]), float(self.meta["dt"])
        self.radius, self.track = float(self.meta["wheel_radius"]), float(self.meta["track"])
        self.terrains = list(self.meta["terrains"])
        # scikit-learn's trees wake OpenMP pools a window is too little work for; numpy and ONNX Runtime do not
        pools = self.runtime == "folder" and hasattr(self.model, "trees_")
        self._limit = one_thread(self.model) if pools else nullcontext

    @property
    def dead_steps(self) -> int:
        """The steps a command waits before the wheels answer it (the powertrain's delay): in a window, the commands
        before it are those already sent, which the model holds as the wheels' speed at the start."""
        return int(self.model.dead_steps)

    def twist_to_wheels(self, vx: float, omega: float) -> tuple[float, float]:
        """The wheel speeds [rad/s] of a body-velocity command (geometry_msgs/Twist: linear.x, angular.z)."""
        return (vx - omega * self.track / 2) / self.radius, (vx + omega * self.track / 2) / self.radius

    def answer(
        self,
        cmd_left,
        cmd_right,
        wheel_left: float,
        wheel_right: float,
        gyro_z: float = 0.0,
        accel_x: float = 0.0,
        terrain: str | dict[str, float] | None = None,
        start=(0.0, 0.0, 0.0),
    ) -> MotionAnswer:
        """The path a window of commands (a number each, or one per step of the horizon) drives from ``start``: the
        :meth:`rollout` of that one sequence (``terrain`` a name, or terrain probabilities)."""
        cmd = [np.broadcast_to(np.asarray(c, dtype=float), (self.steps,)) for c in (cmd_left, cmd_right)]
        r = self.rollout(cmd[0], cmd[1], wheel_left, wheel_right, gyro_z, accel_x, terrain, start)
        return MotionAnswer(path=r.paths[0], end=r.ends[0], half_widths=r.half_widths[0], slip=r.slip[0])

    def _inputs(self, cmd, state, k: int) -> MotionInputs:
        """The motion inputs of ``k`` windows from one state: (wheel left, right, gyro z, accel x); the terrain is
        the answer's (:meth:`.MotionModel.answer`)."""
        wl, wr, gz, ax = (np.full(k, float(v)) for v in state)
        return MotionInputs(
            cmd_left=cmd[0],
            cmd_right=cmd[1],
            wheel_left=wl,
            wheel_right=wr,
            gyro_z=gz,
            accel_x=ax,
            terrain=None,
            dt=self.dt,
            wheel_radius=self.radius,
            track=self.track,
        )

    def rollout(
        self,
        cmd_left=None,
        cmd_right=None,
        wheel_left: float = 0.0,
        wheel_right: float = 0.0,
        gyro_z: float = 0.0,
        accel_x: float = 0.0,
        terrain: str | dict[str, float] | None = None,
        start=(0.0, 0.0, 0.0),
        twist: tuple | None = None,
    ) -> MotionRollout:
        """K candidate command sequences from one state, in one call (a sampling planner's candidates): the wheel
        commands (K, T) per side [rad/s], or ``twist=(vx, omega)`` (K, T) each converted by the robot's geometry;
        ``terrain`` a name, or terrain probabilities (``{"sand": 0.7, "grass": 0.3}``: the answers on each terrain
        mixed by them, body velocities and half-widths alike). Each path equals :meth:`answer`'s for that sequence."""
        if twist is not None:
            vx, omega = (np.atleast_2d(np.asarray(v, dtype=float)) for v in twist)
            cmd_left, cmd_right = (
                (vx - omega * self.track / 2) / self.radius,
                (vx + omega * self.track / 2) / self.radius,
            )
        cmd = [np.atleast_2d(np.asarray(c, dtype=float)) for c in (cmd_left, cmd_right)]
        k = max(len(cmd[0]), len(cmd[1]))
        cmd = [np.broadcast_to(c, (k, self.steps)).copy() for c in cmd]
        mix = terrain if isinstance(terrain, dict) else {terrain: 1.0}
        if not sum(mix.values()) > 0 or any(p < 0 for p in mix.values()):
            raise DeepterraError(f"terrain probabilities {mix}: expected weights >= 0 with a positive sum")
        X = self._inputs(cmd, (wheel_left, wheel_right, gyro_z, accel_x), k)
        with self._limit():
            velocity, paths, half = self.model.answer(X, mix, np.asarray(start, float))
        slip = (idd(cmd[0], cmd[1], self.radius, self.track)[:, :-1] - velocity).mean(axis=1)
        return MotionRollout(paths=paths, ends=paths[:, -1], half_widths=half, slip=slip)

    def answer_window(self, w: MotionWindows, i: int, start=None) -> MotionAnswer:
        """The answer for window ``i`` of ``w``: its commands, its start state and terrain (from ``start``, the
        origin unless given)."""
        b = w.blocks
        state = [b[k][i, 0] for k in ("wheel_left", "wheel_right", "gyro_z", "accel_x")]
        return self.answer(
            b["cmd_left"][i],
            b["cmd_right"][i],
            *state,
            terrain=w.terrain[i],
            start=(0, 0, 0) if start is None else start,
        )


MotionStudy.online_estimator = OnlineMotionEstimator
