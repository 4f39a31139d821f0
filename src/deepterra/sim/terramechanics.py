"""Rigid-wheel terramechanics after Bekker, Wong–Reece and Ishigami: forces and sinkage of a wheel
driven or braked, running straight or under a slip angle, vectorised over its states.

Sources of the formulas (angles from the vertical through the axle, positive forward):

* Pressure–sinkage (Bekker 1956; Wong 2008, *Theory of Ground Vehicles*, 4th ed., eq. 2.44):
  ``p = (k_c / b + k_phi) z^n``.
* Normal stress over the contact arc (Wong & Reece 1967, J. Terramechanics 4(1), Part I, eqs. 4–5):
  front region ``theta_m <= theta <= theta_1``: ``sigma = (k_c/b + k_phi) r^n (cos theta - cos theta_1)^n``;
  rear region ``theta_2 <= theta < theta_m``: the same with the equivalent front angle
  ``theta_1 - (theta - theta_2) / (theta_m - theta_2) (theta_1 - theta_m)``.
* Maximum-stress angle rising with driving slip (Wong & Reece 1967, Part I): ``theta_m = (a0 + a1 s) theta_1``;
  braked, ``(a0 + a2 |s|) theta_1`` (the rig authors tune it apart for skid, ``update_thetas.m``).
* Slip-sinkage: the sinkage exponent rises with slip, ``n(s) = n + n1 s`` driving (Ding et al. 2011,
  J. Terramechanics 48(1), 27–45) and ``n + n2 |s|`` braked (the rig's authors found skid sinks the wheel
  far more than driving slip: robomechanics/3d-terramechanics, ``sigma.m``); ``n2`` defaults to ``n1``.
* Kinematics under a slip angle ``beta`` (Ishigami, Miwa, Nagatani & Yoshida 2007, J. Field Robotics 24(3),
  233–250): the wheel's own frame has ``v_x = V cos beta`` along its heading and ``v_y = V sin beta`` across;
  the shear displacements of the soil under the rim are
  ``j_x = r_s [(theta_1 - theta) - (v_x / r omega)(sin theta_1 - sin theta)]`` and
  ``j_y = r_s (v_y / r omega)(theta_1 - theta)`` (their eqs. 10–11; at ``beta = 0`` the first is Wong & Reece's
  eq. 6), driven or braked.
* Shear: Mohr–Coulomb strength ``c + sigma tan(phi)`` mobilised by the Janosi–Hanamoto (1961) law
  ``tau = (c + sigma tan phi)(1 - exp(-|j| / K))`` on the resultant displacement, shared between the two
  directions as ``j_x / |j|`` and ``j_y / |j|`` (the strength bounds the resultant, as in the rig authors'
  ``tau_t.m`` / ``tau_l.m``).
* Side-wall bulldozing under a slip angle (Ishigami et al. 2007, eqs. 14–16, after Hegedus and Wong):
  ``R_b(h) = D1 (c h + D2 rho h^2 / 2)`` with ``D1 = cot X_c + tan(X_c + phi)``,
  ``D2 = cot X_c + cot^2 X_c / cot phi``, ``X_c = 45 deg - phi / 2`` (Wong 2008), acting on the side face
  at depth ``h(theta) = r (cos theta - cos theta_1)`` with lever ``r - h cos theta``, scaled by ``sin beta``.
* Integrated forces (Wong 2008, eqs. 2.71–2.73; Ishigami et al. 2007, eqs. 7–9, 13):
  ``W = r b ∫ (sigma cos theta + tau_x sin theta) dtheta``,
  ``DP = r b ∫ (tau_x cos theta - sigma sin theta) dtheta``,
  ``F_y = r b ∫ tau_y dtheta + sin beta ∫ R_b (r - h cos theta) dtheta``, ``T = r_s^2 b ∫ tau_x dtheta``.
* Sinkage: the ``z`` at which ``W(z, s, beta)`` equals the load (vertical force balance), by regula falsi
  (Illinois) up to ``Z_MAX`` radii (a braked or sideways-dragged wheel buries itself beyond its axle on the rig).

Slip as the rig defines it, on the travel speed ``V``: driving ``s = 1 - V / (omega r)`` (0..1); skid
``s = (omega r - V) / V`` (-1..0, -1 locked). Positive ``beta`` and ``F_y`` as the CMU rig reports them (its
lateral force is positive for a positive slip angle). Grousers are modelled by shearing at the grouser tips,
``r_s = r + h_g`` (a common simplification, e.g. Ding et al. 2011); their periodic engagement is in the
testbed model.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from ..errors import DeepterraError

N_GAUSS = 16  # Gauss–Legendre nodes on each side of the maximum-stress angle; test_sim checks the convergence
MAX_ROOT_STEPS = 40
Z_MAX = 1.5  # deepest sinkage solved for, in wheel radii (beyond it W(z) need not rise)


def _check(obj, name, value, lo=None, hi=None, lo_open=True):
    ok = True
    if lo is not None:
        ok &= value > lo if lo_open else value >= lo
    if hi is not None:
        ok &= value < hi
    if not ok or not np.isfinite(value):
        rng = f"{'(' if lo_open else '['}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'})"
        raise DeepterraError(f"{type(obj).__name__.lower()} parameter {name} = {value}: expected a value in {rng}")


@dataclass(frozen=True)
class Soil:
    """Bekker / Mohr–Coulomb / Janosi soil. SI units: k_c [N/m^(n+1)], k_phi [N/m^(n+2)], c [Pa], K [m]."""

    name: str
    n: float
    k_c: float
    k_phi: float
    c: float
    phi_deg: float
    K: float
    a0: float = 0.4  # Wong & Reece 1967: theta_m = (a0 + a1 s) theta_1
    a1: float = 0.15
    a2: float = 0.0  # skid: theta_m = (a0 + a2 |s|) theta_1 (a braked wheel's peak stress moves forward)
    rebound: float = 0.0  # theta_2 = -rebound * theta_1 (0: no rebound behind the wheel)
    n1: float = 0.0  # Ding et al. 2011: n(s) = n + n1 s, driving
    n2: float | None = None  # skid: n(s) = n + n2 |s|; None: as n1
    n3: float = 0.0  # under a slip angle: n + n3 (1 - cos beta) (empirical, fitted to the CMU rig)
    fade: float = 1.0  # the contact's fore-aft asymmetry scales with cos(beta)^fade (fitted to the CMU rig)
    rho: float = 1.5e4  # unit weight [N/m^3] of the soil the side wall bulldozes (Wong 2008: dry sand ~15 kN/m^3)
    source: str = ""

    def __post_init__(self):
        _check(self, "n", self.n, 0, 3)
        _check(self, "k_c", self.k_c, 0, None, lo_open=False)
        _check(self, "k_phi", self.k_phi, 0, None, lo_open=False)
        if self.k_c == 0 and self.k_phi == 0:
            raise DeepterraError(
                "soil parameters k_c and k_phi are both 0: expected a positive pressure-sinkage modulus"
            )
        _check(self, "c", self.c, 0, None, lo_open=False)
        _check(self, "phi_deg", self.phi_deg, 0, 90)
        _check(self, "K", self.K, 0, 1)
        _check(self, "a0", self.a0, 0, 1)
        _check(self, "a1", self.a1, -1, 1)
        _check(self, "a2", self.a2, -1, 1)
        _check(self, "rebound", self.rebound, 0, 1, lo_open=False)
        _check(self, "n1", self.n1, -1, 3)
        if self.n2 is not None:
            _check(self, "n2", self.n2, -1, 3)
        _check(self, "n3", self.n3, -1, 3)
        _check(self, "rho", self.rho, 0, 1e6, lo_open=False)
        _check(self, "fade", self.fade, 0, 10)

    @property
    def skid_n1(self) -> float:
        return self.n1 if self.n2 is None else self.n2


@dataclass(frozen=True)
class Wheel:
    """Rigid wheel: radius and width [m]; optional grousers (height [m], count)."""

    name: str
    radius: float
    width: float
    grouser_height: float = 0.0
    grousers: int = 0
    source: str = ""

    def __post_init__(self):
        _check(self, "radius", self.radius, 0, 10)
        _check(self, "width", self.width, 0, 10)
        _check(self, "grouser_height", self.grouser_height, 0, self.radius, lo_open=False)
        if self.grousers < 0:
            raise DeepterraError(f"wheel parameter grousers = {self.grousers}: expected a count >= 0")

    @property
    def shear_radius(self) -> float:
        return self.radius + self.grouser_height


def replace(obj, **changes):
    """A copy with some parameters changed (validated again)."""
    known = {f.name for f in fields(obj)}
    unknown = set(changes) - known
    if unknown:
        raise DeepterraError(
            f"{type(obj).__name__.lower()}: unknown parameter {sorted(unknown)[0]!r}; "
            f"expected one of {', '.join(sorted(known - {'name', 'source'}))}"
        )
    return type(obj)(**{**{f.name: getattr(obj, f.name) for f in fields(obj)}, **changes})


class Contact(NamedTuple):
    """Forces on the wheel [N] and its driving torque [N m] at one sinkage."""

    load: np.ndarray  # W, vertical
    drawbar_pull: np.ndarray  # along the wheel's heading, forward positive
    lateral_force: np.ndarray  # across it, positive for a positive slip angle (the rig's sign)
    torque: np.ndarray


class Steady(NamedTuple):
    """The steady state at a vertical load: the sinkage [m] that carries it and the forces there."""

    sinkage: np.ndarray
    drawbar_pull: np.ndarray
    lateral_force: np.ndarray
    torque: np.ndarray
    load: np.ndarray


def rim_speed_ratio(s):
    """``q = r omega / V`` of the rig's slip (driving ``1 / (1 - s)``, skid ``1 + s``)."""
    s = np.asarray(s, float)
    return np.where(s >= 0, 1 / np.maximum(1 - s, 1e-3), 1 + s)


