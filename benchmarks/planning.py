"""Closed loop: pytorch-mppi's MPPI planning at 20 Hz with three dynamics — the naive ideal drive of the commands,
DRIVE's model, deepterra's — driving a **simulated** robot on sand. The world is a motion model of another family
(DRIVE's model) fitted on one of the shared sand sessions; the planners' models never saw that session (they are
fitted on every other session, the other sand session among them). The world is simulated: a model's answer, one
0.05 s step at a time, from its own powertrain's wheel speeds, each side following the command sent its fitted
delay ago (the Warthog's dead time, 6-8 steps). Each planner sends its nominal sequence's twist at its model's dead
time (``MotionPlanner``'s default); one row sends the first twist instead, as MPPI itself would.

    python benchmarks/bench.py planning [--samples 1000] [--seeds 1] [--json]

Two tasks: follow a circle of 2 m radius at 0.8 m/s (the tracking error: the robot's distance to the circle, mean
and 95th percentile over 20 s; the mean after the first 5 s, once under way, beside), and reach three goals in turn (reached within 0.3 m, and the time it took; 15 s
each at most). Each planner's cycle time (its MPPI command, the model's rollout of every candidate inside) on this
machine's two cores, against the 50 ms of a 20 Hz cycle.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DT, HZ = 0.05, 20
CIRCLE_RADIUS, CIRCLE_SPEED, CIRCLE_SECONDS = 2.0, 0.8, 20.0
GOALS = ((3.0, 1.0), (3.0, -2.0), (0.0, 0.0))
GOAL_SECONDS, GOAL_RADIUS = 15.0, 0.3
PLANNERS = ("idd", "drive", "gbm")
#: The rows: (label, the planner's model, its MotionPlanner settings beyond the defaults): the three dynamics, then
#: the defaults' alternatives on DRIVE's model: MPPI's own first twist sent instead of the one at the dead time, and
#: that with the narrow kernel of before (2 steps: the twists fall toward zero between support points).
ROWS = (
    ("idd", "idd", {}),
    ("drive", "drive", {}),
    ("gbm", "gbm", {}),
    ("drive, first twist sent", "drive", {"send_step": 0}),
    ("drive, first twist, kernel 2 steps", "drive", {"send_step": 0, "kernel_width": 2.0}),
)


class World:
    """The simulated robot: a motion model's answer for the command held, one step at a time, from the wheel speeds
    its own powertrain gives: each side follows the command sent its delay ago (the robot at rest was sent zero) by
    a first-order lag, clipped to the speeds it saw."""

    def __init__(self, est):
        self.est, self.train = est, est.model.powertrain_
        self.pose, self.wheels, self.gyro, self.accel = np.zeros(3), np.zeros(2), 0.0, 0.0
        self.sent = [np.zeros(2)] * (max(self.train.delay) + 1)  # the commands sent, the latest last

    def step(self, vx: float, omega: float) -> None:
        left, right = self.est.twist_to_wheels(vx, omega)
        a = self.est.answer(left, right, *self.wheels, self.gyro, self.accel, terrain="sand", start=tuple(self.pose))
        previous = self.pose
        self.pose = a.path[1]
        self.sent = [*self.sent[1:], np.array([left, right])]
        cmd = np.array([self.sent[-1 - d][side] for side, d in enumerate(self.train.delay)])
        gain = 1 - np.exp(-DT / np.array(self.train.tau))
        self.wheels = np.clip(self.wheels + gain * (cmd - self.wheels), self.train.low, self.train.high)
        speed = np.hypot(*(self.pose[:2] - previous[:2])) / DT
        self.gyro = float(np.angle(np.exp(1j * (self.pose[2] - previous[2])))) / DT
        self.accel, self._speed = (speed - getattr(self, "_speed", 0.0)) / DT, speed


def circle_cost(clock: list):
    """Candidate paths against the circle's points over the horizon, from the time now (``cost.clock[0]``, set by
    the caller each cycle)."""

    def cost(paths: np.ndarray) -> np.ndarray:
        steps = paths.shape[1]
        t = cost.clock[0] + DT * np.arange(steps)
        angle = CIRCLE_SPEED * t / CIRCLE_RADIUS
        ref = np.stack([CIRCLE_RADIUS * np.sin(angle), CIRCLE_RADIUS * (1 - np.cos(angle))], axis=-1)
        return np.hypot(*(paths[..., :2] - ref[None]).transpose(2, 0, 1)).mean(axis=1)

    cost.clock = clock
    return cost


def _models(tmp: Path):
    """The world (DRIVE's model on one sand session) and the planners' models (on every other session)."""
    from deepterra.data.drive import load_drive_windows
    from deepterra.data.sources import resolve
    from deepterra.models.persist import save_model
    from deepterra.studies.motion import OnlineMotionEstimator, fit_model, make_model

    w = load_drive_windows(resolve("drive"))
    sand = sorted({s for s, t in zip(w.session, w.terrain) if t == "sand"})
    world_rows, other_rows = np.flatnonzero(w.session == sand[0]), np.flatnonzero(w.session != sand[0])
    meta = {
        "study": "motion",
        "dt": w.dt,
        "horizon": int(w.path.shape[1]),
        "wheel_radius": w.wheel_radius,
        "track": w.track,
        "terrains": sorted(set(w.terrain)),
    }
    folders = {}
    for name, rows in (("world", world_rows), *((p, other_rows) for p in PLANNERS)):
        model = "drive" if name == "world" else name
        est = fit_model(make_model(model), w, rows)
        save_model(est, tmp / name, {**meta, "input": "commands", "model": model})
        folders[name] = tmp / name
    return {k: OnlineMotionEstimator(v, compile=True) for k, v in folders.items()}, sand[0]


def _drive(planner, world, seconds: float, done=None) -> dict:
    """Drive ``world`` by ``planner`` for ``seconds`` (or until ``done(pose)``): the poses and the cycle times."""
    poses, cycles = [], []
    for _ in range(int(seconds * HZ)):
        planner.observe(*world.wheels, gyro_z=world.gyro, accel_x=world.accel, terrain="sand")
        t = time.perf_counter()
        vx, omega = planner.command(world.pose)
        cycles.append(time.perf_counter() - t)
        world.step(vx, omega)
        poses.append(world.pose.copy())
        if done is not None and done(world.pose):
            break
    return {"poses": np.array(poses), "cycles": np.array(cycles)}


def _circle(planner, world) -> dict:
    """Follow the circle for :data:`CIRCLE_SECONDS`: the robot's distance to it, and the cycle times."""
    poses, cycles = [], []
    for k in range(int(CIRCLE_SECONDS * HZ)):
        planner.cost.clock[0] = k * DT
        out = _drive(planner, world, DT)
        poses.append(out["poses"][-1])
        cycles += list(out["cycles"])
    poses = np.array(poses)
    error = np.abs(np.hypot(poses[:, 0], poses[:, 1] - CIRCLE_RADIUS) - CIRCLE_RADIUS)
    return {"error": error, "cycles": cycles}


def run(as_json: bool = False, samples: int = 1000, seeds: int = 1):
    from deepterra.planning import MotionPlanner, goal_cost

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        models, world_session = _models(Path(tmp))
        for name, model, settings in ROWS:
            errors, cycles, reached, seconds, finals = [], [], 0, [], []
            for seed in range(seeds):
                cost = circle_cost([0.0])
                planner = MotionPlanner(models[model], cost, samples=samples, seed=seed, **settings)
                out = _circle(planner, World(models["world"]))
                errors.append(out["error"])
                cycles += out["cycles"]
                world = World(models["world"])
                for goal in GOALS:
                    planner = MotionPlanner(models[model], goal_cost(goal), samples=samples, seed=seed, **settings)
                    near = lambda pose, g=goal: np.hypot(pose[0] - g[0], pose[1] - g[1]) < GOAL_RADIUS  # noqa: E731
                    out = _drive(planner, world, GOAL_SECONDS, near)
                    hit = bool(near(out["poses"][-1]))
                    reached += hit
                    seconds.append(len(out["poses"]) * DT if hit else float("nan"))
                    finals.append(float(np.hypot(*(out["poses"][-1][:2] - np.array(goal)))))
                    cycles += list(out["cycles"])
            error = np.concatenate(errors)
            after = np.concatenate([e[int(5 * HZ) :] for e in errors])
            row = {"planner": name, "world": f"drive on {world_session}", "samples": samples, "seeds": seeds}
            row |= {
                "tracking_error_mean": float(error.mean()),
                "tracking_error_p95": float(np.quantile(error, 0.95)),
                "tracking_error_mean_after_5s": float(after.mean()),
                "tracking_error_mean_per_seed": [float(e.mean()) for e in errors],
                "reached": reached,
                "goals": len(GOALS) * seeds,
                "seconds": seconds,
                "final_distance": finals,
                "cycle_ms_median": 1e3 * float(np.median(cycles)),
                "cycle_ms_p95": 1e3 * float(np.quantile(cycles, 0.95)),
            }
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    if as_json:
        print(json.dumps(rows, indent=1))
        return
    print(
        f"**Closed loop, simulated** (MPPI, {samples} candidates, 20 Hz; the world: DRIVE's model fitted on "
        f"{world_session}, a session no planner's model saw; {seeds} seed(s) of MPPI's sampling)\n"
    )
    print(
        "| planner's dynamics | circle: tracking error mean / p95, m | after 5 s, mean | goals reached | mean "
        "seconds to one reached | cycle ms median / p95 |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        secs = [t for t in r["seconds"] if t == t]
        print(
            f"| {r['planner']} | {r['tracking_error_mean']:.3f} / {r['tracking_error_p95']:.3f} | "
            f"{r['tracking_error_mean_after_5s']:.3f} | {r['reached']} of {r['goals']} | "
            f"{np.mean(secs) if secs else float('nan'):.1f} | {r['cycle_ms_median']:.0f} / {r['cycle_ms_p95']:.0f} |"
        )
