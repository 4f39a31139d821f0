"""Rigid-wheel terramechanics after Bekker and Wong–Reece, vectorised over slip and load.

Sources of the formulas (angles from the vertical through the axle, positive forward):

* Pressure–sinkage (Bekker 1956; Wong 2008, *Theory of Ground Vehicles*, 4th ed., eq. 2.44):
  ``p = (k_c / b + k_phi) z^n``.
* Normal stress over the contact arc (Wong & Reece 1967, J. Terramechanics 4(1), Part I, eqs. 4–5):
  front region ``theta_m <= theta <= theta_1``: ``sigma = (k_c/b + k_phi) r^n (cos theta - cos theta_1)^n``;
  rear region ``theta_2 <= theta < theta_m``: the same with the equivalent front angle
  ``theta_1 - (theta - theta_2) / (theta_m - theta_2) (theta_1 - theta_m)``.
* Maximum-stress angle rising with slip (Wong & Reece 1967, Part I): ``theta_m = (a0 + a1 s) theta_1``.
* Shear: Mohr–Coulomb strength ``c + sigma tan(phi)`` mobilised by the Janosi–Hanamoto (1961) law
  ``tau = (c + sigma tan phi)(1 - exp(-j / K))`` with shear displacement
  ``j(theta) = r_s [(theta_1 - theta) - (1 - s)(sin theta_1 - sin theta)]`` (Wong & Reece 1967, eq. 6).
* Integrated forces (Wong 2008, eqs. 2.71–2.73; Iagnemma & Dubowsky 2004, *Mobile Robots in Rough Terrain*):
  ``W = r b ∫ (sigma cos theta + tau sin theta) dtheta``,
  ``DP = r b ∫ (tau cos theta - sigma sin theta) dtheta``, ``T = r_s^2 b ∫ tau dtheta``.
* Slip-sinkage: the sinkage exponent rises with slip, ``n(s) = n + n1 |s|`` (Ding et al. 2011,
  J. Terramechanics 48(1), 27–45); ``n1 = 0`` gives the classical model.
* Sinkage: the ``z`` at which ``W(z, s)`` equals the load (vertical force balance), by bisection.

Slip ``s = 1 - v / (omega r)`` for driving (0..1); skid ``s = (omega r - v) / v`` (-1..0).
Grousers are modelled by shearing at the grouser tips, ``r_s = r + h_g`` (a common simplification,
e.g. Ding et al. 2011, J. Terramechanics 48(1)); their periodic engagement is in the testbed model.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..errors import DeepterraError

N_THETA = 121  # integration points over the contact arc; see test_terramechanics for the convergence check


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
    rebound: float = 0.0  # theta_2 = -rebound * theta_1 (0: no rebound behind the wheel)
    n1: float = 0.0  # Ding et al. 2011: n(s) = n + n1 |s|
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
        _check(self, "rebound", self.rebound, 0, 1, lo_open=False)
        _check(self, "n1", self.n1, -1, 3)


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


def contact_forces(z, s, soil: Soil, wheel: Wheel):
    """Vertical force W, drawbar pull DP [N] and driving torque T [N m] at sinkage z [m] and slip s (arrays)."""
    z, s = np.broadcast_arrays(np.asarray(z, float), np.asarray(s, float))
    r, b, rs = wheel.radius, wheel.width, wheel.shear_radius
    theta1 = np.arccos(np.clip(1 - z / r, -1, 1))[..., None]
    theta2 = -soil.rebound * theta1
    theta_m = (soil.a0 + soil.a1 * np.clip(s, 0, 1))[..., None] * theta1
    u = np.linspace(0.0, 1.0, N_THETA)
    theta = theta2 + (theta1 - theta2) * u
    n = np.maximum(soil.n + soil.n1 * np.abs(s), 0.05)[..., None]
    k = (soil.k_c / b + soil.k_phi) * r**n
    front = theta >= theta_m
    equiv = np.where(front, theta, theta1 - (theta - theta2) / np.maximum(theta_m - theta2, 1e-12) * (theta1 - theta_m))
    sigma = k * np.maximum(np.cos(equiv) - np.cos(theta1), 0.0) ** n
    j = rs * ((theta1 - theta) - (1 - s[..., None]) * (np.sin(theta1) - np.sin(theta)))
    tau = np.sign(j) * (soil.c + sigma * np.tan(np.radians(soil.phi_deg))) * (1 - np.exp(-np.abs(j) / soil.K))
    dtheta = (theta1 - theta2)[..., 0] / (N_THETA - 1)
    integ = lambda f: np.trapezoid(f, dx=1.0, axis=-1) * dtheta  # noqa: E731
    W = r * b * integ(sigma * np.cos(theta) + tau * np.sin(theta))
    DP = r * b * integ(tau * np.cos(theta) - sigma * np.sin(theta))
    T = rs * rs * b * integ(tau)
    return W, DP, T


def solve_sinkage(load, s, soil: Soil, wheel: Wheel, tol: float = 1e-7):
    """Sinkage z [m] balancing the vertical load [N] at slip s, with its DP and T; vectorised bisection."""
    load, s = np.broadcast_arrays(np.asarray(load, float), np.asarray(s, float))
    if (load <= 0).any():
        raise DeepterraError(f"wheel load must be > 0 N, got {load.min()}")
    lo = np.zeros(load.shape)
    hi = np.full(load.shape, wheel.radius * 0.999)
    W_hi, _, _ = contact_forces(hi, s, soil, wheel)
    if (W_hi < load).any():
        raise DeepterraError(
            f"load {load.max():.0f} N exceeds what soil {soil.name!r} bears under a {wheel.radius} m "
            f"wheel even fully sunk: expected a lighter load or a stiffer soil"
        )
    for _ in range(int(np.ceil(np.log2(wheel.radius / tol)))):
        mid = 0.5 * (lo + hi)
        W, _, _ = contact_forces(mid, s, soil, wheel)
        below = W < load
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    z = 0.5 * (lo + hi)
    W, DP, T = contact_forces(z, s, soil, wheel)
    return z, DP, T, W


@dataclass
class WheelTable:
    """Steady-state solution tabulated over slip x load, bilinear look-up: fast enough for time series."""

    slip: np.ndarray
    load: np.ndarray
    sinkage: np.ndarray
    drawbar: np.ndarray
    torque: np.ndarray

    @classmethod
    def build(
        cls, soil: Soil, wheel: Wheel, slip=(-0.6, 0.99), load=(50.0, 1000.0), n_slip: int = 80, n_load: int = 24
    ):
        sg = np.linspace(*slip, n_slip)
        lg = np.linspace(*load, n_load)
        S, L = np.meshgrid(sg, lg, indexing="ij")
        z, dp, t, _ = solve_sinkage(L, S, soil, wheel)
        return cls(sg, lg, z, dp, t)

    def __call__(self, s, load):
        """(sinkage, drawbar pull, torque) at each (s, load); values outside the grid are clamped to it."""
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

        return interp(self.sinkage), interp(self.drawbar), interp(self.torque)