@lru_cache(maxsize=8)
def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return (x + 1) / 2, w / 2


def contact_forces(z, s, soil: Soil, wheel: Wheel, slip_angle=0.0) -> Contact:
    """Forces at sinkage z [m], slip s and slip angle [rad] (arrays, broadcast together)."""
    z, s, beta = np.broadcast_arrays(np.asarray(z, float), np.asarray(s, float), np.asarray(slip_angle, float))
    r, b, rs = wheel.radius, wheel.width, wheel.shear_radius
    t, wt = _gauss(N_GAUSS)
    theta1 = np.arccos(np.clip(1 - z / r, -1, 1))[..., None]
    # The contact's fore-aft asymmetry comes from the forward travel: it fades with cos(beta)^fade, and a wheel
    # dragged sideways (beta = 90 deg) presses a symmetric rut, its rear angle -theta_1, its peak at the bottom.
    ahead = (np.abs(np.cos(beta)) ** soil.fade)[..., None]
    theta2 = -(soil.rebound * ahead + 1 - ahead) * theta1
    peak = soil.a0 + np.where(s >= 0, soil.a1, soil.a2) * np.abs(s)
    theta_m = np.clip(ahead * peak[..., None] * theta1, theta2, theta1)
    # Gauss–Legendre over the rear [theta_2, theta_m] and the front [theta_m, theta_1] apart: the stress has a
    # kink at theta_m. The rear's equivalent front angle runs linearly from theta_1 down to theta_m, so with
    # nodes symmetric about the middle the rear's stresses are the front's in reverse order.
    front = theta_m + (theta1 - theta_m) * t
    theta = np.concatenate([theta2 + (theta_m - theta2) * t, front], axis=-1)
    weight = np.concatenate([(theta_m - theta2) * wt, (theta1 - theta_m) * wt], axis=-1)
    cos, sin, cos1, sin1 = np.cos(theta), np.sin(theta), np.cos(theta1), np.sin(theta1)
    n = soil.n + np.where(s >= 0, soil.n1, soil.skid_n1) * np.abs(s) + soil.n3 * (1 - np.abs(np.cos(beta)))
    n = np.maximum(n, 0.05)[..., None]
    sigma_front = (soil.k_c / b + soil.k_phi) * r**n * np.maximum(cos[..., N_GAUSS:] - cos1, 0.0) ** n
    sigma = np.concatenate([sigma_front[..., ::-1], sigma_front], axis=-1)
    # Sheared since the rim turned to it, time (theta_1 - theta) / omega, driven or braked (Wong & Reece;
    # Ishigami); a locked wheel shears without bound. (Integrating over the time the wheel takes to travel over
    # a braked element instead, finite when locked, predicted the held-out rig trials worse: BENCHMARKS.md.)
    q = np.maximum(rim_speed_ratio(s), 1e-3)[..., None]
    jx = rs * ((theta1 - theta) - np.cos(beta)[..., None] / q * (sin1 - sin))
    jy = rs * np.sin(beta)[..., None] / q * (theta1 - theta)
    j = np.sqrt(jx * jx + jy * jy)
    tau = (soil.c + sigma * np.tan(np.radians(soil.phi_deg))) * -np.expm1(-j / soil.K)
    share = tau / np.maximum(j, 1e-300)  # j = 0 only where tau = 0
    tau_x, tau_y = share * jx, share * jy
    W = r * b * ((sigma * cos + tau_x * sin) * weight).sum(-1)
    DP = r * b * ((tau_x * cos - sigma * sin) * weight).sum(-1)
    T = rs * rs * b * (tau_x * weight).sum(-1)
    # Side-wall bulldozing on its own nodes: the wall reaches no higher than the axle (|theta| <= 90 deg), as
    # the rig authors' R_b.m has it, front and rear alike.
    phi = np.radians(soil.phi_deg)
    x_c = np.pi / 4 - phi / 2
    d1 = 1 / np.tan(x_c) + np.tan(x_c + phi)
    d2 = 1 / np.tan(x_c) + np.tan(phi) / np.tan(x_c) ** 2
    top, bottom = np.minimum(theta1, np.pi / 2), np.maximum(theta2, -np.pi / 2)
    wall = bottom + (top - bottom) * t
    h = r * np.maximum(np.cos(wall) - cos1, 0.0)
    bulldoze = (d1 * (soil.c * h + d2 * soil.rho * h * h / 2) * (r - h * np.cos(wall)) * (top - bottom) * wt).sum(-1)
    Fy = r * b * (tau_y * weight).sum(-1) + np.sin(beta) * bulldoze
    return Contact(W, DP, Fy, T)


