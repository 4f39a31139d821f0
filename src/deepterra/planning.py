"""A fitted motion model as the dynamics of a sampling planner: pytorch-mppi's MPPI (the MPPI most robotics users
start from; ``pip install 'deepterra[planning]'``), its candidates rolled out by the model in one call a cycle.

    from deepterra.planning import MotionPlanner, goal_cost
    planner = MotionPlanner("models/motion", goal_cost(goal=(4.0, 1.0)), samples=1000)
    for pose, wheels, imu in robot:                      # every 0.05 s (the model's step)
        planner.observe(*wheels, gyro_z=imu.wz, accel_x=imu.ax, terrain="sand")   # or {"sand": 0.7, "grass": 0.3}
        vx, omega = planner.command(pose)                # the twist to send now

The state MPPI sees is the pose ``(x, y, yaw)`` [m, m, rad] in the planner's frame; its action the body twist
``(vx, omega)`` [m/s, rad/s], held for one step of the model (its ``dt``) and turned into wheel speeds by the
robot's geometry. The horizon is the model's (40 steps of 0.05 s for DRIVE's windows). The robot's measured state
(the wheel speeds, yaw rate and forward acceleration at the start of the horizon, and the terrain) is what
:meth:`MotionPlanner.observe` last gave.

Why the model is not MPPI's step function: its answer for a step depends on the whole command window (the
powertrain's lag, the trees' slip over the horizon), so a step-wise ``dynamics(state, action)`` would call it once a
step for every step. Instead MPPI's own loop integrates the ideal differential drive of each candidate (cheap,
bookkeeping only: :meth:`MotionPlanner.dynamics`, over K samples), and the cost of every candidate is taken on the
motion model's paths of the whole sequence (:meth:`deepterra.studies.motion.OnlineMotionEstimator.rollout`, K
candidates in one call) through MPPI's terminal cost: the choice rests on the model's paths alone.

What is sent is the nominal sequence's twist at the model's dead time (the estimator's ``dead_steps``, the
powertrain's delay; 0 for the ideal drive), not its first: in a model's window the wheels answer no command before
the delay (they hold their speed: the commands already on their way), so MPPI's first twists move no candidate's
path and are noise, while the one at the delay is the first the wheels will follow, once the delay has passed — the
command to send now. Every candidate's twists before the dead time are
the ones already sent (:attr:`MotionPlanner.in_flight`), so that no candidate is scored on noise the robot will
never drive (a model whose slip reads the commands, as deepterra's trees, would otherwise answer them).

The candidates are pytorch-mppi's ``KMPPI`` (its MPPI with the twists drawn at a few support points and interpolated
between them): a robot's command over 2 s is smooth, and steps drawn independently would average out over the
horizon, leaving candidates whose paths barely differ and a first twist that is mostly noise.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import DeepterraError

#: The state and action layouts MPPI sees.
STATE = ("x", "y", "yaw")
ACTION = ("vx", "omega")


def _mppi():
    try:
        import torch
        from pytorch_mppi import KMPPI
        from pytorch_mppi.mppi import RBFKernel
    except ImportError:
        raise DeepterraError("planning needs pytorch-mppi: pip install 'deepterra[planning]'") from None
    return torch, KMPPI, RBFKernel


def goal_cost(goal, heading: float | None = None, weight_path: float = 0.1) -> Callable[[np.ndarray], np.ndarray]:
    """A cost of candidate paths (K, steps, 3): the end's distance to ``goal`` (x, y), its heading's error where one
    is given, and a tenth of the mean distance along the way (reach it, and soon)."""
    gx, gy = float(goal[0]), float(goal[1])

    def cost(paths: np.ndarray) -> np.ndarray:
        d = np.hypot(paths[..., 0] - gx, paths[..., 1] - gy)
        out = d[:, -1] + weight_path * d.mean(axis=1)
        if heading is not None:
            out = out + 0.5 * np.abs(np.angle(np.exp(1j * (paths[:, -1, 2] - heading))))
        return out

    return cost


class MotionPlanner:
    """MPPI (pytorch-mppi) whose candidates are scored on a motion model's paths (see the module's text).

    ``model``: a motion model folder (answered on its saved ONNX graph) or an online motion estimator; ``cost``: the
    cost of candidate paths (K, steps, 3) as an array (K,); ``noise``: the standard deviation of the candidates'
    twists about the nominal one (vx [m/s], omega [rad/s]); ``limits``: the largest twist (vx, omega) sent;
    ``support``: the twists drawn per candidate over the horizon (interpolated between); ``temperature``: MPPI's
    lambda, in the cost's units (metres for :func:`goal_cost`); ``send_step``: the step of the nominal sequence
    :meth:`command` sends (None: the model's dead time; 0: the first, as MPPI itself would); ``kernel_width``: the
    width [steps] of the kernel interpolating the twists between support points (None: their spacing)."""

    def __init__(
        self,
        model,
        cost: Callable[[np.ndarray], np.ndarray],
        samples: int = 1000,
        noise=(1.0, 1.0),
        limits=(2.0, 2.0),
        support: int = 5,
        temperature: float = 0.01,
        seed: int = 0,
        send_step: int | None = None,
        kernel_width: float | None = None,
    ):
        torch, KMPPI, RBFKernel = _mppi()
        if isinstance(model, (str, Path)):
            from .app.models import open_model

            model = open_model(model).online(compile=True)
        if not hasattr(model, "rollout"):
            raise DeepterraError(f"{model}: not a motion model (its estimator has no rollout)")
        self.est, self.cost, self.samples = model, cost, samples
        self.send_step = min(model.dead_steps if send_step is None else int(send_step), model.steps - 1)
        self.state = dict(wheel_left=0.0, wheel_right=0.0, gyro_z=0.0, accel_x=0.0, terrain=None)
        self.pose = np.zeros(3)
        torch.manual_seed(seed)
        limit = torch.tensor(limits, dtype=torch.float64)
        self.mppi = KMPPI(
            self.dynamics,
            lambda state, action: torch.zeros(len(state), dtype=torch.float64),
            nx=len(STATE),
            noise_sigma=torch.diag(torch.tensor(noise, dtype=torch.float64) ** 2),
            num_samples=samples,
            horizon=self.est.steps,
            lambda_=temperature,
            u_min=-limit,
            u_max=limit,
            terminal_state_cost=self._terminal_cost,
            num_support_pts=support,
            kernel=RBFKernel(sigma=self._kernel_width(support) if kernel_width is None else kernel_width),
        )
        self.last_paths: np.ndarray | None = None
        #: The twists sent and not yet answered by the wheels (the last ``send_step``, oldest first; none at rest).
        self.in_flight = np.zeros((self.send_step, len(ACTION)))

    def _kernel_width(self, support: int) -> float:
        """The interpolating kernel's width [steps]: the support points' spacing, so that the twists between two of
        them pass smoothly from one to the other (much narrower, they fall toward zero between the points)."""
        return (self.est.steps - 1) / max(support - 1, 1)

    def dynamics(self, state, action):
        """MPPI's step over K samples (``state`` (K, 3), ``action`` (K, 2)): the ideal differential drive of the
        twist for one step of the model; bookkeeping only, the cost is the model's (see the module's text)."""
        torch = _mppi()[0]
        dt = self.est.dt
        yaw = state[:, 2]
        step = torch.stack([action[:, 0] * torch.cos(yaw), action[:, 0] * torch.sin(yaw), action[:, 1]], dim=1)
        return state + dt * step

    def _terminal_cost(self, states, actions):
        """The cost of each candidate, on the motion model's paths of its whole twist sequence (actions (1, K, T, 2))."""
        torch = _mppi()[0]
        twist = actions[0].detach().cpu().numpy().astype(float)
        twist[:, : self.send_step] = self.in_flight  # the steps before the dead time: what was sent, for every one
        roll = self.est.rollout(twist=(twist[..., 0], twist[..., 1]), start=tuple(self.pose), **self.state)
        self.last_paths = roll.paths
        return torch.as_tensor(self.cost(roll.paths), dtype=torch.float64)

    def observe(self, wheel_left: float, wheel_right: float, gyro_z: float = 0.0, accel_x: float = 0.0, terrain=None):
        """The robot's measured state for the next command: wheel speeds [rad/s], yaw rate [rad/s], forward
        acceleration [m/s^2], and the terrain (a name, probabilities, or None: not told)."""
        self.state = dict(
            wheel_left=wheel_left, wheel_right=wheel_right, gyro_z=gyro_z, accel_x=accel_x, terrain=terrain
        )

    def command(self, pose) -> tuple[float, float]:
        """The twist (vx, omega) to send now from ``pose`` (x, y, yaw): MPPI's nominal sequence (shifted one step a
        call) at the model's dead time, the step whose command the wheels answer (see the module's text)."""
        torch = _mppi()[0]
        self.pose = np.asarray(pose, dtype=float)
        self.mppi.command(torch.as_tensor(self.pose, dtype=torch.float64))
        action = self.mppi.get_action_sequence()[self.send_step].detach().cpu().numpy().astype(float)
        if self.send_step:
            self.in_flight = np.vstack([self.in_flight[1:], action])
        return float(action[0]), float(action[1])