def solve_sinkage(load, s, soil: Soil, wheel: Wheel, slip_angle=0.0, rtol: float = 1e-6, bury=False) -> Steady:
    """Sinkage z [m] balancing the vertical load [N] at slip s and slip angle [rad], vectorised: the vertical
    force within ``rtol`` of the load. A load the soil cannot bear within ``Z_MAX`` radii is an error, or with
    ``bury`` the wheel sits at ``Z_MAX`` (what a fit needs of a trial state the soil being tried cannot carry)."""
    load, s, beta = np.broadcast_arrays(np.asarray(load, float), np.asarray(s, float), np.asarray(slip_angle, float))
    if (load <= 0).any():
        raise DeepterraError(f"wheel load must be > 0 N, got {load.min()}")
    lo, hi = np.zeros(load.shape), np.full(load.shape, wheel.radius * Z_MAX)
    f_lo = -load  # W(0) = 0
    deepest = contact_forces(hi, s, soil, wheel, beta)
    f_hi = deepest.load - load
    buried = f_hi < 0
    if bury:
        f_hi = np.where(buried, load, f_hi)  # a bracket that converges to z = Z_MAX r
    elif buried.any():
        raise DeepterraError(
            f"load {load.max():.0f} N exceeds what soil {soil.name!r} bears under a {wheel.radius} m "
            f"wheel sunk {Z_MAX} radii: expected a lighter load or a stiffer soil"
        )
    # Regula falsi with the Illinois step (Dowell & Jarratt 1971): W(z) is smooth and rising, so a handful of
    # force evaluations replace bisection's twenty.
    side = np.zeros(load.shape)
    for _ in range(MAX_ROOT_STEPS):
        z = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        c = contact_forces(z, s, soil, wheel, beta)
        f = np.where(buried, 0.0, c.load - load)
        if (np.abs(f) <= rtol * load).all():
            break
        below = f < 0
        lo, hi = np.where(below, z, lo), np.where(below, hi, z)
        f_lo, f_hi = (
            np.where(below, f, np.where(side > 0, 0.5 * f_lo, f_lo)),
            np.where(below, np.where(side < 0, 0.5 * f_hi, f_hi), f),
        )
        side = np.where(below, -1.0, 1.0)
    if buried.any():
        z = np.where(buried, wheel.radius * Z_MAX, z)
        c = Contact(*(np.where(buried, d, v) for d, v in zip(deepest, c)))
    return Steady(z, c.drawbar_pull, c.lateral_force, c.torque, c.load)


@dataclass
class WheelTable:
    """Steady-state solution at one slip angle tabulated over slip x load, bilinear look-up: fast enough for
    time series."""

    slip: np.ndarray
    load: np.ndarray
    sinkage: np.ndarray
    drawbar: np.ndarray
    lateral: np.ndarray
    torque: np.ndarray
    slip_angle: float = 0.0  # deg

    @classmethod
    def build(
        cls,
        soil: Soil,
        wheel: Wheel,
        slip=(-0.6, 0.99),
        load=(50.0, 1000.0),
        n_slip: int = 80,
        n_load: int = 24,
        slip_angle: float = 0.0,  # deg
    ):
        sg = np.linspace(*slip, n_slip)
        lg = np.linspace(*load, n_load)
        S, L = np.meshgrid(sg, lg, indexing="ij")
        st = solve_sinkage(L, S, soil, wheel, np.radians(slip_angle))
        return cls(sg, lg, st.sinkage, st.drawbar_pull, st.lateral_force, st.torque, slip_angle)

    def __call__(self, s, load) -> Steady:
        """The steady state at each (s, load); values outside the grid are clamped to it."""
        s = np.clip(np.asarray(s, float), self.slip[0], self.slip[-1])
        load = np.clip(np.asarray(load, float), self.load[0], self.load[-1])
        fi = (s - self.slip[0]) / (self.slip[1] - self.slip[0])
        fj = (load - self.load[0]) / (self.load[1] - self.load[0])
        i = np.clip(fi.astype(int), 0, len(self.slip) - 2)
        j = np.clip(fj.astype(int), 0, len(self.load) - 2)
        u, v = fi - i, fj - j

        def interp(tab):
            return (
                (1 - u) * (1 - v) * tab[i, j]
                + u * (1 - v) * tab[i + 1, j]
                + (1 - u) * v * tab[i, j + 1]
                + u * v * tab[i + 1, j + 1]
            )

        return Steady(interp(self.sinkage), interp(self.drawbar), interp(self.lateral), interp(self.torque), load)
